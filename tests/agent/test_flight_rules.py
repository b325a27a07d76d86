"""The pure rules of the MAVLink vehicle (agent/flight_rules.py): retry schedules, flying,
health. Laws with hypothesis, and a few cases by hand."""

from __future__ import annotations

import math

from hypothesis import given
from hypothesis import strategies as st

from agent.flight_rules import (
    AIRBORNE_ALT_M,
    IN_AIR,
    LANDED_UNDEFINED,
    ON_GROUND,
    airborne,
    backoff_s,
    failsafe_problems,
    failsafe_settings,
    layer,
    layer_alt_m,
    layer_count,
    rank,
    schedule_s,
    since,
    unhealthy,
)

attempts = st.integers(1, 200)
bases = st.floats(0.01, 100.0)


def test_backoff_by_hand() -> None:
    assert [backoff_s(n, 2.0, 30.0) for n in range(0, 7)] == [0.0, 2.0, 4.0, 8.0, 16.0, 30.0, 30.0]
    assert schedule_s(4, 2.0, 30.0) == 30.0  # the takeoff's waits: 2 + 4 + 8 + 16


@given(attempts, bases, st.floats(1.0, 1000.0))
def test_backoff_grows_from_the_base_and_never_passes_the_cap(n: int, base: float, factor: float) -> None:
    cap = base * factor
    b = backoff_s(n, base, cap)
    assert base <= b <= cap
    assert backoff_s(n + 1, base, cap) >= b  # never shorter than the one before
    assert backoff_s(n + 1, base, cap) <= 2 * b  # at most doubles


@given(attempts, bases, st.floats(1.0, 1000.0))
def test_a_schedule_is_bounded_by_its_attempts_times_the_cap(n: int, base: float, factor: float) -> None:
    cap = base * factor
    assert n * base * (1 - 1e-12) <= schedule_s(n, base, cap) <= n * cap * (1 + 1e-12)


@given(st.floats(-100.0, 1000.0) | st.just(math.nan), st.sampled_from([None, 0, 1, 2, 3, 4]))
def test_never_airborne_disarmed(alt: float, landed: int | None) -> None:
    assert not airborne(False, alt, landed)


def test_airborne_by_the_land_detector_else_by_height() -> None:
    assert airborne(True, 0.0, IN_AIR)  # the land detector wins over a barometer at 0
    assert not airborne(True, 50.0, ON_GROUND)  # on a hill above home
    assert airborne(True, AIRBORNE_ALT_M, None) and airborne(True, 30.0, LANDED_UNDEFINED)
    assert not airborne(True, 1.0, None) and not airborne(True, math.nan, None)


conditions = st.dictionaries(st.sampled_from(["landed", "disarmed", "overridden", "no_fix"]),
                             st.booleans())


@given(conditions, conditions, st.floats(0.0, 1e6), st.floats(0.0, 100.0))
def test_since_keeps_the_start_of_what_still_holds(a: dict[str, bool], b: dict[str, bool],
                                                   t0: float, dt: float) -> None:
    first = since({}, a, t0)
    assert first == {k: t0 for k, v in a.items() if v}
    second = since(first, b, t0 + dt)
    for k, v in b.items():
        assert (k in second) == v
        if v:
            assert second[k] == (t0 if a.get(k) else t0 + dt)


@given(st.dictionaries(st.sampled_from(["landed", "disarmed", "overridden"]), st.floats(0.0, 100.0)),
       st.floats(0.0, 200.0), st.floats(0.0, 50.0))
def test_unhealthy_once_a_condition_held_its_limit_and_stays_so(
        started: dict[str, float], now: float, later: float) -> None:
    limits = {"landed": 5.0, "disarmed": 2.0, "overridden": 10.0}
    verdict = unhealthy(started, now, limits)
    expect = [k for k in limits if k in started and now - started[k] >= limits[k]]
    assert verdict == (expect[0] if expect else None)
    if verdict is not None:  # time only makes it worse while the conditions hold
        assert unhealthy(started, now + later, limits) is not None


