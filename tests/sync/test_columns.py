"""Sync's pandas-free Arrow columns against pyarrow's own conversions."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest

from walkit_data.sync import columns


@pytest.mark.parametrize("dtype", [np.int8, np.int32, np.int64, np.uint16, np.float32, np.float64])
def test_numbers_round_trip_like_pyarrow(dtype: type) -> None:
    values = (np.arange(-7, 30) * 3).astype(dtype)
    array = columns.from_numpy(values)
    assert array.equals(pa.array(values))
    np.testing.assert_array_equal(columns.to_numpy(array), values)
    # a slice keeps an offset into the buffer
    np.testing.assert_array_equal(columns.to_numpy(array.slice(5, 9)), values[5:14])


@pytest.mark.parametrize("size", [0, 1, 7, 8, 9, 63])
def test_booleans_are_bit_packed(size: int) -> None:
    values = np.random.default_rng(size).random(size) > 0.5
    array = columns.from_numpy(values)
    assert array.equals(pa.array(values, type=pa.bool_()))
    np.testing.assert_array_equal(columns.to_numpy(array), values)
    if size > 3:
        np.testing.assert_array_equal(columns.to_numpy(array.slice(3)), values[3:])


def test_strings_with_nulls() -> None:
    values = ["S01/T01/rgb/000001", None, "", "déjà", None]
    array = columns.from_strings(values)
    assert array.equals(pa.array(values, type=pa.large_string()))
    assert array.null_count == 2


def test_chunked_columns_and_refusals() -> None:
    chunked = pa.chunked_array([pa.array([1.5, 2.5]), pa.array([3.5])])
    np.testing.assert_array_equal(columns.to_numpy(chunked), [1.5, 2.5, 3.5])
    with pytest.raises(ValueError, match="nulls"):
        columns.to_numpy(pa.array([1.0, None]))
    with pytest.raises(TypeError, match="not a numeric column"):
        columns.to_numpy(pa.array(["a"]))
    with pytest.raises(ValueError, match="1-D"):
        columns.from_numpy(np.zeros((2, 2)))


def test_ipc_file_round_trip(tmp_path: Path) -> None:
    table = pa.table(
        {
            "t_ns": columns.from_numpy(np.arange(5, dtype=np.int64) * 10**9),
            "ok": columns.from_numpy(np.array([True, False, True, True, False])),
            "ref": columns.from_strings(["a", None, "c", "d", "e"]),
        }
    )
    columns.write_ipc(table, tmp_path / "t.arrow")
    assert columns.read_ipc(tmp_path / "t.arrow").equals(table)
    # the format is Feather v2: pyarrow's feather reader takes it
    import pyarrow.feather as feather

    assert feather.read_table(tmp_path / "t.arrow").equals(table)
