"""Signals inside the compiled time loop: Ctrl-C (SIGINT) and SIGTERM honoured within a few
sub-steps, whatever the sub-step count.

CPython runs a Python signal handler only between bytecodes, so a signal that arrives while
the fused engine is inside one compiled call (:func:`cdm_arm.engine.loop._k_run`, thousands of
periods, or one period of many sub-steps) would wait for the call to return. CPython's C
handler also writes the signal number to a *wakeup file descriptor*
(:func:`signal.set_wakeup_fd`); :class:`SignalWatch` points it at a non-blocking pipe for the
duration of a run, and the compiled loop reads that pipe every :data:`POLL_EVERY` Rosenbrock
attempts (:func:`poll`: one ``read`` system call, nothing to read most of the time). A byte
read stops the loop at that sub-step with the period marked for resumption: the caller
returns to Python, where the handler runs (``KeyboardInterrupt`` for SIGINT, the CLI's
``Interrupted`` for SIGTERM); a handler that does not raise (another signal) lets the loop
resume the period exactly where it stopped, so the result is the same as without the signal.

Only the main thread can set the wakeup descriptor: elsewhere (a viewer's worker thread) the
run is not watched and signals wait for the chunk of periods, as before.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import signal
import threading
from collections.abc import Iterator

import numba as nb
import numpy as np

from .layout import _H_POLLN, _H_RBUF, _H_READFN, _H_SIGFD, _H_STOP
from .pointers import _addr, _c_read

__all__ = ["POLL_EVERY", "poll", "watch_signals"]

#: Rosenbrock attempts (of all the elements of a call) between two polls of the pipe: a
#: system call of about 1 µs against at least 16 attempts of 5 µs or more.
POLL_EVERY = 16


@nb.njit(cache=True, inline="always")
def poll(ih):
    """Whether a signal has arrived (checked every :data:`POLL_EVERY` calls; ``ih``: the
    engine's int header, see :mod:`cdm_arm.plant.kernels.layout`). Sets the stop flag."""
    if ih[_H_SIGFD] == 0:
        return False
    if ih[_H_STOP] != 0:
        return True
    ih[_H_POLLN] += 1
    if ih[_H_POLLN] < POLL_EVERY:
        return False
    ih[_H_POLLN] = 0
    if _c_read(ih[_H_READFN], ih[_H_SIGFD] - 1, _addr(ih) + 8 * _H_RBUF, 8) > 0:
        ih[_H_STOP] = 1
        return True
    return False


def _libc_read() -> int:
    """Address of the C library's ``read``."""
    return int(ctypes.cast(ctypes.CDLL(None).read, ctypes.c_void_p).value or 0)


@contextlib.contextmanager
def watch_signals(ih: np.ndarray) -> Iterator[bool]:
    """Watch for signals during a run of the engine whose int header is ``ih``: yields
    whether the compiled loop polls (main thread only). Restores the previous wakeup
    descriptor on exit."""
    if threading.current_thread() is not threading.main_thread() or os.name != "posix":
        yield False
        return
    r, w = os.pipe()
    os.set_blocking(r, False)
    os.set_blocking(w, False)
    try:
        previous = signal.set_wakeup_fd(w, warn_on_full_buffer=False)
    except ValueError:  # not the main interpreter
        os.close(r)
        os.close(w)
        yield False
        return
    ih[_H_READFN] = _libc_read()
    ih[_H_SIGFD] = r + 1
    try:
        yield True
    finally:
        ih[_H_SIGFD] = 0
        signal.set_wakeup_fd(previous)
        os.close(r)
        os.close(w)
