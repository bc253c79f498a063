"""The build's file list trial by trial: the manifest's order and the stale files removed."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from walkit_data.contracts import SCHEMA_VERSION
from walkit_data.dataset.errors import DatasetError
from walkit_data.dataset.filelist import group_of, manifest_entries, remove_stale, trial_of
from walkit_data.dataset.images import RECORD_DIR, sha256_file
from walkit_data.dataset.manifest import write_manifest, write_manifest_entries


def _write(root: Path, relative: str, data: bytes = b"x") -> None:
    path = root / relative
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(data)


def _record(root: Path, stem: str, files: list[str]) -> Path:
    for name in files:
        _write(root, name, name.encode())
    path = root / RECORD_DIR / f"{stem}.json"
    payload = {
        "schema_version": SCHEMA_VERSION,
        "key": stem,
        "floor": {},
        "frames": {},
        "files": {name: sha256_file(root / name) for name in sorted(files)},
    }
    _write(root, path.relative_to(root).as_posix(), json.dumps(payload).encode())
    return path


def _study(root: Path, subjects: int, trials: int) -> tuple[set[str], dict[str, Path]]:
    """Records of every trial (images, some untrimmed/transitions) and the loose names."""
    loose = {"README.md", "meta/info.json", "data/train-00000-of-00001.parquet"}
    loose |= {"transitions/train-00000-of-00002.parquet", "untrimmed/test-00000-of-00001.parquet"}
    records: dict[str, Path] = {}
    for subject in range(1, subjects + 1):
        for trial in range(1, trials + 1):
            sid, tid = f"S{subject:02d}", f"T{trial:02d}"
            files = [f"images/{sid}/{tid}/{kind}/{i:06d}.png" for kind in ("rgb", "mask")
                     for i in (0, 7, 12)]  # fmt: skip
            files += [f"transitions/{sid}/{tid}/depth/{i:06d}.png" for i in (3, 4)]
            if subject % 3 == 0:
                files += [f"untrimmed/{sid}/{tid}/rgb/{i:06d}.png" for i in range(3)]
                loose.add(f"untrimmed/{sid}/{tid}/frames.parquet")
            loose.add(f"transitions/{sid}/{tid}/frames.parquet")  # inside the record's folder
            records[f"{sid}_{tid}"] = _record(root, f"{sid}_{tid}", files)
            loose.add(f"{RECORD_DIR}/{sid}_{tid}.json")
    for name in loose:
        if not (root / name).exists():
            _write(root, name, name.encode())
    return loose, records


def _groups(records: dict[str, Path]) -> dict[str, Path]:
    groups: dict[str, Path] = {}
    for path in records.values():
        for name in json.loads(path.read_text())["files"]:
            prefix = group_of(name)
            assert prefix is not None
            groups[prefix] = path
    return groups


def test_names_belong_to_their_trial_or_to_the_dataset() -> None:
    assert trial_of("images/S01/T02/rgb/000001.png") == "S01_T02"
    assert trial_of("transitions/S10/T24/frames.parquet") == "S10_T24"
    assert trial_of(f"{RECORD_DIR}/S03_T04.json") == "S03_T04"
    assert trial_of(f"{RECORD_DIR}/.S03_T04.pending") == "S03_T04"
    assert trial_of("transitions/train-00000-of-00002.parquet") is None
    assert trial_of("meta/info.json") is None
    assert group_of("untrimmed/S01/T01/rgb/000000.png") == "untrimmed/S01/T01/"
    assert group_of("data/train-00000-of-00001.parquet") is None


def test_manifest_entries_are_every_file_sorted_with_the_records_hashes(tmp_path: Path) -> None:
    loose, records = _study(tmp_path, subjects=3, trials=12)
    entries = list(manifest_entries(loose, _groups(records)))
    names = [name for name, _ in entries]
    every = set(loose)
    for path in records.values():
        every |= set(json.loads(path.read_text())["files"])
    assert names == sorted(every)
    hashed = {name: digest for name, digest in entries if digest is not None}
    assert hashed and all(name not in loose for name in hashed)
    assert all(hashed[name] == sha256_file(tmp_path / name) for name in hashed)


def test_streamed_manifest_equals_the_one_written_from_every_name(tmp_path: Path) -> None:
    loose, records = _study(tmp_path, subjects=2, trials=11)
    write_manifest_entries(tmp_path, manifest_entries(loose, _groups(records)))
    streamed = (tmp_path / "manifest.json").read_bytes()
    every = set(loose)
    for path in records.values():
        every |= set(json.loads(path.read_text())["files"])
    write_manifest(tmp_path, files=every)
    assert streamed == (tmp_path / "manifest.json").read_bytes()
    payload = json.loads(streamed)
    assert list(payload["files"]) == sorted(every)
    assert payload["files"]["README.md"]["bytes"] == (tmp_path / "README.md").stat().st_size


def test_manifest_names_out_of_order_leave_no_manifest(tmp_path: Path) -> None:
    for name in ("a.txt", "b.txt"):
        _write(tmp_path, name)
    with pytest.raises(DatasetError, match="out of order"):
        write_manifest_entries(tmp_path, iter([("b.txt", None), ("a.txt", None)]))
    assert not (tmp_path / "manifest.json").exists()
    assert not list(tmp_path.glob(".manifest.json*"))


def test_remove_stale_takes_only_the_builds_own_files_trial_by_trial(tmp_path: Path) -> None:
    root = tmp_path
    kept = _record(root, "S01_T01", ["images/S01/T01/rgb/000001.png"])
    dropped = ["images/S01/T02/rgb/000001.png", "transitions/S01/T02/depth/000004.png"]
    _record(root, "S01_T02", dropped)  # a trial this build no longer uses
    _write(root, "transitions/S01/T02/frames.parquet")  # its table, in the marker's list
    pending = ["images/S01/T01/rgb/000001.png", "images/S01/T01/rgb/000009.png"]
    _write(root, pending[1])  # written by a killed run, not in the current record
    _write(root, f"{RECORD_DIR}/.S01_T01.pending", json.dumps({"files": pending}).encode())
    # no file of ours is named so; a killed run's temporary
    _write(root, "images/S01/T01/rgb/.000002.png.walkit-0badcafe.123.tmp")
    _write(root, "images/S01/T01/rgb/.000001.png.walkit-0badcafe.123.tmp")
    _write(root, "images/S01/T01/rgb/person.txt")  # a person's file
    _write(root, "data/train-00000-of-00003.parquet")  # an earlier build's shard
    _write(root, "data/train-00000-of-00001.parquet")
    _write(root, "notes.md")  # a person's file at the top
    claimed = {
        "transitions/S01/T02/frames.parquet",
        "data/train-00000-of-00003.parquet",
        "data/train-00000-of-00001.parquet",
    }
    remove_stale(root, {"data/train-00000-of-00001.parquet"}, claimed, {"S01_T01": kept})

    assert (root / "images/S01/T01/rgb/000001.png").is_file()
    assert kept.is_file()
    gone = [
        *dropped,
        pending[1],
        "transitions/S01/T02/frames.parquet",
        "data/train-00000-of-00003.parquet",
        f"{RECORD_DIR}/S01_T02.json",
        f"{RECORD_DIR}/.S01_T01.pending",
        "images/S01/T01/rgb/.000001.png.walkit-0badcafe.123.tmp",
    ]
    for name in gone:
        assert not (root / name).exists(), name
    assert not (root / "images/S01/T02").exists()  # emptied folders go
    for person in ("images/S01/T01/rgb/person.txt", "notes.md",
                   "images/S01/T01/rgb/.000002.png.walkit-0badcafe.123.tmp"):  # fmt: skip
        assert (root / person).is_file(), person
    assert (root / "data/train-00000-of-00001.parquet").is_file()
