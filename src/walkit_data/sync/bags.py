"""Streaming ROS bag reader over rosbags' AnyReader that survives what real recorders write.

Handled here, each with a test that writes such a file:

- AnyReader wants `pathlib.Path` and tells ROS 1 from ROS 2 by the `.bag` suffix alone: the format
  is sniffed from the file's magic bytes and a misnamed file is opened through a correctly named
  symlink;
- rosbags >= 0.11.6 yields zero messages from a ROS 2 directory whose metadata.yaml QoS differs
  from the storage file's: every topic the metadata counts is probed, and the storage files are
  read directly when a probe comes back empty;
- ROS 2 bags of format < 8 carry no type definitions: a default typestore fills in;
- an unindexed ROS 1 bag (recorder killed) is refused with a hint to `rosbag reindex`;
- an empty bag (start 2^63-1, end 0) reports no start and no end;
- a truncated bag or MCAP is refused with a one-line reason naming the file.
"""

from __future__ import annotations

import contextlib
import enum
import functools
import shutil
import struct
import tempfile
from collections import Counter
from collections.abc import Collection, Generator, Iterator
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any

from rosbags.highlevel import AnyReader, AnyReaderError
from rosbags.typesys import Stores, get_typestore

from walkit_data.contracts import BAG_FILE, ROS2_BAG_DIR
from walkit_data.sync.errors import BagError
from walkit_data.sync.messages import LayoutError, header_stamps

EMPTY_START_NS = 2**63 - 1  # what rosbags reports as start of a bag without messages

_MAGIC_ROS1 = b"#ROSBAG V2.0\n"
_MAGIC_MCAP = b"\x89MCAP0\r\n"
_MAGIC_SQLITE = b"SQLite format 3\x00"


@functools.cache
def _typestore(store: Stores) -> Any:
    # Building a typestore costs ~0.4 s (hundreds of dataclasses): once per process, on demand.
    return get_typestore(store)


class BagFormat(enum.StrEnum):
    """The storage formats a walker recording can come in."""

    ROS1 = "rosbag1"
    ROS2_DIR = "rosbag2"
    MCAP = "mcap"
    SQLITE3 = "sqlite3"


_SUFFIX = {BagFormat.ROS1: ".bag", BagFormat.MCAP: ".mcap", BagFormat.SQLITE3: ".db3"}


@dataclass(frozen=True)
class TopicSummary:
    """One topic of a bag: its message type and how many messages the bag says it holds."""

    topic: str
    msgtype: str
    count: int


@dataclass(frozen=True)
class RawMessage:
    """One serialised message: topic, its n-th position on that topic, receive time, bytes."""

    topic: str
    msgtype: str
    index: int
    rx_ns: int
    data: bytes


def detect_format(path: Path) -> BagFormat:
    """Tell the storage format from the file's content, not its name.

    Args:
        path: a bag file or a rosbag2 directory.

    Returns:
        The detected format.

    Raises:
        BagError: the path is missing, empty or not a bag.
    """
    if path.is_dir():
        if (path / "metadata.yaml").exists():
            return BagFormat.ROS2_DIR
        raise BagError("folder is not a rosbag2 directory (no metadata.yaml)", path=path)
    try:
        with path.open("rb") as handle:
            head = handle.read(16)
    except FileNotFoundError as exc:
        raise BagError("bag not found", path=path) from exc
    except OSError as exc:
        raise BagError(f"cannot read bag: {exc.strerror}", path=path) from exc
    if not head:
        raise BagError("bag file is empty (0 bytes)", path=path)
    if head.startswith(_MAGIC_ROS1):
        return BagFormat.ROS1
    if head.startswith(_MAGIC_MCAP):
        return BagFormat.MCAP
    if head.startswith(_MAGIC_SQLITE):
        return BagFormat.SQLITE3
    raise BagError("not a ROS 1 bag, MCAP or rosbag2 sqlite3 file (unknown magic bytes)", path=path)


