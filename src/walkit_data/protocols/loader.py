"""Load and validate a protocol TOML file; every error names the offending field."""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

from walkit_data.config_keys import check_keys
from walkit_data.errors import ProtocolError

DIRECTIONS = ("right", "left")
# The keys each table of a protocol may hold: anything else is a typo, refused by name.
PROTOCOL_KEYS = (
    "extends", "name", "description", "circuits", "speeds_mps", "repetitions", "lighting",
    "phases", "walker", "camera", "xsens",
)  # fmt: skip
CIRCUIT_KEYS = ("name", "direction", "radius_m")
PHASES_KEYS = (
    "standing_before_s", "walk_before_m", "turn_angle_deg", "walk_after_m", "standing_after_s",
)  # fmt: skip
WALKER_KEYS = (
    "wheel_separation_m", "max_angular_velocity_rad_s", "max_linear_acceleration_mps2",
    "max_angular_acceleration_rad_s2", "velocity_time_constant_s",
)  # fmt: skip
CAMERA_KEYS = ("rate_hz", "width", "height")
XSENS_KEYS = ("rate_hz", "configuration")


@dataclass(frozen=True)
class Circuit:
    """One circuit: a quarter-circle turn of a given direction and radius between two walks."""

    name: str
    direction: str
    radius_m: float


@dataclass(frozen=True)
class Phases:
    """The phases of every trial, in order."""

    standing_before_s: float
    walk_before_m: float
    turn_angle_deg: float
    walk_after_m: float
    standing_after_s: float


@dataclass(frozen=True)
class WalkerSpec:
    """Walker geometry and the limits of its automatic trajectory mode."""

    wheel_separation_m: float
    max_angular_velocity_rad_s: float
    max_linear_acceleration_mps2: float
    max_angular_acceleration_rad_s2: float
    velocity_time_constant_s: float


@dataclass(frozen=True)
class CameraSpec:
    """The lower RGB-D camera."""

    rate_hz: float
    width: int
    height: int


@dataclass(frozen=True)
class XsensSpec:
    """The Xsens MVN recording."""

    rate_hz: float
    configuration: str


@dataclass(frozen=True)
class Protocol:
    """A validated acquisition protocol."""

    name: str
    description: str
    circuits: tuple[Circuit, ...]
    speeds_mps: tuple[float, ...]
    repetitions: int
    lighting: tuple[str, ...]
    phases: Phases
    walker: WalkerSpec
    camera: CameraSpec
    xsens: XsensSpec
    source: str

    def circuit(self, name: str) -> Circuit:
        """The circuit called `name`."""
        for circuit in self.circuits:
            if circuit.name == name:
                return circuit
        known = ", ".join(c.name for c in self.circuits)
        raise ProtocolError(f"unknown circuit {name!r} (known: {known})", path=self.source)

    @property
    def trials_per_subject(self) -> int:
        return len(self.circuits) * len(self.speeds_mps) * self.repetitions


def default_protocol_path() -> Path:
    """The WALKit protocol shipped with the package."""
    return shipped_protocol_path("walkit")


def shipped_protocol_path(name: str) -> Path:
    """A protocol shipped with the package, by name ("walkit", "demo")."""
    return Path(str(resources.files("walkit_data.protocols").joinpath(f"{name}.toml")))


def load_protocol(path: Path | None = None) -> Protocol:
    """Read and validate a protocol file (the shipped WALKit protocol when `path` is None).

    Raises:
        ProtocolError: the file is missing, is not TOML, or a field is missing, mistyped or invalid.
    """
    path = path or default_protocol_path()
    return parse_protocol(_read_document(path, seen=()), source=str(path))


