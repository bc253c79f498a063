"""Unknown keys in a user's TOML table are errors naming the key and the nearest valid one.

A misspelt key (`speedz` for `speeds_mps`) must never fall back silently to a default: every
loader of a user-edited table (acquisition.toml `[topics]` and `[export]`, protocol files, QC
thresholds) calls `check_keys` before reading it.
"""

from __future__ import annotations

import difflib
from collections.abc import Collection, Mapping
from pathlib import Path
from typing import Any

from walkit_data.errors import WalkitError


class ConfigKeyError(WalkitError):
    """A configuration table holds a key that nothing reads."""


def nearest_key(key: str, allowed: Collection[str]) -> str | None:
    """The valid key closest to `key`, or None when none is close.

    A plain similarity cutoff misses short prefixes of long names (`speedz` for `speeds_mps`),
    so a key that shares its first four characters with exactly one valid key also matches.
    """
    options = sorted(allowed)
    lowered = {option.lower(): option for option in options}
    if key.lower() in lowered:
        return lowered[key.lower()]
    close = difflib.get_close_matches(key, options, n=1, cutoff=0.6)
    if close:
        return close[0]
    prefix = key[:4].lower()
    starting = [option for option in options if len(prefix) == 4 and option.startswith(prefix)]
    if len(starting) == 1:
        return starting[0]
    close = difflib.get_close_matches(key, options, n=1, cutoff=0.4)
    return close[0] if close else None


def unknown_key_message(key: str, allowed: Collection[str], where: str) -> str:
    """One line: the unknown key, where it is, and the nearest valid key (or the valid ones)."""
    nearest = nearest_key(key, allowed)
    if nearest is not None:
        hint = f"did you mean '{nearest}'?"
    else:
        hint = "valid keys: " + ", ".join(sorted(allowed))
    return f"unknown key '{key}' in {where} ({hint})"


def check_keys(
    table: Mapping[str, Any],
    allowed: Collection[str],
    where: str,
    *,
    path: Path | str | None = None,
    error: type[WalkitError] = ConfigKeyError,
) -> None:
    """Refuse a table holding a key outside `allowed`.

    Args:
        table: the parsed TOML table.
        allowed: the keys its reader knows.
        where: how the message names the table, e.g. "[topics]" or "the protocol".
        path: the file, for the message.
        error: the error class to raise (a stage's own, e.g. ProtocolError).

    Raises:
        WalkitError: `error`, naming the first unknown key (in file order) and the nearest one.
    """
    for key in table:
        if key not in allowed:
            raise error(unknown_key_message(str(key), allowed, where), path=path)
