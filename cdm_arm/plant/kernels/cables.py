"""The routed, slack-capable plant's error-controlled step as numba kernels: the algorithm of
:meth:`cdm_arm.plant.cables.CablePlant.step_info` (the readable definition) line for line:
each sub-step fixes the mode (which open cables are taut) at its start, takes that mode's
exact Jacobian, and a trial that passes the error test but ends beyond a kink is shortened
by regula falsi (Illinois) to end on it.

The stage system is dense: (I/(hγ) − J) of size 2(n + m), factored by
:func:`~.linalg._lu_factor` per trial (the routing couples every joint and motor a cable
crosses, so the per-joint Schur elimination of :mod:`.schur` does not apply; 2(n + m) <= 24
on the shipped arms). Pinocchio runs through the native shim (``aba`` per stage evaluation,
``computeABADerivatives`` per sub-step).

``P``, the plant's parameters, is the tuple (R (c, n), B (c, m), k, d, t_0, open (c,),
J, d_m (m,), F_v, F_c, v_s (n,)); ``W``, the scratch arrays, is made by :func:`_work`;
``nat`` = [aba address, derivatives address, C++ model, C++ data].
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from .linalg import _lu_factor, _lu_solve
from .pointers import _addr, _c_call6

#: |s| [N] below which a sub-step ends on a kink (CablePlant's KINK_TOL).
KINK_TOL = 1e-7
#: Regula-falsi trials per kink (CablePlant's KINK_ITERATIONS).
KINK_ITERATIONS = 40
# Outcome of a period (ST[_K_KIND]): 0 done, 2 a diverged state, 3 the step-size floor.
(_K_KIND, _K_IDX, _K_ACC, _K_REJ) = range(4)
(_G_T, _G_VALUE, _G_CARRY, _G_HMIN) = range(4)


@nb.njit(cache=True)
def _work(n, m, c, s):
    """Scratch: Pinocchio's inputs and output, the stage system, its stages."""
    N = 2 * (n + m)
    return (np.zeros(n), np.zeros(n), np.zeros(n), np.zeros(n + 3 * n * n),  # 0-3 pin
            np.zeros((N, N)), np.zeros((N, N)), np.zeros(N, np.int64),  # 4 J, 5 LU, 6 piv
            np.zeros((s, N)), np.zeros(N), np.zeros(N), np.zeros(N),  # 7 ks, 8 f0, 9 f, 10 xi
            np.zeros(N), np.zeros(N), np.zeros(N), np.zeros(N),  # 11 x_new, 12 err, 13-14
            np.zeros(c), np.zeros(c), np.zeros(c), np.zeros(c),  # 15 s0, 16 s1, 17 st, 18 t
            np.zeros(c), np.zeros(N), np.zeros(c),  # 19 taut, 20 x_lo, 21 s_lo
            np.zeros((2 * n, c)), np.zeros(c), np.zeros(c))  # 22 Rᵀ diag(a k; a d), 23 s_t,
    # 24 the cables crossing


@nb.njit(cache=True, inline="always")
def _stretch(v, P, j, q_at, th_at):
    """(B v_θ − R v_q)_j of cable j, v_q at v[q_at:], v_θ at v[th_at:] (a state or its
    derivative: δ, δ̇ or δ̈)."""
    R, Bm = P[0], P[1]
    bth = 0.0
    for i in range(Bm.shape[1]):
        bth += Bm[j, i] * v[th_at + i]
    rq = 0.0
    for i in range(R.shape[1]):
        rq += R[j, i] * v[q_at + i]
    return bth - rq


@nb.njit(cache=True)
def _tension_argument(x, P, out):
    """s = k ∘ (B θ − R q) + d ∘ (B θ̇ − R q̇) + t_0 [N] per cable."""
    k, d, t0 = P[2], P[3], P[4]
    n, m = P[0].shape[1], P[1].shape[1]
    for j in range(k.shape[0]):
        out[j] = (k[j] * _stretch(x, P, j, 0, n) + d[j] * _stretch(x, P, j, n + m, 2 * n + m)
                  + t0[j])


