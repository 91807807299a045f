"""``python -m sim.sitl ...`` (same as ``uavform sitl ...``)."""

import sys

from sim.sitl.cli import main

sys.exit(main())
