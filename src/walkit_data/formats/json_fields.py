"""Typed fields out of a parsed JSON object, each mistake one line naming the file and the key.

The folder records (`formats.synced`, `formats.reports`, `formats.dataset`) read their files
through `Fields`: a key that is absent or null reads as None (files written by an earlier
walkit-data lack keys added since), a key of the wrong type is a `FormatError`. Numbers are
kept as the file holds them (an int stays an int): a record read from a file dumps the same
bytes again.
"""

from __future__ import annotations

import dataclasses
import json
import numbers
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import TYPE_CHECKING, ClassVar, TypeAlias, TypeGuard, TypeVar, cast

from walkit_data.errors import WalkitError

if TYPE_CHECKING:
    from _typeshed import DataclassInstance

__all__ = [
    "Fields",
    "FormatError",
    "JsonObject",
    "JsonRecord",
    "JsonValue",
    "json_of",
    "read_json_object",
]

# What json.loads gives. A record keeps a section nobody reads field by field (a rerun's input
# stamp, a check's measurements) as this, unchanged. Tuples are accepted: json.dumps writes them
# as arrays, and records hold their lists as tuples.
JsonValue: TypeAlias = (
    bool
    | int
    | float
    | str
    | list["JsonValue"]
    | tuple["JsonValue", ...]
    | dict[str, "JsonValue"]
    | None
)
JsonObject: TypeAlias = dict[str, JsonValue]

T = TypeVar("T")


class JsonRecord:
    """A frozen dataclass whose fields are its JSON object's keys, in the file's order.

    `to_json` writes every field, None as null, except the fields named in `OMIT_WHEN_NONE`:
    keys the file holds only sometimes, left out when None (so a file without them reads and
    writes back without them).
    """

    OMIT_WHEN_NONE: ClassVar[frozenset[str]] = frozenset()

    def to_json(self) -> JsonObject:
        """The record as its JSON object."""
        return {
            field.name: json_of(value)
            for field in dataclasses.fields(cast("DataclassInstance", self))
            if (value := getattr(self, field.name)) is not None
            or field.name not in self.OMIT_WHEN_NONE
        }


def json_of(value: object) -> JsonValue:
    """A field's value as JSON: records by their `to_json`, arrays and objects item by item.

    Numbers pass unchanged (json.dumps writes an int as an int, a float by its repr).
    """
    if isinstance(value, JsonRecord):
        return value.to_json()
    if isinstance(value, tuple | list):
        return [json_of(item) for item in value]
    if isinstance(value, Mapping):
        return {str(key): json_of(item) for key, item in value.items()}
    return cast(JsonValue, value)


class FormatError(WalkitError):
    """A file of a folder contract is missing, is not JSON, or holds a key of the wrong type."""


def read_json_object(path: Path, *, trial: str | None = None) -> Fields:
    """The JSON object in `path`, as `Fields`.

    Raises:
        FormatError: the file is missing ("missing"), unreadable or not JSON, or not an object.
    """
    if not path.is_file():
        raise FormatError("missing", path=path, trial=trial)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise FormatError(f"unreadable JSON: {exc}", path=path, trial=trial) from exc
    if not isinstance(data, dict):
        raise FormatError("not a JSON object", path=path, trial=trial)
    return Fields(data, path=path, trial=trial)


def _is_integer(value: object) -> TypeGuard[int]:
    # numbers.Integral: numpy's integers too (a record built in memory may hold them)
    return isinstance(value, numbers.Integral) and not isinstance(value, bool)


def _is_number(value: object) -> TypeGuard[float]:
    return isinstance(value, numbers.Real) and not isinstance(value, bool)


def _is_string(value: object) -> TypeGuard[str]:
    return isinstance(value, str)


def _is_object(value: object) -> TypeGuard[Mapping[str, object]]:
    return isinstance(value, Mapping)


