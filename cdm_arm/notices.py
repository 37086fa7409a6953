"""One way to tell the user things (the ground floor, beside :mod:`cdm_arm.errors`).

:func:`say` prints a line to stdout for the commands (``cdm-arm``) and the library functions
that report progress (``run_sweep(..., say=say)``); a closed or full stdout is not an error,
since the files are written anyway. Warnings (``ArmNotice`` and its kin) stay Python warnings;
errors are the exceptions of :mod:`cdm_arm.errors`.
"""

from __future__ import annotations

import os
import sys

__all__ = ["say", "silence_stdout"]


def say(text: str) -> None:
    """Print to stdout; a closed or full stdout is not an error (the files are written)."""
    try:
        print(text, flush=True)
    except OSError:
        silence_stdout()


def silence_stdout() -> None:
    """Point stdout at /dev/null (after a write to it failed), so that later prints are
    dropped instead of raising again."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
    except (OSError, ValueError):
        pass
