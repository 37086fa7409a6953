"""The multistep method's control period (:mod:`cdm_arm.plant.multistep`, the definition and
the algebra): one Adams PECE step per period for the elements that run it and whose history
is full, the fallback Rosenbrock period (:func:`.period._period`) for the others and for the
steps the error estimate rejects.

Per element: MSG (p, 4n) the history f(x_j) newest first (node 0 = the current state), MSU and
MSD (p, n) the inputs τ_m, τ_d each f was evaluated with, MSP (p, 2n) the inputs of the period
that ended at each node, MSV (8, 4n) scratch (row 7: this period's inputs), and MSI the
counters (``_M_*``: nodes held, node of the current state held, runs the method, steps
accepted, steps rejected, evaluations its link derivatives have served); MSW the table of
:meth:`~cdm_arm.plant.multistep.MultistepMethod.table`.

Numba caches a compiled function by its own file: the fused loop (``engine/loop.py``) and the
compiled plant (``compiled_step.py``) keep a copy of these kernels in their cache, so after an
edit here clear the ``__pycache__`` folders (or touch those two files).
"""

from __future__ import annotations

import math

import numba as nb

from .layout import (
    _C_ACC,
    _C_MAX,
    _H_RESUME,
    _N_DATA,
    _N_MODEL,
    _N_OUT,
    _N_Q,
    _N_TAU,
    _N_V,
    _P_DM,
    _P_DS,
    _P_FC,
    _P_FV,
    _P_J,
    _P_KS,
    _P_VS,
    _S_DKIND,
)
from .period import _period
from .pointers import _c_call6, _view
from .rosenbrock import _f_value, _pin_inputs

(_M_NODES, _M_HAVE, _M_ON, _M_ACC, _M_REJ, _M_AGE) = range(6)
_NMSI = 6
_NMSV = 8  # scratch rows of MSV


@nb.njit(cache=True, inline="always")
def _pin_slope(x, pp, td, pq, pv, pt, dv, n):
    """Pinocchio's (q, q̇, τ) at x (:func:`~.rosenbrock._pin_inputs`) and D_v = d_s + f_r'(q̇)
    (the Rosenbrock's first stage's), one tanh per joint for both."""
    for j in range(n):
        q, v = x[j], x[2 * n + j]
        th = math.tanh(v / pp[_P_VS, j])
        tau_s = pp[_P_DS, j] * (x[3 * n + j] - v) + pp[_P_KS, j] * (x[n + j] - q)
        pq[j] = q
        pv[j] = v
        pt[j] = tau_s - (pp[_P_FV, j] * v + pp[_P_FC, j] * th) - td[j]
        dv[j] = pp[_P_DS, j] + (pp[_P_FV, j] + pp[_P_FC, j] * (1.0 - th * th) / pp[_P_VS, j])


@nb.njit(cache=True, inline="always")
def _jv(v, out, aq, av, mi, s0, s1, pp, dv, tmp, n):
    """out = J v, J = ∂f/∂x in its blocks (:func:`cdm_arm.plant.stage_system.dense_jacobian`):
    Pinocchio's ∂q̈/∂q, ∂q̈/∂q̇ (aq, av) and M⁻¹ (mi) read with strides s0, s1; D_v in dv."""
    for j in range(n):
        vq, vth, vv, vw = v[j], v[n + j], v[2 * n + j], v[3 * n + j]
        ks, ds = pp[_P_KS, j], pp[_P_DS, j]
        out[j] = vv
        out[n + j] = vw
        out[3 * n + j] = (ks * (vq - vth) + ds * (vv - vw) - pp[_P_DM, j] * vw) / pp[_P_J, j]
        tmp[j] = ks * (vth - vq) + ds * vw - dv[j] * vv
    for i in range(n):
        acc = 0.0
        for j in range(n):
            o = i * s0 + j * s1
            acc += aq[o] * v[j] + av[o] * v[2 * n + j] + mi[o] * tmp[j]
        out[2 * n + i] = acc


@nb.njit(cache=True, inline="always")
def _push(G, U, D, P, f, u, d, last, m, n):
    """The history one node older; node 0 = (f, u, d) with ``last`` (2n: τ_m, τ_d) the inputs
    of the period that ended at it."""
    for i in range(G.shape[0] - 1, 0, -1):
        for r in range(m):
            G[i, r] = G[i - 1, r]
        for j in range(n):
            U[i, j] = U[i - 1, j]
            D[i, j] = D[i - 1, j]
        for j in range(2 * n):
            P[i, j] = P[i - 1, j]
    for r in range(m):
        G[0, r] = f[r]
    for j in range(n):
        U[0, j] = u[j]
        D[0, j] = d[j]
    for j in range(2 * n):
        P[0, j] = last[j]


@nb.njit(cache=True, inline="always")
def _minus_minv(mi, s0, s1, t, out, n):
    """The q̈ rows of out −= M⁻¹ t (a τ_d difference t, M⁻¹ read with strides s0, s1)."""
    for i in range(n):
        acc = 0.0
        for j in range(n):
            acc += mi[i * s0 + j * s1] * t[j]
        out[2 * n + i] -= acc


