"""`FrameReader`: resolve the image references of a synced trial, streaming each raw file once.

References (docs/internals.md) are `"<kind>:<relative path>:<locator>"`, relative to the raw
trial folder named in sync.json: `bag:walker.bag:<topic>#<n>` (the n-th message on the topic,
in bag order), `avi:<file.avi>#<n>` (the n-th video frame) and `png:<file.png>`. Colour comes out
as uint8 H x W x 3 in RGB order, depth as uint16 H x W (mm).
"""

from __future__ import annotations

import os
from collections import defaultdict
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np
import numpy.typing as npt

from walkit_data.contracts import SYNC_FILE
from walkit_data.formats import synced
from walkit_data.sync.bags import BagReader
from walkit_data.sync.errors import ExportError, FrameDecodeError, SyncError
from walkit_data.sync.folder_export import ZIP_SEPARATOR, read_export_frames
from walkit_data.sync.images import ImageDecodeError, as_rgb, decode_message

Image = npt.NDArray[Any]


@dataclass(frozen=True)
class FrameRef:
    """A parsed frame reference."""

    text: str
    kind: str  # bag | avi | png
    path: str
    topic: str | None
    number: int | None


def parse_ref(text: str) -> FrameRef:
    """Parse one reference string.

    Raises:
        SyncError: the string is not a frame reference.
    """
    kind, _, rest = text.partition(":")
    try:
        if kind == "bag":
            path, _, locator = rest.partition(":")
            topic, _, number = locator.rpartition("#")
            if not path or not topic:
                raise ValueError(text)
            return FrameRef(text, kind, path, topic, int(number))
        if kind == "avi":
            path, _, number = rest.rpartition("#")
            if not path:
                raise ValueError(text)
            return FrameRef(text, kind, path, None, int(number))
        if kind == "png" and rest:
            return FrameRef(text, kind, rest, None, None)
    except ValueError as exc:
        raise SyncError(f"malformed frame reference {text!r}") from exc
    raise SyncError(f"unknown frame reference {text!r} (expected bag:, avi: or png:)")


def _frame_image(image: Image) -> Image:
    # Colour topics may carry mono8; depth stays 16-bit.
    if image.ndim == 2 and image.dtype == np.uint8:
        return as_rgb(image)
    return image


def _export_order(ref: str) -> tuple[int, str, int]:
    kind, _, rest = ref.partition(":")
    if kind == "avi":
        file, _, number = rest.rpartition("#")
        return 0, file, int(number) if number.isdigit() else -1
    return 1, rest, 0


