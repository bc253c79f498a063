"""One front over every raw source: a trial's walker streams and Xsens, whatever holds them.

The pipeline knows sources only through `RawTrialSource`: it finds them (`find_subjects`, one
call per kind in `SOURCE_KINDS`), stamps their input files, reads them into a `RawTrial` and
names them in synced/index.parquet and sync.json. Two kinds exist:

- `BagTrialSource`: raw/S01/T01/ holding the walker's bag (ROS 1 .bag, ROS 2 folder, .mcap or
  .db3, read with rosbags' AnyReader) and xsens.mvnx;
- `ExportTrialSource`: a trial of a WALKit folder export (a folder or zip, sync/folder_export/):
  the gait camera's video and depth frames, a start stamp, the MVNX or MVN Excel export, and
  the walker's bag when it is kept beside them.

Adding a kind of raw source is one class with these methods, listed in `SOURCE_KINDS`, and
the module of the files it reads. A kind with a table of its own in raw/acquisition.toml names
it (`TABLE`) and reads it (`read_table`: its keys, types and defaults); `read_source_options`
gives each kind its options, which reach its `find_subjects` (docs/internals.md, "Adding a raw
source"). Its walker topics, if it has any, are read by role through sync/roles.py.
"""

from __future__ import annotations

import os
import tomllib
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, ClassVar, Final, Protocol

import numpy as np

from walkit_data import contracts
from walkit_data.contracts import BAG_FILE, NS_PER_S, ROS2_BAG_DIR
from walkit_data.sync.bags import find_bag
from walkit_data.sync.camera import CameraMessages
from walkit_data.sync.errors import SyncError
from walkit_data.sync.folder_export import (
    ZIP_SEPARATOR,
    DepthStream,
    ExportLayout,
    ExportTrial,
    ExportVideo,
    WalkitExport,
    find_exports,
)
from walkit_data.sync.naming import NamingError, canonical_subject, canonical_trial, check_unique
from walkit_data.sync.trial import (
    XSENS_CHANNELS,
    XSENS_OPTIONAL,
    XSENS_SEGMENTS,
    AcquisitionConfig,
    WalkerStreams,
    XsensStreams,
    read_walker,
    read_xsens,
    xsens_from_recording,
)


@dataclass(frozen=True)
class SourceNames:
    """A trial as raw/ names it (synced/index.parquet source_* columns, sync.json `source`)."""

    subject: str
    trial: str
    path: str  # the raw trial relative to raw/ (`S01.zip!/T01` inside a zip)


@dataclass
class RawTrial:
    """What a source gives the pipeline for one trial."""

    walker: WalkerStreams  # camera frames, walker topics, trigger
    xsens: XsensStreams
    bag_ref: str  # the walker recording, relative to the raw trial ("" when there is none)
    contacts_source: str | None  # the file the foot contacts came from; None: none
    # role -> {"file", "format"}: how each lab text file was read (sync.json `text_formats`)
    text_formats: dict[str, dict[str, str]] = field(default_factory=dict)


@dataclass
class Claims:
    """What the source kinds listed so far took from raw/: its entries and canonical subjects."""

    entries: set[str] = field(default_factory=set)
    subjects: set[str] = field(default_factory=set)


@dataclass(frozen=True)
class RawSubject:
    """One participant found in raw/ by a source kind."""

    entry: str  # the raw/ entry holding it (`S01`, `Participant_1.zip`)
    name: str  # the subject as raw/ names it (`Participant_1`)
    canonical: str  # S01
    list_trials: Callable[[], dict[str, RawTrialSource]]  # canonical trial -> its source
    # A schedule row without a trial, given as the row names it (`Trial_2`): its (absent)
    # source, skipped as not recorded; None when the kind lists every trial it holds, so that a
    # row it lacks is an error.
    unrecorded: Callable[[str], RawTrialSource | None]


