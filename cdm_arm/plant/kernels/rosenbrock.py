"""The plant's Rosenbrock step as kernels over a batch of elements (the tableaus and the
equations of :class:`cdm_arm.plant.flexible.FlexiblePlant`, which is the readable definition):
the cable / motor / friction terms, the stage system factored with the motor rows eliminated
(:mod:`.schur`, Pinocchio's derivatives read in place), the stage solves, and the divergence
check of the new state.

Between the kernels the caller runs Pinocchio on the inputs they prepare (PIN rows):
``computeABADerivatives`` before :func:`_stage0`, ``aba`` before each stage that needs a new
evaluation.
"""

from __future__ import annotations

import math

import numba as nb

from .layout import (
    _C_ACC,
    _C_MAX,
    _C_NOW,
    _C_REJ,
    _E_ATOL,
    _E_EXP,
    _E_GROW,
    _E_MIN,
    _E_RTOL,
    _E_SAFE,
    _E_SHRINK,
    _F_DT,
    _F_DV,
    _J_AGE,
    _J_CARRY,
    _J_MAX,
    _P_DM,
    _P_DS,
    _P_FC,
    _P_FV,
    _P_J,
    _P_KS,
    _P_VS,
    _S_ACTIVE,
    _S_DIDX,
    _S_DKIND,
    _S_DSTEP,
    _S_LAST,
)
from .pointers import _view
from .schur import _schur_factor, _schur_solve


@nb.njit(cache=True, inline="always")
def _pin_inputs(x, pp, td, tau_m, pq, pv, pt, n):
    """Pinocchio's (q, q̇, τ) for the link ABA at state x: τ = τ_s − f_r(q̇) − τ_d."""
    for j in range(n):
        q = x[j]
        th = x[n + j]
        v = x[2 * n + j]
        w = x[3 * n + j]
        tau_s = pp[_P_DS, j] * (w - v) + pp[_P_KS, j] * (th - q)
        fr = pp[_P_FV, j] * v + pp[_P_FC, j] * math.tanh(v / pp[_P_VS, j])
        pq[j] = q
        pv[j] = v
        pt[j] = tau_s - fr - td[j]


@nb.njit(cache=True, inline="always")
def _f_value(x, ddq, pp, tau_m, f, n):
    """ẋ = [q̇, θ̇, q̈ (Pinocchio), θ̈] at x."""
    for j in range(n):
        q = x[j]
        th = x[n + j]
        v = x[2 * n + j]
        w = x[3 * n + j]
        tau_s = pp[_P_DS, j] * (w - v) + pp[_P_KS, j] * (th - q)
        f[j] = v
        f[n + j] = w
        f[2 * n + j] = ddq[j]
        f[3 * n + j] = (tau_m[j] - tau_s - pp[_P_DM, j] * w) / pp[_P_J, j]


@nb.njit(cache=True, inline="always")
def _next_point(i, X, KS, tab_a, XI, m):
    """XI = x + Σ_j a_ij k_j (terms with a_ij = 0 skipped, as in FlexiblePlant)."""
    for r in range(m):
        XI[r] = X[r]
    for j in range(i):
        a = tab_a[i, j]
        if a != 0.0:
            for r in range(m):
                XI[r] += a * KS[j, r]


@nb.njit(cache=True, inline="always")
def _stage0(active, X, XN, XI, KS, F, LU, PIV, PP, TAUM, TD, PIN, PTRS, STRD, DFR, JAGE, tab_a,
            tab_m, gamma, HB, n):
    """First Rosenbrock stage for every active element (step size HB[b]): the stage system
    I/(hγ) − J factored with the motor rows eliminated (:mod:`.schur`) from Pinocchio's
    outputs read in place (M⁻¹ and q̈ at x; ∂q̈/∂q, ∂q̈/∂q̇ at x or, when reused, at the
    point JAGE[b] dates them from) and the friction slope at x, k_0, and the inputs of
    stage 1."""
    m = 4 * n
    for b in range(X.shape[0]):
        if active[b] == 0:
            continue
        x = X[b]
        pp = PP[b]
        A = LU[b]
        dv = DFR[b]
        for j in range(n):
            th = math.tanh(x[2 * n + j] / pp[_P_VS, j])
            dv[j] = pp[_P_DS, j] + (pp[_P_FV, j] + pp[_P_FC, j] * (1.0 - th * th)
                                    / pp[_P_VS, j])
        _schur_factor(pp, _view(PTRS[b, 0], n * n), _view(PTRS[b, 1], n * n),
                      _view(PTRS[b, 2], n * n), STRD[b, 0], STRD[b, 1], dv, HB[b] * gamma, A,
                      PIV[b], n)
        if JAGE[b, _J_AGE] == 0:
            JAGE[b, _J_AGE] = 1
        f = F[b]
        _f_value(x, _view(PTRS[b, 3], n), pp, TAUM[b], f, n)
        k = KS[b, 0]
        for r in range(m):
            k[r] = f[r]
        _schur_solve(A, PIV[b], pp, k, n)
        xn = XN[b]
        for r in range(m):
            xn[r] = x[r]
        for r in range(m):
            xn[r] += tab_m[0] * k[r]
        if tab_m.shape[0] > 1:
            _next_point(1, x, KS[b], tab_a, XI[b], m)
            _pin_inputs(XI[b], pp, TD[b], TAUM[b], PIN[0, b], PIN[1, b], PIN[2, b], n)


