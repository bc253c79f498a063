"""Per-subject schedules: every trial once, seeded, different per subject, round-trips as CSV."""

from __future__ import annotations

from collections import Counter
from pathlib import Path

from walkit_data.protocols import load_protocol, read_schedule, schedule_for_subject, write_schedule


def test_schedule_holds_each_circuit_speed_repetition_once() -> None:
    protocol = load_protocol()
    schedule = schedule_for_subject(protocol, subject=1, seed=7)
    assert len(schedule) == 24
    combos = Counter((s.circuit, s.speed_mps, s.repetition) for s in schedule)
    assert len(combos) == 24 and set(combos.values()) == {1}
    assert [s.trial for s in schedule] == [f"T{n:02d}" for n in range(1, 25)]
    for spec in schedule:
        circuit = protocol.circuit(spec.circuit)
        assert (spec.direction, spec.radius_m) == (circuit.direction, circuit.radius_m)
        assert spec.lighting in protocol.lighting


def test_same_seed_same_order_other_subject_other_order() -> None:
    protocol = load_protocol()
    first = schedule_for_subject(protocol, subject=3, seed=11)
    assert first == schedule_for_subject(protocol, subject=3, seed=11)
    orders = {
        tuple((s.circuit, s.speed_mps, s.repetition) for s in schedule_for_subject(protocol, n, 11))
        for n in range(1, 16)
    }
    assert len(orders) == 15
    other_seed = schedule_for_subject(protocol, subject=3, seed=12)
    assert [s.circuit for s in other_seed] != [s.circuit for s in first] or [
        s.speed_mps for s in other_seed
    ] != [s.speed_mps for s in first]


def test_schedule_csv_round_trip(tmp_path: Path) -> None:
    schedule = schedule_for_subject(load_protocol(), subject=2, seed=0)
    path = tmp_path / "S02" / "schedule.csv"
    write_schedule(path, schedule)
    assert path.read_text().splitlines()[0] == (
        "trial,circuit,direction,radius_m,speed_mps,repetition,lighting"
    )
    assert read_schedule(path) == schedule
    assert not list(path.parent.glob(".*tmp"))
