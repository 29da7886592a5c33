"""The processes' loops kept on time: garbage collection in the loop's idle time, a count
of how late each paced frame went out, and opt-in real-time scheduling (docs/protocol.md
§5, "Pauses" and "Real-time scheduling").

Python's cyclic garbage collector runs when the count of container allocations crosses a
threshold, wherever the loop is: measured in ``hfv run --realtime`` (``gc.callbacks``), a
full (generation 2) collection in the flight computer took 186 ms, over the ~10⁵–10⁶
objects of its set-up (numba, scipy, the filters), and missed 46 frames in a row; a
generation-0 collection took up to 4.7 ms. :class:`IdleCollector` takes the collector
out of the loop's way:

* :meth:`IdleCollector.start` (after the set-up, before frame 0) moves every object alive
  then out of the collector's reach (``gc.freeze``): a collection no longer traverses them;
  it turns the automatic collections off (``gc.disable``);
* :meth:`IdleCollector.collect_if_due`, called by the loop where it has time (after a
  frame's answer and work, before it waits for the next frame), runs the collection the
  interpreter would have run by then: the oldest generation whose count exceeds its
  threshold (``gc.get_count`` against ``gc.get_threshold``, 700 / 10 / 10 by default),
  as ``gc.collect(generation)``, which resets the counts as an automatic collection does;
* :meth:`IdleCollector.stop` turns the automatic collections back on and unfreezes.

Nothing is collected differently, only at a different moment: an object of the set-up that
became garbage is collected after :meth:`stop`; a cycle made in the loop, at the loop's next
idle time after the threshold. Numbers computed are the same (the collector frees memory;
it changes no value), so lockstep still flies bit for bit as ``hfv sim``.
"""

from __future__ import annotations

import gc
import math
import os
import time
from dataclasses import dataclass, field


@dataclass
class CollectorCounters:
    """What :class:`IdleCollector` did: collections by generation, and the longest, s."""

    collections: list[int] = field(default_factory=lambda: [0, 0, 0])
    longest_s: float = 0.0
    frozen_objects: int = 0  # objects moved out of the collector's reach at start
    #: collections between start and stop that were not ours (``gc.get_stats``): the
    #: automatic ones (0 while disabled) and any ``gc.collect`` called by other code
    other_collections: list[int] = field(default_factory=lambda: [0, 0, 0])


class IdleCollector:
    """Garbage collection at the loop's idle times, not where the allocation count crossed
    the threshold (module docstring). ``enabled=False`` leaves the collector as it is
    (every method does nothing but count nothing)."""

    def __init__(self, enabled: bool = True):
        self.enabled = enabled
        self.counters = CollectorCounters()
        self._was_enabled: bool | None = None  # None: not started
        self._froze = False
        self._stats_at_start: list[int] = [0, 0, 0]

    def start(self) -> None:
        if not self.enabled or self._was_enabled is not None:
            return
        self._was_enabled = gc.isenabled()
        self._stats_at_start = _collections_so_far()
        gc.disable()
        if not gc.get_freeze_count():  # someone else's freeze: theirs to undo
            gc.freeze()
            self._froze = True
        self.counters.frozen_objects = gc.get_freeze_count()

    def due_generation(self) -> int | None:
        """The generation the interpreter would collect now (the oldest one whose count
        exceeds its threshold), or None."""
        counts, thresholds = gc.get_count(), gc.get_threshold()
        due = None
        for generation in range(3):
            if thresholds[generation] > 0 and counts[generation] > thresholds[generation]:
                due = generation
            elif generation == 0:
                return None  # an older generation is only collected with a young one due
        return due

    def collect_if_due(self) -> int | None:
        """Run the collection due, if any; returns its generation (None: nothing due)."""
        if self._was_enabled is None:
            return None
        generation = self.due_generation()
        if generation is None:
            return None
        begun = time.perf_counter()
        gc.collect(generation)
        took = time.perf_counter() - begun
        self.counters.collections[generation] += 1
        self.counters.longest_s = max(self.counters.longest_s, took)
        return generation

    def stop(self) -> None:
        if self._was_enabled is None:
            return
        self.counters.other_collections = [
            now - then - ours for now, then, ours in
            zip(_collections_so_far(), self._stats_at_start, self.counters.collections,
                strict=True)]
        if self._froze:
            gc.unfreeze()
            self._froze = False
        if self._was_enabled:
            gc.enable()
        self._was_enabled = None

    def summary(self) -> dict:
        c = self.counters
        return {"idle_collections": list(c.collections), "longest_collection_ms":
                c.longest_s * 1e3, "frozen_objects": c.frozen_objects,
                "other_collections": list(c.other_collections)}