@nb.njit(cache=True)
def _tensions(x, P, s, t):
    """t = s, clipped at 0 on open cables (s computed into ``s``)."""
    _tension_argument(x, P, s)
    opn = P[5]
    for j in range(s.shape[0]):
        t[j] = max(s[j], 0.0) if opn[j] != 0.0 else s[j]


@nb.njit(cache=True)
def _link_torque(x, P, t, td, W):
    """Pinocchio's inputs (q, q̇, τ = Rᵀ t − f_r(q̇) − τ_d) in W[0..2]."""
    R, Fv, Fc, vs = P[0], P[8], P[9], P[10]
    c, n = R.shape
    m = P[1].shape[1]
    pq, pv, pt = W[0], W[1], W[2]
    for i in range(n):
        v = x[n + m + i]
        rt = 0.0
        for j in range(c):
            rt += R[j, i] * t[j]
        pq[i] = x[i]
        pv[i] = v
        pt[i] = rt - (Fv[i] * v + Fc[i] * math.tanh(v / vs[i])) - td[i]


@nb.njit(cache=True)
def _motor_rows(x, P, u, t, f):
    """θ̇ rows and θ̈ = (u − Bᵀ t − d_m θ̇) / J of f; q̇ rows."""
    Bm, J, dm = P[1], P[6], P[7]
    c, m = Bm.shape
    n = P[0].shape[1]
    for i in range(n):
        f[i] = x[n + m + i]
    for i in range(m):
        w = x[2 * n + m + i]
        bt = 0.0
        for j in range(c):
            bt += Bm[j, i] * t[j]
        f[n + i] = w
        f[2 * n + m + i] = (u[i] - bt - dm[i] * w) / J[i]


@nb.njit(cache=True)
def _derivative(x, u, td, P, W, nat, f):
    """ẋ = f(x) with u and τ_d held (CablePlant.derivative): ABA through the shim."""
    n = P[0].shape[1]
    m = P[1].shape[1]
    s, t = W[17], W[18]
    _tensions(x, P, s, t)
    _link_torque(x, P, t, td, W)
    ddq = W[14]
    _c_call6(nat[0], nat[2], nat[3], _addr(W[0]), _addr(W[1]), _addr(W[2]), _addr(ddq))
    _motor_rows(x, P, u, t, f)
    for i in range(n):
        f[n + m + i] = ddq[i]