class FrameReader:
    """Decode the frames of one synced trial, in raw file order.

    Use as a context manager::

        with FrameReader(Path("synced/S01/T01")) as frames:
            for ref, image in frames.read(table["rgb_ref"].dropna()):
                ...

    Attributes:
        raw_trial: the raw trial folder the references are relative to.
    """

    def __init__(self, synced_trial: Path | str, *, raw_trial: Path | str | None = None) -> None:
        self.synced_trial = Path(synced_trial)
        self.trial = f"{self.synced_trial.parent.name}/{self.synced_trial.name}"
        if raw_trial is None:
            raw_trial = self._raw_trial_of_sync_json()
        text = str(raw_trial)
        archive, sep, inner = text.partition(ZIP_SEPARATOR)
        base = Path(archive)
        if not base.is_absolute():
            base = self.synced_trial / base
        # a trial inside a zip export is `archive.zip!/folder`
        self.location = f"{base}{sep}{inner}" if sep else str(base)
        self.raw_trial = base
        self._open = False

    def _raw_trial_of_sync_json(self) -> str:
        """sync.json's `raw_trial`.

        Raises:
            SyncError: sync.json is missing, unreadable or without raw_trial.
        """
        unknown = SyncError(
            "cannot find the raw trial: sync.json missing or without raw_trial",
            path=self.synced_trial / SYNC_FILE,
            trial=self.trial,
        )
        try:
            raw_trial = synced.load(self.synced_trial).raw_trial
        except synced.FormatError as exc:
            raise unknown from exc
        if raw_trial is None:
            raise unknown
        return raw_trial

    def __enter__(self) -> FrameReader:
        if not self.raw_trial.exists():
            raise SyncError("raw trial not found", path=self.raw_trial, trial=self.trial)
        self._open = True
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc_val: BaseException | None,
        exc_tb: TracebackType | None,
    ) -> None:
        self._open = False

    def missing_files(self, refs: Sequence[str]) -> list[Path]:
        """The raw files the references need that do not exist (without opening any).

        A cheap check before a long read: a synced/ folder moved away from its raw/ names the
        raw file it lacks. A zip export is checked as a whole (its members when it is read).

        Raises:
            SyncError: a malformed reference.
        """
        if ZIP_SEPARATOR in self.location:
            return [] if self.raw_trial.is_file() else [self.raw_trial]
        files = dict.fromkeys(parse_ref(ref).path for ref in dict.fromkeys(refs))
        paths = [Path(os.path.normpath(self.raw_trial / file)) for file in files]
        return [path for path in paths if not path.is_file()]

    def read(self, refs: Sequence[str]) -> Iterator[tuple[str, Image]]:
        """Yield (reference, image) for every distinct reference, streaming each file once.

        Images come in the order of the raw files (each bag in bag order), not of `refs`.

        Args:
            refs: reference strings from frames.parquet (rgb_ref / depth_ref).

        Yields:
            The reference and its decoded image.

        Raises:
            FrameDecodeError: a frame cannot be decoded (its `ref` names it).
            SyncError: a malformed reference, a missing file or a reference past the end.
        """
        parsed = [parse_ref(ref) for ref in dict.fromkeys(refs)]
        groups: dict[tuple[str, str], list[FrameRef]] = defaultdict(list)
        for ref in parsed:
            groups[(ref.kind, ref.path)].append(ref)
        exported: list[str] = []
        for (kind, path), members in sorted(groups.items()):
            if kind == "bag":
                yield from self._read_bag(self.raw_trial / path, members)
            else:
                exported.extend(ref.text for ref in members)
        if exported:
            # WALKit folder exports (folder or zip): the export reader decodes them in file order.
            yield from self._read_export(exported)

    def _read_export(self, refs: list[str]) -> Iterator[tuple[str, Image]]:
        # read_export_frames yields videos first (frame order), then PNGs by name; the frame it
        # failed on is the first of that order not yet yielded.
        order = sorted(refs, key=_export_order)
        done = 0
        try:
            for ref, image in read_export_frames(self.location, refs):
                done += 1
                yield ref, image
        except ExportError as exc:
            if done >= len(order):
                raise
            raise FrameDecodeError(
                f"frame {order[done]}: {exc.reason}",
                ref=order[done],
                path=exc.path,
                trial=self.trial,
            ) from exc

    def _read_bag(self, path: Path, refs: list[FrameRef]) -> Iterator[tuple[str, Image]]:
        wanted: dict[str, dict[int, str]] = defaultdict(dict)
        for ref in refs:
            assert ref.topic is not None and ref.number is not None
            wanted[ref.topic][ref.number] = ref.text
        remaining = {topic: len(numbers) for topic, numbers in wanted.items()}
        with BagReader(path, trial=self.trial) as bag:
            for message in bag.messages(set(wanted)):
                text = wanted[message.topic].get(message.index)
                if text is None:
                    continue
                try:
                    image = decode_message(message.msgtype, bag.deserialize(message))
                except ImageDecodeError as exc:
                    raise FrameDecodeError(
                        f"frame {text}: {exc.reason}", ref=text, path=path, trial=self.trial
                    ) from exc
                yield text, _frame_image(image)
                remaining[message.topic] -= 1
                if not any(remaining.values()):
                    return
        missing = [
            text
            for topic, numbers in wanted.items()
            for number, text in numbers.items()
            if remaining[topic] > 0 and number >= 0
        ]
        if missing:
            raise SyncError(
                f"{sum(remaining.values())} referenced frames not in the bag (first: {missing[0]})",
                path=path,
                trial=self.trial,
            )