def _collections_so_far() -> list[int]:
    """Collections run so far in this process, by generation (``gc.get_stats``)."""
    return [s["collections"] for s in gc.get_stats()]


#: Upper edges of :class:`LagHistogram`'s bins, ms (the last bin: from 10 ms up).
LAG_EDGES_MS = (0.1, 0.25, 0.5, 1.0, 2.0, 3.0, 4.0, 6.0, 10.0)


class LagHistogram:
    """How many paced frames went out how late behind their time, in fixed bins (upper
    edges :data:`LAG_EDGES_MS`, ms, each bin [previous edge, edge); the last bin from 10 ms
    up): ``{"<0.1": n, "<0.25": n, …, ">=10": n}``. A frame period is 4 ms: a frame sent
    more than that late has no time left for its answer."""

    def __init__(self) -> None:
        self.counts = [0] * (len(LAG_EDGES_MS) + 1)

    def add(self, lag_s: float) -> None:
        lag_ms = lag_s * 1e3
        if math.isnan(lag_ms):
            self.counts[-1] += 1
            return
        for i, edge in enumerate(LAG_EDGES_MS):
            if lag_ms < edge:
                self.counts[i] += 1
                return
        self.counts[-1] += 1

    def as_dict(self) -> dict[str, int]:
        names = [f"<{e:g}" for e in LAG_EDGES_MS] + [f">={LAG_EDGES_MS[-1]:g}"]
        return dict(zip(names, self.counts, strict=True))


#: ``--rt-priority``'s range: the SCHED_FIFO priorities of Linux (0: off).
RT_PRIORITY_MAX = 99


def use_realtime_scheduling(priority: int) -> tuple[bool, str]:
    """Run the calling process under SCHED_FIFO at ``priority`` (1–99; 0: leave it as it
    is), so that a process of ordinary priority cannot delay it: it runs as soon as its
    datagram or its timer is there, and only waits for other real-time processes (and for
    the kernel's real-time throttling: 5 % of each second is kept for ordinary processes,
    ``/proc/sys/kernel/sched_rt_runtime_us``). ``SCHED_RESET_ON_FORK``: a child started
    from it runs at ordinary priority. Needs CAP_SYS_NICE or an rtprio limit (``ulimit
    -r``, ``/etc/security/limits.conf``): without them, or off Linux, nothing changes and
    the message says why. Returns (applied, what was done, for a stderr line and the
    summary)."""
    if priority <= 0:
        return False, "normal (SCHED_OTHER)"
    setter = getattr(os, "sched_setscheduler", None)
    if setter is None or not hasattr(os, "SCHED_FIFO"):
        return False, f"normal: SCHED_FIFO {priority} is not available on this system"
    try:
        setter(0, os.SCHED_FIFO | getattr(os, "SCHED_RESET_ON_FORK", 0),
               os.sched_param(priority))
    except PermissionError:
        return False, (f"normal: SCHED_FIFO {priority} not permitted (needs CAP_SYS_NICE or "
                       "an rtprio limit: ulimit -r)")
    except OSError as exc:
        return False, f"normal: SCHED_FIFO {priority} refused: {exc}"
    return True, f"SCHED_FIFO {priority}"
