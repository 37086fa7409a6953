"""The poses a run visits and what they ask of the arm, independent of the run's length.

The reference q_d(t) is held before its start t0 and after its end t1, so the poses of a run
are those of the move: q_d sampled evenly over [t0, t1] (both ends included), and the initial
position q0 when the run starts elsewhere. Nothing here depends on the duration: a run held
for 20 s visits the same poses as one held for 5 s, so it gets the same default transmission
and the same automatic gains (:mod:`cdm_arm.tuning`).

The envelope, which may keep tightening after the move, is taken up to the run's end, but a
bound within :data:`SETTLED` of its floor counts as settled: once the run is longer than the
time the envelope takes to settle, its length no longer changes the width (hence the gains).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

__all__ = ["MOVE_SAMPLES", "SETTLED", "envelope_horizon", "move_poses", "inertia_over"]

#: Poses of the move sampled evenly over [t0, t1] (both ends included).
MOVE_SAMPLES = 9
#: An exponential bound a e^(−b t) + c is settled once a e^(−b t) <= SETTLED × c.
SETTLED = 0.01


def move_poses(reference: Any, q0: np.ndarray | None = None,
               samples: int = MOVE_SAMPLES) -> np.ndarray:
    """``(P, n)`` poses [rad or m]: q_d(t) at ``samples`` times evenly over the reference's
    move [t0, t1], then ``q0`` if it is given and differs from q_d(t0)."""
    times = np.linspace(float(reference.t0), float(reference.t1), samples)
    poses = [np.asarray(reference(float(t)).q, dtype=float) for t in times]
    if q0 is not None and not np.allclose(q0, poses[0], rtol=0.0, atol=1e-12):
        poses.append(np.asarray(q0, dtype=float))
    return np.array(poses)


def inertia_over(arm: Any, poses: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per joint, the smallest and largest link inertia M_ii(q) [kg·m² or kg] over
    ``poses``."""
    diag = np.array([np.diag(arm.mass_matrix(q)) for q in poses])
    return diag.min(axis=0), diag.max(axis=0)


def envelope_horizon(envelope: Any, duration: float) -> float:
    """The time [s] up to which the envelope's tightest width is taken: the run's duration,
    or less when every exponential bound has settled (:data:`SETTLED`) before it. A bound of
    another kind (a user function) is taken over the whole run."""
    from .envelope import ExponentialBound

    if envelope is None:
        return float(duration)
    settle = 0.0
    for side in (envelope.low, envelope.high):
        if not isinstance(side, ExponentialBound):
            return float(duration)
        for a, b, c in zip(side.a, side.b, side.c, strict=True):
            if not math.isfinite(c) or a <= SETTLED * c or b == 0.0:
                continue  # unconstrained, constant, or settled from the start
            settle = max(settle, math.log(a / (SETTLED * c)) / b)
    return float(min(duration, settle))
