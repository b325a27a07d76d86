"""`python -m agent.ctl ...`: the same as `uav-ctl ...`."""

import sys

from agent.ctl import main

sys.exit(main())
