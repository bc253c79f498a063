"""Where a WALKit trial folder keeps each file (`ExportLayout`, the `[export]` table), and the
glob and file-name patterns that find them.
"""

from __future__ import annotations

import functools
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields, replace
from pathlib import PurePosixPath
from typing import Any, Final

from walkit_data.contracts import NS_PER_S
from walkit_data.sync.errors import ExportError

__all__ = [
    "DEFAULT_LAYOUT",
    "ExportLayout",
    "depth_name_stamp",
    "sync_name_stamp",
]


@dataclass(frozen=True)
class ExportLayout:
    """Where a WALKit trial folder keeps each file: glob patterns relative to the trial folder.

    The defaults read both the WALKit recorder's names (`gait_rgb.avi`, `sync_<sec>_<nsec>.stamp`)
    and the lab's per-trial names (`gait_rgb_T1_P1.avi`): files are picked by substring and
    extension at any depth below the trial folder, as the lab's own scripts pick them. Patterns
    match case-insensitively (`*gait*.avi` is `Gait RGB T1 P1.AVI` too); `*` is any characters
    inside one path part, `?` one character, `[...]` one of the characters listed (`[Gg]`,
    `[0-9]`, `[!._]` for any but), `**/` any folders (none included). A role with several
    patterns takes the first pattern that matches anything; two files that match it are refused
    with both named. `start_stamp_name` and `depth_name` are file-name
    patterns with `<sec>`, `<nsec>` (up to 9 digits, the nanosecond count: `_5_123` is 5 s +
    123 ns) and optionally `<index>`; they are set in the `[export]` table of
    raw/acquisition.toml or in a file given to `sync --export-layout`.
    """

    start_stamp: tuple[str, ...] = ("*.stamp",)
    start_stamp_name: str = "*_<sec>_<nsec>.stamp"
    video: tuple[str, ...] = ("**/*gait*.avi",)
    video_stamps: tuple[str, ...] = ("**/*gait*.txt",)
    depth: tuple[str, ...] = ("**/*gait*/**/*.png",)
    depth_name: str = "*_<sec>_<nsec>.png"
    xsens: tuple[str, ...] = ("**/*.mvnx", "**/*.xlsx")
    contacts: tuple[str, ...] = ("**/*FC*.xlsx",)
    walker: tuple[str, ...] = ("**/*.bag", "**/*.mcap")  # the walker's recording, when beside

    @classmethod
    def from_table(
        cls, table: Mapping[str, Any], *, where: str, base: ExportLayout | None = None
    ) -> ExportLayout:
        """The layout of an `[export]` table: its keys replace those of `base` (the defaults).

        Raises:
            ConfigKeyError: A key that is not a field (the nearest field is named).
            ExportError: A value that is not a pattern (or a list of them).
        """
        from walkit_data.config_keys import check_keys

        names = [f.name for f in fields(cls)]
        check_keys(table, names, "[export]", path=where)
        values: dict[str, Any] = {}
        for key, value in table.items():
            items = [value] if isinstance(value, str) else value
            if (
                not isinstance(items, list)
                or not items
                or not all(isinstance(v, str) and v.strip() for v in items)
            ):
                raise ExportError(f"[export] {key} must be a pattern or a list of them", path=where)
            if key in _NAME_PATTERNS:
                if len(items) != 1 or "<sec>" not in items[0] or "<nsec>" not in items[0]:
                    raise ExportError(
                        f"[export] {key} must be one file-name pattern holding <sec> and <nsec>",
                        path=where,
                    )
                values[key] = items[0]
            else:
                if key == "start_stamp" and any("/" in v for v in items):
                    raise ExportError(
                        "[export] start_stamp matches file names (the trial folder is the one "
                        "holding the file): no '/'",
                        path=where,
                    )
                values[key] = tuple(items)
        return replace(base or cls(), **values)

    def to_json(self) -> dict[str, Any]:
        """The layout as plain JSON values (it travels to workers and into sync's input stamp)."""
        return {f.name: getattr(self, f.name) for f in fields(self)}

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> ExportLayout:
        """Inverse of `to_json`."""
        values: dict[str, Any] = {
            key: value if isinstance(value, str) else tuple(value) for key, value in data.items()
        }
        return cls(**values)


_NAME_PATTERNS: Final = frozenset({"start_stamp_name", "depth_name"})