def _read_document(path: Path, seen: tuple[Path, ...]) -> dict[str, Any]:
    """Read a TOML protocol; `extends = "name-or-path"` starts from another protocol."""
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ProtocolError(f"cannot read protocol: {exc.strerror}", path=path) from exc
    try:
        document = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ProtocolError(f"not valid TOML: {exc}", path=path) from exc
    base_name = document.pop("extends", None)
    if base_name is None:
        return document
    if not isinstance(base_name, str) or not base_name:
        raise ProtocolError("field 'extends' must name a protocol", path=path)
    base_path = path.parent / base_name
    if not base_path.is_file():
        base_path = shipped_protocol_path(base_name)
    if not base_path.is_file():
        raise ProtocolError(f"field 'extends': no protocol {base_name!r}", path=path)
    if base_path.resolve() in seen:
        raise ProtocolError(f"field 'extends': {base_name!r} extends itself", path=path)
    base = _read_document(base_path, seen=(*seen, path.resolve()))
    return _merge(base, document)


def _merge(base: dict[str, Any], override: dict[str, Any]) -> dict[str, Any]:
    merged = dict(base)
    for key, value in override.items():
        if isinstance(value, dict) and isinstance(merged.get(key), dict):
            merged[key] = _merge(merged[key], value)
        else:
            merged[key] = value
    return merged


class _Fields:
    """Typed access to one TOML table, naming the full field path in every error."""

    def __init__(self, table: Any, prefix: str, source: str) -> None:
        if not isinstance(table, dict):
            raise ProtocolError(f"field '{prefix}' must be a table", path=source)
        self.table: dict[str, Any] = table
        self.prefix = prefix
        self.source = source

    def check_keys(self, allowed: tuple[str, ...]) -> None:
        where = f"[{self.prefix}]" if self.prefix else "the protocol"
        check_keys(self.table, allowed, where, path=self.source, error=ProtocolError)

    def name(self, key: str) -> str:
        return f"{self.prefix}.{key}" if self.prefix else key

    def raw(self, key: str) -> Any:
        if key not in self.table:
            raise ProtocolError(f"missing field '{self.name(key)}'", path=self.source)
        return self.table[key]

    def text(self, key: str, default: str | None = None) -> str:
        if default is not None and key not in self.table:
            return default
        value = self.raw(key)
        if not isinstance(value, str) or not value:
            raise ProtocolError(
                f"field '{self.name(key)}' must be a non-empty string, got {value!r}",
                path=self.source,
            )
        return value

    def number(self, key: str, *, positive: bool = True, allow_zero: bool = False) -> float:
        value = self.raw(key)
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ProtocolError(
                f"field '{self.name(key)}' must be a number, got {value!r}", path=self.source
            )
        if not math.isfinite(value):  # TOML's nan and inf are floats; no duration or size is
            raise ProtocolError(
                f"field '{self.name(key)}' must be a finite number, got {value!r}",
                path=self.source,
            )
        if positive and (value < 0 or (value == 0 and not allow_zero)):
            bound = "non-negative" if allow_zero else "positive"
            raise ProtocolError(
                f"field '{self.name(key)}' must be {bound}, got {value!r}", path=self.source
            )
        return float(value)

    def integer(self, key: str) -> int:
        value = self.raw(key)
        if isinstance(value, bool) or not isinstance(value, int) or value <= 0:
            raise ProtocolError(
                f"field '{self.name(key)}' must be a positive integer, got {value!r}",
                path=self.source,
            )
        return value

    def table_of(self, key: str) -> _Fields:
        return _Fields(self.raw(key), self.name(key), self.source)

    def list_of(self, key: str) -> list[Any]:
        value = self.raw(key)
        if not isinstance(value, list) or not value:
            raise ProtocolError(
                f"field '{self.name(key)}' must be a non-empty list", path=self.source
            )
        return value


