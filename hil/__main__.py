"""``python -m hil``: run the plant (same as ``hfv plant``)."""

import sys

from hil.plant_process import main

sys.exit(main())
