"""Joint reference trajectories: a quintic per joint (SPEC section 2, paper Section IV)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import ScenarioError

__all__ = ["Quintic", "ReferenceSample"]


@dataclass(frozen=True)
class ReferenceSample:
    """q_d [rad], q̇_d [rad/s], q̈_d [rad/s²] at one time, each of shape ``(n,)``."""

    q: np.ndarray
    dq: np.ndarray
    ddq: np.ndarray


def _per_joint(value: object, n: int, name: str) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 0:
        arr = np.full(n, float(arr))
    if arr.shape != (n,):
        raise ScenarioError(f"expected a scalar or {n} values, got shape {arr.shape}",
                            key=name, value=value)
    if not np.all(np.isfinite(arr)):
        raise ScenarioError(f"values must be finite, got {arr.tolist()}", key=name, value=value)
    return arr


class Quintic:
    """Quintic polynomial per joint from (q0, v0, a0) at t0 to (q1, v1, a1) at t1.

    Coefficients as printed in the paper's Section IV (k0..k5), with T = t1 − t0 and
    h = q1 − q0. Before t0 the reference is held at its t0 value; after t1 it is held at q1
    with zero velocity and acceleration (so v1 and a1 must be zero for a continuous hold).

    Args:
        q0, q1: Start and end positions [rad], scalars or shape ``(n,)``.
        t0, t1: Start and end times [s], t1 > t0.
        v0, v1: Start and end velocities [rad/s] (default 0).
        a0, a1: Start and end accelerations [rad/s²] (default 0).
        n: Number of joints (needed when every argument is a scalar).
    """

    def __init__(
        self, q0: object, q1: object, t0: float, t1: float, v0: object = 0.0, v1: object = 0.0,
        a0: object = 0.0, a1: object = 0.0, n: int | None = None,
    ) -> None:
        if n is None:
            n = max(np.size(x) for x in (q0, q1, v0, v1, a0, a1))
        if not (np.isfinite(t0) and np.isfinite(t1) and t1 > t0):
            raise ScenarioError(f"need finite t0 < t1, got t0 = {t0}, t1 = {t1}", key="t1",
                                value=t1)
        q0, q1 = _per_joint(q0, n, "q0"), _per_joint(q1, n, "q1")
        v0, v1 = _per_joint(v0, n, "v0"), _per_joint(v1, n, "v1")
        a0, a1 = _per_joint(a0, n, "a0"), _per_joint(a1, n, "a1")
        if np.any(v1 != 0.0) or np.any(a1 != 0.0):
            raise ScenarioError("the reference is held after t1: v1 and a1 must be zero",
                                key="v1", value=v1.tolist())
        T, h = float(t1 - t0), q1 - q0
        self.n, self.t0, self.t1 = n, float(t0), float(t1)
        self.q0, self.q1 = q0, q1
        k = np.zeros((6, n))
        k[0], k[1], k[2] = q0, v0, a0 / 2
        k[3] = (20 * h - (8 * v1 + 12 * v0) * T - (3 * a0 - a1) * T**2) / (2 * T**3)
        k[4] = (-30 * h + (14 * v1 + 16 * v0) * T + (3 * a0 - 2 * a1) * T**2) / (2 * T**4)
        k[5] = (12 * h - 6 * (v1 + v0) * T + (a1 - a0) * T**2) / (2 * T**5)
        self.coefficients = k
        self._zeros = np.zeros(n)

    def extremum_times(self, t_end: float | None = None) -> np.ndarray:
        """The times in [t0, min(t1, ``t_end``)] where some joint's q_d may be extreme: the
        ends and every real root of the quintic's derivative (a quartic, by
        :class:`numpy.polynomial.Polynomial`) inside the move, sorted. q_d between samples
        taken at these times cannot exceed the sampled values (exact for every joint)."""
        end = self.t1 if t_end is None else min(self.t1, float(t_end))
        T = end - self.t0
        times = [self.t0, end] if T > 0 else [self.t0]
        k = self.coefficients
        for j in range(self.n):
            d = np.polynomial.Polynomial([k[1, j], 2 * k[2, j], 3 * k[3, j], 4 * k[4, j],
                                          5 * k[5, j]]).trim()
            if d.degree() < 1:
                continue
            for r in d.roots():
                if abs(r.imag) <= 1e-9 * max(1.0, abs(r.real)) and 0.0 < r.real < T:
                    times.append(self.t0 + float(r.real))
        return np.unique(np.asarray(times, dtype=float))

    def sample(self, t: np.ndarray) -> np.ndarray:
        """q_d, q̇_d, q̈_d at every time of ``t`` at once, shape ``(len(t), 3, n)``: the
        expressions of :meth:`__call__`, vectorised."""
        t = np.asarray(t, dtype=float)
        out = np.zeros((len(t), 3, self.n))
        k = self.coefficients
        moving = t < self.t1
        s = (np.maximum(t[moving], self.t0) - self.t0)[:, None]
        out[moving, 0] = k[0] + s * (k[1] + s * (k[2] + s * (k[3] + s * (k[4] + s * k[5]))))
        dq = k[1] + s * (2 * k[2] + s * (3 * k[3] + s * (4 * k[4] + s * 5 * k[5])))
        ddq = 2 * k[2] + s * (6 * k[3] + s * (12 * k[4] + s * 20 * k[5]))
        before = t[moving] < self.t0
        dq[before] = 0.0
        ddq[before] = 0.0
        out[moving, 1], out[moving, 2] = dq, ddq
        out[~moving, 0] = self.q1
        return out

    def __call__(self, t: float) -> ReferenceSample:
        """q_d, q̇_d, q̈_d at time ``t`` [s]."""
        if t >= self.t1:
            return ReferenceSample(self.q1, self._zeros, self._zeros)
        s = max(t, self.t0) - self.t0
        k = self.coefficients
        q = k[0] + s * (k[1] + s * (k[2] + s * (k[3] + s * (k[4] + s * k[5]))))
        dq = k[1] + s * (2 * k[2] + s * (3 * k[3] + s * (4 * k[4] + s * 5 * k[5])))
        ddq = 2 * k[2] + s * (6 * k[3] + s * (12 * k[4] + s * 20 * k[5]))
        if t < self.t0:
            return ReferenceSample(q, self._zeros, self._zeros)
        return ReferenceSample(q, dq, ddq)
