"""manifest.json and info.json of the wrong shape: one line naming the file and the field."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

from walkit_data.dataset.errors import DatasetError, VerifyError
from walkit_data.dataset.integrity import HashCache, ManifestCheck
from walkit_data.dataset.manifest import read_info, read_manifest, write_manifest

GOOD_INFO = {
    "schema_version": 1,
    "fps": 15.0,
    "classes": {"0": "STOP", "1": "WALK", "2": "TR", "3": "TL"},
    "sequence_length": 40,
    "window": 4,
    "splits": {"train": {"subjects": ["S01"], "sequences": 0, "frames": 0, "windows": 0}},
    "total_frames": 0,
}
SHA = "0" * 64


def _verify(root: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]):
    from walkit_data.cli import main

    monkeypatch.setattr(sys, "argv", ["walkit-data", "dataset", "verify", str(root)])
    with pytest.raises(SystemExit) as exit_info:
        main()
    captured = capsys.readouterr()
    return exit_info.value.code, captured.err


@pytest.mark.parametrize(
    ("payload", "field"),
    [
        ([], "a list, expected a JSON object"),
        ({"schema_version": 1}, "field 'files' is missing"),
        ({"files": []}, "field 'files' is a list, expected an object"),
        ({"files": {"meta/info.json": "abc"}}, "files['meta/info.json'] is a string"),
        ({"files": {"a.png": {"bytes": 3}}}, "field \"files['a.png'].sha256\" is missing"),
        ({"files": {"a.png": {"sha256": "xyz", "bytes": 3}}}, "not a sha256 hex digest"),
        (
            {"files": {"a.png": {"sha256": SHA, "bytes": "3"}}},
            "field \"files['a.png'].bytes\" is a string, expected a non-negative integer",
        ),
        ({"files": {"a.png": {"sha256": SHA, "bytes": -1}}}, "is a number (-1)"),
        ({"files": {"../x.png": {"sha256": SHA, "bytes": 1}}}, "not a path inside the dataset"),
    ],
)
def test_manifest_of_the_wrong_shape_is_one_line(tmp_path, monkeypatch, capsys, payload, field):
    (tmp_path / "manifest.json").write_text(json.dumps(payload))
    with pytest.raises(VerifyError, match=r"manifest\.json") as error:
        read_manifest(tmp_path)
    assert field in str(error.value)
    code, err = _verify(tmp_path, monkeypatch, capsys)
    assert code == 1 and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1 and "manifest.json" in err and field in err


@pytest.mark.parametrize(
    ("change", "field"),
    [
        (lambda info: [info], "dataset metadata is a list, expected a JSON object"),
        (lambda info: {k: v for k, v in info.items() if k != "window"}, "field 'window' is"),
        (lambda info: {**info, "window": "4"}, "field 'window' is a string, expected a pos"),
        (lambda info: {**info, "window": 0}, "field 'window' is a number (0)"),
        (lambda info: {**info, "total_frames": None}, "field 'total_frames' is null"),
        (lambda info: {**info, "splits": []}, "field 'splits' is a list"),
        (lambda info: {**info, "splits": {"train": 3}}, "field 'splits.train' is a number"),
        (
            lambda info: {**info, "splits": {"train": {**info["splits"]["train"], "frames": "0"}}},
            "field 'splits.train.frames' is a string, expected a non-negative integer",
        ),
        (lambda info: {**info, "images": {"rgb": {"dtype": "uint8"}}}, "'images.rgb.shape'"),
    ],
)
def test_info_of_the_wrong_shape_is_one_line(tmp_path, monkeypatch, capsys, change, field):
    (tmp_path / "meta").mkdir()
    (tmp_path / "meta" / "info.json").write_text(json.dumps(change(GOOD_INFO)))
    write_manifest(tmp_path)  # the manifest agrees: only the shape is wrong
    with pytest.raises(DatasetError, match=r"info\.json") as error:
        read_info(tmp_path)
    assert field in str(error.value)
    code, err = _verify(tmp_path, monkeypatch, capsys)
    assert code == 1 and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1 and "meta/info.json" in err and field in err


def test_good_info_reads_back(tmp_path):
    (tmp_path / "meta").mkdir()
    (tmp_path / "meta" / "info.json").write_text(json.dumps(GOOD_INFO))
    assert read_info(tmp_path).to_json() == GOOD_INFO


def test_info_that_is_not_json_names_the_file(tmp_path):
    (tmp_path / "meta").mkdir()
    (tmp_path / "meta" / "info.json").write_text("{not json")
    with pytest.raises(DatasetError, match=r"info\.json: dataset metadata is not JSON"):
        read_info(tmp_path)


def test_check_looks_at_every_size_before_any_hash(tmp_path):
    for name in ("a.bin", "b.bin"):
        (tmp_path / name).write_bytes(b"x" * 10)
    manifest = read_manifest(_manifest(tmp_path))
    (tmp_path / "b.bin").write_bytes(b"x" * 11)
    hashes = HashCache()
    with pytest.raises(VerifyError, match=r"b\.bin: size differs from manifest\.json \(11 bytes"):
        ManifestCheck(tmp_path, manifest, hashes).check(["a.bin", "b.bin"])
    assert hashes.hashed == 0


def test_check_names_a_missing_and_an_unlisted_file(tmp_path):
    (tmp_path / "a.bin").write_bytes(b"a")
    manifest = read_manifest(_manifest(tmp_path))
    check = ManifestCheck(tmp_path, manifest, HashCache())
    with pytest.raises(VerifyError, match=r"c\.bin: not in manifest\.json"):
        check.check(["c.bin"])
    (tmp_path / "a.bin").unlink()
    with pytest.raises(VerifyError, match=r"a\.bin: listed in manifest\.json but missing"):
        check.check(["a.bin"])


def _manifest(root: Path) -> Path:
    write_manifest(root)
    return root
