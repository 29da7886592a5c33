"""``python -m ground``: the ground station (same as ``hfv ground``)."""

import sys

from ground.station import main

sys.exit(main())
