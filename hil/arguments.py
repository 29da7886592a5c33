"""Command-line argument types shared by every process's shell (no heavy imports, so that
``hfv trim`` does not load the MAVLink stack)."""

from __future__ import annotations

import argparse
import math


def finite_number(name: str, positive: bool = False, non_negative: bool = False):
    """An argparse ``type=`` for a finite float option called ``name`` (optionally > 0 or
    >= 0); a bad value gets ``argparse.ArgumentTypeError`` naming the option."""
    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name}: {text!r} is not a number") from None
        if not math.isfinite(value):
            raise argparse.ArgumentTypeError(f"{name}: must be finite, got {text!r}")
        if positive and not value > 0:
            raise argparse.ArgumentTypeError(f"{name}: must be > 0, got {text!r}")
        if non_negative and value < 0:
            raise argparse.ArgumentTypeError(f"{name}: must be >= 0, got {text!r}")
        return value

    return parse