def test_the_rank_is_the_index_of_the_uavs_path_in_the_plan() -> None:
    uavs = ("uav-0", "uav-2", "uav-7")  # a plan's paths, sorted by UAV id
    assert [rank(uavs, u) for u in uavs] == [0, 1, 2]
    assert rank(uavs, "uav-1") is None  # no path for it in this plan


def test_layers_by_hand() -> None:
    assert layer_count(30.0, 5.0, 120.0) == 19  # 30, 35, ..., 120
    assert layer_count(30.0, 0.0, 120.0) == 1 and layer_count(30.0, 5.0, 30.0) == 1
    assert layer_alt_m(0, 30.0, 5.0) == 30.0 and layer_alt_m(3, 30.0, 5.0) == 45.0
    # numbered ids keep their layers when others leave or join: uav-1 stays on 1 after uav-0
    # died, and the layer of uav-0's hovering copter is taken by no one
    assert [layer(("uav-0", "uav-1", "uav-2"), u, 19) for u in ("uav-0", "uav-1", "uav-2")] \
        == [0, 1, 2]
    assert layer(("uav-1", "uav-2"), "uav-1", 19) == 1
    assert layer(("uav-12", "uav-3"), "uav-3", 19) == 3
    assert layer(("uav-20", "uav-3"), "uav-20", 19) == 1  # modulo the layers
    # an id without a number, or two alike modulo the layers: the rank
    assert layer(("uav-1", "uav-x"), "uav-1", 19) == 0
    assert layer(("uav-1", "uav-x"), "uav-x", 19) == 1
    assert layer(("uav-1", "uav-20"), "uav-20", 19) == 1  # 20 mod 19 == 1 == uav-1's
    assert layer(("uav-0", "uav-1"), "uav-5", 19) is None  # no path for it


ids = st.lists(st.one_of(st.integers(0, 60).map(lambda n: f"uav-{n}"),
                         st.sampled_from(["uav-a", "uav-b", "scout"])),
               min_size=1, max_size=30, unique=True).map(sorted)


@given(ids, st.integers(1, 40))
def test_layers_are_distinct_while_there_are_enough(uavs: list[str], count: int) -> None:
    got = [layer(uavs, u, count) for u in uavs]
    assert all(g is not None and 0 <= g < count for g in got)
    if len(uavs) <= count:
        assert len(set(got)) == len(uavs), got


def test_the_failsafe_watches_this_companion_only_when_on_and_naming_its_sysid() -> None:
    on = {"FS_GCS_ENABLE": 1.0, "FS_GCS_TIMEOUT": 5.0, "MAV_GCS_SYSID": 1.0}
    assert failsafe_problems(on, 1) == [] and failsafe_settings(on, 1, 1) == {}
    # ArduCopter's defaults: off, and watching a ground station's sysid 255
    default = {"FS_GCS_ENABLE": 0.0, "FS_GCS_TIMEOUT": 5.0, "MAV_GCS_SYSID": 255.0}
    problems = failsafe_problems(default, 1)
    assert len(problems) == 2 and "FS_GCS_ENABLE=0" in problems[0] and "255" in problems[1]
    assert failsafe_settings(default, 1, 5) == {"FS_GCS_ENABLE": 5.0, "MAV_GCS_SYSID": 1.0}
    # firmware before 4.7 names it SYSID_MYGCS; an action chosen already is kept
    old = {"FS_GCS_ENABLE": 3.0, "SYSID_MYGCS": 255.0}
    assert failsafe_settings(old, 1, 1) == {"SYSID_MYGCS": 1.0}
    # a timeout shorter than two of our heartbeats fires while the agent lives
    (short,) = failsafe_problems({**on, "FS_GCS_TIMEOUT": 1.0}, 1)
    assert "FS_GCS_TIMEOUT=1" in short
    # nothing answered: unknown, and nothing to set blindly
    assert len(failsafe_problems({}, 1)) == 2 and failsafe_settings({}, 1, 1) == {}