@nb.njit(cache=True, inline="always")
def _jacobian_aged(b, accepted, JAGE):
    """After a step of element b, the age of its link derivatives ∂q̈/∂q, ∂q̈/∂q̇ (1 =
    evaluated at this step's start): an accepted step ages them, due again once they have
    served JAGE[b, _J_MAX] steps (0 or 1: new ones every step); a rejected step keeps those
    of its own start (the retry starts there too) and drops older ones (new ones when the
    error estimate asks for them)."""
    age = JAGE[b, _J_AGE]
    if accepted:
        JAGE[b, _J_AGE] = 0 if age >= JAGE[b, _J_MAX] else age + 1
    elif age > 1:
        JAGE[b, _J_AGE] = 0


@nb.njit(cache=True, inline="always")
def _stage(i, new_eval, next_eval, last, active, X, XN, XI, KS, F, LU, PIV, PP, TAUM, TD,
           PIN, PTRS, ACCA, ACCSEL, tab_a, tab_c, tab_m, HB, n):
    """Stage i >= 1 for every active element (step size HB[b]; f from Pinocchio's q̈ when
    ``new_eval``), and the inputs of stage i+1 (``next_eval``), or x = x_new after the last
    stage (``last``; else x_new stays in XN)."""
    m = 4 * n
    for b in range(X.shape[0]):
        if active[b] == 0:
            continue
        h = HB[b]
        pp = PP[b]
        f = F[b]
        if new_eval:
            if ACCSEL[b] == 0:
                ddq = _view(PTRS[b, 3], n)
            else:
                ddq = ACCA[b]
            _f_value(XI[b], ddq, pp, TAUM[b], f, n)
        ks = KS[b]
        k = ks[i]
        for r in range(m):
            k[r] = f[r]
        for j in range(i):
            cj = tab_c[i, j] / h
            for r in range(m):
                k[r] += cj * ks[j, r]
        _schur_solve(LU[b], PIV[b], pp, k, n)
        xn = XN[b]
        mi = tab_m[i]
        for r in range(m):
            xn[r] += mi * k[r]
        if last:
            x = X[b]
            for r in range(m):
                x[r] = xn[r]
        elif next_eval:
            _next_point(i + 1, X[b], ks, tab_a, XI[b], m)
            _pin_inputs(XI[b], pp, TD[b], TAUM[b], PIN[0, b], PIN[1, b], PIN[2, b], n)


@nb.njit(cache=True, inline="always")
def _stop(b, active, STAT, STATF, kind, idx, step, last, t, value):
    """Element b stops with a divergence record: its kind (1 torque, 2 state, 3 error-control
    floor), the index of the offending entry, the control step it happened in, the last
    sample kept, the time and the offending value."""
    active[b] = 0
    STAT[b, _S_ACTIVE] = 0
    STAT[b, _S_DKIND] = kind
    STAT[b, _S_DIDX] = idx
    STAT[b, _S_DSTEP] = step
    STAT[b, _S_LAST] = last
    STATF[b, _F_DT] = t
    STATF[b, _F_DV] = value


@nb.njit(cache=True, inline="always")
def _after_step(active, X, PP, TAUM, TD, PIN, STAT, STATF, t_new, k, limit, n):
    """Divergence check of the new states (FlexiblePlant.step's rule); Pinocchio inputs for
    the next step's derivatives are prepared by the controller kernel. Returns the number of
    elements that stopped."""
    stopped = 0
    m = 4 * n
    for b in range(X.shape[0]):
        if active[b] == 0:
            continue
        x = X[b]
        for r in range(m):
            v = x[r]
            if not (abs(v) <= limit):  # non-finite or too large
                _stop(b, active, STAT, STATF, 2, r, k + 1, k, t_new, v)
                stopped += 1
                break
    return stopped


@nb.njit(cache=True)
def _substep_inputs(active, X, PP, TAUM, TD, PIN, n):
    for b in range(X.shape[0]):
        if active[b] != 0:
            _pin_inputs(X[b], PP[b], TD[b], TAUM[b], PIN[0, b], PIN[1, b], PIN[2, b], n)



