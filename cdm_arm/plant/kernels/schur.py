"""The stage systems (I/(hγ) − J) k = r of the Rosenbrock step with the motor rows eliminated
in closed form: equations (S1)-(S3) of :mod:`cdm_arm.plant.stage_system` (the NumPy definition,
with the algebra), in place and without allocation.

Per element the LU buffer holds (rows of length n; see ``LU_ROWS``)::

    rows 0 .. n-1     the LU factors of S (S3), pivots in PIV
    rows n .. 2n-1    hγ ∂q̈/∂q
    rows 2n .. 3n-1   M⁻¹
    row 3n            1/D (S2)
    row 3n+1          c (S2)
    row 3n+2          [hγ, ...]
    row 3n+3          scratch (e of S3)
"""

from __future__ import annotations

import numba as nb

from .layout import _P_DM, _P_DS, _P_J, _P_KS
from .linalg import _lu_factor, _lu_solve


@nb.njit(cache=True, inline="always")
def _schur_factor(pp, dqm, dvm, mim, s0, s1, dv, hg, W, piv, n):
    """Factor the stage system of a step: S of (S3) from Pinocchio's ∂q̈/∂q, ∂q̈/∂q̇ and M⁻¹
    (read with strides s0, s1), the slope D_v = d_s + f_r'(q̇) in ``dv`` and hγ; its LU and
    the vectors the solves need in W (the module docstring)."""
    a = 1.0 / hg
    W[3 * n + 2, 0] = hg
    for i in range(n):
        for j in range(n):
            o = i * s0 + j * s1
            W[n + i, j] = hg * dqm[o]
            W[2 * n + i, j] = mim[o]
    for j in range(n):
        kh = pp[_P_KS, j] * hg
        kd = kh + pp[_P_DS, j]
        d = pp[_P_J, j] * a + kd + pp[_P_DM, j]
        c = kd / d
        p = kh + dv[j] - kd * c
        W[3 * n, j] = 1.0 / d
        W[3 * n + 1, j] = c
        for i in range(n):
            W[i, j] = W[2 * n + i, j] * p - W[n + i, j] - dvm[i * s0 + j * s1]
        W[j, j] += a
    _lu_factor(W, piv, n)


@nb.njit(cache=True, inline="always")
def _schur_solve(W, piv, pp, r, n):
    """r ← k with (I/(hγ) − J) k = r, from the factors of :func:`_schur_factor`."""
    hg = W[3 * n + 2, 0]
    e = W[3 * n + 3]
    for j in range(n):
        kh = pp[_P_KS, j] * hg
        rq = r[j]
        rth = r[n + j]
        g = (pp[_P_J, j] * r[3 * n + j] + kh * (rq - rth)) * W[3 * n, j]       # (S2)
        r[3 * n + j] = g
        e[j] = kh * (rth - rq) + (kh + pp[_P_DS, j]) * g                          # (S3)
    for i in range(n):
        acc = r[2 * n + i]
        for j in range(n):
            acc += W[n + i, j] * r[j] + W[2 * n + i, j] * e[j]
        r[2 * n + i] = acc
    _lu_solve(W, piv, r[2 * n : 3 * n], n)
    for j in range(n):
        kv = r[2 * n + j]
        kw = r[3 * n + j] + W[3 * n + 1, j] * kv
        r[3 * n + j] = kw
        r[j] = hg * (r[j] + kv)                                                   # (S1)
        r[n + j] = hg * (r[n + j] + kw)