class Fields:
    """One JSON object of a file, read key by key; `where` is its place in the file."""

    def __init__(
        self,
        data: Mapping[str, object],
        *,
        path: Path | None = None,
        trial: str | None = None,
        where: str = "",
    ) -> None:
        self.data = data
        self.path = path
        self.trial = trial
        self.where = where

    def error(self, key: str, reason: str) -> FormatError:
        """The one-line error for `key` of this object."""
        return FormatError(f"{self.where}{key}: {reason}", path=self.path, trial=self.trial)

    def _wrong(self, key: str, expected: str, value: object) -> FormatError:
        shown = repr(value)
        shown = shown if len(shown) <= 60 else shown[:57] + "..."
        return self.error(key, f"expected {expected}, got {shown}")

    def need(self, value: T | None, key: str) -> T:
        """`value` (read from `key`), refused when the file lacks it."""
        if value is None:
            raise self.error(key, "missing")
        return value

    def as_json(self) -> JsonObject:
        """This object kept as JSON."""
        return cast(JsonObject, dict(self.data))

    def has(self, key: str) -> bool:
        """Whether the object holds `key` (null included)."""
        return key in self.data

    def _get(self, key: str, expected: str, accept: Callable[[object], bool]) -> object:
        """The value of `key` (None when absent), refused unless null or `accept`ed."""
        value = self.data.get(key)
        if value is not None and not accept(value):
            raise self._wrong(key, expected, value)
        return value

    def string(self, key: str) -> str | None:
        """A string; None when absent or null."""
        value = self._get(key, "a string", lambda v: isinstance(v, str))
        return value if isinstance(value, str) else None

    def integer(self, key: str) -> int | None:
        """An integer, as stored; None when absent or null."""
        value = self._get(key, "an integer", _is_integer)
        return value if _is_integer(value) else None

    def number(self, key: str) -> float | None:
        """A number, as stored (an int stays an int); None when absent or null."""
        value = self._get(key, "a number", _is_number)
        return value if _is_number(value) else None

    def boolean(self, key: str) -> bool | None:
        """true or false; None when absent or null."""
        value = self._get(key, "true or false", lambda v: isinstance(v, bool))
        return value if isinstance(value, bool) else None

    def _array(self, key: str) -> list[object] | tuple[object, ...] | None:
        value = self._get(key, "an array", lambda v: isinstance(v, list | tuple))
        return value if isinstance(value, list | tuple) else None

    def _items(
        self, key: str, expected: str, accept: Callable[[object], TypeGuard[T]]
    ) -> tuple[T, ...] | None:
        items = self._array(key)
        if items is None:
            return None
        kept = tuple(item for item in items if accept(item))
        if len(kept) != len(items):
            raise self._wrong(key, f"an array of {expected}", items)
        return kept

    def strings(self, key: str) -> tuple[str, ...]:
        """An array of strings; () when absent or null."""
        return self._items(key, "strings", _is_string) or ()

    def integers(self, key: str) -> tuple[int, ...]:
        """An array of integers, as stored; () when absent or null."""
        return self._items(key, "integers", _is_integer) or ()

    def numbers(self, key: str) -> tuple[float, ...] | None:
        """An array of numbers, as stored; None when absent or null."""
        return self._items(key, "numbers", _is_number)

    def nested(self, key: str) -> Fields | None:
        """A nested object; None when absent or null."""
        value = self._get(key, "an object", lambda v: isinstance(v, Mapping))
        if not isinstance(value, Mapping):
            return None
        return Fields(value, path=self.path, trial=self.trial, where=f"{self.where}{key}.")

    def objects(self, key: str) -> tuple[Fields, ...]:
        """An array of objects; () when absent or null."""
        items = self._items(key, "objects", _is_object) or ()
        return tuple(
            Fields(item, path=self.path, trial=self.trial, where=f"{self.where}{key}[{i}].")
            for i, item in enumerate(items)
        )

    def json_objects(self, key: str) -> tuple[JsonObject, ...]:
        """An array of objects kept as JSON (not read field by field); () when absent or null."""
        items = self._items(key, "objects", _is_object) or ()
        return tuple(cast(JsonObject, dict(item)) for item in items)

    def records(self, key: str, read: Callable[[Fields], T]) -> tuple[T, ...]:
        """An array of objects, each read by `read`; () when absent or null."""
        return tuple(read(item) for item in self.objects(key))

    def record(self, key: str, read: Callable[[Fields], T]) -> T | None:
        """A nested object read by `read`; None when absent or null."""
        found = self.nested(key)
        return None if found is None else read(found)

    def by_name(self, key: str, read: Callable[[Fields], T]) -> dict[str, T]:
        """An object of objects (name -> object), each read by `read`; {} when absent or null."""
        found = self.nested(key)
        if found is None:
            return {}
        return {name: read(item) for name, item in found.named_objects()}

    def named_objects(self) -> list[tuple[str, Fields]]:
        """This object's values, each an object, with their keys."""
        out = []
        for name, value in self.data.items():
            if not isinstance(value, Mapping):
                raise self._wrong(name, "an object", value)
            out.append((name, Fields(value, path=self.path, trial=self.trial,
                                     where=f"{self.where}{name}.")))  # fmt: skip
        return out

    def _values(
        self, key: str, expected: str, accept: Callable[[object], TypeGuard[T]]
    ) -> dict[str, T]:
        found = self.json_object(key) or {}
        kept = {name: value for name, value in found.items() if accept(value)}
        if len(kept) != len(found):
            raise self._wrong(key, f"an object of {expected}", found)
        return kept

    def string_map(self, key: str) -> dict[str, str]:
        """An object of strings; {} when absent or null."""
        return self._values(key, "strings", _is_string)

    def integer_map(self, key: str) -> dict[str, int]:
        """An object of integers, as stored; {} when absent or null."""
        return self._values(key, "integers", _is_integer)

    def number_map(self, key: str) -> dict[str, float]:
        """An object of numbers, as stored; {} when absent or null."""
        return self._values(key, "numbers", _is_number)

    def json_object(self, key: str) -> JsonObject | None:
        """A nested object kept as JSON (not read field by field); None when absent or null."""
        value = self._get(key, "an object", _is_object)
        return cast(JsonObject, dict(value)) if _is_object(value) else None

    def json_value(self, key: str) -> JsonValue:
        """Any JSON value, kept as the file holds it (None when absent)."""
        return cast(JsonValue, self.data.get(key))
