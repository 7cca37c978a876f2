"""The argument parser every armplan command uses: it raises instead of
exiting, so each command reports usage errors in its own one-line format."""

from __future__ import annotations

import argparse

__all__ = ["StrictParser", "UsageError"]


class UsageError(Exception):
    """A command line argparse rejected (the message says why)."""


class StrictParser(argparse.ArgumentParser):
    """argparse that raises :class:`UsageError` rather than calling sys.exit."""

    def error(self, message: str) -> None:  # type: ignore[override]
        raise UsageError(message)
