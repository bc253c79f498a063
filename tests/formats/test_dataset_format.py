"""dataset/ metadata as records (walkit_data.formats.dataset): info.json and manifest.json."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from walkit_data.formats import dataset

SHA = "ab" * 32
MINIMAL = {
    "schema_version": 1,
    "fps": 15.0,
    "classes": ["STOP", "WALK", "TR", "TL"],  # a hand-made dataset's: kept as written
    "sequence_length": 40,
    "window": 4,
    "splits": {"train": {"subjects": ["S01"], "sequences": 1, "frames": 40, "windows": 37}},
    "total_frames": 40,
    "untrimmed": {"speed_mps": {"S08/T01": 1.0}},
}


def test_an_info_json_without_the_later_keys_reads_and_writes_back_as_it_was(
    tmp_path: Path,
) -> None:
    (tmp_path / "meta").mkdir()
    (tmp_path / dataset.INFO_FILE).write_text(json.dumps(MINIMAL, indent=2) + "\n")
    info = dataset.load_info(tmp_path)
    assert info.window == 4 and info.splits["train"].windows == 37
    assert info.source is None and not info.embed_images and info.images is None
    assert info.untrimmed is not None and info.untrimmed.speed_mps == {"S08/T01": 1.0}
    before = (tmp_path / dataset.INFO_FILE).read_bytes()
    dataset.dump_info(info, tmp_path)
    assert (tmp_path / dataset.INFO_FILE).read_bytes() == before


@pytest.mark.parametrize(
    ("change", "reason"),
    [
        ({"window": 0}, "field 'window' is a number (0), expected a positive integer"),
        ({"splits": {"train": []}}, "field 'splits.train' is a list, expected an object"),
        ({"images": {"rgb": {"shape": [0], "dtype": "uint8"}}},
         "field 'images.rgb.shape' is not a list of sizes"),
        ({"name": 3}, "name: expected a string, got 3"),
    ],
)  # fmt: skip
def test_a_malformed_info_json_is_refused_naming_the_field(
    tmp_path: Path, change: dict[str, object], reason: str
) -> None:
    (tmp_path / "meta").mkdir()
    (tmp_path / dataset.INFO_FILE).write_text(json.dumps({**MINIMAL, **change}))
    with pytest.raises(dataset.FormatError) as error:
        dataset.load_info(tmp_path)
    assert error.value.one_line() == f"{tmp_path / dataset.INFO_FILE}: {reason}"


def test_the_manifest_is_written_as_json_dumps_would_and_read_back(tmp_path: Path) -> None:
    entries = [("README.md", SHA, 12), ("data/train-00000-of-00001.parquet", SHA, 0)]
    assert dataset.dump_manifest(tmp_path, entries) == 2
    text = (tmp_path / "manifest.json").read_text()
    payload = {
        "schema_version": 1,
        "algorithm": "sha256",
        "files": {name: {"sha256": digest, "bytes": size} for name, digest, size in entries},
    }
    assert text == json.dumps(payload, indent=2) + "\n"
    manifest = dataset.load_manifest(tmp_path)
    assert manifest.files["README.md"] == dataset.ManifestEntry(SHA, 12)
    assert dataset.dump_manifest(tmp_path, []) == 0
    assert json.loads((tmp_path / "manifest.json").read_text())["files"] == {}
    with pytest.raises(dataset.FormatError, match="out of order"):
        dataset.dump_manifest(tmp_path, list(reversed(entries)))
    assert (tmp_path / "manifest.json").read_text() == json.dumps({**payload, "files": {}},
                                                                   indent=2) + "\n"  # fmt: skip