class RawTrialSource(Protocol):
    """One raw trial, whatever holds it (picklable: it travels to worker processes)."""

    # The raw/acquisition.toml table holding this kind's options ("": it has none).
    TABLE: ClassVar[str]

    @property
    def names(self) -> SourceNames:
        """The trial as raw/ names it."""
        ...

    def missing(self) -> str | None:
        """Why there is nothing to read (the trial is skipped); None when there is."""
        ...

    def input_files(self, trial: str) -> list[Path]:
        """Every file the trial is read from, for the input stamp of a rerun.

        Raises:
            SyncError: a file the trial needs is absent (naming it and `trial`).
        """
        ...

    def stamp_options(self) -> dict[str, Any]:
        """Options of this kind that a rerun compares (besides the stage's)."""
        ...

    def raw_trial_ref(self, final_dir: Path) -> str:
        """The raw trial as sync.json names it: relative to the synced trial folder."""
        ...

    def read(self, config: AcquisitionConfig, *, trial: str) -> RawTrial:
        """Read the trial's streams.

        Raises:
            WalkitError: unreadable or incomplete raw trial (naming the file, `trial`, why).
        """
        ...

    @classmethod
    def read_table(cls, table: Mapping[str, Any], *, where: str, base: Any = None) -> Any:
        """This kind's options from its table: an unknown key refused (config_keys.check_keys
        names the nearest), values checked, the defaults (or `base`'s) for keys it lacks.

        Args:
            table: the table as parsed ({} when the file or the table is absent).
            where: the file, for messages.
            base: options whose values the table's keys replace (None: the defaults).

        Raises:
            WalkitError: a key nothing reads, or a value of the wrong type or form.
        """
        ...

    @classmethod
    def find_subjects(cls, raw: Path, options: Any, claims: Claims) -> list[RawSubject]:
        """The participants of this kind in `raw`, skipping what earlier kinds claimed.

        Args:
            raw: the acquisition folder.
            options: this kind's options (`read_table`'s).
            claims: what the kinds listed before took.

        Raises:
            NamingError: a name that maps to no or to a shared canonical name.
            ExportError: an export that cannot be listed.
        """
        ...


# -- bags --------------------------------------------------------------------------------------


def _is_id(name: str, prefix: str) -> bool:
    return len(name) >= 2 and name[0] == prefix and name[1:].isdigit()


def _has_bag(folder: Path) -> bool:
    return any(
        (folder / name).exists()
        for name in (BAG_FILE, ROS2_BAG_DIR, f"{ROS2_BAG_DIR}.mcap", f"{ROS2_BAG_DIR}.db3")
    )


def _bag_trials(subject: Path) -> dict[str, str]:
    """canonical trial -> folder name: `T01` folders, and any numbered folder holding a bag."""
    found: list[tuple[str, str]] = []
    for folder in sorted(p for p in subject.iterdir() if p.is_dir()):
        canonical = canonical_trial(folder.name)
        if canonical is not None and (_is_id(folder.name, "T") or _has_bag(folder)):
            found.append((folder.name, canonical))
    check_unique(found, what="trial folders", path=subject)
    return {canonical: name for name, canonical in found}


@dataclass(frozen=True)
class BagTrialSource:
    """raw/<subject>/<trial>/: the walker's bag and xsens.mvnx."""

    raw: str
    subject_folder: str
    trial_folder: str

    TABLE: ClassVar[str] = ""  # no table of its own ([topics] is every walker recording's)

    @classmethod
    def read_table(cls, table: Mapping[str, Any], *, where: str, base: Any = None) -> None:
        del table, where, base  # no options

    @property
    def names(self) -> SourceNames:
        return SourceNames(
            self.subject_folder, self.trial_folder, f"{self.subject_folder}/{self.trial_folder}"
        )

    @property
    def folder(self) -> Path:
        return Path(self.raw) / self.subject_folder / self.trial_folder

    def missing(self) -> str | None:
        return None if self.folder.is_dir() else "no raw trial folder"

    def input_files(self, trial: str) -> list[Path]:
        raw_trial = self.folder
        bag = find_bag(raw_trial)
        files = sorted(p for p in bag.iterdir() if p.is_file()) if bag.is_dir() else [bag]
        mvnx = raw_trial / contracts.MVNX_FILE
        if not mvnx.exists():
            raise SyncError("no Xsens export (xsens.mvnx)", path=raw_trial, trial=trial)
        files.append(mvnx)
        shared = (
            Path(self.raw) / contracts.ACQUISITION_FILE,
            Path(self.raw) / self.subject_folder / contracts.SCHEDULE_FILE,
        )
        return files + [path for path in shared if path.exists()]

    def stamp_options(self) -> dict[str, Any]:
        return {}  # a bag trial's stamp does not depend on the export layout

    def raw_trial_ref(self, final_dir: Path) -> str:
        return os.path.relpath(self.folder, final_dir)

    def read(self, config: AcquisitionConfig, *, trial: str) -> RawTrial:
        raw_trial = self.folder
        bag_path = find_bag(raw_trial)
        walker = read_walker(bag_path, config, trial=trial)
        xsens = read_xsens(raw_trial / contracts.MVNX_FILE, trial=trial)
        contacts = contracts.MVNX_FILE if xsens.contacts is not None else None
        return RawTrial(walker, xsens, os.path.relpath(bag_path, raw_trial), contacts)

    @classmethod
    def find_subjects(cls, raw: Path, options: None, claims: Claims) -> list[RawSubject]:
        """Subject folders (`S01`, or any numbered folder holding numbered trial folders with a
        bag) that no earlier kind claimed."""
        del options
        subjects: list[RawSubject] = []
        for folder in sorted(
            p for p in raw.iterdir() if p.is_dir() and p.name not in claims.entries
        ):
            canonical = canonical_subject(folder.name)
            if canonical is None:
                continue
            trial_folders = _bag_trials(folder)
            if not trial_folders and not _is_id(folder.name, "S"):
                continue
            if not trial_folders and canonical in claims.subjects:
                continue  # raw/S01/ holding only the schedule of the export Participant_1.zip
            subjects.append(
                RawSubject(
                    folder.name,
                    folder.name,
                    canonical,
                    list_trials=_bag_sources(str(raw), folder.name, trial_folders),
                    unrecorded=_unrecorded_bag(str(raw), folder.name),
                )
            )
        return subjects


