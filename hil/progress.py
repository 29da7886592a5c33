"""Progress bars of long work (``hfv sim``, ``hfv run``, ``hfv analyze``): simulation time
done, percentage and an estimate of the time left, drawn by tqdm on stderr.

A bar is drawn only for a person: never with ``--quiet`` and never when stderr is not a
terminal (a log file, a pipe, a test), so scripts and logs see no control characters.
"""

from __future__ import annotations

import sys

#: sim time done / total, percentage, wall time elapsed and left (tqdm's estimate)
SIM_TIME_FORMAT = ("{desc}: sim {n:.1f} of {total:.1f} s {percentage:3.0f}% |{bar}| "
                   "{elapsed} elapsed, {remaining} left")
#: the same for work counted in steps (log records, flights)
STEPS_FORMAT = "{desc}: {n_fmt} of {total_fmt} {unit} {percentage:3.0f}% |{bar}| " \
               "{elapsed} elapsed, {remaining} left"


def wanted(quiet: bool, stream=None) -> bool:
    """Whether a bar is drawn: not quiet, and ``stream`` (stderr) is a terminal."""
    stream = sys.stderr if stream is None else stream
    return not quiet and bool(getattr(stream, "isatty", lambda: False)())


class _Bar:
    """What the bars share: a tqdm bar on a terminal, or nothing at all."""

    _bar = None

    @staticmethod
    def _tqdm(quiet: bool, stream, **options):
        if not wanted(quiet, stream):
            return None
        from tqdm import tqdm

        return tqdm(file=sys.stderr if stream is None else stream, **options)

    @property
    def shown(self) -> bool:
        return self._bar is not None

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class SimTimeBar(_Bar):
    """A bar over ``total_s`` of simulation time; :meth:`at` moves it to a sim time (s).

    Cheap to call on every frame: the bar is updated only when the time has moved by
    ``step_s`` (and tqdm redraws it at most every ``mininterval_s`` of wall time). Closed,
    it stays on screen as one line with its end figures."""

    def __init__(self, total_s: float, desc: str, quiet: bool = False, stream=None,
                 step_s: float = 0.25, mininterval_s: float = 0.1):
        self.total_s = float(total_s)
        self.step_s = step_s
        self._next_s = 0.0
        self._bar = self._tqdm(quiet, stream, total=self.total_s, desc=desc,
                               bar_format=SIM_TIME_FORMAT, mininterval=mininterval_s)

    def at(self, t_s: float) -> None:
        if self._bar is None or (t_s < self._next_s and t_s < self.total_s):
            return  # (the end is always shown)
        self._next_s = t_s + self.step_s
        self._bar.update(min(t_s, self.total_s) - self._bar.n)


class StepsBar(_Bar):
    """A bar over ``total`` steps of work (fits, flights); :meth:`advance` counts one done,
    :meth:`grow` adds steps found on the way (segments of a log). Drawn as :class:`SimTimeBar`
    is: on a terminal only, never with ``quiet``."""

    def __init__(self, total: int, desc: str, unit: str, quiet: bool = False, stream=None,
                 mininterval_s: float = 0.1):
        self._bar = self._tqdm(quiet, stream, total=total, desc=desc, unit=unit,
                               bar_format=STEPS_FORMAT, mininterval=mininterval_s)

    def advance(self, n: int = 1) -> None:
        if self._bar is not None:
            self._bar.update(n)

    def grow(self, n: int) -> None:
        if self._bar is not None and n:
            self._bar.total += n
            self._bar.refresh()