@nb.njit(cache=True, inline="always")
def _inputs(u, d, out, n):
    """out = [u, d]."""
    for j in range(n):
        out[j] = u[j]
        out[n + j] = d[j]


@nb.njit(cache=True, inline="always")
def _history(G, U, D, w, count, u, d, mi, s0, s1, pp, out, tmp, n):
    """out += Σ_j w_j g_j over the nodes j < count: the stored f shifted to the current
    inputs (item 1 of :mod:`cdm_arm.plant.multistep`; τ_d through the current M⁻¹, mi)."""
    m = 4 * n
    wsum = 0.0
    for j in range(count):
        wsum += w[j]
        for r in range(m):
            out[r] += w[j] * G[j, r]
    for j in range(n):
        su, sd = wsum * u[j], wsum * d[j]
        for i in range(count):
            su -= w[i] * U[i, j]
            sd -= w[i] * D[i, j]
        out[3 * n + j] += su / pp[_P_J, j]
        tmp[j] = sd
    _minus_minv(mi, s0, s1, tmp, out, n)


@nb.njit(cache=True, inline="always")
def _kink_sum(P, W, row, top, u, d, h, aq, av, mi, s0, s1, pp, dv, out, V, n):
    """out = Σ_j w_j e_j (item 2 of :mod:`cdm_arm.plant.multistep`): with e_j = Σ_i≤j
    Φ^(j−i) ψ b_i and Φ^k ψ = h̄ (I + (k + 1/2) h̄J) to first order in h̄J (h̄ = −h), the sum
    is h̄ (S_0 + h̄J S_1), S_r = Σ_i C_r,i b_i, the coefficients C_r,i in rows row, row + 1 of W
    (:meth:`MultistepMethod.table`), b_i the input difference over the period that ended
    at node i−1. V[0..2] scratch."""
    m = 4 * n
    p = P.shape[0]
    hb = -h
    acc, tmp, w = V[0], V[1], V[2]
    for r in range(m):
        out[r] = 0.0
    for rr in range(top, -1, -1):  # Horner: out ← S_r + h̄ J out
        if rr < top:
            _jv(out, acc, aq, av, mi, s0, s1, pp, dv, w, n)
            for r in range(m):
                out[r] = hb * acc[r]
        for j in range(n):
            su, sd = 0.0, 0.0
            for i in range(1, p):
                c = W[row + rr, i]
                su += c * (u[j] - P[i - 1, j])
                sd += c * (d[j] - P[i - 1, n + j])
            out[3 * n + j] += su / pp[_P_J, j]
            tmp[j] = sd
        _minus_minv(mi, s0, s1, tmp, out, n)
    for r in range(m):
        out[r] *= hb


@nb.njit(cache=True, inline="always")
def _links(b, MSI, MSW, nat, fn):
    """Pinocchio at the inputs in PIN: ``computeABADerivatives`` when the multistep method's
    link derivatives are due (they serve MSW[2, 3] evaluations; the fallback keeps its own
    rule, JAGE), else ``aba`` + ``computeMinverse``."""
    due = MSI[b, _M_AGE] == 0
    _c_call6(fn[1] if due else fn[2], nat[b, _N_MODEL], nat[b, _N_DATA], nat[b, _N_Q],
             nat[b, _N_V], nat[b, _N_TAU], nat[b, _N_OUT])
    MSI[b, _M_AGE] += 1
    if MSI[b, _M_AGE] >= MSW[2, 3]:
        MSI[b, _M_AGE] = 0


@nb.njit(cache=True, inline="always")
def _node(b, X, F, PP, TAUM, PTRS, MSI, MSW, nat, fn, n):
    """f at the current state of element b into F (Pinocchio's inputs at X prepared by the
    caller)."""
    _links(b, MSI, MSW, nat, fn)
    _f_value(X[b], _view(PTRS[b, 3], n), PP[b], TAUM[b], F[b], n)