def _part_regex(part: str, *, star: str = "[^/]*", one: str = "[^/]") -> str:
    """One path part of a glob (`*`, `?`, `[...]`; anything else literal) as regex text."""
    out: list[str] = []
    position = 0
    while position < len(part):
        ch = part[position]
        position += 1
        if ch == "*":
            out.append(star)
        elif ch == "?":
            out.append(one)
        elif ch == "[":
            # fnmatch's class: `[!...]` negates, `]` first is literal; unclosed `[` is literal
            end = position + (1 if part[position : position + 1] in ("!", "^") else 0)
            end = part.find("]", end + 1 if part[end : end + 1] == "]" else end)
            if end < 0:
                out.append(re.escape(ch))
                continue
            body = part[position:end]
            position = end + 1
            negate = body[:1] in ("!", "^")
            body = body[1:] if negate else body
            text = body.replace("\\", "\\\\").replace("^", "\\^")
            out.append(f"[^/{text}]" if negate else f"[{text}]")
        else:
            out.append(re.escape(ch))
    return "".join(out)


@functools.lru_cache(maxsize=256)
def _glob_regex(pattern: str) -> re.Pattern[str]:
    """A relative-path glob (`*`, `?`, `[...]`, `**/`) as a compiled regex matching whole paths,
    case-insensitively (exports made on Windows name the same file `Gait_RGB.AVI`)."""
    parts = pattern.strip("/").split("/")
    out: list[str] = []
    for number, part in enumerate(parts):
        last = number == len(parts) - 1
        if part == "**":
            out.append(".*" if last else "(?:[^/]+/)*")
            continue
        text = _part_regex(part)
        out.append(text if last else f"{text}/")
    return re.compile("".join(out) + r"\Z", re.IGNORECASE)


@functools.lru_cache(maxsize=64)
def _name_regex(pattern: str) -> re.Pattern[str]:
    """A file-name pattern with `<sec>`, `<nsec>`, `<index>`, `*`, `?` and `[...]` as a compiled
    regex (case-insensitive)."""
    groups = {"<sec>": r"(?P<sec>\d+)", "<nsec>": r"(?P<nsec>\d+)", "<index>": r"(?P<index>\d+)"}
    out: list[str] = []
    for token in re.split(r"(<sec>|<nsec>|<index>)", pattern):
        out.append(groups[token] if token in groups else _part_regex(token, star=".*", one="."))
    return re.compile("".join(out) + r"\Z", re.IGNORECASE)


def _matches(patterns: Sequence[str], rel: str) -> bool:
    return any(_glob_regex(pattern).match(rel) for pattern in patterns)


DEFAULT_LAYOUT: Final = ExportLayout()


def _sec_nsec(sec: str, nsec: str) -> int | None:
    # nsec is the nanosecond count as ROS writes it (`stamp.nsec`), zero-padded to 9 digits by
    # the WALKit recorder (ASBGO TrialDataParameters nsec_length = 9) but not by every writer:
    # `_5_123` is 5 s + 123 ns, as `_5_000000123`. A 10th digit cannot be a nanosecond count.
    if not (sec.isdigit() and nsec.isdigit()) or len(nsec) > 9:
        return None
    return int(sec) * NS_PER_S + int(nsec)


def _name_stamp(name: str, pattern: str) -> tuple[int, int] | None:
    match = _name_regex(pattern).match(PurePosixPath(name).name)
    if match is None:
        return None
    stamp = _sec_nsec(match["sec"], match["nsec"])
    if stamp is None:
        return None
    if "index" in match.re.groupindex:
        return stamp, int(match["index"])
    # Without <index> in the pattern, the recorder's frame index is the part before <sec>.
    head = PurePosixPath(name).name[: match.start("sec")].rstrip("_")
    last = head.rpartition("_")[2]
    return stamp, int(last) if last.isdigit() and head != last else -1


def depth_name_stamp(name: str, layout: ExportLayout | None = None) -> tuple[int, int] | None:
    """(stamp_ns, index) from `…[_<index>]_<sec>_<nsec>.png` (index -1 if absent), else None."""
    return _name_stamp(name, (layout or DEFAULT_LAYOUT).depth_name)


def sync_name_stamp(name: str, layout: ExportLayout | None = None) -> int | None:
    """The trial start in ns from `…_<sec>_<nsec>.stamp`; None if the name does not match."""
    parsed = _name_stamp(name, (layout or DEFAULT_LAYOUT).start_stamp_name)
    return None if parsed is None else parsed[0]
