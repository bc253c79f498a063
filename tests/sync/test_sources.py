"""The raw-source front (sync/sources.py): every kind of source gives the pipeline the same
streams for the same recording, and a source without a required topic role is refused in one
line naming the file, the trial, the role and the topics tried."""

from __future__ import annotations

import os
import shutil
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path
from typing import Any, ClassVar

import bag_factory as bf
import export_factory as ef
import numpy as np
import pyarrow.parquet as pq
import pytest

from shared_acquisition import Acquisition, writable_copy
from walkit_data import contracts
from walkit_data.config_keys import ConfigKeyError, check_keys
from walkit_data.sync import FrameReader, sources, sync_acquisition
from walkit_data.sync.errors import SyncError
from walkit_data.sync.folder_export import ExportLayout
from walkit_data.sync.naming import canonical_subject, canonical_trial
from walkit_data.sync.pipeline import discover
from walkit_data.sync.roles import TOPIC_ROLES, candidates
from walkit_data.sync.sources import (
    SOURCE_KINDS,
    BagTrialSource,
    Claims,
    ExportTrialSource,
    RawSubject,
    RawTrial,
    RawTrialSource,
    SourceNames,
    read_source_options,
)
from walkit_data.sync.trial import AcquisitionConfig, read_walker, read_xsens


@pytest.fixture(scope="module")
def sim(one_trial_raw: Acquisition) -> Path:
    """One simulated trial: the shared one_trial_raw (read-only)."""
    return one_trial_raw.raw


