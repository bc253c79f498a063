"""The raw-source front (sync/sources.py): every kind of source gives the pipeline the same
streams for the same recording, and a source without a required topic role is refused in one
line naming the file, the trial, the role and the topics tried."""

from __future__ import annotations

import shutil
from pathlib import Path

import bag_factory as bf
import export_factory as ef
import numpy as np
import pytest

from shared_acquisition import Acquisition, writable_copy
from walkit_data import contracts
from walkit_data.sync import sync_acquisition
from walkit_data.sync.pipeline import discover
from walkit_data.sync.roles import TOPIC_ROLES, candidates
from walkit_data.sync.sources import (
    SOURCE_KINDS,
    BagTrialSource,
    ExportTrialSource,
    RawTrial,
    RawTrialSource,
)
from walkit_data.sync.trial import AcquisitionConfig


@pytest.fixture(scope="module")
def sim(one_trial_raw: Acquisition) -> Path:
    """One simulated trial: the shared one_trial_raw (read-only)."""
    return one_trial_raw.raw


@pytest.fixture(scope="module")
def both(sim: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """The simulated acquisition, and the same recording as a WALKit folder export (the
    walker's bag kept beside the export's video, depth PNGs and MVN workbooks)."""
    raw = tmp_path_factory.mktemp("sources_export") / "raw"
    raw.mkdir()
    shutil.copy(sim / contracts.ACQUISITION_FILE, raw)
    ef.write_lab_participant(sim, raw, as_zip=False)
    return sim, raw


def _only_source(raw: Path) -> RawTrialSource:
    found = [item for item in discover(raw) if item.source is not None and item.error is None]
    present = [item.source for item in found if item.source.missing() is None]
    assert len(present) == 1, found
    return present[0]


def test_every_kind_is_one_class_satisfying_the_protocol() -> None:
    assert set(SOURCE_KINDS) == {BagTrialSource, ExportTrialSource}
    for kind in SOURCE_KINDS:
        for name in ("missing", "input_files", "stamp_options", "raw_trial_ref", "read"):
            assert callable(getattr(kind, name)), (kind, name)
        assert callable(kind.find_subjects)


def test_bag_and_export_give_the_same_streams_for_one_recording(both: tuple[Path, Path]) -> None:
    sim, export_raw = both
    bag_source, export_source = _only_source(sim), _only_source(export_raw)
    assert isinstance(bag_source, BagTrialSource)
    assert isinstance(export_source, ExportTrialSource)
    assert export_source.names.subject == "Participant_1"
    assert export_source.names.trial == "Trial_1"
    config = AcquisitionConfig.load(sim)
    bag: RawTrial = bag_source.read(config, trial="S01/T01")
    export: RawTrial = export_source.read(AcquisitionConfig.load(export_raw), trial="S01/T01")

    # The walker topics and the trigger: both read the same bag through the same role table.
    for name in ("cmd_t", "cmd_v", "cmd_w", "odom_t", "odom_v", "odom_w", "joy_t", "trigger_t"):
        np.testing.assert_array_equal(getattr(export.walker, name), getattr(bag.walker, name))
    assert export.walker.trigger_edges == bag.walker.trigger_edges
    assert [b.tolist() for b in export.walker.joy_buttons] == [
        b.tolist() for b in bag.walker.joy_buttons
    ]
    # The camera frames: the export's stamp file and PNG names hold the bag's header stamps.
    assert set(export.walker.cameras) == set(bag.walker.cameras) == {"rgb", "depth"}
    for role in ("rgb", "depth"):
        np.testing.assert_array_equal(
            export.walker.cameras[role].stamp_ns, bag.walker.cameras[role].stamp_ns
        )
    assert bag.bag_ref == "walker.bag" and export.bag_ref.endswith(".bag")

    # The Xsens recording: the MVNX against the MVN and foot-contact workbooks made from it.
    np.testing.assert_array_equal(export.xsens.frame, bag.xsens.frame)
    np.testing.assert_allclose(export.xsens.time_s, bag.xsens.time_s, rtol=0, atol=1e-9)
    assert export.xsens.frame_rate == bag.xsens.frame_rate
    assert bag.xsens.contacts is not None and export.xsens.contacts is not None
    for column in contracts.CONTACT_COLUMNS:
        np.testing.assert_array_equal(export.xsens.contacts[column], bag.xsens.contacts[column])
    shared = set(bag.xsens.channels) & set(export.xsens.channels)
    assert {"Pelvis_velocity_x", "Pelvis_position_x", "LeftFoot_orientation_q0"} <= shared
    for name in shared:
        np.testing.assert_allclose(
            export.xsens.channels[name], bag.xsens.channels[name], rtol=0, atol=1e-6
        )
    assert bag.contacts_source == contracts.MVNX_FILE
    assert export.contacts_source is not None and export.contacts_source.endswith("_FC.xlsx")


def _drop_topics(bag: Path, topics: list[str]) -> None:
    # The connection stays, its messages go: the bag lists the topic with no message.
    for topic in topics:
        copy = bag.with_name("copy.bag")
        bf.rewrite_ros1(bag, copy, topic, lambda rx, msg: [])
        copy.replace(bag)


@pytest.mark.parametrize("roles", [("odom",), ("rgb", "depth")])
def test_a_missing_required_role_is_one_line_naming_file_trial_role_and_candidates(
    sim: Path, tmp_path: Path, roles: tuple[str, ...]
) -> None:
    raw = writable_copy(sim, tmp_path / "raw")
    bag = raw / "S01" / "T01" / contracts.BAG_FILE
    configured = AcquisitionConfig.load(raw).topics
    tried = {role: candidates(role, configured) for role in roles}
    _drop_topics(bag, sorted({topic for topics in tried.values() for topic in topics}))
    summary = sync_acquisition(raw, tmp_path / "synced", show_progress=False)
    (result,) = [r for r in summary.results if r.status != "skipped"]
    assert result.status == "failed"
    (reason,) = result.reasons
    assert "\n" not in reason
    assert "S01/T01" in reason and str(bag) in reason
    for role, topics in tried.items():
        assert f"role {role} (tried {', '.join(topics)})" in reason
    if "rgb" in roles:  # the table's fallbacks were tried after the configured topic
        assert set(TOPIC_ROLES["rgb"].fallbacks) <= set(tried["rgb"])
        assert contracts.TOPIC_RGB_RAW in reason
    assert not (tmp_path / "synced" / "S01" / "T01").exists()
