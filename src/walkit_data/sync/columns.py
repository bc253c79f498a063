"""Arrow columns to and from numpy without pandas.

pyarrow's `pa.array`, `Array.to_numpy`, `read_table` and `write_feather` each import pandas on
first use (to check for pandas objects), and that import takes 0.3 s: longer than a whole trial's
MVNX. Sync builds and reads its columns from the Arrow buffers instead; the other stages, which
use pandas anyway, do not need this.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import pyarrow as pa  # type: ignore[import-untyped]
import pyarrow.ipc  # type: ignore[import-untyped]


def from_numpy(values: npt.ArrayLike, dtype: npt.DTypeLike | None = None) -> Any:
    """A numeric or boolean 1-D numpy array as an Arrow array (no nulls)."""
    array = np.ascontiguousarray(values, dtype=dtype)
    if array.ndim != 1:
        raise ValueError(f"expected a 1-D array, got shape {array.shape}")
    if array.dtype == np.bool_:
        bits = np.packbits(array, bitorder="little")
        return pa.Array.from_buffers(pa.bool_(), array.size, [None, pa.py_buffer(bits)])
    return pa.Array.from_buffers(
        pa.from_numpy_dtype(array.dtype), array.size, [None, pa.py_buffer(array)]
    )


def from_strings(values: Sequence[str | None]) -> Any:
    """Strings (None for null) as an Arrow large_string array."""
    has_nulls = None in values  # one C-level scan: the usual case needs no mask
    texts: Sequence[str] = [value or "" for value in values] if has_nulls else values  # type: ignore[assignment]
    data = "".join(texts).encode()
    lengths = np.fromiter(map(len, texts), dtype=np.int64, count=len(texts))
    if int(lengths.sum()) != len(data):  # not ASCII: characters are not bytes
        lengths = np.fromiter(map(len, map(str.encode, texts)), dtype=np.int64, count=len(texts))
    offsets = np.zeros(len(texts) + 1, dtype=np.int64)
    np.cumsum(lengths, out=offsets[1:])
    validity, null_count = None, 0
    if has_nulls:
        nulls = np.fromiter((value is None for value in values), dtype=np.bool_, count=len(values))
        validity = pa.py_buffer(np.packbits(~nulls, bitorder="little"))
        null_count = int(nulls.sum())
    return pa.Array.from_buffers(
        pa.large_string(),
        len(texts),
        [validity, pa.py_buffer(offsets), pa.py_buffer(data)],
        null_count=null_count,
    )


def repeated_string(value: str, count: int) -> Any:
    """One string `count` times as an Arrow large_string array (a constant key column)."""
    encoded = value.encode()
    offsets = np.arange(count + 1, dtype=np.int64) * len(encoded)
    return pa.Array.from_buffers(
        pa.large_string(), count, [None, pa.py_buffer(offsets), pa.py_buffer(encoded * count)]
    )


_NUMPY_TYPES = {
    name: np.dtype(name)
    for name in (
        "int8",
        "int16",
        "int32",
        "int64",
        "uint8",
        "uint16",
        "uint32",
        "uint64",
        "float32",
        "float64",
    )
}
_NUMPY_TYPES["float"] = np.dtype("float32")
_NUMPY_TYPES["double"] = np.dtype("float64")


def to_numpy(column: Any) -> npt.NDArray[Any]:
    """A numeric or boolean Arrow column without nulls (Array or ChunkedArray) as numpy."""
    chunks = column.chunks if isinstance(column, pa.ChunkedArray) else [column]
    kind = column.type
    if kind == pa.bool_():
        parts = [
            np.unpackbits(
                np.frombuffer(chunk.buffers()[1], dtype=np.uint8),
                count=chunk.offset + len(chunk),
                bitorder="little",
            )[chunk.offset :].astype(np.bool_)
            for chunk in chunks
        ]
        return np.concatenate(parts) if parts else np.empty(0, dtype=np.bool_)
    dtype = _NUMPY_TYPES.get(str(kind))
    if dtype is None:
        raise TypeError(f"not a numeric column: {kind}")
    for chunk in chunks:
        if chunk.null_count:
            raise ValueError(f"column of {kind} has {chunk.null_count} nulls")
    parts = [
        np.frombuffer(
            chunk.buffers()[1], dtype=dtype, count=len(chunk), offset=chunk.offset * dtype.itemsize
        )
        for chunk in chunks
    ]
    if not parts:
        return np.empty(0, dtype=dtype)
    return parts[0].copy() if len(parts) == 1 else np.concatenate(parts)


def nan_as_null(column: Any) -> Any:
    """A float column with its NaNs marked null (the values underneath kept); others as they are.

    Parquet readers that know nulls (DuckDB, polars, Spark) then skip them in `avg()`; pandas
    reads them back as NaN, as before.
    """
    if isinstance(column, pa.ChunkedArray):
        return pa.chunked_array([nan_as_null(chunk) for chunk in column.chunks], column.type)
    if not pa.types.is_floating(column.type) or column.null_count:
        return column
    values = to_numpy(column)
    missing = np.isnan(values)
    if not missing.any():
        return column
    validity = pa.py_buffer(np.packbits(~missing, bitorder="little"))
    return pa.Array.from_buffers(
        column.type,
        len(values),
        [validity, pa.py_buffer(values)],
        null_count=int(missing.sum()),
    )


def for_queries(table: Any, subject: str, trial: str) -> Any:
    """`table` as written to synced/: `subject` and `trial` columns first, NaN as null.

    The key columns hold one value each; Parquet's dictionary encoding stores it once per
    row group, so they cost a few bytes, and a query over synced/**/*.parquet needs no
    filename parsing.
    """
    keys = {"subject": subject, "trial": trial}
    data = {name: repeated_string(value, table.num_rows) for name, value in keys.items()}
    for name in table.column_names:
        if name not in keys:
            data[name] = nan_as_null(table.column(name))
    return pa.table(data)


def write_ipc(table: Any, path: Path) -> None:
    """Write a table as an uncompressed Arrow IPC file (the Feather v2 format)."""
    with pa.OSFile(str(path), "wb") as sink, pa.ipc.new_file(sink, table.schema) as writer:
        writer.write_table(table)


def read_ipc(path: Path) -> Any:
    """Read an Arrow IPC (Feather v2) file whole."""
    with pa.OSFile(str(path), "rb") as source:
        return pa.ipc.open_file(source).read_all()