@pytest.fixture(scope="module")
def both(sim: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """The simulated acquisition, and the same recording as a WALKit folder export (the
    walker's bag kept beside the export's video, depth PNGs and MVN workbooks)."""
    raw = tmp_path_factory.mktemp("sources_export") / "raw"
    raw.mkdir()
    shutil.copy(sim / contracts.ACQUISITION_FILE, raw)
    ef.write_lab_participant(sim, raw, as_zip=False)
    return sim, raw


def _only_source(raw: Path) -> RawTrialSource:
    found = [item for item in discover(raw) if item.source is not None and item.error is None]
    present = [item.source for item in found if item.source.missing() is None]
    assert len(present) == 1, found
    return present[0]


def test_every_kind_is_one_class_satisfying_the_protocol() -> None:
    assert set(SOURCE_KINDS) == {BagTrialSource, ExportTrialSource}
    for kind in SOURCE_KINDS:
        for name in ("missing", "input_files", "stamp_options", "raw_trial_ref", "read"):
            assert callable(getattr(kind, name)), (kind, name)
        assert callable(kind.find_subjects) and callable(kind.read_table)
        assert isinstance(kind.TABLE, str)
    assert (BagTrialSource.TABLE, ExportTrialSource.TABLE) == ("", "export")


def test_each_kind_reads_its_own_table(tmp_path: Path) -> None:
    (tmp_path / contracts.ACQUISITION_FILE).write_text('[export]\nvideo = "cam/*.avi"\n')
    options = read_source_options(tmp_path)
    assert options[BagTrialSource] is None
    assert options[ExportTrialSource] == ExportLayout(video=("cam/*.avi",))
    layout = tmp_path / "layout.toml"
    layout.write_text('depth = "d/*.png"\n')
    given = read_source_options(tmp_path, {"export": layout})[ExportTrialSource]
    assert given == ExportLayout(video=("cam/*.avi",), depth=("d/*.png",))
    assert read_source_options(tmp_path / "absent")[ExportTrialSource] == ExportLayout()
    (tmp_path / contracts.ACQUISITION_FILE).write_text("export = 3\n")
    with pytest.raises(SyncError, match=r"acquisition\.toml: invalid acquisition file: "):
        read_source_options(tmp_path)


def test_bag_and_export_give_the_same_streams_for_one_recording(both: tuple[Path, Path]) -> None:
    sim, export_raw = both
    bag_source, export_source = _only_source(sim), _only_source(export_raw)
    assert isinstance(bag_source, BagTrialSource)
    assert isinstance(export_source, ExportTrialSource)
    assert export_source.names.subject == "Participant_1"
    assert export_source.names.trial == "Trial_1"
    config = AcquisitionConfig.load(sim)
    bag: RawTrial = bag_source.read(config, trial="S01/T01")
    export: RawTrial = export_source.read(AcquisitionConfig.load(export_raw), trial="S01/T01")

    # The walker topics and the trigger: both read the same bag through the same role table.
    for name in ("cmd_t", "cmd_v", "cmd_w", "odom_t", "odom_v", "odom_w", "joy_t", "trigger_t"):
        np.testing.assert_array_equal(getattr(export.walker, name), getattr(bag.walker, name))
    assert export.walker.trigger_edges == bag.walker.trigger_edges
    assert [b.tolist() for b in export.walker.joy_buttons] == [
        b.tolist() for b in bag.walker.joy_buttons
    ]
    # The camera frames: the export's stamp file and PNG names hold the bag's header stamps.
    assert set(export.walker.cameras) == set(bag.walker.cameras) == {"rgb", "depth"}
    for role in ("rgb", "depth"):
        np.testing.assert_array_equal(
            export.walker.cameras[role].stamp_ns, bag.walker.cameras[role].stamp_ns
        )
    assert bag.bag_ref == "walker.bag" and export.bag_ref.endswith(".bag")

    # The Xsens recording: the MVNX against the MVN and foot-contact workbooks made from it.
    np.testing.assert_array_equal(export.xsens.frame, bag.xsens.frame)
    np.testing.assert_allclose(export.xsens.time_s, bag.xsens.time_s, rtol=0, atol=1e-9)
    assert export.xsens.frame_rate == bag.xsens.frame_rate
    assert bag.xsens.contacts is not None and export.xsens.contacts is not None
    for column in contracts.CONTACT_COLUMNS:
        np.testing.assert_array_equal(export.xsens.contacts[column], bag.xsens.contacts[column])
    shared = set(bag.xsens.channels) & set(export.xsens.channels)
    assert {"Pelvis_velocity_x", "Pelvis_position_x", "LeftFoot_orientation_q0"} <= shared
    for name in shared:
        np.testing.assert_allclose(
            export.xsens.channels[name], bag.xsens.channels[name], rtol=0, atol=1e-6
        )
    assert bag.contacts_source == contracts.MVNX_FILE
    assert export.contacts_source is not None and export.contacts_source.endswith("_FC.xlsx")


def _drop_topics(bag: Path, topics: list[str]) -> None:
    # The connection stays, its messages go: the bag lists the topic with no message.
    for topic in topics:
        copy = bag.with_name("copy.bag")
        bf.rewrite_ros1(bag, copy, topic, lambda rx, msg: [])
        copy.replace(bag)


@pytest.mark.parametrize("roles", [("odom",), ("rgb", "depth")])
def test_a_missing_required_role_is_one_line_naming_file_trial_role_and_candidates(
    sim: Path, tmp_path: Path, roles: tuple[str, ...]
) -> None:
    raw = writable_copy(sim, tmp_path / "raw")
    bag = raw / "S01" / "T01" / contracts.BAG_FILE
    configured = AcquisitionConfig.load(raw).topics
    tried = {role: candidates(role, configured) for role in roles}
    _drop_topics(bag, sorted({topic for topics in tried.values() for topic in topics}))
    summary = sync_acquisition(raw, tmp_path / "synced", show_progress=False)
    (result,) = [r for r in summary.results if r.status != "skipped"]
    assert result.status == "failed"
    (reason,) = result.reasons
    assert "\n" not in reason
    assert "S01/T01" in reason and str(bag) in reason
    for role, topics in tried.items():
        assert f"role {role} (tried {', '.join(topics)})" in reason
    if "rgb" in roles:  # the table's fallbacks were tried after the configured topic
        assert set(TOPIC_ROLES["rgb"].fallbacks) <= set(tried["rgb"])
        assert contracts.TOPIC_RGB_RAW in reason
    assert not (tmp_path / "synced" / "S01" / "T01").exists()


# -- a kind of raw source added in one class ----------------------------------------------------
# docs/internals.md "Adding a raw source": a lab that keeps a subject's recordings side by side
# in one folder, raw/<subject>/<trial><walker_suffix> beside <trial><xsens_suffix>, the suffixes
# set in its own acquisition.toml table [flat]. Its "format module" is `FlatLayout`; nothing
# outside this file knows the kind, but the registry entry the test makes.


@dataclass(frozen=True)
class FlatLayout:
    """[flat] of raw/acquisition.toml: the file suffixes of a trial's recordings."""

    walker_suffix: str = ".bag"
    xsens_suffix: str = ".mvnx"

    @classmethod
    def from_table(
        cls, table: Mapping[str, Any], *, where: str, base: FlatLayout | None = None
    ) -> FlatLayout:
        check_keys(table, [f.name for f in fields(cls)], "[flat]", path=where)
        for key, value in table.items():
            if not isinstance(value, str) or not value.startswith("."):
                raise SyncError(f"[flat] {key} must be a file suffix such as '.bag'", path=where)
        return replace(base or cls(), **table)


@dataclass(frozen=True)
class FlatTrialSource:
    """raw/<subject>/<trial><walker_suffix> and <trial><xsens_suffix>, side by side."""

    raw: str
    subject: str
    trial: str
    layout: FlatLayout

    TABLE: ClassVar[str] = "flat"

    @classmethod
    def read_table(
        cls, table: Mapping[str, Any], *, where: str, base: FlatLayout | None = None
    ) -> FlatLayout:
        return FlatLayout.from_table(table, where=where, base=base)

    @property
    def names(self) -> SourceNames:
        return SourceNames(self.subject, self.trial, f"{self.subject}/{self.trial}")

    def _file(self, suffix: str) -> Path:
        return Path(self.raw) / self.subject / f"{self.trial}{suffix}"

    def missing(self) -> str | None:
        return None if self._file(self.layout.walker_suffix).is_file() else "no recording"

    def input_files(self, trial: str) -> list[Path]:
        del trial
        return [self._file(self.layout.walker_suffix), self._file(self.layout.xsens_suffix)]

    def stamp_options(self) -> dict[str, Any]:
        return {"flat_layout": asdict(self.layout)}

    def raw_trial_ref(self, final_dir: Path) -> str:
        return os.path.relpath(Path(self.raw) / self.subject, final_dir)

    def read(self, config: AcquisitionConfig, *, trial: str) -> RawTrial:
        walker_file = self._file(self.layout.walker_suffix)
        xsens_file = self._file(self.layout.xsens_suffix)
        xsens = read_xsens(xsens_file, trial=trial)
        contacts = xsens_file.name if xsens.contacts is not None else None
        return RawTrial(read_walker(walker_file, config, trial=trial), xsens, walker_file.name,
                        contacts)  # fmt: skip

    @classmethod
    def find_subjects(cls, raw: Path, options: FlatLayout, claims: Claims) -> list[RawSubject]:
        subjects: list[RawSubject] = []
        for folder in sorted(p for p in raw.iterdir() if p.is_dir()):
            suffix = options.walker_suffix
            trials = [p.name[: -len(suffix)] for p in sorted(folder.iterdir())
                      if p.is_file() and p.name.endswith(suffix)]  # fmt: skip
            canonical = canonical_subject(folder.name)
            if folder.name in claims.entries or canonical is None or not trials:
                continue
            listed = _flat_trials(str(raw), folder.name, trials, options)
            unrecorded = _flat_unrecorded(str(raw), folder.name, options)
            subjects.append(RawSubject(folder.name, folder.name, canonical, listed, unrecorded))
        return subjects


def _flat_trials(
    raw: str, subject: str, trials: list[str], layout: FlatLayout
) -> Callable[[], dict[str, RawTrialSource]]:
    def listed() -> dict[str, RawTrialSource]:
        return {
            str(canonical_trial(name)): FlatTrialSource(raw, subject, name, layout)
            for name in trials
        }

    return listed


def _flat_unrecorded(
    raw: str, subject: str, layout: FlatLayout
) -> Callable[[str], RawTrialSource | None]:
    def unrecorded(written: str) -> RawTrialSource | None:
        return FlatTrialSource(raw, subject, written, layout)

    return unrecorded


@pytest.fixture
def flat(sim: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """The simulated trial kept the flat way, and the kind listed (its one registry line)."""
    monkeypatch.setattr(sources, "SOURCE_KINDS", (*sources.SOURCE_KINDS, FlatTrialSource))
    raw = tmp_path / "raw"
    subject = raw / "Walker_1"
    subject.mkdir(parents=True)
    config = (sim / contracts.ACQUISITION_FILE).read_text()
    config += '\n[flat]\nwalker_suffix = ".walker.bag"\nxsens_suffix = ".suit.mvnx"\n'
    (raw / contracts.ACQUISITION_FILE).write_text(config)
    shutil.copy(sim / "S01" / contracts.SCHEDULE_FILE, subject)
    shutil.copy(sim / "S01" / "T01" / contracts.BAG_FILE, subject / "walk_1.walker.bag")
    shutil.copy(sim / "S01" / "T01" / contracts.MVNX_FILE, subject / "walk_1.suit.mvnx")
    return raw


def test_a_kind_added_in_one_class_is_found_read_and_synced(
    sim: Path, flat: Path, tmp_path: Path
) -> None:
    source = _only_source(flat)
    assert isinstance(source, FlatTrialSource)
    assert source.layout == FlatLayout(".walker.bag", ".suit.mvnx")  # its table, read by itself
    assert (source.names.subject, source.names.trial) == ("Walker_1", "walk_1")

    summary = sync_acquisition(flat, tmp_path / "synced", show_progress=False)
    reference = sync_acquisition(sim, tmp_path / "synced_bag", show_progress=False)
    assert [(r.subject, r.trial, r.status) for r in summary.results] == [
        (r.subject, r.trial, r.status) for r in reference.results
    ]
    trial, bag_trial = tmp_path / "synced" / "S01" / "T01", tmp_path / "synced_bag" / "S01" / "T01"
    reader = FrameReader(trial)
    assert reader.raw_trial.resolve() == (flat / "Walker_1").resolve()
    # The same recording gives the same synced streams; only the frame references name the file.
    for name in ("frames.parquet", "xsens.parquet", "events.parquet"):
        got, want = pq.read_table(trial / name), pq.read_table(bag_trial / name)
        refs = [c for c in ("rgb_ref", "depth_ref") if c in got.column_names]
        assert got.drop_columns(refs).equals(want.drop_columns(refs)), name
        for column in refs:
            assert [None if r is None else r.replace("walk_1.walker.bag", "walker.bag")
                    for r in got[column].to_pylist()] == want[column].to_pylist()  # fmt: skip
    # The references resolve against the flat raw trial: a frame decodes from walk_1.walker.bag.
    first = next(r for r in pq.read_table(trial / "frames.parquet")["rgb_ref"].to_pylist() if r)
    with reader as frames:
        ((ref, image),) = list(frames.read([first]))
    assert ref == first and image.ndim == 3


def test_a_kinds_table_is_checked_by_the_kind(flat: Path, tmp_path: Path) -> None:
    config = flat / contracts.ACQUISITION_FILE
    config.write_text(config.read_text().replace("walker_suffix", "walker_sufix"))
    with pytest.raises(ConfigKeyError) as info:
        sync_acquisition(flat, tmp_path / "synced", show_progress=False)
    assert info.value.one_line() == (
        f"{config}: unknown key 'walker_sufix' in [flat] (did you mean 'walker_suffix'?)"
    )
    config.write_text(
        config.read_text().replace('walker_sufix = ".walker.bag"', "walker_suffix = 3")
    )
    with pytest.raises(SyncError, match=r"\[flat\] walker_suffix must be a file suffix"):
        sync_acquisition(flat, tmp_path / "synced", show_progress=False)
