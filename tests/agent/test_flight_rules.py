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
    layers,
    preferred,
    rank,
    schedule_s,
    since,
    unhealthy,
)
from shared_state.model import UAV_STATUSES, UavRecord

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


def row(uav: str, incarnation: int, status: str = "active", time_ms: int = 0) -> UavRecord:
    return UavRecord(uav, status, 0.0, 0.0, 1.0, incarnation, 1, time_ms)


def test_layers_by_hand() -> None:
    assert layer_count(30.0, 5.0, 120.0) == 19  # 30, 35, ..., 120
    assert layer_count(30.0, 0.0, 120.0) == 1 and layer_count(30.0, 5.0, 30.0) == 1
    assert layer_alt_m(0, 30.0, 5.0) == 30.0 and layer_alt_m(3, 30.0, 5.0) == 45.0
    # numbered ids take their numbers (modulo the layers)
    assert layers(("uav-0", "uav-1", "uav-2"), {}, 19) == {"uav-0": 0, "uav-1": 1, "uav-2": 2}
    assert layer(("uav-12", "uav-3"), "uav-3", 19) == 3
    assert layer(("uav-20", "uav-3"), "uav-20", 19) == 1  # modulo the layers
    assert layer(("uav-0", "uav-1"), "uav-5", 19) is None  # no path for it
    # an id without a number asks for a hash of it, the same in every process
    assert preferred("uav-x", 19) == 3 and layer(("uav-1", "uav-x"), "uav-x", 19) == 3
    # two alike modulo the layers: the one that started first keeps it, the other moves up
    rows = {"uav-1": row("uav-1", 200), "uav-20": row("uav-20", 100)}
    assert layers(("uav-1", "uav-20"), rows, 19) == {"uav-1": 2, "uav-20": 1}
    assert layers(("uav-1", "uav-18"), {}, 19) == {"uav-1": 1, "uav-18": 18}
    assert layers(("uav-18", "uav-37"), {}, 19) == {"uav-18": 18, "uav-37": 0}  # cyclically


def test_a_dead_uavs_layer_is_an_obstacle_until_it_comes_back() -> None:
    # issue #26: uav-0 died; its copter hovers at layer 0 until the autopilot's failsafe takes
    # it home. uav-19 (19 mod 19 = 0) joins: before, the layers went by rank and a survivor
    # descended into uav-0's layer; now uav-0's row in the view keeps layer 0 taken
    rows = {"uav-0": row("uav-0", 100, time_ms=5_000), "uav-1": row("uav-1", 101),
            "uav-19": row("uav-19", 300)}
    alive = layers(("uav-0", "uav-1", "uav-19"), rows, 19)
    assert alive == {"uav-0": 0, "uav-1": 1, "uav-19": 2}
    after = layers(("uav-1", "uav-19"), rows, 19)
    assert after == {"uav-1": 1, "uav-19": 2}  # nobody moved, nobody on layer 0
    # leaving (flying home) is an obstacle too; "gone" (landed for good) frees the layer
    leaving = {**rows, "uav-0": row("uav-0", 100, "leaving")}
    assert 0 not in layers(("uav-1", "uav-19"), leaving, 19).values()
    gone = {**rows, "uav-0": row("uav-0", 100, "gone")}
    assert layers(("uav-1", "uav-19"), gone, 19) == {"uav-1": 1, "uav-19": 0}
    # restarted (a new incarnation), uav-0 is a joiner: layer 0 is no longer held for it, so
    # uav-19 takes its own and uav-0 the next free one (each moves vertically where it is)
    back = {**rows, "uav-0": row("uav-0", 400)}
    assert layers(("uav-0", "uav-1", "uav-19"), back, 19) == {"uav-0": 2, "uav-1": 1,
                                                               "uav-19": 0}
    # more UAVs and obstacles than layers: the obstacle silent longest gives its layer up
    few = {"uav-0": row("uav-0", 1, time_ms=10), "uav-1": row("uav-1", 2, time_ms=20),
           "uav-2": row("uav-2", 3), "uav-3": row("uav-3", 4)}
    assert layers(("uav-2", "uav-3"), few, 3) == {"uav-2": 2, "uav-3": 0}  # uav-1 keeps 1
    assert layers(("uav-1", "uav-2", "uav-3"), few, 2) == {"uav-1": 1, "uav-2": 0, "uav-3": 0}


ids = st.lists(st.one_of(st.integers(0, 60).map(lambda n: f"uav-{n}"),
                         st.sampled_from(["uav-a", "uav-b", "scout"])),
               min_size=1, max_size=30, unique=True).map(sorted)


@st.composite
def fleets(draw: st.DrawFn) -> tuple[list[str], dict[str, UavRecord], int]:
    """A plan's UAVs, the view's rows (every planned UAV's, and obstacles'), a layer count."""
    everyone = draw(ids)
    planned = sorted(draw(st.lists(st.sampled_from(everyone), min_size=1, unique=True)))
    starts = draw(st.permutations(range(len(everyone))))
    rows = {u: row(u, 1000 + starts[i], draw(st.sampled_from(UAV_STATUSES)),
                   draw(st.integers(0, 10))) for i, u in enumerate(everyone)}
    return planned, rows, draw(st.integers(1, 40))


def obstacles(planned: list[str], rows: dict[str, UavRecord]) -> list[str]:
    return [u for u, r in rows.items() if u not in planned and r.status != "gone"]


@given(fleets())
def test_layers_are_distinct_and_clear_of_obstacles_while_there_are_enough(
        fleet: tuple[list[str], dict[str, UavRecord], int]) -> None:
    planned, rows, count = fleet
    got = layers(planned, rows, count)
    assert sorted(got) == planned and all(0 <= n < count for n in got.values())
    if len(planned) <= count:
        assert len(set(got.values())) == len(planned), got
    held = obstacles(planned, rows)
    if len(planned) + len(held) <= count:
        # each obstacle's layer is the one it held when planned with the others: no one's
        together = layers(sorted([*planned, *held]), rows, count)
        assert together == {**got, **{u: together[u] for u in held}}, (got, together)


@given(fleets(), st.data())
def test_no_layer_moves_when_a_uav_dies_or_joins(
        fleet: tuple[list[str], dict[str, UavRecord], int], data: st.DataObject) -> None:
    planned, rows, count = fleet
    rows = {u: r for u, r in rows.items() if r.status != "gone"}
    planned = [u for u in planned if u in rows]
    if not planned or len(rows) > count:
        return
    before = layers(planned, rows, count)
    dead = data.draw(st.sampled_from(planned))
    survivors = [u for u in planned if u != dead]
    after = layers(survivors, rows, count)
    assert after == {u: before[u] for u in survivors}
    assert before[dead] not in after.values()  # its copter's layer stays free
    # a joiner (started after everyone, its row gossiped) leaves everyone's layer alone
    joiner = "uav-99"
    if joiner not in rows and len(rows) < count:
        grown = {**rows, joiner: row(joiner, 10_000)}
        joined = layers(sorted([*planned, joiner]), grown, count)
        assert {u: joined[u] for u in planned} == before
        assert joined[joiner] not in before.values()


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