def _bag_sources(
    raw: str, subject: str, trial_folders: dict[str, str]
) -> Callable[[], dict[str, RawTrialSource]]:
    def sources() -> dict[str, RawTrialSource]:
        return {c: BagTrialSource(raw, subject, name) for c, name in trial_folders.items()}

    return sources


def _unrecorded_bag(raw: str, subject: str) -> Callable[[str], RawTrialSource | None]:
    # A planned trial with no folder was not recorded: skipped, as the index lists it, under
    # the name its schedule row gives it.
    def unrecorded(written: str) -> RawTrialSource | None:
        return BagTrialSource(raw, subject, written)

    return unrecorded


# -- WALKit folder exports ---------------------------------------------------------------------


@dataclass(frozen=True)
class ExportTrialSource:
    """One trial of a WALKit folder export (a folder or zip holding start stamps)."""

    raw: str
    export: str  # the export: its folder or zip
    trial_id: str  # the trial's id inside it
    location: str  # its folder, or `archive.zip!/folder`
    names: SourceNames
    layout: dict[str, Any]  # ExportLayout.to_json()

    TABLE: ClassVar[str] = "export"  # ExportLayout's patterns (docs/internals.md)

    @classmethod
    def read_table(
        cls, table: Mapping[str, Any], *, where: str, base: ExportLayout | None = None
    ) -> ExportLayout:
        return ExportLayout.from_table(table, where=where, base=base)

    def missing(self) -> str | None:
        return None  # an export lists only the trials it holds

    def input_files(self, trial: str) -> list[Path]:
        del trial
        export = Path(self.export)
        if export.is_file():
            files = [export]
        else:
            files = sorted(p for p in Path(self.location).rglob("*") if p.is_file())
        acquisition = Path(self.raw) / contracts.ACQUISITION_FILE
        return files + ([acquisition] if acquisition.exists() else [])

    def stamp_options(self) -> dict[str, Any]:
        return {"export_layout": self.layout}

    def raw_trial_ref(self, final_dir: Path) -> str:
        if ZIP_SEPARATOR in self.location:
            archive, inner = self.location.split(ZIP_SEPARATOR, 1)
            return f"{os.path.relpath(archive, final_dir)}{ZIP_SEPARATOR}{inner}"
        return os.path.relpath(self.location, final_dir)

    def read(self, config: AcquisitionConfig, *, trial: str) -> RawTrial:
        layout = ExportLayout.from_json(self.layout)
        with WalkitExport(Path(self.export), layout=layout) as export:
            found = export.trial(self.trial_id)
            camera, depth = found.camera(), found.depth()
            xsens, contacts = _export_xsens(found)
            bag_rel = found.pick("walker")
            bag_walker = None
            if bag_rel is not None:
                with found.local_path(bag_rel) as bag_path:
                    bag_walker = read_walker(bag_path, config, trial=trial)
        walker = _export_walker(found, camera, depth)
        formats = {}
        if camera.stamps_file is not None and camera.stamps_format is not None:
            formats["video_stamps"] = {
                "file": camera.stamps_file,
                "format": camera.stamps_format.describe(),
            }
        if bag_walker is None or bag_rel is None:
            walker.warnings.append(
                "WALKit folder export: no walker topics (velocity, joystick, odometry)"
            )
            return RawTrial(walker, xsens, "", contacts, formats)
        # The walker's bag beside the vision export: its topics and triggers, the export's frames.
        return RawTrial(_with_walker_bag(walker, bag_walker, found.start_ns), xsens, bag_rel,
                        contacts, formats)  # fmt: skip

    @classmethod
    def find_subjects(cls, raw: Path, layout: ExportLayout, claims: Claims) -> list[RawSubject]:
        """Participant exports directly under raw/ (`*.zip`, folders holding start stamps)."""
        del claims  # listed first: nothing is claimed before
        subjects: list[RawSubject] = []
        for export in find_exports(raw, layout):
            stem = export.stem if export.is_file() else export.name
            canonical = canonical_subject(stem)
            if canonical is None:
                raise NamingError(
                    "export name holds no single subject number (name it S01, P01, "
                    "Participant_1, ...)",
                    path=export,
                )
            subjects.append(
                RawSubject(
                    export.name,
                    stem,
                    canonical,
                    list_trials=_export_sources(str(raw), export, stem, layout),
                    unrecorded=_no_unrecorded,
                )
            )
        return subjects