# ---------------------------------------------------------------------- error control
@nb.njit(cache=True, inline="always")
def _ec_start(active, STEPM, HB, DONE, REJL, SUBC, JW, dt):
    """Start of a control period in error-controlled mode: every active element steps, its
    first sub-step the one the last period's error control proposed (JW[b, _J_CARRY]; the
    whole period at the start, FlexiblePlant.step_info's rule)."""
    for b in range(active.shape[0]):
        STEPM[b] = active[b]
        carry = JW[b, _J_CARRY]
        HB[b] = dt if carry <= 0.0 or carry > dt else carry
        DONE[b] = 0.0
        REJL[b] = 0
        SUBC[b, _C_NOW] = 0


@nb.njit(cache=True, inline="always")
def _ec_clip(STEPM, HB, DONE, dt):
    """The sub-step about to be tried ends the period when it reaches its end: h = dt − done
    (returned per element in HB; FlexiblePlant.step_info's `last`)."""
    for b in range(STEPM.shape[0]):
        if STEPM[b] != 0 and HB[b] >= (dt - DONE[b]) * (1.0 - 1e-12):
            HB[b] = dt - DONE[b]


@nb.njit(cache=True, inline="always")
def _ec_decide(STEPM, active, X, XN, KS, TM, TMH, HB, DONE, REJL, SUBC, ECP, PP, TAUM, TD,
               PIN, STAT, STATF, JAGE, JW, t0, dt, k, limit, n):
    """Accept or reject the sub-step just computed (x⁺ in XN) of every stepping element, as
    FlexiblePlant.step_info does: the RMS of (x⁺ − x̂⁺) / (atol + rtol max(|x|, |x⁺|)) against
    1, the next step size, the divergence check of an accepted intermediate state and the
    floor (divergence kind 3). Elements that finished the period leave STEPM; the others get
    their Pinocchio inputs at X for the next try. Returns the number of elements stopped."""
    m = 4 * n
    s = TM.shape[0]
    rtol, atol, safety = ECP[_E_RTOL], ECP[_E_ATOL], ECP[_E_SAFE]
    grow, shrink, min_step, expo = ECP[_E_GROW], ECP[_E_SHRINK], ECP[_E_MIN], ECP[_E_EXP]
    stopped = 0
    for b in range(X.shape[0]):
        if STEPM[b] == 0:
            continue
        x = X[b]
        xn = XN[b]
        ks = KS[b]
        h = HB[b]
        last = h == dt - DONE[b]
        acc = 0.0
        worst = -1.0
        iworst = 0
        for r in range(m):
            e = 0.0
            for i in range(s):
                w = TM[i] - TMH[i]
                if w != 0.0:
                    e += w * ks[i, r]
            ratio = e / (atol + rtol * max(abs(x[r]), abs(xn[r])))
            acc += ratio * ratio
            a = abs(ratio)
            if not (a <= worst):  # the first non-finite one, else the largest
                if worst == math.inf:
                    continue
                worst = a if math.isfinite(a) else math.inf
                iworst = r
        norm = math.sqrt(acc / m)
        finite = math.isfinite(norm)
        if not finite:
            factor = shrink
        elif norm == 0.0:
            factor = grow
        else:
            factor = min(grow, max(shrink, safety * norm**expo))
        accepted = finite and norm <= 1.0
        _jacobian_aged(b, accepted, JAGE)
        if accepted:
            if SUBC[b, _C_NOW] == 0:
                # The next period starts with the size this first sub-step proposes (inputs
                # change at the period's start: its first sub-step is the hard one).
                JW[b, _J_CARRY] = h * factor
            SUBC[b, _C_ACC] += 1
            SUBC[b, _C_NOW] += 1
            if SUBC[b, _C_NOW] > SUBC[b, _C_MAX]:
                SUBC[b, _C_MAX] = SUBC[b, _C_NOW]
            for r in range(m):
                x[r] = xn[r]
            if last:
                STEPM[b] = 0
                continue
            DONE[b] += h
            for r in range(m):
                v = x[r]
                if not (abs(v) <= limit):  # diverged inside the period
                    STEPM[b] = 0
                    _stop(b, active, STAT, STATF, 2, r, k + 1, k, t0 + DONE[b], v)
                    stopped += 1
                    break
            if STEPM[b] == 0:
                continue
            HB[b] = h * (min(factor, 1.0) if REJL[b] != 0 else factor)
            REJL[b] = 0
        else:
            SUBC[b, _C_REJ] += 1
            REJL[b] = 1
            HB[b] = h * min(factor, 1.0)
            if HB[b] < min_step:
                STEPM[b] = 0
                _stop(b, active, STAT, STATF, 3, iworst, k + 1, k, t0 + DONE[b], HB[b])
                stopped += 1
                continue
        _pin_inputs(x, PP[b], TD[b], TAUM[b], PIN[0, b], PIN[1, b], PIN[2, b], n)
    return stopped


@nb.njit(cache=True, inline="always")
def _any(mask):
    for b in range(mask.shape[0]):
        if mask[b] != 0:
            return True
    return False
