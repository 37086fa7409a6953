"""The linear system of a Rosenbrock stage, solved with the transmission's structure.

Every stage of :meth:`cdm_arm.plant.FlexiblePlant.step` solves (I − hγ J) k = hγ r, i.e.
``(I/(hγ) − J) k = r`` with J = ∂f/∂x, for the state x = [q, θ, q̇, θ̇] (n joints each; SPEC
section 8). J has the blocks (rows: the derivative of q̇, θ̇, q̈, θ̈; columns: q, θ, q̇, θ̇)::

    [ 0              0        I                  0       ]
    [ 0              0        0                  I       ]
    [ A_q − M⁻¹K_s   M⁻¹K_s   A_v − M⁻¹D_v       M⁻¹D_s  ]
    [ J⁻¹K_s        −J⁻¹K_s   J⁻¹D_s            −J⁻¹(D_s + D_m) ]

with A_q = ∂q̈/∂q, A_v = ∂q̈/∂q̇ at fixed τ (Pinocchio's ``computeABADerivatives``), M⁻¹, and
the diagonal matrices J (motor inertia), D_m (motor damping), K_s, D_s (cable stiffness and
damping), D_v = D_s + f_r'(q̇) (cable damping plus the friction slope). Only the q̈ rows are
dense; the motor rows couple to the links through diagonal terms alone. With α = 1/(hγ) and
k = [k_q, k_θ, k_v, k_w], r = [r_q, r_θ, r_v, r_w] the first two block rows give

    k_q = hγ (r_q + k_v),    k_θ = hγ (r_θ + k_w),                                    (S1)

the motor rows, joint by joint (K̂ = hγ K_s),

    k_w = g + c k_v,   g = (J r_w + K̂ (r_q − r_θ)) / D,   c = (K̂ + D_s) / D,
    D = J/(hγ) + K̂ + D_s + D_m,                                                       (S2)

and the q̈ rows then leave one n × n system for k_v:

    S k_v = r_v + hγ A_q r_q + M⁻¹ e,
    S = I/(hγ) − hγ A_q − A_v + M⁻¹ P,   P = K̂ + D_v − (K̂ + D_s) c,
    e = K̂ (r_θ − r_q) + (K̂ + D_s) g.                                                  (S3)

So a step factors S (n × n, LU with partial pivoting) instead of the 4n × 4n matrix (64 times
fewer operations), and each stage costs three n × n products (A_q r_q, M⁻¹ e and the two
triangular solves) instead of sixteen. The result equals the dense solve to round-off
(tests/test_stage_system.py, on random arms, step sizes and states). The engine's kernels
(:mod:`cdm_arm.plant.kernels.schur`) compute the same formulas.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg import lu_factor, lu_solve

__all__ = ["CableDrive", "Linearisation", "StageSystem", "dense_jacobian"]


@dataclass(frozen=True, eq=False)
class Linearisation:
    """The state-dependent blocks of ∂f/∂x at a point (the rest is the transmission's).

    Attributes:
        ddq_dq: ∂q̈/∂q at fixed τ (Pinocchio), shape ``(n, n)`` [1/s²].
        ddq_dv: ∂q̈/∂q̇ at fixed τ, shape ``(n, n)`` [1/s].
        minv: M⁻¹(q), shape ``(n, n)`` [1/(kg·m²)].
        slope_v: D_v = d_s + f_r'(q̇), the link torque's slope in q̇ through the cable
            damping and the friction, shape ``(n,)`` [N·m·s/rad].
    """

    ddq_dq: np.ndarray
    ddq_dv: np.ndarray
    minv: np.ndarray
    slope_v: np.ndarray


@dataclass(frozen=True, eq=False)
class CableDrive:
    """Per-joint constants of the motor and cable rows, shape ``(n,)`` each.

    Attributes:
        J: Motor inertia [kg·m²].
        dm: Motor damping [N·m·s/rad].
        ds: Cable damping [N·m·s/rad].
        ks: Cable stiffness [N·m/rad].
    """

    J: np.ndarray
    dm: np.ndarray
    ds: np.ndarray
    ks: np.ndarray


def dense_jacobian(lin: Linearisation, tr: CableDrive) -> np.ndarray:
    """∂f/∂x, shape ``(4n, 4n)``, assembled from its blocks (the module docstring)."""
    n = lin.minv.shape[0]
    jac = np.zeros((4 * n, 4 * n))
    idx = np.arange(n)
    jac[idx, 2 * n + idx] = 1.0
    jac[n + idx, 3 * n + idx] = 1.0
    jac[3 * n + idx, idx] = tr.ks / tr.J
    jac[3 * n + idx, n + idx] = -tr.ks / tr.J
    jac[3 * n + idx, 2 * n + idx] = tr.ds / tr.J
    jac[3 * n + idx, 3 * n + idx] = -(tr.ds + tr.dm) / tr.J
    jac[2 * n : 3 * n, :n] = lin.ddq_dq - lin.minv * tr.ks
    jac[2 * n : 3 * n, n : 2 * n] = lin.minv * tr.ks
    jac[2 * n : 3 * n, 2 * n : 3 * n] = lin.ddq_dv - lin.minv * lin.slope_v
    jac[2 * n : 3 * n, 3 * n :] = lin.minv * tr.ds
    return jac


class StageSystem:
    """(I/(hγ) − ∂f/∂x) factored once per step by eliminating the motor rows (S1-S3).

    Args:
        lin: The link blocks at the step's start.
        tr: The transmission's constants.
        hg: hγ, the step size times the tableau's γ [s].
    """

    def __init__(self, lin: Linearisation, tr: CableDrive, hg: float) -> None:
        n = lin.minv.shape[0]
        self._lin, self._tr, self._hg, self._n = lin, tr, hg, n
        kh = tr.ks * hg
        d = tr.J / hg + kh + tr.ds + tr.dm                       # D of (S2)
        self._kh, self._kd, self._d = kh, kh + tr.ds, d
        self._c = self._kd / d                                    # c of (S2)
        p = kh + lin.slope_v - self._kd * self._c                  # P of (S3)
        s = lin.minv * p - hg * lin.ddq_dq - lin.ddq_dv
        s[np.diag_indices(n)] += 1.0 / hg
        self._lu = lu_factor(s, check_finite=False)

    def solve(self, r: np.ndarray) -> np.ndarray:
        """k with (I/(hγ) − ∂f/∂x) k = r, shape ``(4n,)`` (a new array)."""
        n, hg, tr, lin = self._n, self._hg, self._tr, self._lin
        rq, rth, rv, rw = r[:n], r[n : 2 * n], r[2 * n : 3 * n], r[3 * n :]
        g = (tr.J * rw + self._kh * (rq - rth)) / self._d                        # (S2)
        e = self._kh * (rth - rq) + self._kd * g                                  # (S3)
        kv = lu_solve(self._lu, rv + hg * (lin.ddq_dq @ rq) + lin.minv @ e,
                      check_finite=False)
        kw = g + self._c * kv
        return np.concatenate([hg * (rq + kv), hg * (rth + kw), kv, kw])          # (S1)