def _no_unrecorded(written: str) -> RawTrialSource | None:
    del written  # an export names its trials itself: a schedule row it lacks is an error
    return None


def _export_sources(
    raw: str, export: Path, stem: str, layout: ExportLayout
) -> Callable[[], dict[str, RawTrialSource]]:
    def sources() -> dict[str, RawTrialSource]:
        with WalkitExport(export, layout=layout) as opened:
            items = opened.trials
        pairs: list[tuple[str, str]] = []
        for item in items:
            canonical = canonical_trial(item.id.rsplit("/", 1)[-1])
            if canonical is None:
                raise NamingError(
                    f"trial folder {item.id!r} holds no single trial number (name it T01, "
                    "Trial_1, ...)",
                    path=export,
                )
            pairs.append((item.id, canonical))
        check_unique(pairs, what="trial folders", path=export)
        separator = ZIP_SEPARATOR if export.is_file() else "/"
        as_json = layout.to_json()
        return {
            canonical: ExportTrialSource(
                raw,
                str(export),
                item.id,
                item.location,
                SourceNames(stem, item.id, f"{export.name}{separator}{item.folder}"),
                as_json,
            )
            for item, (_, canonical) in zip(items, pairs, strict=True)
        }

    return sources


def _export_xsens(trial: ExportTrial) -> tuple[XsensStreams, str | None]:
    """The trial's Xsens streams and the file its foot contacts came from (None: none)."""
    recording = trial.read_xsens(
        channels=(*XSENS_CHANNELS, *XSENS_OPTIONAL, "footContacts"),
        segments=XSENS_SEGMENTS,
        allow_truncated=True,
    )
    contacts = None
    if recording.contact_states is not None:
        xsens_file = trial.xsens_file
        is_mvnx = xsens_file is not None and xsens_file.lower().endswith(".mvnx")
        contacts = xsens_file if is_mvnx else trial.contacts_file
    name = f"{trial.location}/{trial.xsens_file}"  # the file, for messages
    return xsens_from_recording(recording, Path(name)), contacts


def _export_walker(trial: ExportTrial, camera: ExportVideo, depth: DepthStream) -> WalkerStreams:
    """The export's camera frames as walker streams (no walker topic; the start stamp)."""
    cameras: dict[str, CameraMessages] = {}
    refs: dict[str, list[str]] = {}
    for key, stamps, names in (
        ("rgb", camera.stamps_ns, camera.refs),
        ("depth", depth.stamps_ns, depth.refs),
    ):
        if len(names):
            n = list(range(len(names)))
            # no receive time and no bytes in an export: stamps and positions stand in
            cameras[key] = CameraMessages.from_lists(
                key, list(map(int, stamps)), list(map(int, stamps)), n, n
            )
            refs[key] = list(names)
    return WalkerStreams.camera_only(
        Path(trial.location), cameras, refs, trial.start_ns, [*camera.warnings, *depth.warnings]
    )


