"""Config validation and presets, the simulated vehicle, the path follower, the timers."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

from agent.bookkeeping import Timers
from agent.config import DEFAULT, FAST, AgentConfig, load_toml
from agent.servicing import PathFollower
from agent.vehicle import SimVehicle


def test_config_rejects_bad_values_with_expected_wording() -> None:
    with pytest.raises(ValueError, match="Expected lease_ms an integer"):
        AgentConfig(lease_ms=5)
    with pytest.raises(ValueError, match="Expected settle_s >= 0"):
        AgentConfig(settle_s=-1.0)
    with pytest.raises(ValueError, match="finite"):
        AgentConfig(speed_mps=math.nan)
    with pytest.raises(ValueError, match="known config keys"):
        DEFAULT.with_values(nope=1)


def test_presets_share_the_lease(tmp_path: Path) -> None:
    assert FAST.lease_ms == DEFAULT.lease_ms, "every fleet member must run the same lease"
    p = tmp_path / "agent.toml"
    p.write_text('id = "uav-1"\n[agent]\npreset = "fast"\nsettle_s = 0.05\n')
    cfg, rest = load_toml(p)
    assert cfg.settle_s == 0.05 and cfg.initial_settle_s == FAST.initial_settle_s
    assert rest == {"id": "uav-1"}


def test_vehicle_flies_at_speed_and_burns_fuel() -> None:
    v = SimVehicle(speed_mps=10.0, time_scale=2.0, fuel_s=100.0)
    v.goto((100.0, 0.0))
    assert not v.step(1.0)
    assert v.position == pytest.approx((20.0, 0.0)) and v.fuel == pytest.approx(0.98)
    for _ in range(3):
        assert not v.step(1.0)
    assert v.step(1.0) and v.position == (100.0, 0.0)
    v.goto(None)
    v.step(1.0)
    assert v.position == (100.0, 0.0), "no target: hold"


@given(st.lists(st.tuples(st.floats(-1e4, 1e4), st.floats(-1e4, 1e4)), min_size=1, max_size=20),
       st.tuples(st.floats(-1e4, 1e4), st.floats(-1e4, 1e4)))
def test_follower_starts_at_the_nearest_point_and_loops(
        points: list[tuple[float, float]], at: tuple[float, float]) -> None:
    f = PathFollower()
    ids = [f"s{i}" for i in range(len(points))]
    first = f.follow(ids, points, at)
    d = [math.dist(p, at) for p in points]
    assert first is not None and d[ids.index(first)] == min(d)
    seen = [f.advance() for _ in range(len(points))]
    assert seen[-1] == (first, points[ids.index(first)]), "closed path: back to the start"


def test_follower_without_a_path_holds() -> None:
    f = PathFollower()
    assert f.follow([], [], (0.0, 0.0)) is None and f.advance() is None


def test_timers_replace_by_name_and_fire_in_order() -> None:
    t = Timers()
    t.set("a", 5.0)
    t.set("b", 3.0)
    t.set("a", 1.0)
    assert t.next_at() == 1.0
    assert t.pop_due(4.0) == ["a", "b"]
    assert t.next_at() is None


def lap(f: PathFollower, n: int) -> list[str]:
    out = []
    for _ in range(n):
        nxt = f.advance()
        assert nxt is not None
        out.append(nxt[0])
    return out


def test_follower_goes_on_after_the_sensor_serviced_last_in_either_direction() -> None:
    # a square a-b-c-d: c serviced last (visit 3, after a and b), the UAV a metre past c
    ids, points = ["a", "b", "c", "d"], [(0.0, 0.0), (10.0, 0.0), (10.0, 10.0), (0.0, 10.0)]
    served = {"a": 1, "b": 2, "c": 3}
    at = (9.0, 10.0)
    f = PathFollower()
    assert f.follow(ids, points, at, served, 3) == "d", "not c again (the nearest)"
    assert lap(f, 4) == ["a", "b", "c", "d"]
    # the same closed path listed the other way round: on to d, never back to b
    f = PathFollower()
    assert f.follow(ids[::-1], points[::-1], at, served, 3) == "d"
    assert lap(f, 4) == ["a", "b", "c", "d"]
    # a new sensor e inserted after c: e (never serviced) comes before d
    f = PathFollower()
    assert f.follow(["a", "b", "c", "e", "d"], [*points[:3], (5.0, 15.0), points[3]], at,
                    served, 3) == "e"


def test_follower_off_its_old_path_skips_sensors_serviced_within_the_last_lap() -> None:
    ids, points = ["p", "q", "r"], [(0.0, 0.0), (1.0, 0.0), (50.0, 0.0)]
    # z (not on this path) was serviced last; p a lap ago at most, q and r never
    f = PathFollower()
    assert f.follow(ids, points, (0.0, 0.0), {"p": 5, "z": 6}, 6) == "q"
    # every one serviced within the lap: the one serviced longest ago
    f = PathFollower()
    assert f.follow(ids, points, (0.0, 0.0), {"p": 5, "q": 4, "r": 3, "z": 6}, 6) == "r"
    # the only sensor, just serviced: it is the path
    f = PathFollower()
    assert f.follow(["p"], [(0.0, 0.0)], (0.0, 0.0), {"p": 6}, 6) == "p"