@nb.njit(cache=True, inline="always")
def _adams(b, X, XN, XI, F, PP, TAUM, TD, PIN, PTRS, STRD, DFR, MSI, MSG, MSU, MSD, MSP,
           MSW, MSV, nat, fn, h, n):
    """One Adams PECE step of element b over the period h (:mod:`cdm_arm.plant.multistep`):
    x_c in XN, f_p in F, x_p in XI; returns whether its error estimate accepts it (then x_c
    is in X and its node in the history)."""
    m = 4 * n
    x, u, d, pp = X[b], TAUM[b], TD[b], PP[b]
    G, U, D, V = MSG[b], MSU[b], MSD[b], MSV[b]
    p = G.shape[0]
    s0, s1 = STRD[b, 0], STRD[b, 1]
    aq, av = _view(PTRS[b, 0], n * n), _view(PTRS[b, 1], n * n)
    mi = _view(PTRS[b, 2], n * n)
    dv = DFR[b]  # D_v of the last evaluation (this J is an approximation anyway)
    pred, corr, tmp = V[3], V[4], V[6]
    _kink_sum(MSP[b], MSW, 3, 0, u, d, h, aq, av, mi, s0, s1, pp, dv, V[5], V, n)
    _jv(V[5], pred, aq, av, mi, s0, s1, pp, dv, tmp, n)
    _kink_sum(MSP[b], MSW, 5, 1, u, d, h, aq, av, mi, s0, s1, pp, dv, V[5], V, n)
    _jv(V[5], corr, aq, av, mi, s0, s1, pp, dv, tmp, n)
    _history(G, U, D, MSW[0], p, u, d, mi, s0, s1, pp, pred, tmp, n)
    _history(G, U, D, MSW[1, 1:], p - 1, u, d, mi, s0, s1, pp, corr, tmp, n)
    xp, xc, fp = XI[b], XN[b], F[b]
    for r in range(m):
        xp[r] = x[r] + h * pred[r]
    _pin_slope(xp, pp, TD[b], PIN[0, b], PIN[1, b], PIN[2, b], dv, n)
    _links(b, MSI, MSW, nat, fn)
    _f_value(xp, _view(PTRS[b, 3], n), pp, u, fp, n)
    c0 = MSW[1, 0]
    cm, rtol, atol = MSW[2, 0], MSW[2, 1], MSW[2, 2]
    acc = 0.0
    for r in range(m):
        xc[r] = x[r] + h * (c0 * fp[r] + corr[r])
        ratio = cm * (xc[r] - xp[r]) / (atol + rtol * max(abs(x[r]), abs(xc[r])))
        acc += ratio * ratio
    norm = math.sqrt(acc / m)
    if not (norm <= 1.0):
        return False
    dx, fc = V[4], V[5]
    for r in range(m):
        dx[r] = xc[r] - xp[r]
    _jv(dx, fc, aq, av, mi, s0, s1, pp, dv, tmp, n)
    for r in range(m):
        fc[r] += fp[r]
        x[r] = xc[r]
    _push(G, U, D, MSP[b], fc, u, d, V[7], m, n)
    return True


@nb.njit(cache=True)
def _ms_period(MSG, MSU, MSD, MSP, MSW, MSV, MSI, MSM, ec, substeps, active, STEPM, X, XN, XI, KS,
               F, LU, PIV, PP, TAUM, TD, PIN, PTRS, STRD, DFR, ACCA, ACCSEL, JW, JAGE, TA, TC,
               TM, TMH, HB, DONE, REJL, SUBC, ECP, STAT, STATF, nat, fn, ne, gamma, t0, dt, k,
               limit, n, ih):
    """:func:`~.period._period` (same arguments after MSM, same return) with the multistep
    method for the elements that run it (MSI[b, _M_ON]): an accepted Adams step ends their
    period, the others (mask MSM) take the fallback Rosenbrock period. A resumed period (a
    signal interrupted its Rosenbrock part) resumes that part alone."""
    B = X.shape[0]
    m = 4 * n
    if ih[_H_RESUME] == 0:
        for b in range(B):
            MSM[b] = active[b]
            if active[b] == 0 or MSI[b, _M_ON] == 0:
                continue
            last = MSV[b, 7]  # the inputs of the period that ended here (none at the start)
            if MSI[b, _M_HAVE] == 0:
                if MSI[b, _M_NODES] == 0:
                    _inputs(TAUM[b], TD[b], last, n)
                _node(b, X, F, PP, TAUM, PTRS, MSI, MSW, nat, fn, n)
                _push(MSG[b], MSU[b], MSD[b], MSP[b], F[b], TAUM[b], TD[b], last, m, n)
                MSI[b, _M_NODES] = min(MSI[b, _M_NODES] + 1, MSG.shape[1])
                MSI[b, _M_HAVE] = 1
            _inputs(TAUM[b], TD[b], last, n)  # this period's, for the node it ends at
            if MSI[b, _M_NODES] < MSG.shape[1]:
                MSI[b, _M_HAVE] = 0
                continue
            if _adams(b, X, XN, XI, F, PP, TAUM, TD, PIN, PTRS, STRD, DFR, MSI, MSG, MSU, MSD,
                      MSP, MSW, MSV, nat, fn, dt, n):
                MSM[b] = 0
                MSI[b, _M_ACC] += 1
                SUBC[b, _C_ACC] += 1
                SUBC[b, _C_MAX] = max(SUBC[b, _C_MAX], 1)
            else:
                MSI[b, _M_REJ] += 1
                MSI[b, _M_HAVE] = 0
                _pin_inputs(X[b], PP[b], TD[b], TAUM[b], PIN[0, b], PIN[1, b], PIN[2, b], n)
    stopped = 0
    for b in range(B):
        if MSM[b] != 0:
            stopped = _period(ec, substeps, MSM, STEPM, X, XN, XI, KS, F, LU, PIV, PP, TAUM,
                              TD, PIN, PTRS, STRD, DFR, ACCA, ACCSEL, JW, JAGE, TA, TC, TM,
                              TMH, HB, DONE, REJL, SUBC, ECP, STAT, STATF, nat, fn, ne, gamma,
                              t0, dt, k, limit, n, ih)
            break
    for b in range(B):  # the fallback's stops (divergence records) on the element itself
        if STAT[b, _S_DKIND] != 0:
            active[b] = 0
    return stopped