def _with_walker_bag(walker: WalkerStreams, bag: WalkerStreams, start_ns: int) -> WalkerStreams:
    """The bag's walker topics and triggers with the export's frames (the start stamp stands
    in for a start trigger the bag lacks)."""
    warnings = [*bag.warnings, *walker.warnings]
    bag_starts = [
        int(t) for t, edge in zip(bag.trigger_t, bag.trigger_edges, strict=True) if edge == "start"
    ]
    if bag_starts and abs(bag_starts[0] - start_ns) > NS_PER_S // 1000:
        warnings.append(
            f"start stamp differs from the bag's start trigger by "
            f"{(start_ns - bag_starts[0]) / 1e6:.1f} ms: the trigger is used"
        )
    if not bag_starts:
        bag = replace(
            bag,
            trigger_t=np.concatenate([[start_ns], bag.trigger_t]).astype(np.int64),
            trigger_edges=["start", *bag.trigger_edges],
        )
    return replace(
        bag,
        cameras=walker.cameras,
        camera_refs=walker.camera_refs,
        camera_msgtypes=walker.camera_msgtypes,
        counts={**bag.counts, **walker.counts},
        warnings=warnings,
    )


# Listed in this order: a kind sees what the kinds before it claimed (an export's folder is
# not a bag subject; raw/S01/ holding only the schedule of Participant_1.zip is the export's).
SOURCE_KINDS: Final[tuple[type[RawTrialSource], ...]] = (ExportTrialSource, BagTrialSource)

# Each kind of raw source -> its options (`read_table` of its table).
SourceOptions = dict[type[RawTrialSource], Any]


def read_source_options(raw: Path, files: Mapping[str, Path | None] | None = None) -> SourceOptions:
    """Each kind's options: its defaults, then its table of raw/acquisition.toml, then the table
    of a file given for it (`files`: table name -> file, as `sync --export-layout` gives one).

    Raises:
        SyncError: raw/acquisition.toml or a given file is unreadable, or a table is no table.
        WalkitError: a kind's table holds a key nothing reads or a bad value (`read_table`).
    """
    config = AcquisitionConfig.load(raw)
    path = raw / contracts.ACQUISITION_FILE
    options: SourceOptions = {}
    for kind in SOURCE_KINDS:
        try:
            table = dict(config.tables.get(kind.TABLE, {})) if kind.TABLE else {}
            options[kind] = kind.read_table(table, where=str(path))
        except (TypeError, ValueError) as exc:
            raise SyncError(f"invalid acquisition file: {exc}", path=path) from exc
        file = (files or {}).get(kind.TABLE) if kind.TABLE else None
        if file is not None:
            given = _table_file(Path(file), kind.TABLE)
            options[kind] = kind.read_table(given, where=str(file), base=options[kind])
    return options


def _table_file(path: Path, table: str) -> dict[str, Any]:
    """The keys of a kind's table given in a file of their own: at top level or in [table]."""
    try:
        # utf-8-sig: a layout file saved by Notepad starts with a byte order mark
        document = tomllib.loads(path.read_text(encoding="utf-8-sig"))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise SyncError(f"cannot read the {table} layout: {exc}", path=path) from exc
    found = document.get(table, document)
    if not isinstance(found, dict) or (table in document and len(document) > 1):
        raise SyncError(
            f"an {table} layout file holds the [{table}] keys, at top level or in one "
            f"[{table}] table",
            path=path,
        )
    return found


def find_raw_subjects(raw: Path, options: SourceOptions) -> list[RawSubject]:
    """The participants of every kind in `raw`, kind by kind in `SOURCE_KINDS` order (each
    skipping what the kinds before it claimed).

    Raises:
        NamingError: a name that maps to no or to a shared canonical name.
        ExportError: an export that cannot be listed.
    """
    claims = Claims()
    subjects: list[RawSubject] = []
    for kind in SOURCE_KINDS:
        found_here = kind.find_subjects(raw, options[kind], claims)
        claims.entries.update(subject.entry for subject in found_here)
        claims.subjects.update(subject.canonical for subject in found_here)
        subjects += found_here
    return subjects


__all__ = [
    "SOURCE_KINDS",
    "BagTrialSource",
    "Claims",
    "ExportTrialSource",
    "RawSubject",
    "RawTrial",
    "RawTrialSource",
    "SourceNames",
    "SourceOptions",
    "find_raw_subjects",
    "read_source_options",
]