@nb.njit(cache=True)
def _jacobian(x, u, td, taut, P, W, nat, jac, f0):
    """(∂f/∂x, f(x)) of the mode ``taut`` (CablePlant.jacobian): the open cables of ``taut``
    differentiated as taut, the others as slack; computeABADerivatives through the shim."""
    R, Bm, k, d, opn, J, dm = P[0], P[1], P[2], P[3], P[5], P[6], P[7]
    Fv, Fc, vs = P[8], P[9], P[10]
    c, n = R.shape
    m = Bm.shape[1]
    N = 2 * (n + m)
    s, t = W[17], W[18]
    _tensions(x, P, s, t)
    _link_torque(x, P, t, td, W)
    out = W[3]
    _c_call6(nat[1], nat[2], nat[3], _addr(W[0]), _addr(W[1]), _addr(W[2]), _addr(out))
    dq0, dv0, mi0 = n, n + n * n, n + 2 * n * n
    jac[:, :] = 0.0
    iv, iw = n + m, 2 * n + m
    for i in range(n):
        jac[i, iv + i] = 1.0
    for i in range(m):
        jac[n + i, iw + i] = 1.0
    # dt/dx per cable: a_j k_j (−R, B) on (q, θ), a_j d_j (−R, B) on (q̇, θ̇)
    # link rows: ∂q̈ = ∂q̈/∂(q, q̇) + M⁻¹ Rᵀ ∂t − M⁻¹ f_r' on q̇
    G = W[22]  # Rᵀ diag(a k) (n, c), then Rᵀ diag(a d)
    for i in range(n):
        for j in range(c):
            a = 1.0 if (opn[j] == 0.0 or taut[j] != 0.0) else 0.0
            G[i, j] = R[j, i] * a * k[j]
            G[n + i, j] = R[j, i] * a * d[j]
    for r in range(n):
        for col in range(N):
            acc = 0.0
            for i in range(n):
                mri = out[mi0 + r * n + i]
                if col < n:  # q: −Rᵀ a k R
                    g = 0.0
                    for j in range(c):
                        g -= G[i, j] * R[j, col]
                elif col < n + m:  # θ: Rᵀ a k B
                    g = 0.0
                    for j in range(c):
                        g += G[i, j] * Bm[j, col - n]
                elif col < 2 * n + m:  # q̇: −Rᵀ a d R − f_r'
                    cc = col - n - m
                    g = 0.0
                    for j in range(c):
                        g -= G[n + i, j] * R[j, cc]
                    if cc == i:
                        th = math.tanh(x[iv + i] / vs[i])
                        g -= Fv[i] + Fc[i] * (1.0 - th * th) / vs[i]
                else:  # θ̇: Rᵀ a d B
                    g = 0.0
                    for j in range(c):
                        g += G[n + i, j] * Bm[j, col - 2 * n - m]
                acc += mri * g
            if col < n:
                acc += out[dq0 + r * n + col]
            elif n + m <= col < 2 * n + m:
                acc += out[dv0 + r * n + col - n - m]
            jac[iv + r, col] = acc
    # motor rows: −Bᵀ/J ∂t, − d_m/J on θ̇
    for r in range(m):
        for col in range(N):
            acc = 0.0
            for j in range(c):
                a = 1.0 if (opn[j] == 0.0 or taut[j] != 0.0) else 0.0
                if col < n:
                    g = -a * k[j] * R[j, col]
                elif col < n + m:
                    g = a * k[j] * Bm[j, col - n]
                elif col < 2 * n + m:
                    g = -a * d[j] * R[j, col - n - m]
                else:
                    g = a * d[j] * Bm[j, col - 2 * n - m]
                acc -= Bm[j, r] / J[r] * g
            if col == iw + r:
                acc -= dm[r] / J[r]
            jac[iw + r, col] = acc
    _motor_rows(x, P, u, t, f0)
    for i in range(n):
        f0[iv + i] = out[i]


@nb.njit(cache=True)
def _trial(x, jac, f0, u, td, h, P, W, nat, TAB, gamma):
    """One Rosenbrock sub-step of size h from x with the stage matrix I/(hγ) − J factored
    (RosenbrockTableau.step): x⁺ in W[11], the error estimate x⁺ − x̂⁺ in W[12]."""
    ta, tc, tm, tmh, newev = TAB
    N = x.shape[0]
    A, piv, ks, f, xi, xn, err = W[5], W[6], W[7], W[9], W[10], W[11], W[12]
    for r in range(N):
        for q in range(N):
            A[r, q] = -jac[r, q]
        A[r, r] += 1.0 / (h * gamma)
    _lu_factor(A, piv, N)
    for r in range(N):
        xn[r] = x[r]
        err[r] = 0.0
        f[r] = f0[r]
    for i in range(tm.shape[0]):
        if i > 0 and newev[i] != 0:
            for r in range(N):
                xi[r] = x[r]
            for j in range(i):
                a = ta[i, j]
                if a != 0.0:
                    for r in range(N):
                        xi[r] += a * ks[j, r]
            _derivative(xi, u, td, P, W, nat, f)
        k = ks[i]
        for r in range(N):
            k[r] = f[r]
        for j in range(i):
            cj = tc[i, j] / h
            for r in range(N):
                k[r] += cj * ks[j, r]
        _lu_solve(A, piv, k, N)
        e = tm[i] - tmh[i]
        for r in range(N):
            xn[r] += tm[i] * k[r]
            if e != 0.0:
                err[r] += e * k[r]


