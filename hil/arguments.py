"""Command-line argument checks shared by every process's shell (no heavy imports, so that
``hfv trim`` does not load the MAVLink stack; no socket or clock: tests/test_architecture.py).

Two kinds, both refusing with a message that names the option:

* ``type=`` converters for argparse (:func:`finite_number`, :func:`positive_integer`,
  :func:`writable_file`): argparse turns their ``ArgumentTypeError`` into ``usage: ...
  error: argument --x: --x: must be > 0, got '-1'`` and exit 2, before anything starts;
* checks of a path a process will create later (:func:`check_writable_file`,
  :func:`check_new_folder`): they raise :class:`ArgumentError`, for the shell to print and
  exit 2 before it flies, so a bad path never costs a flight nor leaves half a run behind.
"""

from __future__ import annotations

import argparse
import math
import os
from pathlib import Path


class ArgumentError(ValueError):
    """A command-line value that cannot be used; the message names the option."""


def finite_number(name: str, positive: bool = False, non_negative: bool = False,
                  maximum: float | None = None):
    """An argparse ``type=`` for a finite float option called ``name`` (optionally > 0 or
    >= 0, and <= ``maximum``); a bad value gets ``argparse.ArgumentTypeError`` naming the
    option."""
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
        if maximum is not None and value > maximum:
            raise argparse.ArgumentTypeError(f"{name}: must be <= {maximum:g}, got {text!r}")
        return value

    return parse


def positive_integer(name: str, maximum: int | None = None, minimum: int = 1):
    """An argparse ``type=`` for an integer option ``name`` >= ``minimum`` (1) and <=
    ``maximum``."""
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name}: {text!r} is not an integer") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"{name}: must be >= {minimum}, got {text!r}")
        if maximum is not None and value > maximum:
            raise argparse.ArgumentTypeError(f"{name}: must be <= {maximum}, got {text!r}")
        return value

    return parse


def _first_existing(path: Path) -> Path:
    """``path`` or its nearest ancestor that exists (the current folder at worst)."""
    path = Path(os.path.abspath(path))
    while not path.exists() and path.parent != path:
        path = path.parent
    return path


def check_writable_file(name: str, path: str | os.PathLike) -> Path:
    """``path`` as a file this process may create or replace later: not a folder, in an
    existing folder we may write to (or that file itself writable). Creates nothing.
    Raises :class:`ArgumentError` naming the option ``name``."""
    path = Path(path)
    if path.is_dir():
        raise ArgumentError(f"{name}: {path} is a folder, not a file")
    parent = path.parent if str(path.parent) else Path(".")
    if not parent.is_dir():
        raise ArgumentError(f"{name}: cannot write {path}: folder {parent} does not exist")
    if path.exists() and not os.access(path, os.W_OK):
        raise ArgumentError(f"{name}: cannot write {path}: permission denied")
    if not path.exists() and not os.access(parent, os.W_OK | os.X_OK):
        raise ArgumentError(f"{name}: cannot write in folder {parent}: permission denied")
    return path


def writable_file(name: str):
    """An argparse ``type=`` for :func:`check_writable_file`."""
    def parse(text: str) -> str:
        try:
            check_writable_file(name, text)
        except ArgumentError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None
        return text

    return parse


def check_new_folder(name: str, path: str | os.PathLike) -> Path:
    """``path`` as a folder this process may create (with its parents) or write into: an
    existing folder, or a path whose nearest existing ancestor is a folder we may write
    to. Creates nothing. Raises :class:`ArgumentError` naming the option ``name``."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise ArgumentError(f"{name}: {path} exists and is not a folder")
    base = _first_existing(path)
    if not base.is_dir():
        raise ArgumentError(f"{name}: cannot create {path}: {base} is not a folder")
    if not os.access(base, os.W_OK | os.X_OK):
        raise ArgumentError(f"{name}: cannot write in {base}: permission denied")
    return path
