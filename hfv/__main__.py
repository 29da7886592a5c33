"""``python -m hfv``: the ``hfv`` command."""

import sys

from hfv.cli import main

sys.exit(main())
