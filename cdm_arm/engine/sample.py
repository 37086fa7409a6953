"""One control sample of every element of a batch: the loop body of
:func:`cdm_arm.simulate` (the readable definition), compiled."""

from __future__ import annotations

import math

import numba as nb

from ..plant.kernels.layout import (
    _A_FINE,
    _A_MARG,
    _A_MAXE,
    _A_MAXT,
    _A_PREVT,
    _A_SDT,
    _A_SE2,
    _A_ST2,
    _F_VB,
    _F_VE,
    _L_APPLIED,
    _L_LAW,
    _R_DQ,
    _R_E,
    _R_K1,
    _R_Q,
    _R_S,
    _R_TAU,
    _R_TD,
    _S_ACTIVE,
    _S_LAST,
    _S_VJ,
    _S_VK,
    _W_DQM,
    _W_K1,
    _W_QM,
    _W_S,
    _W_TAU,
)
from ..plant.kernels.pointers import _addr, _call_applied, _call_law
from ..plant.kernels.rosenbrock import _pin_inputs, _stop


@nb.njit(cache=True)
def _control(k, K, active, X, T, REF, ENV, uses_env, LAWFN, LP, LX, LSZ, dt, DIST, DTAB,
             use_dtab, NOISE, NIDX, delayed, dropped, LIMIT, has_limit, TAUM, TD, PREV, PP, PIN,
             REC, every, ACC, LASTABOVE, thr, STAT, STATF, limit, SCR):
    """Sample k of simulate's loop for every active element: record, envelope check,
    measurement faults, the controller's compiled law (called by address: this kernel knows
    no controller), the torque check, the applied torque (told to the law), the running
    metrics, and the Pinocchio inputs of the step. Returns the number of elements that
    stopped."""
    B = X.shape[0]
    n = X.shape[1] // 4
    t = T[k]
    qr = REF[k, 0]
    lo = ENV[k, 0]
    hi = ENV[k, 1]
    qm = SCR[_W_QM]
    dqm = SCR[_W_DQM]
    tau = SCR[_W_TAU]
    S = SCR[_W_S]
    k1d = SCR[_W_K1]
    a_qm, a_dqm, a_tau, a_diag = _addr(qm), _addr(dqm), _addr(tau), _addr(S)
    a_ref, a_env = _addr(REF[k]), _addr(ENV[k])
    law, applied = LAWFN[_L_LAW], LAWFN[_L_APPLIED]
    # Recording: every `every`-th sample into row k // every (every = 0: not at all).
    record = every > 0 and k % every == 0
    r = k // every if every > 0 else 0
    stopped = 0
    for b in range(B):
        if active[b] == 0:
            continue
        x = X[b]
        # Disturbance at t.
        td = TD[b]
        if use_dtab:
            for j in range(n):
                td[j] = DTAB[k, j]
        else:
            for j in range(n):
                td[j] = DIST[b, 0, j] * math.cos(DIST[b, 1, j] * t + DIST[b, 2, j]) + DIST[b, 3, j]
        if record:
            for j in range(n):
                REC[b, _R_Q, r, j] = x[j]
                REC[b, _R_DQ, r, j] = x[2 * n + j]
                REC[b, _R_E, r, j] = x[j] - qr[j]
        # Envelope.
        viol_j = -1
        for j in range(n):
            e = x[j] - qr[j]
            if not ((e > -lo[j]) and (e < hi[j])):
                viol_j = j
                break
        stop_here = False
        if STAT[b, _S_VK] < 0 and viol_j >= 0:
            e = x[viol_j] - qr[viol_j]
            STAT[b, _S_VK] = k
            STAT[b, _S_VJ] = viol_j
            STATF[b, _F_VE] = e
            STATF[b, _F_VB] = hi[viol_j] if e >= hi[viol_j] else -lo[viol_j]
            if uses_env:
                stop_here = True
        if not stop_here:
            # Measurement: noise on q, then the delayed-sample swap.
            ni = NIDX[b]
            for j in range(n):
                qm[j] = x[j] if ni < 0 else x[j] + NOISE[ni, k, j]
                dqm[j] = x[2 * n + j]
            if delayed[k]:
                for j in range(n):
                    tq = PREV[b, 0, j]
                    tv = PREV[b, 1, j]
                    PREV[b, 0, j] = qm[j]
                    PREV[b, 1, j] = dqm[j]
                    qm[j] = tq
                    dqm[j] = tv
            else:
                for j in range(n):
                    PREV[b, 0, j] = qm[j]
                    PREV[b, 1, j] = dqm[j]
            np_b, nx_b = LSZ[b, 0], LSZ[b, 1]
            a_p, a_x = _addr(LP[b]), _addr(LX[b])
            _call_law(law, t, dt, n, np_b, nx_b, a_qm, a_dqm, a_ref, a_env, a_p, a_x, a_tau,
                      a_diag)
            bad = -1
            for j in range(n):
                if not (abs(tau[j]) <= limit):
                    bad = j
                    break
            if bad >= 0:
                _stop(b, active, STAT, STATF, 1, bad, k, max(k - 1, 0), t, tau[bad])
                stopped += 1
                continue
            if not dropped[k]:
                for j in range(n):
                    v = tau[j]
                    if has_limit:
                        v = min(max(v, -LIMIT[b, j]), LIMIT[b, j])
                    TAUM[b, j] = v
            # The law learns what the plant received (saturated, or held when dropped).
            _call_applied(applied, n, np_b, nx_b, a_p, a_x, _addr(TAUM[b]))
        if record:
            for j in range(n):
                REC[b, _R_TAU, r, j] = TAUM[b, j]
                REC[b, _R_TD, r, j] = td[j]
                if not stop_here:
                    REC[b, _R_S, r, j] = S[j]
                    REC[b, _R_K1, r, j] = k1d[j]
        # Running metrics of row k.
        acc = ACC[b]
        for j in range(n):
            e = x[j] - qr[j]
            ae = abs(e)
            acc[_A_SE2, j] += e * e
            if ae > acc[_A_MAXE, j] or math.isnan(ae):
                acc[_A_MAXE, j] = ae
            acc[_A_FINE, j] = ae
            if ae >= thr:
                LASTABOVE[b, j] = k
            tm = TAUM[b, j]
            acc[_A_ST2, j] += tm * tm
            if abs(tm) > acc[_A_MAXT, j]:
                acc[_A_MAXT, j] = abs(tm)
            if k > 0:
                acc[_A_SDT, j] += abs(tm - acc[_A_PREVT, j])
            acc[_A_PREVT, j] = tm
            marg = min(hi[j] - e, e + lo[j])
            if marg < acc[_A_MARG, j]:
                acc[_A_MARG, j] = marg
        STAT[b, _S_LAST] = k
        if stop_here:
            active[b] = 0
            STAT[b, _S_ACTIVE] = 0
            stopped += 1
            continue
        if k < K:
            _pin_inputs(x, PP[b], td, TAUM[b], PIN[0, b], PIN[1, b], PIN[2, b], n)
    return stopped


# ---------------------------------------------------------------------- packed entry points
