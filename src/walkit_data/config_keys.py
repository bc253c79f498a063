"""Unknown keys in configuration tables: refused with the nearest valid key named."""

from __future__ import annotations

import difflib
from collections.abc import Iterable, Mapping
from typing import Any

from walkit_data.errors import WalkitError

__all__ = ["UnknownKeyError", "check_keys"]


class UnknownKeyError(WalkitError):
    """A configuration table holds a key nobody reads (a typo would otherwise be ignored)."""


def check_keys(table: Mapping[str, Any], allowed: Iterable[str], where: str) -> None:
    """Refuse any key of `table` that is not in `allowed`.

    Args:
        table: The parsed table (e.g. the `[export]` table of acquisition.toml).
        allowed: The keys the reader knows.
        where: The file and table, for the message ("raw/acquisition.toml [export]").

    Raises:
        UnknownKeyError: The first unknown key, with the nearest valid one when there is one.
    """
    known = sorted(allowed)
    for key in table:
        if key in known:
            continue
        near = difflib.get_close_matches(str(key), known, n=1)
        hint = f"did you mean {near[0]!r}?" if near else f"valid keys: {', '.join(known)}"
        raise UnknownKeyError(f"unknown key {key!r} ({hint})", path=where)