def find_bag(raw_trial: Path) -> Path:
    """The walker recording of one raw trial folder: walker.bag, walker/ or walker.mcap|db3.

    Args:
        raw_trial: the raw trial folder (raw/S01/T01).

    Returns:
        The path to open with `BagReader`.

    Raises:
        BagError: no recording is there.
    """
    candidates = [
        raw_trial / BAG_FILE,
        raw_trial / ROS2_BAG_DIR,
        raw_trial / f"{ROS2_BAG_DIR}.mcap",
        raw_trial / f"{ROS2_BAG_DIR}.db3",
    ]
    for candidate in candidates:
        if candidate.exists():
            return candidate
    raise BagError(
        f"no walker recording ({BAG_FILE}, {ROS2_BAG_DIR}/, {ROS2_BAG_DIR}.mcap or .db3)",
        path=raw_trial,
    )


def header_stamp_ns(data: bytes, *, ros2: bool) -> int:
    """header.stamp of a serialised message whose first field is a std_msgs/Header.

    Reading the 8 stamp bytes avoids deserialising whole images just to learn their time.

    Args:
        data: the serialised message (ROS 1 or CDR).
        ros2: CDR (4-byte encapsulation, no seq) instead of ROS 1 (seq first).

    Returns:
        The stamp in nanoseconds.
    """
    return int(header_stamps([bytes(data[:12])], ros2=ros2)[0])