def parse_protocol(document: dict[str, Any], *, source: str = "<protocol>") -> Protocol:
    """Validate a parsed protocol document."""
    root = _Fields(document, "", source)
    root.check_keys(PROTOCOL_KEYS)
    circuits = tuple(
        _parse_circuit(_Fields(entry, f"circuits[{index}]", source))
        for index, entry in enumerate(root.list_of("circuits"))
    )
    names = [circuit.name for circuit in circuits]
    if len(set(names)) != len(names):
        raise ProtocolError("field 'circuits' repeats a circuit name", path=source)

    speeds = []
    for index, value in enumerate(root.list_of("speeds_mps")):
        if (
            isinstance(value, bool)
            or not isinstance(value, int | float)
            or not math.isfinite(value)
            or value <= 0
        ):
            raise ProtocolError(
                f"field 'speeds_mps[{index}]' must be a positive speed in m/s, got {value!r}",
                path=source,
            )
        speeds.append(float(value))

    lighting = root.table.get("lighting", ["default"])
    if (
        not isinstance(lighting, list)
        or not lighting
        or not all(isinstance(item, str) and item for item in lighting)
    ):
        raise ProtocolError("field 'lighting' must be a non-empty list of names", path=source)

    phases_table = root.table_of("phases")
    phases_table.check_keys(PHASES_KEYS)
    phases = Phases(
        standing_before_s=phases_table.number("standing_before_s"),
        walk_before_m=phases_table.number("walk_before_m"),
        turn_angle_deg=phases_table.number("turn_angle_deg"),
        walk_after_m=phases_table.number("walk_after_m"),
        standing_after_s=phases_table.number("standing_after_s"),
    )
    if phases.turn_angle_deg > 360:
        raise ProtocolError("field 'phases.turn_angle_deg' must be at most 360", path=source)

    walker_table = root.table_of("walker")
    walker_table.check_keys(WALKER_KEYS)
    walker = WalkerSpec(
        wheel_separation_m=walker_table.number("wheel_separation_m"),
        max_angular_velocity_rad_s=walker_table.number("max_angular_velocity_rad_s"),
        max_linear_acceleration_mps2=walker_table.number("max_linear_acceleration_mps2"),
        max_angular_acceleration_rad_s2=walker_table.number("max_angular_acceleration_rad_s2"),
        velocity_time_constant_s=walker_table.number("velocity_time_constant_s", allow_zero=True),
    )
    for circuit_index, circuit in enumerate(circuits):
        if circuit.radius_m <= walker.wheel_separation_m / 2:
            raise ProtocolError(
                f"field 'circuits[{circuit_index}].radius_m' must exceed half the wheel separation "
                f"({walker.wheel_separation_m / 2} m), got {circuit.radius_m}",
                path=source,
            )

    camera_table = root.table_of("camera")
    camera_table.check_keys(CAMERA_KEYS)
    camera = CameraSpec(
        rate_hz=camera_table.number("rate_hz"),
        width=camera_table.integer("width"),
        height=camera_table.integer("height"),
    )
    xsens_table = root.table_of("xsens")
    xsens_table.check_keys(XSENS_KEYS)
    xsens = XsensSpec(
        rate_hz=xsens_table.number("rate_hz"),
        configuration=xsens_table.text("configuration", default="FullBody"),
    )
    if xsens.configuration not in ("FullBody", "LowerBody", "UpperBody"):
        raise ProtocolError(
            "field 'xsens.configuration' must be FullBody, LowerBody or UpperBody, "
            f"got {xsens.configuration!r}",
            path=source,
        )

    return Protocol(
        name=root.text("name"),
        description=root.text("description", default="-"),
        circuits=circuits,
        speeds_mps=tuple(speeds),
        repetitions=root.integer("repetitions"),
        lighting=tuple(lighting),
        phases=phases,
        walker=walker,
        camera=camera,
        xsens=xsens,
        source=source,
    )


def _parse_circuit(fields: _Fields) -> Circuit:
    fields.check_keys(CIRCUIT_KEYS)
    direction = fields.text("direction")
    if direction not in DIRECTIONS:
        raise ProtocolError(
            f"field '{fields.name('direction')}' must be 'right' or 'left', got {direction!r}",
            path=fields.source,
        )
    return Circuit(
        name=fields.text("name"), direction=direction, radius_m=fields.number("radius_m")
    )