@nb.njit(cache=True)
def _error_norm(x, xn, err, ECP):
    """RMS of err / (atol + rtol max(|x|, |x⁺|)) (StepControl)."""
    acc = 0.0
    for r in range(x.shape[0]):
        q = err[r] / (ECP[1] + ECP[0] * max(abs(x[r]), abs(xn[r])))
        acc += q * q
    return math.sqrt(acc / x.shape[0])


@nb.njit(cache=True)
def _mode(s, f0, P, taut):
    """The open cables taut for a sub-step starting at s: s > KINK_TOL, or on the kink
    heading up (ṡ > 0 from the taut law's derivative) (CablePlant._mode)."""
    k, d = P[2], P[3]
    n, m = P[0].shape[1], P[1].shape[1]
    for j in range(k.shape[0]):
        ds = k[j] * _stretch(f0, P, j, 0, n) + d[j] * _stretch(f0, P, j, n + m, 2 * n + m)
        up = ds > 0.0 if abs(s[j]) <= KINK_TOL else s[j] > 0.0
        taut[j] = 1.0 if up else 0.0


@nb.njit(cache=True)
def _crossing(s, taut, opn, out):
    """Per cable, whether s lies beyond the kink on the side ``taut`` excludes; any."""
    hit = False
    for j in range(s.shape[0]):
        w = opn[j] != 0.0 and (s[j] < -KINK_TOL if taut[j] != 0.0 else s[j] > KINK_TOL)
        out[j] = 1.0 if w else 0.0
        hit = hit or w
    return hit


@nb.njit(cache=True)
def _first(s_lo, s_hi, wrong):
    """The cable that crosses first (smallest s_lo / (s_lo − s_hi) among ``wrong``)."""
    best = math.inf
    j = 0
    for i in range(s_lo.shape[0]):
        fr = s_lo[i] / (s_lo[i] - s_hi[i]) if wrong[i] != 0.0 else math.inf
        if fr < best:
            best = fr
            j = i
    return j


@nb.njit(cache=True)
def _locate(x, jac, f0, u, td, h, P, W, nat, TAB, gamma, ECP):
    """The sub-step from x that ends on the first kink in (0, h] (CablePlant._locate):
    x⁺ in W[11] or W[20]; returns (τ, trials, x⁺ is W[20])."""
    s0, s1, taut, x_lo, s_lo, s_t, wrong = W[15], W[16], W[19], W[20], W[21], W[23], W[24]
    opn = P[5]
    lo, hi = 0.0, h
    for j in range(s0.shape[0]):
        s_lo[j] = s0[j]
    _crossing(s1, taut, opn, wrong)
    j = _first(s0, s1, wrong)
    g_lo, g_hi = s0[j], s1[j]
    side = 0
    for tries in range(1, KINK_ITERATIONS + 1):
        tau = (lo * g_hi - hi * g_lo) / (g_hi - g_lo)
        if not lo < tau < hi:
            tau = 0.5 * (lo + hi)
        _trial(x, jac, f0, u, td, tau, P, W, nat, TAB, gamma)
        xt = W[11]
        _tension_argument(xt, P, s_t)
        _crossing(s_t, taut, opn, wrong)
        wrong[j] = 0.0
        others = False
        for i in range(wrong.shape[0]):
            others = others or wrong[i] != 0.0
        if others:  # another cable crosses first: locate that one in [lo, tau]
            j = _first(s_lo, s_t, wrong)
            hi = tau
            g_lo, g_hi, side = s_lo[j], s_t[j], 0
            continue
        g = s_t[j]
        if abs(g) <= KINK_TOL and _error_norm(x, xt, W[12], ECP) <= 1.0:
            return tau, tries, False
        if (g > 0.0) == (taut[j] != 0.0):  # not there yet
            lo, g_lo = tau, g
            x_lo[:] = xt
            s_lo[:] = s_t
            if side == -1:
                g_hi *= 0.5
            side = -1
        else:
            hi, g_hi = tau, g
            if side == 1:
                g_lo *= 0.5
            side = 1
    if lo > 0.0:
        return lo, KINK_ITERATIONS, True
    _trial(x, jac, f0, u, td, hi, P, W, nat, TAB, gamma)
    return hi, KINK_ITERATIONS, False


