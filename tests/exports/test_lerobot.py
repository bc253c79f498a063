"""`walkit-data export lerobot`: the LeRobot v3.0 layout, read back with pyarrow, PyAV, datasets."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from shared_acquisition import Acquisition
from walkit_data.sync.frames import FrameReader
from walkit_data.sync.index import read_synced_index

from .conftest import TRAIN_ONLY, copy_synced, run_cli

RGB = "observation.images.rgb"
DEPTH = "observation.images.depth"


@pytest.fixture(scope="module")
def exported(labelled: Acquisition, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("lerobot") / "lerobot"
    done = run_cli("export", "lerobot", str(labelled.synced), "--out", str(out), "--no-progress",
                   *TRAIN_ONLY)  # fmt: skip
    assert done.returncode == 0, done.stdout + done.stderr
    assert done.stdout.startswith("export lerobot: 2 episodes"), done.stdout
    notes = [line for line in done.stdout.splitlines() if line.startswith("note:")]
    assert notes == [
        "note: validation split empty: no validation subject asked (--val-subjects '')",
        "note: test split empty: no test subject asked (--test-subjects '')",
    ]
    return out


def _trials(labelled: Acquisition) -> list[Path]:
    return [t.path for t in read_synced_index(labelled.synced) if t.status == "ok"]


def _psnr(a: np.ndarray, b: np.ndarray) -> float:
    mse = float(np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2))
    return 99.0 if mse == 0 else 10 * np.log10(255.0**2 / mse)


def test_layout_info_and_episode_count(exported: Path, labelled: Acquisition) -> None:
    trials = _trials(labelled)
    info = json.loads((exported / "meta/info.json").read_text())
    frames = [len(pd.read_parquet(t / "frames.parquet")) for t in trials]
    assert info["codebase_version"] == "v3.0"
    assert info["fps"] == 30
    assert info["total_episodes"] == len(trials) == 2
    assert info["total_frames"] == sum(frames)
    assert info["splits"] == {"train": "0:2"}  # no test or validation subject asked
    assert info["data_path"] == "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
    assert info["features"][RGB]["dtype"] == "video"
    width, height = labelled.camera  # as simulate wrote it into raw/acquisition.toml
    assert info["features"][RGB]["shape"] == [height, width, 3]
    assert info["features"][DEPTH]["dtype"] == "video"
    assert info["features"][DEPTH]["shape"] == [height, width, 3]
    assert info["features"]["observation.state"]["names"] == [
        "v_odom", "w_odom", "lh", "lt", "rh", "rt"
    ]  # fmt: skip
    assert info["features"]["action"]["names"] == ["v_ref", "w_ref"]
    for number in range(2):
        assert (exported / f"data/chunk-000/file-{number:03d}.parquet").is_file()
        assert (exported / f"depth_mm/chunk-000/file-{number:03d}.parquet").is_file()
        for key in (RGB, DEPTH):
            assert (exported / f"videos/{key}/chunk-000/file-{number:03d}.mp4").is_file()
    for name in (
        "meta/stats.json",
        "meta/tasks.parquet",
        "meta/episodes/chunk-000/file-000.parquet",
    ):
        assert (exported / name).is_file()


def test_episodes_and_tasks(exported: Path, labelled: Acquisition) -> None:
    episodes = pd.read_parquet(exported / "meta/episodes/chunk-000/file-000.parquet")
    tasks = pd.read_parquet(exported / "meta/tasks.parquet")
    listed = [t for t in read_synced_index(labelled.synced) if t.status == "ok"]
    assert list(episodes["episode_index"]) == [0, 1]
    assert list(episodes["trial"]) == [t.trial for t in listed]
    assert list(episodes["dataset_from_index"]) == [0, episodes["length"][0]]
    assert list(episodes["dataset_to_index"]) == list(episodes["length"].cumsum())
    assert np.allclose(episodes[f"videos/{RGB}/to_timestamp"], episodes["length"] / 30)
    expected = [f"{t.circuit} at {t.speed_mps:g} m/s" for t in listed]
    assert [list(task) for task in episodes["tasks"]] == [[task] for task in expected]
    assert sorted(tasks.index) == sorted(set(expected))
    assert list(tasks["task_index"]) == list(range(len(tasks)))


def test_data_rows_match_synced(exported: Path, labelled: Acquisition) -> None:
    tasks = pd.read_parquet(exported / "meta/tasks.parquet")
    first = 0
    for number, trial in enumerate(_trials(labelled)):
        table = pq.read_table(exported / f"data/chunk-000/file-{number:03d}.parquet")
        schema = table.schema
        for key, width in (("observation.state", 6), ("action", 2)):
            kind = schema.field(key).type
            assert pa.types.is_fixed_size_list(kind) and kind.list_size == width
            assert kind.value_type == pa.float32()
        assert schema.field("timestamp").type == pa.float32()
        assert schema.field("label").type == pa.int64()
        rows = table.to_pandas()
        frames = pd.read_parquet(trial / "frames.parquet").sort_values("t_ns")
        labels = pd.read_parquet(trial / "labels.parquet").set_index("frame_index")
        n = len(frames)
        assert list(rows["index"]) == list(range(first, first + n))
        assert set(rows["episode_index"]) == {number}
        assert np.allclose(rows["timestamp"], np.arange(n) / 30, atol=1e-4)
        assert list(rows["t_ns"]) == list(frames["t_ns"])
        assert list(rows["label"]) == list(labels.loc[frames["frame_index"], "label"])
        assert list(rows["label_joy"]) == list(labels.loc[frames["frame_index"], "label_joy"])
        # Unknown values (NaN, contact -1) are 0 with a 0 in the validity mask, else as synced.
        columns = {
            "action": ["v_ref", "w_ref"],
            "observation.state": ["v_odom", "w_odom", "lh", "lt", "rh", "rt"],
        }
        for key, names in columns.items():
            values = np.stack(rows[key].to_numpy()).astype(np.float64)
            valid_key = "observation.action_valid" if key == "action" else f"{key}_valid"
            valid = np.stack(rows[valid_key].to_numpy())
            source = frames[names].astype("float64").to_numpy()
            unknown = np.isnan(source)
            if key != "action":
                unknown[:, 2:] |= source[:, 2:] == -1
            assert np.array_equal(valid, (~unknown).astype(np.float32))
            assert np.array_equal(values[unknown], np.zeros(int(unknown.sum())))
            assert np.allclose(values[~unknown], source[~unknown])
            assert not np.isnan(values).any()
            if key != "action":
                assert set(np.unique(values[:, 2:])) <= {0.0, 1.0}  # contacts: no -1 as data
        task_name = json.loads((trial / "sync.json").read_text())["schedule"]["circuit"]
        assert tasks.index[rows["task_index"][0]].startswith(task_name)
        first += n


def test_depth_is_exact_in_depth_mm_through_datasets(exported: Path, labelled: Acquisition) -> None:
    """`datasets` reads depth_mm/'s PNG as an Image feature: the 16-bit mm come back exact."""
    datasets = pytest.importorskip("datasets")
    data = datasets.load_dataset(
        "parquet", data_files=str(exported / "depth_mm/chunk-000/file-000.parquet"), split="train"
    )
    assert isinstance(data.features["depth_mm"], datasets.Image)
    trial = _trials(labelled)[0]
    frames = pd.read_parquet(trial / "frames.parquet").sort_values("t_ns")
    rows = [0, len(frames) // 2, len(frames) - 1]
    refs = list(frames["depth_ref"].iloc[rows])
    with FrameReader(trial) as reader:
        source = dict(reader.read(refs))
    for row, ref in zip(rows, refs, strict=True):
        decoded = np.asarray(data[row]["depth_mm"])
        assert decoded.shape == source[ref].shape
        assert np.array_equal(decoded.astype(np.uint16), source[ref])
        assert data[row]["t_ns"] == frames["t_ns"].iloc[row]
        assert data[row]["trial_frame_index"] == frames["frame_index"].iloc[row]
        assert (data[row]["subject"], data[row]["trial"]) == (trial.parent.name, trial.name)
        assert (data[row]["episode_index"], data[row]["frame_index"]) == (0, row)


def test_depth_video_is_the_documented_grey_picture(exported: Path, labelled: Acquisition) -> None:
    import av

    from walkit_data.exports.lerobot import DEPTH_RANGE_MM, depth_visual

    picture = depth_visual(np.array([[0, 1, DEPTH_RANGE_MM // 2], [DEPTH_RANGE_MM, 9000, 65535]]))
    assert picture.shape == (2, 3, 3) and picture.dtype == np.uint8
    assert picture[..., 0].tolist() == [[0, 1, 128], [255, 255, 0]]  # 0 only where no reading
    assert (picture[..., 0] == picture[..., 2]).all()
    trial = _trials(labelled)[0]
    frames = pd.read_parquet(trial / "frames.parquet").sort_values("t_ns")
    with FrameReader(trial) as reader:
        source = dict(reader.read(list(frames["depth_ref"])))
    with av.open(str(exported / f"videos/{DEPTH}/chunk-000/file-000.mp4")) as container:
        decoded = [frame.to_ndarray(format="rgb24") for frame in container.decode(video=0)]
    assert len(decoded) == len(frames)
    for row in range(0, len(frames), 60):
        wanted = depth_visual(source[frames["depth_ref"].iloc[row]])
        assert _psnr(decoded[row], wanted) > 30.0


def test_video_has_every_frame_close_to_the_source(exported: Path, labelled: Acquisition) -> None:
    import av

    trial = _trials(labelled)[0]
    frames = pd.read_parquet(trial / "frames.parquet").sort_values("t_ns")
    with FrameReader(trial) as reader:
        source = dict(reader.read(list(frames["rgb_ref"])))
    with av.open(str(exported / f"videos/{RGB}/chunk-000/file-000.mp4")) as container:
        stream = container.streams.video[0]
        assert stream.codec_context.name in ("h264", "libx264")
        assert stream.codec_context.pix_fmt == "yuv420p"
        decoded = [frame.to_ndarray(format="rgb24") for frame in container.decode(stream)]
    assert len(decoded) == len(frames)
    psnr = [_psnr(decoded[i], source[frames["rgb_ref"].iloc[i]]) for i in range(0, len(frames), 50)]
    assert min(psnr) > 30.0, psnr


def test_stats_match_the_data(exported: Path) -> None:
    stats = json.loads((exported / "meta/stats.json").read_text())
    rows = pd.concat(
        [pd.read_parquet(path) for path in sorted((exported / "data").glob("*/*.parquet"))]
    )
    state = np.stack(rows["observation.state"].to_numpy()).astype(np.float64)
    assert np.allclose(stats["observation.state"]["mean"], state.mean(axis=0))
    assert np.allclose(stats["observation.state"]["max"], state.max(axis=0))
    assert np.allclose(stats["observation.state"]["std"], state.std(axis=0))
    assert np.allclose(stats["observation.state"]["q50"], np.quantile(state, 0.5, axis=0))
    assert stats["observation.state"]["count"] == [len(rows)]
    assert stats["label"]["min"] == [float(rows["label"].min())]
    assert stats["label"]["max"] == [float(rows["label"].max())]
    # image stats: per channel, (3, 1, 1), in [0, 1], of the pictures the videos hold
    for key in (RGB, DEPTH):
        for name in ("min", "max", "mean", "std", "q01", "q50", "q99"):
            assert np.asarray(stats[key][name]).shape == (3, 1, 1), (key, name)
        assert stats[key]["count"] == [len(rows)]
    rgb = np.asarray(stats[RGB]["mean"])
    assert (rgb > 0).all() and (rgb < 1).all()
    from walkit_data.exports.lerobot import depth_visual

    depth = pd.concat(
        [pd.read_parquet(path) for path in sorted((exported / "depth_mm").glob("*/*.parquet"))]
    )
    grey = (
        np.stack(
            [
                depth_visual(cv2.imdecode(np.frombuffer(value["bytes"], np.uint8), -1))[..., 0]
                for value in depth["depth_mm"]
            ]
        ).astype(np.float64)
        / 255.0
    )
    assert np.allclose(np.asarray(stats[DEPTH]["mean"]).ravel(), grey.mean())
    assert np.allclose(np.asarray(stats[DEPTH]["std"]).ravel(), grey.std())
    assert np.allclose(np.asarray(stats[DEPTH]["max"]).ravel(), grey.max())
    # per episode, the quantiles are exact (the dataset's are LeRobot's frame-weighted mean)
    episodes = pq.read_table(exported / "meta/episodes/chunk-000/file-000.parquet")
    first = grey[depth["episode_index"].to_numpy() == 0]
    q10 = np.array(episodes.column(f"stats/{DEPTH}/q10").to_pylist()[0])
    assert q10.shape == (3, 1, 1)
    assert np.allclose(q10, np.quantile(first, 0.10))


def _as_second_subject(synced: Path) -> None:
    """Make S01/T02 the trial S02/T01 (its raw_trial still resolves from the new folder)."""
    (synced / "S02").mkdir()
    (synced / "S01/T02").rename(synced / "S02/T01")
    sync_path = synced / "S02/T01/sync.json"
    sync = json.loads(sync_path.read_text())
    sync_path.write_text(json.dumps({**sync, "subject": "S02", "trial": "T01"}))
    index = pd.read_parquet(synced / "index.parquet")
    moved = (index["subject"] == "S01") & (index["trial"] == "T02")
    index.loc[moved, ["subject", "trial"]] = ["S02", "T01"]
    index.to_parquet(synced / "index.parquet", index=False)


def test_splits_by_subject_rerun_and_a_broken_trial(labelled: Acquisition, tmp_path: Path) -> None:
    synced = copy_synced(labelled, tmp_path)
    _as_second_subject(synced)
    out = tmp_path / "lerobot"
    args = ("export", "lerobot", str(synced), "--out", str(out), "--no-progress",
            "--test-subjects", "1", "--val-subjects", "")  # fmt: skip
    assert run_cli(*args).returncode == 0
    info = json.loads((out / "meta/info.json").read_text())
    assert info["splits"] == {"train": "0:1", "test": "1:2"}
    episodes = pd.read_parquet(out / "meta/episodes/chunk-000/file-000.parquet")
    assert list(episodes["subject"]) == ["S02", "S01"]  # train episodes first
    assert list(episodes["split"]) == ["train", "test"]
    again = run_cli(*args)
    assert again.returncode == 0
    assert "(0 encoded, 2 unchanged)" in again.stdout
    assert not [p for p in out.rglob("*") if p.name.endswith(".tmp")]
    (synced / "S02/T01/labels.parquet").write_bytes(b"not parquet")
    broken = run_cli(*args)
    assert broken.returncode == 1
    assert broken.stdout.startswith("export lerobot: 1 episodes"), broken.stdout
    assert "S02/T01" in broken.stdout and "labels.parquet" in broken.stdout
    info = json.loads((out / "meta/info.json").read_text())
    assert info["total_episodes"] == 1
    assert info["splits"] == {"test": "0:1"}
    assert not (out / "data/chunk-000/file-001.parquet").exists()  # the old episode 1 is gone
    assert not (out / f"videos/{RGB}/chunk-000/file-001.mp4").exists()
    (synced / "S01/T01/labels.parquet").unlink()
    none_left = run_cli(*args)
    assert none_left.returncode == 1
    assert none_left.stdout.startswith("export lerobot: 0 episodes"), none_left.stdout
    assert "missing (run `walkit-data label-qc synced/`)" in none_left.stdout
    assert not (out / "meta/info.json").exists()  # no earlier export passing for this one
    assert not list((out / "data").rglob("*.parquet"))


def test_missing_extra_is_one_line(labelled: Acquisition, tmp_path: Path) -> None:
    code = (
        "import sys; sys.modules['av'] = None; sys.argv = ['walkit-data', 'export', 'lerobot', "
        f"{str(labelled.synced)!r}, '--out', {str(tmp_path / 'out')!r}]; "
        "from walkit_data.cli import main; main()"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert done.returncode == 1
    from walkit_data.extras import install_command

    assert install_command("export") in done.stderr
    assert len(done.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "out").exists()


def test_output_of_another_stage_is_refused(labelled: Acquisition, tmp_path: Path) -> None:
    done = run_cli("export", "lerobot", str(labelled.synced), "--out", str(labelled.reports),
                   *TRAIN_ONLY)  # fmt: skip
    assert done.returncode == 2
    assert "label-qc" in done.stderr
    shutil.rmtree(tmp_path, ignore_errors=True)


def test_frames_found_by_timestamp_as_lerobot_seeks(exported: Path, labelled: Acquisition) -> None:
    """LeRobot decodes `from_timestamp + timestamp` of a row: seeking lands on that row's frame."""
    import av

    episodes = pd.read_parquet(exported / "meta/episodes/chunk-000/file-000.parquet")
    episode = episodes.iloc[1]
    rows = pd.read_parquet(exported / "data/chunk-000/file-001.parquet")
    trial = _trials(labelled)[1]
    frames = pd.read_parquet(trial / "frames.parquet").sort_values("t_ns")
    picks = [5, len(rows) // 2, len(rows) - 3]
    refs = [frames["rgb_ref"].iloc[i] for i in picks]
    with FrameReader(trial) as reader:
        source = dict(reader.read(refs))
    video = (
        exported
        / f"videos/{RGB}/chunk-{episode[f'videos/{RGB}/chunk_index']:03d}"
        / (f"file-{episode[f'videos/{RGB}/file_index']:03d}.mp4")
    )
    with av.open(str(video)) as container:
        stream = container.streams.video[0]
        for pick, ref in zip(picks, refs, strict=True):
            wanted = episode[f"videos/{RGB}/from_timestamp"] + rows["timestamp"].iloc[pick]
            container.seek(int(wanted / stream.time_base), stream=stream, backward=True)
            found = next(
                f
                for f in container.decode(stream)
                if float(f.pts * stream.time_base) >= wanted - 1e-4
            )
            assert abs(float(found.pts * stream.time_base) - wanted) < 1e-4
            assert _psnr(found.to_ndarray(format="rgb24"), source[ref]) > 30.0


def test_ctrl_c_leaves_nothing_half_written(labelled: Acquisition, tmp_path: Path) -> None:
    """SIGINT while a trial is being encoded: exit 130, no temporary file, a rerun completes."""
    import signal
    import time

    out = tmp_path / "lerobot"
    args = ["export", "lerobot", str(labelled.synced), "--out", str(out), "--no-progress",
            *TRAIN_ONLY]  # fmt: skip
    process = subprocess.Popen(
        # The console script, as a person runs it: under `python -m walkit_data.cli` the
        # interpreter itself sometimes ends by SIGINT after our exit 130 (seen here, unexplained).
        [str(Path(sys.executable).with_name("walkit-data")), *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and process.poll() is None:
        cache = tmp_path / "lerobot.walkit-data" / "episodes"
        if cache.is_dir() and any(cache.glob(".*.tmp")):
            break
        time.sleep(0.05)
    assert process.poll() is None, "the export ended before it could be interrupted"
    process.send_signal(signal.SIGINT)
    _, stderr = process.communicate(timeout=60)
    assert process.returncode == 130, stderr
    assert "interrupted" in stderr
    assert not [p for p in tmp_path.rglob("*") if p.name.endswith(".tmp")]
    assert not (out / "meta/info.json").exists()
    done = run_cli(*args)
    assert done.returncode == 0, done.stdout + done.stderr
    assert json.loads((out / "meta/info.json").read_text())["total_episodes"] == 2


def test_the_folder_holds_only_the_dataset_and_its_card(exported: Path) -> None:
    """The marker, lock and episode cache live beside the folder; `load_dataset` reads it."""
    datasets = pytest.importorskip("datasets")
    state = exported.parent / "lerobot.walkit-data"
    assert sorted(p.name for p in exported.iterdir()) == [
        "README.md", "data", "depth_mm", "meta", "videos"
    ]  # fmt: skip
    assert not [p for p in exported.rglob(".*")]
    assert (state / ".walkit-data").is_file()
    assert sorted(p.name for p in (state / "episodes").iterdir()) == ["S01_T01", "S01_T02"]
    marker = json.loads((state / ".walkit-data").read_text())
    assert marker["stage"] == "export-lerobot"
    assert all(not name.startswith(".") for name in marker["files"])
    card = (exported / "README.md").read_text()
    header = card.split("---\n")[1]
    assert '"license": "cc-by-4.0"' in header and '"LeRobot"' in header
    assert '"path": "data/*/*.parquet"' in header
    assert "License: CC-BY-4.0" in card
    tasks = pd.read_parquet(exported / "meta/tasks.parquet")
    assert all(f"- {task}\n" in card for task in tasks.index)
    info = json.loads((exported / "meta/info.json").read_text())
    assert all(f"| `{key}` |" in card for key in info["features"])
    env_cache = exported.parent / "hf-cache"
    frames = datasets.load_dataset(str(exported), cache_dir=str(env_cache))
    assert list(frames) == ["train"] and len(frames["train"]) == info["total_frames"]
    assert frames["train"].features["observation.state"].length == 6
    by_split = datasets.load_dataset(str(exported), "subject_splits", cache_dir=str(env_cache))
    assert {split: len(rows) for split, rows in by_split.items()} == {"train": info["total_frames"]}
    depth = datasets.load_dataset(
        str(exported), "depth_mm", split="train", cache_dir=str(env_cache)
    )
    assert np.asarray(depth[0]["depth_mm"]).dtype in (np.uint16, np.int32)


def test_an_earlier_layout_moves_its_bookkeeping_beside(
    labelled: Acquisition, tmp_path: Path
) -> None:
    """An export made when the marker and .episodes/ lived inside is taken over and tidied."""
    out = tmp_path / "lerobot"
    state = tmp_path / "lerobot.walkit-data"
    args = ["export", "lerobot", str(labelled.synced), "--out", str(out), "--no-progress",
            *TRAIN_ONLY]  # fmt: skip
    assert run_cli(*args).returncode == 0
    marker = json.loads((state / ".walkit-data").read_text())
    marker["files"] = [*marker["files"], ".episodes", ".episodes/S01_T01"]
    (out / ".walkit-data").write_text(json.dumps(marker))
    (state / "episodes").rename(out / ".episodes")
    shutil.rmtree(state)
    again = run_cli(*args)
    assert again.returncode == 0, again.stdout + again.stderr
    assert "(0 encoded, 2 unchanged)" in again.stdout  # the moved cache was reused
    assert not [p for p in out.iterdir() if p.name.startswith(".")]
    moved = json.loads((state / ".walkit-data").read_text())
    assert not [name for name in moved["files"] if name.startswith(".")]


def test_a_foreign_bookkeeping_folder_is_refused(labelled: Acquisition, tmp_path: Path) -> None:
    out = tmp_path / "lerobot"
    (tmp_path / "lerobot.walkit-data").mkdir()
    (tmp_path / "lerobot.walkit-data" / "notes.txt").write_text("a person's file")
    done = run_cli("export", "lerobot", str(labelled.synced), "--out", str(out), *TRAIN_ONLY)
    assert done.returncode == 2
    (line,) = done.stderr.strip().splitlines()
    assert "lerobot.walkit-data" in line and "not written by walkit-data" in line
    assert not out.exists()
    assert (tmp_path / "lerobot.walkit-data" / "notes.txt").read_text() == "a person's file"


def test_split_subjects_not_in_synced_are_a_usage_error(
    labelled: Acquisition, tmp_path: Path
) -> None:
    """Issue 25: the default test (8, 11, 15) and validation (5) subjects are not S01's export:
    without the refusal every episode went to train, exit 0, no word."""
    out = tmp_path / "lerobot"
    for options, says in (
        ((), "test subjects 8, 11, 15 and validation subject 5 are not in"),
        (("--test-subjects", "1", "--val-subjects", "2"), "validation subject 2 is not in"),
    ):
        done = run_cli("export", "lerobot", str(labelled.synced), "--out", str(out), *options)
        assert done.returncode == 2, done.stdout + done.stderr
        (line,) = done.stderr.strip().splitlines()
        assert line.startswith(f"error: {says} {labelled.synced} (its subjects: 1): "), line
        assert not out.exists()
