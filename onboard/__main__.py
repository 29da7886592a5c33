"""``python -m onboard``: the flight computer (same as ``hfv onboard``)."""

import sys

from onboard.process import main

sys.exit(main())