@nb.njit(cache=True)
def _period(x, u, td, dt, t0, P, W, nat, TAB, gamma, ECP, ST, SG, limit):
    """Advance x in place by dt [s] from t0 with u, τ_d held (CablePlant.step_info): the first
    sub-step the one the last period proposed (SG[_G_CARRY]; 0: dt). ST gets the outcome
    (kind, state index, accepted, rejected sub-steps), SG the time and value of a stop, the
    carry and the smallest sub-step. Returns the kind (0 done)."""
    rtol, atol, safety, grow, shrink, min_step, expo = (ECP[0], ECP[1], ECP[2], ECP[3],
                                                        ECP[4], ECP[5], ECP[6])
    jac, f0, f_true, s0, s1, taut = W[4], W[8], W[13], W[15], W[16], W[19]
    N = x.shape[0]
    carry = SG[_G_CARRY]
    h = carry if 0.0 < carry <= dt else dt
    done = 0.0
    first = True
    ST[_K_KIND] = 0
    ST[_K_ACC] = 0
    ST[_K_REJ] = 0
    SG[_G_HMIN] = math.inf
    while done < dt * (1.0 - 1e-12):
        h = min(h, dt - done)
        _tension_argument(x, P, s0)
        _derivative(x, u, td, P, W, nat, f_true)
        _mode(s0, f_true, P, taut)
        _jacobian(x, u, td, taut, P, W, nat, jac, f0)
        rejected = 0
        while True:  # CablePlant._accepted_trial
            _trial(x, jac, f0, u, td, h, P, W, nat, TAB, gamma)
            xn, err = W[11], W[12]
            norm = _error_norm(x, xn, err, ECP)
            if not math.isfinite(norm):
                factor = shrink
            elif norm == 0.0:
                factor = grow
            else:
                factor = min(grow, max(shrink, safety * norm**expo))
            if math.isfinite(norm) and norm <= 1.0:
                _tension_argument(xn, P, s1)
                if not _crossing(s1, taut, P[5], W[24]):
                    factor = min(factor, 1.0) if rejected else factor
                    break
                h_k, tries, use_lo = _locate(x, jac, f0, u, td, h, P, W, nat, TAB, gamma,
                                             ECP)
                if use_lo:
                    xn[:] = W[20]
                rejected += tries
                factor = h * min(factor, 1.0) / h_k
                h = h_k
                break
            rejected += 1
            h *= min(factor, 1.0)
            if h < min_step:
                worst, iw = -1.0, 0
                for r in range(N):
                    q = abs(err[r]) / (atol + rtol * abs(x[r]))
                    q = q if math.isfinite(q) else math.inf
                    if q > worst:
                        worst, iw = q, r
                ST[_K_KIND], ST[_K_IDX] = 3, iw
                ST[_K_REJ] += rejected
                SG[_G_T], SG[_G_VALUE] = t0 + done, h
                return 3
        ST[_K_REJ] += rejected
        if first:
            SG[_G_CARRY] = h * factor
            first = False
        ST[_K_ACC] += 1
        SG[_G_HMIN] = min(SG[_G_HMIN], h)
        done += h
        for r in range(N):
            x[r] = xn[r]
        for r in range(N):
            v = x[r]
            if not (abs(v) <= limit):  # non-finite or huge (CablePlant._check)
                ST[_K_KIND], ST[_K_IDX] = 2, r
                SG[_G_T], SG[_G_VALUE] = t0 + done, v
                return 2
        h *= factor
    return 0