class BagReader:
    """Open one walker recording and stream its messages in bag (receive-time) order.

    Use as a context manager::

        with BagReader(path, trial="S01/T01") as bag:
            for message in bag.messages({"/walker/odom"}):
                odom = bag.deserialize(message)

    Attributes:
        path: the recording as given.
        format: what its content is.
        warnings: things that went wrong but were recovered from (fallbacks used).
    """

    def __init__(self, path: Path | str, *, trial: str | None = None) -> None:
        self.path = Path(path)
        self.trial = trial
        self.format = detect_format(self.path)
        self.warnings: list[str] = []
        self._reader: AnyReader | None = None
        self._alias_dir: Path | None = None
        self._topics: dict[str, TopicSummary] = {}

    # -- opening -------------------------------------------------------------------------

    def _error(self, reason: str, cause: BaseException | None = None) -> BagError:
        error = BagError(reason, path=self.path, trial=self.trial)
        if cause is not None:
            error.__cause__ = cause
        return error

    @contextlib.contextmanager
    def _reading(self, stream: Generator[Any, None, None]) -> Iterator[None]:
        """Read messages from `stream`: a damaged bag becomes a BagError; the stream is closed."""
        try:
            yield
        except Exception as exc:
            damaged = self._damaged(exc)
            if damaged is None:
                raise
            raise damaged from exc
        finally:
            stream.close()

    def _damaged(self, exc: Exception) -> BagError | None:
        """The error to report when reading messages failed on a damaged or truncated bag."""
        # rosbags' storage readers raise their own ReaderError classes, not exported alike.
        if isinstance(exc, AnyReaderError | OSError | ValueError | struct.error) or (
            type(exc).__name__ == "ReaderError"
        ):
            return self._error(f"bag is truncated or damaged while reading: {exc}", exc)
        return None

    def _open_paths(self, paths: list[Path]) -> AnyReader:
        # The default types only matter for ROS 2 bags without definitions (format < 8).
        default = _typestore(Stores.ROS2_HUMBLE) if self.format is not BagFormat.ROS1 else None
        reader = AnyReader(paths, default_typestore=default)
        try:
            reader.open()
        except AnyReaderError as exc:
            raise self._error(self._explain(str(exc)), exc) from exc
        except (OSError, ValueError, KeyError, IndexError, struct.error) as exc:
            raise self._error(f"unreadable bag ({type(exc).__name__}: {exc})", exc) from exc
        return reader

    def _explain(self, message: str) -> str:
        lowered = message.lower()
        if "not indexed" in lowered:
            return (
                "ROS 1 bag is not indexed (the recorder was killed before closing it): "
                f"run `rosbag reindex {self.path.name}` and sync again"
            )
        if "end magic" in lowered or "footer" in lowered:
            return (
                "MCAP file is truncated (no footer: the recorder stopped before closing it); "
                "recover it with `mcap recover` and sync again"
            )
        if "index looks damaged" in lowered or "got only" in lowered or "could not read" in lowered:
            return f"bag is truncated or damaged ({message}); try `rosbag reindex` on a copy"
        return f"cannot open bag: {message}"

    def _aliased(self, fmt: BagFormat) -> Path:
        # AnyReader decides ROS 1 vs ROS 2 from the suffix; give it a name that tells the truth.
        wanted = _SUFFIX[fmt]
        if self.path.suffix == wanted:
            return self.path
        self._alias_dir = Path(tempfile.mkdtemp(prefix="walkit-bag-"))
        alias = self._alias_dir / f"{self.path.stem or 'bag'}{wanted}"
        alias.symlink_to(self.path.resolve())
        self.warnings.append(
            f"{self.path.name}: content is {fmt.value} but the name says "
            f"{self.path.suffix or 'nothing'}; read by content"
        )
        return alias

    def open(self) -> None:
        """Open the recording, checking that every counted message can be yielded.

        Raises:
            BagError: the bag is unindexed, truncated, damaged or not a bag.
        """
        if self.format is BagFormat.ROS2_DIR:
            reader = self._open_paths([self.path])
            empty_topics = self._probe_empty(reader)
            if empty_topics:
                storage = self._storage_files()
                reader.close()
                self.warnings.append(
                    f"{self.path.name}: metadata.yaml counts messages on "
                    f"{', '.join(sorted(empty_topics))} that rosbags does not yield (QoS in "
                    "metadata.yaml differs from the storage file's); read the storage "
                    f"file{'s' if len(storage) > 1 else ''} directly"
                )
                reader = self._open_paths(storage)
        else:
            reader = self._open_paths([self._aliased(self.format)])
        self._reader = reader
        self._topics = {
            name: TopicSummary(name, info.msgtype or "", int(info.msgcount))
            for name, info in reader.topics.items()
        }

    def _probe_empty(self, reader: AnyReader) -> set[str]:
        # A topic counted in metadata.yaml must give at least its first message.
        empty: set[str] = set()
        for connection in reader.connections:
            if connection.msgcount <= 0:
                continue
            probe = reader.messages(connections=[connection])
            try:
                first = next(probe, None)
            finally:
                probe.close()
            if first is None:
                empty.add(connection.topic)
        return empty

    def _storage_files(self) -> list[Path]:
        files = sorted(
            path
            for path in self.path.iterdir()
            if path.suffix in (".mcap", ".db3") and not path.name.startswith(".")
        )
        if not files:
            raise self._error("rosbag2 directory has no .mcap or .db3 storage file")
        return files

    def close(self) -> None:
        """Close the recording and drop any alias made for it."""
        if self._reader is not None:
            reader, self._reader = self._reader, None
            reader.close()
        if self._alias_dir is not None:
            shutil.rmtree(self._alias_dir, ignore_errors=True)
            self._alias_dir = None

    def __enter__(self) -> BagReader:
        self.open()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc_val: BaseException | None,
        exc_tb: TracebackType | None,
    ) -> None:
        self.close()

    # -- what is inside --------------------------------------------------------------------

    @property
    def reader(self) -> AnyReader:
        """The open rosbags reader."""
        if self._reader is None:
            raise self._error("bag is not open")
        return self._reader

    @property
    def is_ros2(self) -> bool:
        """Messages are CDR (ROS 2) rather than ROS 1 serialised."""
        return bool(self.reader.is2)

    @property
    def topics(self) -> dict[str, TopicSummary]:
        """Topic name -> type and message count."""
        self.reader  # noqa: B018 - raises when closed
        return dict(self._topics)

    @property
    def message_count(self) -> int:
        """Messages in the bag, as its index or metadata counts them."""
        return sum(summary.count for summary in self._topics.values())

    @property
    def start_ns(self) -> int | None:
        """Receive time of the first message; None for an empty bag (rosbags says 2^63-1)."""
        start = int(self.reader.start_time)
        return None if start >= EMPTY_START_NS or self.message_count == 0 else start

    @property
    def end_ns(self) -> int | None:
        """Receive time just after the last message; None for an empty bag (rosbags says 0)."""
        end = int(self.reader.end_time)
        return None if end == 0 or self.message_count == 0 else end

    def require_topics(self, topics: Collection[str]) -> None:
        """Fail unless every topic is present with at least one message.

        Raises:
            BagError: naming the missing topics and the ones the bag has.
        """
        missing = [t for t in topics if self._topics.get(t, TopicSummary(t, "", 0)).count == 0]
        if missing:
            have = ", ".join(sorted(self._topics)) or "none"
            raise self._error(f"no messages on {', '.join(missing)} (topics present: {have})")

    # -- streaming -------------------------------------------------------------------------

    def messages(self, topics: Collection[str] | None = None) -> Iterator[RawMessage]:
        """Stream serialised messages of some topics in bag order (no deserialisation).

        Args:
            topics: topic names to keep; None keeps all. Unknown names are ignored.

        Yields:
            RawMessage with its 0-based position on its topic.

        Raises:
            BagError: the bag ends early or a record is damaged.
        """
        reader = self.reader
        connections = (
            list(reader.connections)
            if topics is None
            else [c for c in reader.connections if c.topic in topics]
        )
        if not connections:
            return
        counters: Counter[str] = Counter()
        stream = _in_bag_order(reader, connections)
        with self._reading(stream):
            for connection, timestamp, data in stream:
                topic = connection.topic
                index = counters[topic]
                counters[topic] = index + 1
                yield RawMessage(topic, connection.msgtype, index, int(timestamp), data)
        self._warn_short({c.topic: counters[c.topic] for c in connections})

    def stream(self, topics: Collection[str]) -> Iterator[tuple[str, int, bytes]]:
        """Stream (topic, receive time, bytes) of some topics in bag order: `messages` without a
        RawMessage per message, for reading whole topics in one pass.

        Raises:
            BagError: the bag ends early or a record is damaged.
        """
        reader = self.reader
        connections = [c for c in reader.connections if c.topic in topics]
        if not connections:
            return
        counts = dict.fromkeys((c.topic for c in connections), 0)
        stream = _in_bag_order(reader, connections)
        with self._reading(stream):
            for connection, timestamp, data in stream:
                topic = connection.topic
                counts[topic] += 1
                yield topic, timestamp, data
        self._warn_short(counts)

    def _warn_short(self, counts: dict[str, int]) -> None:
        for topic, got in sorted(counts.items()):
            expected = self._topics[topic].count if topic in self._topics else got
            if got != expected:
                self.warnings.append(
                    f"{topic}: read {got} messages, the bag's index counts {expected}"
                )

    def deserialize(self, message: RawMessage) -> Any:
        """Deserialise one message with the bag's own type definitions (or the defaults).

        Raises:
            BagError: the bytes do not match the type.
        """
        reader = self.reader
        try:
            if message.msgtype in reader.typestore.fielddefs:
                return reader.deserialize(message.data, message.msgtype)
            # Type missing from the bag's own definitions (old ROS 2 formats): use the defaults.
            if reader.is2:
                return _typestore(Stores.ROS2_HUMBLE).deserialize_cdr(message.data, message.msgtype)
            return _typestore(Stores.ROS1_NOETIC).deserialize_ros1(message.data, message.msgtype)
        except Exception as exc:
            raise self._error(
                f"{message.topic} message #{message.index}: cannot deserialise "
                f"{message.msgtype}: {exc}",
                exc,
            ) from exc

    def stamp_ns(self, message: RawMessage) -> int:
        """header.stamp of a message that starts with a Header, read without deserialising."""
        try:
            return header_stamp_ns(message.data, ros2=self.is_ros2)
        except (LayoutError, IndexError) as exc:
            raise self._error(
                f"{message.topic} message #{message.index}: too short for a header", exc
            ) from exc


def count_messages(path: Path) -> dict[str, int]:
    """Messages per topic actually yielded (not as counted by the index): a reading check.

    Args:
        path: a bag file or rosbag2 directory.

    Returns:
        Topic -> number of messages yielded.
    """
    with BagReader(path) as bag:
        counts = Counter(message.topic for message in bag.messages())
    return dict(counts)


def _in_bag_order(reader: AnyReader, connections: list[Any]) -> Generator[Any, None, None]:
    """`reader.messages(connections=...)`: straight from the one bag file that holds them all
    (the usual case), without AnyReader's merge across files, a step per message."""
    owners = {id(connection.owner) for connection in connections}
    if len(owners) == 1:
        owner: Any = connections[0].owner
        return owner.messages(connections=connections)  # type: ignore[no-any-return]
    return reader.messages(connections=connections)
