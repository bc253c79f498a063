"""The protocol loader accepts the shipped protocol and names the field of every bad one."""

from __future__ import annotations

import re
import subprocess
import sys
import tomllib
from pathlib import Path
from typing import Any

import pytest

from walkit_data.errors import ProtocolError
from walkit_data.protocols import default_protocol_path, load_protocol, parse_protocol


def _document() -> dict[str, Any]:
    return tomllib.loads(default_protocol_path().read_text(encoding="utf-8"))


def test_shipped_protocol_is_the_walkit_protocol() -> None:
    protocol = load_protocol()
    assert {(c.direction, c.radius_m) for c in protocol.circuits} == {
        ("right", 1.5),
        ("right", 0.7),
        ("left", 1.5),
        ("left", 0.7),
    }
    assert protocol.speeds_mps == (0.5, 0.7, 1.0)
    assert protocol.repetitions == 2
    assert protocol.trials_per_subject == 24
    assert protocol.phases.standing_before_s == 10.0
    assert protocol.phases.walk_before_m == 3.0
    assert protocol.phases.turn_angle_deg == 90.0
    assert protocol.camera.rate_hz == 30.0
    assert protocol.xsens.rate_hz == 60.0


def _break(document: dict[str, Any], dotted: str, value: object) -> dict[str, Any]:
    *parents, leaf = dotted.split(".")
    table: Any = document
    for key in parents:
        table = table[int(key)] if key.isdigit() else table[key]
    if value is _DELETE:
        del table[leaf]
    else:
        table[leaf] = value
    return document


_DELETE = object()


@pytest.mark.parametrize(
    ("dotted", "value", "field"),
    [
        ("walker.wheel_separation_m", _DELETE, "walker.wheel_separation_m"),
        ("phases.standing_before_s", "ten", "phases.standing_before_s"),
        ("camera.rate_hz", -30, "camera.rate_hz"),
        ("circuits.1.direction", "up", "circuits[1].direction"),
        ("circuits.0.radius_m", 0, "circuits[0].radius_m"),
        ("repetitions", 1.5, "repetitions"),
        ("xsens.configuration", "Hands", "xsens.configuration"),
    ],
)
def test_bad_field_is_named(dotted: str, value: object, field: str) -> None:
    document = _break(_document(), dotted, value)
    with pytest.raises(ProtocolError, match=f"'{re.escape(field)}'"):
        parse_protocol(document, source="bad.toml")


@pytest.mark.parametrize("speed", [0, -0.5, "fast", True])
def test_non_positive_or_mistyped_speed_is_named(speed: object) -> None:
    document = _document()
    document["speeds_mps"][1] = speed
    with pytest.raises(ProtocolError, match=r"'speeds_mps\[1\]'"):
        parse_protocol(document)


def test_unknown_circuit_lists_the_known_ones() -> None:
    protocol = load_protocol()
    with pytest.raises(ProtocolError, match=r"unknown circuit 'zigzag'.*right-wide"):
        protocol.circuit("zigzag")


def test_not_toml_names_the_file(tmp_path: Path) -> None:
    path = tmp_path / "broken.toml"
    path.write_text("name = \n", encoding="utf-8")
    with pytest.raises(ProtocolError, match=r"broken\.toml.*not valid TOML"):
        load_protocol(path)


def test_cli_bad_protocol_is_one_line_without_traceback(tmp_path: Path) -> None:
    text = default_protocol_path().read_text(encoding="utf-8")
    path = tmp_path / "mine.toml"
    path.write_text(text.replace("speeds_mps = [0.5, 0.7, 1.0]", "speeds_mps = [0.5, -1]"))
    command = [sys.executable, "-m", "walkit_data.cli", "protocol", "show", "--protocol", str(path)]
    result = subprocess.run(command, capture_output=True, text=True, check=False)
    assert result.returncode == 1
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, result.stderr
    assert "speeds_mps[1]" in lines[0] and "mine.toml" in lines[0]
    assert "Traceback" not in result.stderr

    verbose = subprocess.run(
        [sys.executable, "-m", "walkit_data.cli", "--verbose", *command[3:]],
        capture_output=True,
        text=True,
        check=False,
    )
    assert verbose.returncode == 1
    assert "Traceback" in verbose.stderr


