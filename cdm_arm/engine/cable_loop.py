"""The closed loop on a routed cable transmission, compiled: the loop body of
:func:`cdm_arm.simulation.cable_loop.simulate_cables` (the readable definition) per sample,
with the controller's compiled law called by address, the compiled tension distribution
(:func:`cdm_arm.control.distribution.distribute`) and the compiled kink-locating plant step
(:mod:`cdm_arm.plant.kernels.cables`). One run, the state in arrays, stepped in chunks so a
signal is handled between them."""

from __future__ import annotations

import math

import numba as nb

from ..control.distribution import distribute
from ..plant.kernels.cables import (
    _G_T,
    _G_VALUE,
    _K_ACC,
    _K_IDX,
    _K_REJ,
    _period,
    _tensions,
)
from ..plant.kernels.pointers import _addr, _call_applied, _call_law

# Loop status (int): next sample, last sample kept, violation sample and joint, divergence
# kind (1 torque, 2 state, 3 step-size floor), its index and control step, sub-steps
# (accepted, most in one period, rejected), the held command saturated.
(_L_NEXT, _L_LAST, _L_VK, _L_VJ, _L_DKIND, _L_DIDX, _L_DSTEP, _L_SUBS, _L_SUBMAX, _L_REJ,
 _L_SAT) = range(11)
_NLOOP = 11
# Loop status (float): violation error and bound, divergence time and value.
(_LF_VE, _LF_VB, _LF_DT, _LF_DV) = range(4)
_NLOOPF = 4
# Recorded channels (N, n): q, q̇, e, τ_m (Rᵀ t), τ_d, S, k1.
(_C_Q, _C_DQ, _C_E, _C_TAU, _C_TD, _C_S, _C_K1) = range(7)


@nb.njit(cache=True)
def _cable_run(k0, k1, K, x, T, REF, ENV, DTAB, lawfn, LP, LX, dt, uses_env, P, D, nat,
               TAB, gamma, ECP, limit, W, ST, SG, LS, LF, HOLD, SCR, TP, FAULTS, REC, TENS,
               CMD, SLACK, SAT, MOTOR):
    """Samples k0 .. k1-1 of simulate_cables' loop (each but the last followed by its period
    of the plant). The held command (tensions, motor and joint torques) lives in HOLD rows
    0-2, its saturation in LS[_L_SAT]; SCR rows: measured q, q̇, the command, the law's
    diagnostics (2 rows); TP scratch of the distribution. FAULTS: (noise (N, n) or (1, n),
    delayed, dropped (N,), the joint-torque limit (n,), the previous measurement (2, n)).
    Returns k1, or -1 where the run stopped early (LS says why)."""
    n = REF.shape[2]
    c, m = P[1].shape
    qm, dqm, tau, diag = SCR[0], SCR[1], SCR[2], SCR[3:5]
    s_buf = W[17]
    ht, hu, hj = HOLD[0, :c], HOLD[1, :m], HOLD[2, :n]
    law, applied = lawfn[0], lawfn[1]
    noise, delayed, dropped, tlim, prev = FAULTS
    noisy = noise.shape[0] == REF.shape[0]
    for k in range(k0, k1):
        t = T[k]
        qr, lo, hi = REF[k, 0], ENV[k, 0], ENV[k, 1]
        for j in range(n):
            REC[_C_Q, k, j] = x[j]
            REC[_C_DQ, k, j] = x[n + m + j]
            REC[_C_E, k, j] = x[j] - qr[j]
        _tensions(x, P, s_buf, TENS[k])
        for i in range(c):
            SLACK[k, i] = P[5][i] != 0.0 and s_buf[i] <= 0.0
        viol = -1
        for j in range(n):
            e = x[j] - qr[j]
            if not ((e > -lo[j]) and (e < hi[j])):
                viol = j
                break
        if LS[_L_VK] < 0 and viol >= 0:
            e = x[viol] - qr[viol]
            LS[_L_VK], LS[_L_VJ] = k, viol
            LF[_LF_VE] = e
            LF[_LF_VB] = hi[viol] if e >= hi[viol] else -lo[viol]
            if uses_env:
                for j in range(n):
                    REC[_C_TAU, k, j] = hj[j]
                    REC[_C_TD, k, j] = DTAB[k, j]
                CMD[k, :] = ht
                MOTOR[k, :] = hu
                SAT[k] = LS[_L_SAT] != 0
                LS[_L_LAST] = k
                return -1
        for j in range(n):
            qm[j] = x[j] + noise[k, j] if noisy else x[j]
            dqm[j] = x[n + m + j]
        for j in range(n):  # a delayed sample: the law sees the previous measurement
            if delayed[k]:
                qm[j], prev[0, j] = prev[0, j], qm[j]
                dqm[j], prev[1, j] = prev[1, j], dqm[j]
            else:
                prev[0, j], prev[1, j] = qm[j], dqm[j]
        a_p, a_x = _addr(LP), _addr(LX)
        _call_law(law, t, dt, n, LP.shape[0], LX.shape[0], _addr(qm), _addr(dqm),
                  _addr(REF[k]), _addr(ENV[k]), a_p, a_x, _addr(tau), _addr(diag))
        for j in range(n):
            if not math.isfinite(tau[j]):
                LS[_L_DKIND], LS[_L_DIDX], LS[_L_DSTEP] = 1, j, k
                LF[_LF_DT], LF[_LF_DV] = t, tau[j]
                LS[_L_LAST] = max(k - 1, 0)
                return -1
        if not dropped[k]:  # else the drives hold the last tensions
            for j in range(n):
                tau[j] = min(max(tau[j], -tlim[j]), tlim[j])
            LS[_L_SAT] = 1 if distribute(tau, D, ht, TP) else 0
            for i in range(m):
                acc = 0.0
                for r in range(c):
                    acc += P[1][r, i] * ht[r]
                hu[i] = acc
            for j in range(n):
                acc = 0.0
                for r in range(c):
                    acc += P[0][r, j] * ht[r]
                hj[j] = acc
        _call_applied(applied, n, LP.shape[0], LX.shape[0], a_p, a_x, _addr(hj))
        for j in range(n):
            REC[_C_TAU, k, j] = hj[j]
            REC[_C_TD, k, j] = DTAB[k, j]
            REC[_C_S, k, j] = diag[0, j]
            REC[_C_K1, k, j] = diag[1, j]
        CMD[k, :] = ht
        MOTOR[k, :] = hu
        SAT[k] = LS[_L_SAT] != 0
        LS[_L_LAST] = k
        if k < K:
            kind = _period(x, hu, DTAB[k], dt, t, P, W, nat, TAB, gamma, ECP, ST, SG, limit)
            LS[_L_SUBS] += ST[_K_ACC]
            LS[_L_SUBMAX] = max(LS[_L_SUBMAX], ST[_K_ACC])
            LS[_L_REJ] += ST[_K_REJ]
            if kind != 0:
                LS[_L_DKIND], LS[_L_DIDX], LS[_L_DSTEP] = kind, ST[_K_IDX], k + 1
                LF[_LF_DT], LF[_LF_DV] = SG[_G_T], SG[_G_VALUE]
                return -1
    LS[_L_NEXT] = k1
    return k1
