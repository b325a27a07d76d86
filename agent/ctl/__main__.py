"""`python -m agent.ctl ...`: the same as `uav-ctl ...`."""

from agent.ctl import console

console()