def test_demo_protocol_extends_walkit() -> None:
    from walkit_data.protocols import shipped_protocol_path

    walkit = load_protocol()
    demo = load_protocol(shipped_protocol_path("demo"))
    assert demo.name == "walkit-demo"
    assert demo.trials_per_subject == 4
    assert demo.phases.standing_before_s == 6.0
    assert demo.phases.walk_before_m == walkit.phases.walk_before_m
    assert demo.walker == walkit.walker
    assert demo.circuits == walkit.circuits


def test_extends_a_file_beside_it_and_refuses_cycles(tmp_path: Path) -> None:
    (tmp_path / "lab.toml").write_text(
        'extends = "walkit"\nname = "lab"\n[walker]\nwheel_separation_m = 0.6\n'
    )
    (tmp_path / "mine.toml").write_text('extends = "lab.toml"\nname = "mine"\n')
    mine = load_protocol(tmp_path / "mine.toml")
    assert mine.name == "mine" and mine.walker.wheel_separation_m == 0.6
    (tmp_path / "loop.toml").write_text('extends = "loop.toml"\nname = "loop"\n')
    with pytest.raises(ProtocolError, match="extends itself"):
        load_protocol(tmp_path / "loop.toml")


def test_camera_size_protocol_extends_walkit() -> None:
    from walkit_data.protocols import shipped_protocol_path

    walkit = load_protocol()
    real = load_protocol(shipped_protocol_path("walkit-640x480"))
    assert (real.camera.width, real.camera.height) == (640, 480)
    assert real.camera.rate_hz == walkit.camera.rate_hz
    assert real.circuits == walkit.circuits and real.phases == walkit.phases
    assert real.trials_per_subject == walkit.trials_per_subject


@pytest.mark.parametrize(("key", "value"), [("width", 0), ("height", -480), ("width", 64.5)])
def test_camera_size_must_be_a_positive_integer(tmp_path: Path, key: str, value: object) -> None:
    (tmp_path / "cam.toml").write_text(
        f'extends = "walkit"\nname = "cam"\n[camera]\n{key} = {value}\n'
    )
    with pytest.raises(ProtocolError, match=f"camera.{key}"):
        load_protocol(tmp_path / "cam.toml")


@pytest.mark.parametrize(
    ("dotted", "value", "field"),
    [
        ("phases.standing_before_s", float("nan"), "phases.standing_before_s"),
        ("phases.standing_before_s", float("inf"), "phases.standing_before_s"),
        ("phases.standing_before_s", -1.0, "phases.standing_before_s"),
        ("walker.velocity_time_constant_s", float("nan"), "walker.velocity_time_constant_s"),
        ("circuits.0.radius_m", float("inf"), "circuits[0].radius_m"),
        ("camera.rate_hz", float("-inf"), "camera.rate_hz"),
    ],
)
def test_a_number_that_is_not_finite_or_negative_is_named(
    dotted: str, value: float, field: str
) -> None:
    document = _break(_document(), dotted, value)
    with pytest.raises(ProtocolError, match=f"'{re.escape(field)}' must be") as raised:
        parse_protocol(document, source="bad.toml")
    assert str(raised.value).startswith("bad.toml: ")


@pytest.mark.parametrize("speed", [float("nan"), float("inf")])
def test_a_speed_that_is_not_finite_is_named(speed: float) -> None:
    document = _document()
    document["speeds_mps"][1] = speed
    with pytest.raises(ProtocolError, match=r"'speeds_mps\[1\]'"):
        parse_protocol(document)


@pytest.mark.parametrize("value", ["nan", "inf", "-inf"])
def test_simulate_with_a_nan_standing_phase_is_one_line_naming_file_and_key(
    tmp_path: Path, value: str
) -> None:
    # TOML's nan and inf are floats: before, they passed validation and every trial failed
    # with "ValueError: cannot convert float NaN to integer".
    text = default_protocol_path().read_text(encoding="utf-8")
    path = tmp_path / "mine.toml"
    path.write_text(text.replace("standing_before_s = 10.0", f"standing_before_s = {value}"))
    out = tmp_path / "raw"
    command = [sys.executable, "-m", "walkit_data.cli", "simulate", "--subjects", "1"]
    result = subprocess.run(
        [*command, "--trials", "1", "--protocol", str(path), "--out", str(out), "-q"],
        capture_output=True,
        text=True,
        check=False,
    )
    assert result.returncode == 1, result.stdout + result.stderr
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert lines == [
        f"error: {path}: field 'phases.standing_before_s' must be a finite number, got {value}"
    ]
    assert not out.exists()  # refused before anything was written
