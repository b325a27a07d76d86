"""`python -m agent`: the same as `uav-agent`."""

import sys

from agent.cli import main

sys.exit(main())
