"""``hfv run``'s children: the scheduling priority they are launched with (hfv/run.py)."""

import os
import subprocess
import sys

from hfv.run import REALTIME_GROUND_NICENESS, _die_with_parent


def _child_niceness(niceness: int) -> int:
    out = subprocess.run([sys.executable, "-c", "import os; print(os.nice(0))"],
                         preexec_fn=_die_with_parent(niceness), capture_output=True,
                         text=True, check=True, timeout=60)
    return int(out.stdout)


def test_a_nicer_child_runs_at_lower_priority():
    mine = os.nice(0)
    assert _child_niceness(0) == mine
    # lowering the priority needs no privilege; the kernel caps niceness at 19
    assert _child_niceness(5) == min(19, mine + 5)
    assert _child_niceness(REALTIME_GROUND_NICENESS) == min(19, mine + REALTIME_GROUND_NICENESS)
