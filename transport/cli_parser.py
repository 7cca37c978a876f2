"""The argument parser every armplan command uses: it raises instead of
exiting, so each command reports usage errors in its own one-line format."""

from __future__ import annotations

import argparse
import re
from typing import Any

__all__ = ["StrictParser", "UsageError"]


class UsageError(Exception):
    """A command line argparse rejected (the message says why)."""


NEGATIVE_VALUE = re.compile(r"^-(\d|\.\d)")
"""An argument that starts with a minus and a digit is a value (-1e-05,
-0.5,1.2,-0.6,0.4,0.2), never an option: no option of ours starts so."""


class StrictParser(argparse.ArgumentParser):
    """argparse that raises :class:`UsageError` rather than calling sys.exit,
    and takes every negative number spelling as a value (argparse's own test
    knows only -1 and -1.5: "-1e-05" or "-0.5,1.2" became unknown options)."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._negative_number_matcher = NEGATIVE_VALUE

    def error(self, message: str) -> None:  # type: ignore[override]
        raise UsageError(message)
