"""Command-line conventions shared by every ``sync-env`` command.

- :class:`CommandParser`: argparse with one-line errors (``sync-env CMD: argument
  --horizon: must be > 0, got -1``, exit 2) instead of usage plus error.
- Number types that validate at parse time, so a bad value never reaches a run, and
  :func:`folder_path`, which refuses an empty path.
- :class:`UsageError`: raised by a command for a bad combination of arguments; the
  dispatcher prints it as one line and exits 2, like argparse.
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Callable
from pathlib import Path
from typing import NoReturn


class UsageError(Exception):
    """A command's arguments cannot be run as given (printed as one line, exit 2)."""


class CommandParser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are one line that names the option, exit 2."""

    def error(self, message: str) -> NoReturn:
        print(f"{self.prog}: {message} (see {self.prog} --help)", file=sys.stderr)
        raise SystemExit(2)


def _number(kind: type, test: Callable[[float], bool], what: str) -> Callable[[str], float]:
    def parse(text: str) -> float:
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from None
        if not (math.isfinite(value) and test(value)):
            raise argparse.ArgumentTypeError(f"must be {what}, got {text}")
        return value

    parse.__name__ = what  # argparse names the type in its messages
    return parse


positive_float = _number(float, lambda x: x > 0, "a number > 0")
nonneg_float = _number(float, lambda x: x >= 0, "a number >= 0")
finite_float = _number(float, lambda x: True, "a finite number")
positive_int = _number(int, lambda x: x >= 1, "an integer >= 1")
nonneg_int = _number(int, lambda x: x >= 0, "an integer >= 0")


def folder_path(text: str) -> Path:
    """A folder argument: a non-empty path. ``--out ""`` (an unset shell variable,
    ``--out "$OUT"``) would otherwise be the current folder, and a run would write into it."""
    if not text.strip():
        raise argparse.ArgumentTypeError("expected a folder path, got an empty string (an unset variable?)")
    return Path(text)


folder_path.__name__ = "a folder path"  # type: ignore[attr-defined]
