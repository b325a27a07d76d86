"""harness_bench's sites options: the defaults are the FAST run every earlier figure came
from, a slower time scale reaches the agents' config and the JSON, bad values stop at once."""

from __future__ import annotations

import pytest
from harness_bench import SitesSettings, build_parser, main, sites_settings

from agent.config import FAST


def settings(*argv: str) -> SitesSettings:
    return sites_settings(build_parser().parse_args(["sites", *argv]))


def test_the_defaults_are_the_fast_run_of_the_16_and_48_agent_figures() -> None:
    st = settings()
    assert st.config() == FAST
    rec = st.record(48)
    assert rec["agent_changed"] == {} and rec["lease_ms"] == rec["router_lease_ms"] == 1000
    assert (rec["first_wait_s"], rec["wait_s"], rec["router_nice"]) == (120.0, 30.0, 0)


def test_a_slower_time_scale_reaches_the_config_and_is_recorded() -> None:
    st = settings("--lease-ms", "3000", "--first-wait", "300", "--wait", "60",
                  "--set", "status_fleet_hz=16", "--set", "initial_settle_s = 2",
                  "--router-nice", "-10")
    cfg = st.config()
    assert (cfg.lease_ms, cfg.status_fleet_hz, cfg.initial_settle_s) == (3000, 16.0, 2)
    assert cfg.time_scale == FAST.time_scale  # the rest stays FAST
    rec = st.record(100)
    assert rec["agent_changed"] == {"lease_ms": 3000, "status_fleet_hz": 16.0,
                                    "initial_settle_s": 2}
    assert rec["router_lease_ms"] == 3000 and rec["status_period_s"] == 6.25  # 100 / 16 Hz
    assert (rec["first_wait_s"], rec["wait_s"], rec["router_nice"]) == (300.0, 60.0, -10)


@pytest.mark.parametrize("argv", [
    ["--lease-ms", "50"],  # below the agent's range
    ["--set", "no_such_field=1"],
    ["--set", "status_interval_s=-1"],
    ["--set", "status_interval_s"],  # no value
    ["--set", "lease_ms=3000"],  # the routers would not run it: --lease-ms
    ["--first-wait", "0"],
    ["--router-nice", "-21"],
])
def test_a_bad_option_exits_2_before_anything_starts(argv: list[str],
                                                     capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as e:
        main(["sites", *argv])
    assert e.value.code == 2
    assert "error:" in capsys.readouterr().err
