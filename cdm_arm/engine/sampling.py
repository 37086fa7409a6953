"""Inputs sampled once for every sample time before the loop runs: the reference, the
envelope and the disturbance (the same NumPy expressions as their ``__call__``)."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from ..signals.disturbance import CosineDisturbance, Disturbance, NoDisturbance
from ..signals.envelope import Envelope
from ..signals.trajectory import Quintic

__all__ = ["sample_reference", "sample_envelope", "disturbance_params"]


def sample_reference(reference: Quintic, t: np.ndarray) -> np.ndarray:
    """(N, 3, n): q_d, q̇_d, q̈_d at the times ``t`` (:meth:`Quintic.sample`; any other
    reference object is called once per time)."""
    if isinstance(reference, Quintic):
        return reference.sample(t)
    out = np.zeros((len(t), 3, reference.n))
    for i, ti in enumerate(t):
        r = reference(float(ti))
        out[i, 0], out[i, 1], out[i, 2] = r.q, r.dq, r.ddq
    return out


def sample_envelope(envelope: Envelope, t: np.ndarray) -> np.ndarray:
    """(N, 4, n): Ω_L, Ω_H, Ω̇_L, Ω̇_H at the times ``t`` (:meth:`Envelope.sample`)."""
    return envelope.sample(t)


def disturbance_params(disturbance: Disturbance | Callable | None, n: int
                        ) -> np.ndarray | None:
    """(4, n) amplitude, omega, phase, offset of a cosine (or none) disturbance; None if the
    disturbance must be sampled by calling it."""
    if disturbance is None or type(disturbance) is NoDisturbance:
        return np.zeros((4, n))
    if type(disturbance) is CosineDisturbance:
        return np.stack([disturbance.amplitude, disturbance.omega, disturbance.phase,
                         disturbance.offset])
    return None

