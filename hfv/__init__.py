"""The ``hfv`` command and what it runs across the three processes.

``cli`` (the command and its subcommands), ``run`` (``hfv run``: the launcher of plant, flight
computer and ground station as processes), ``sim`` (``hfv sim``: plant and flight computer in
one process, the same numbers as ``hfv run``), ``demo`` and ``responder`` (``hfv demo``: the
plant flown by a trim-holding stand-in flight computer), ``simlog`` (an in-process flight
written to a tlog, for the analysis' tests and calibration). The post-flight analysis and
reports are beside the ground station, in :mod:`ground.analysis`; ``tools/`` in the source
tree is the workshop (benchmarks, calibration), not installed.
"""
