"""A fused, compiled closed loop: the same equations as :func:`cdm_arm.simulate.simulate`,
fast (issue 5, part 1) and batched over a leading axis (the engine of :mod:`cdm_arm.batch`).

What is fused and what is not:

* The rigid-body dynamics stay in Pinocchio: one ``computeABADerivatives`` per Rosenbrock
  step (∂q̈/∂q, ∂q̈/∂q̇, M⁻¹, q̈) and one ``aba`` per further stage evaluation. By default they
  are called from compiled code through :mod:`cdm_arm.native` (a C ABI over
  ``libpinocchio_default``, the library of the Python bindings; bit for bit the same
  numbers), so the whole time loop is one numba call (:func:`_k_run`). Without a C++ compiler
  the engine falls back to calling ``pinocchio.aba`` / ``abaInParallel`` from Python between
  the kernels (:meth:`Engine.run`'s loop), reading Pinocchio's ``Data`` buffers in place.
* Everything else of a control sample is a numba kernel working on preallocated buffers with a
  leading batch axis: the cable / motor / friction terms and the 4n×4n Jacobian, its LU
  factorisation (partial pivoting) and the stage solves of the Rosenbrock method (the
  tableaus of :mod:`cdm_arm.plant`), the controller laws (AST-MFTSM, AST-NFTSM, TDC and the
  shared TDE, same order of updates, start-up rule and clamps as :mod:`cdm_arm.control`), the
  envelope check, faults (noise, delay, dropped samples, torque limit), recording and the
  running metrics.

Per control sample on the paper's arm that is 6 Pinocchio calls (5 ``aba``, 1 derivatives);
their cost (about 3.8 µs on this machine) is the floor of a step.

The reference, envelope and (non-cosine) disturbance are sampled once for all sample times
with the same NumPy expressions as their ``__call__``; a :class:`~cdm_arm.envelope.CallableBound`
or a plain callable disturbance is sampled by calling it at every sample time.

Results agree with :func:`~cdm_arm.simulate.simulate` to round-off (the LU and a few
elementary functions are not LAPACK's / NumPy's bit for bit): ``tests/test_fast.py`` checks
max |Δq| < 1e-9 on the paper case and equal metrics.
"""

from __future__ import annotations

import math
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numba as nb
import numpy as np
import pinocchio as pin
from llvmlite import ir
from numba import types
from numba.extending import intrinsic

from . import native as _native
from .arm import Arm
from .control.astmftsm import BARRIER_CLAMP, AstMftsm
from .control.base import Controller
from .control.nftsm import Nftsm
from .control.tdc import Tdc
from .disturbance import CosineDisturbance, Disturbance, NoDisturbance
from .envelope import Envelope
from .errors import EnvelopeViolation, ScenarioError, SimulationDiverged
from .plant import DIVERGENCE_LIMIT, FlexiblePlant, RosenbrockTableau
from .reference import Quintic
from .simulate import Faults, SimulationResult, check_feasible, check_run_inputs

__all__ = ["simulate_fast", "Engine", "sample_reference", "sample_envelope",
           "controller_params", "CONTROLLER_CODES", "warmup"]

#: Controller name -> code of the compiled law.
CONTROLLER_CODES = {"astmftsm": 0, "nftsm": 1, "tdc": 2}

# Record channels (per element, per sample, per joint).
_R_Q, _R_DQ, _R_E, _R_TAU, _R_TD, _R_S, _R_K1 = range(7)
_NREC = 7
# Running-metric accumulators (per element, per joint).
(_A_SE2, _A_MAXE, _A_FINE, _A_ST2, _A_MAXT, _A_SDT, _A_MARG, _A_PREVT) = range(8)
_NACC = 8
# Integer status per element.
(_S_ACTIVE, _S_LAST, _S_VK, _S_VJ, _S_DKIND, _S_DIDX, _S_DSTEP) = range(7)
_NSTAT = 7
# Float status per element.
(_F_VE, _F_VB, _F_DT, _F_DV) = range(4)
_NSTATF = 4
# Plant parameters (per element, per joint).
(_P_J, _P_DM, _P_DS, _P_KS, _P_FV, _P_FC, _P_VS) = range(7)
_NPP = 7


# ---------------------------------------------------------------------- pointer access
@intrinsic
def _c_call6(typingctx, fn, a0, a1, a2, a3, a4, a5):  # noqa: ARG001 - intrinsic signature
    """Call the C function at address ``fn`` with six intptr_t arguments (the ABI of
    ``cdm_arm/native/pinocchio_calls.cpp``); the address is data, so kernels stay cacheable."""
    sig = types.void(types.int64, types.int64, types.int64, types.int64, types.int64,
                     types.int64, types.int64)

    def codegen(context, builder, signature, args):  # noqa: ARG001
        i64 = ir.IntType(64)
        fnty = ir.FunctionType(ir.VoidType(), [i64] * 6)
        builder.call(builder.inttoptr(args[0], fnty.as_pointer()), list(args[1:]))
        return context.get_dummy_value()

    return sig, codegen


@intrinsic
def _as_ptr(typingctx, addr):  # noqa: ARG001 - numba intrinsic signature
    """int64 address -> float64* (to read Pinocchio's Data buffers in place)."""
    sig = types.CPointer(types.float64)(types.int64)

    def codegen(context, builder, signature, args):  # noqa: ARG001
        return builder.inttoptr(args[0], context.get_value_type(types.CPointer(types.float64)))

    return sig, codegen


@nb.njit(cache=True, inline="always")
def _view(addr, size):
    return nb.carray(_as_ptr(addr), (size,))


# ---------------------------------------------------------------------- linear algebra
@nb.njit(cache=True)
def _lu_factor(A, piv, m):
    """In-place LU with partial pivoting (LAPACK dgetf2's algorithm)."""
    for k in range(m):
        p = k
        amax = abs(A[k, k])
        for i in range(k + 1, m):
            v = abs(A[i, k])
            if v > amax:
                amax = v
                p = i
        piv[k] = p
        if p != k:
            for j in range(m):
                tmp = A[k, j]
                A[k, j] = A[p, j]
                A[p, j] = tmp
        if A[k, k] != 0.0:
            inv = 1.0 / A[k, k]
            for i in range(k + 1, m):
                A[i, k] *= inv
        for i in range(k + 1, m):
            lik = A[i, k]
            if lik != 0.0:
                for j in range(k + 1, m):
                    A[i, j] -= lik * A[k, j]


@nb.njit(cache=True)
def _lu_solve(A, piv, b, m):
    """Solve in place with the factors of :func:`_lu_factor`."""
    for k in range(m):
        p = piv[k]
        if p != k:
            tmp = b[k]
            b[k] = b[p]
            b[p] = tmp
    for i in range(m):
        s = b[i]
        for j in range(i):
            s -= A[i, j] * b[j]
        b[i] = s
    for i in range(m - 1, -1, -1):
        s = b[i]
        for j in range(i + 1, m):
            s -= A[i, j] * b[j]
        b[i] = s / A[i, i]


# ---------------------------------------------------------------------- plant pieces
@nb.njit(cache=True)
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


@nb.njit(cache=True)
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


@nb.njit(cache=True)
def _next_point(i, X, KS, tab_a, XI, m):
    """XI = x + Σ_j a_ij k_j (terms with a_ij = 0 skipped, as in FlexiblePlant)."""
    for r in range(m):
        XI[r] = X[r]
    for j in range(i):
        a = tab_a[i, j]
        if a != 0.0:
            for r in range(m):
                XI[r] += a * KS[j, r]


@nb.njit(cache=True)
def _stage0(active, X, XN, XI, KS, F, LU, PIV, PP, TAUM, TD, PIN, PTRS, STRD, DFR, tab_a,
            tab_m, gamma, h, n):
    """First Rosenbrock stage for every active element: exact Jacobian (Pinocchio's
    derivatives read in place), LU of I/(hγ) − J, k_0, and the inputs of stage 1."""
    m = 4 * n
    inv_hg = 1.0 / (h * gamma)
    for b in range(X.shape[0]):
        if active[b] == 0:
            continue
        x = X[b]
        pp = PP[b]
        dqm = _view(PTRS[b, 0], n * n)
        dvm = _view(PTRS[b, 1], n * n)
        mim = _view(PTRS[b, 2], n * n)
        ddq = _view(PTRS[b, 3], n)
        s0 = STRD[b, 0]
        s1 = STRD[b, 1]
        A = LU[b]
        for r in range(m):
            for c in range(m):
                A[r, c] = 0.0
        for j in range(n):
            J = pp[_P_J, j]
            ks = pp[_P_KS, j]
            ds = pp[_P_DS, j]
            # Constant rows (kinematics and motor), as FlexiblePlant._jac_const.
            A[j, 2 * n + j] = -1.0
            A[n + j, 3 * n + j] = -1.0
            A[3 * n + j, j] = -(ks / J)
            A[3 * n + j, n + j] = -(-ks / J)
            A[3 * n + j, 2 * n + j] = -(ds / J)
            A[3 * n + j, 3 * n + j] = -(-(ds + pp[_P_DM, j]) / J)
        dfr = DFR[b]
        for j in range(n):
            th = math.tanh(x[2 * n + j] / pp[_P_VS, j])
            dfr[j] = pp[_P_DS, j] + (pp[_P_FV, j] + pp[_P_FC, j] * (1.0 - th * th)
                                     / pp[_P_VS, j])
        for i in range(n):
            for j in range(n):
                mi = mim[i * s0 + j * s1]
                ks = pp[_P_KS, j]
                A[2 * n + i, j] = -(dqm[i * s0 + j * s1] - mi * ks)
                A[2 * n + i, n + j] = -(mi * ks)
                A[2 * n + i, 2 * n + j] = -(dvm[i * s0 + j * s1] - mi * dfr[j])
                A[2 * n + i, 3 * n + j] = -(mi * pp[_P_DS, j])
        for r in range(m):
            A[r, r] += inv_hg
        _lu_factor(A, PIV[b], m)
        f = F[b]
        _f_value(x, ddq, pp, TAUM[b], f, n)
        k = KS[b, 0]
        for r in range(m):
            k[r] = f[r]
        _lu_solve(A, PIV[b], k, m)
        xn = XN[b]
        for r in range(m):
            xn[r] = x[r]
        for r in range(m):
            xn[r] += tab_m[0] * k[r]
        if tab_m.shape[0] > 1:
            _next_point(1, x, KS[b], tab_a, XI[b], m)
            _pin_inputs(XI[b], pp, TD[b], TAUM[b], PIN[0, b], PIN[1, b], PIN[2, b], n)


@nb.njit(cache=True)
def _stage(i, new_eval, next_eval, last, active, X, XN, XI, KS, F, LU, PIV, PP, TAUM, TD,
           PIN, PTRS, ACCA, ACCSEL, tab_a, tab_c, tab_m, h, n):
    """Stage i >= 1 for every active element (f from Pinocchio's q̈ when ``new_eval``), and
    the inputs of stage i+1 (``next_eval``), or x = x_new after the last stage."""
    m = 4 * n
    for b in range(X.shape[0]):
        if active[b] == 0:
            continue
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
        _lu_solve(LU[b], PIV[b], k, m)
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


@nb.njit(cache=True)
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
                active[b] = 0
                STAT[b, _S_ACTIVE] = 0
                STAT[b, _S_DKIND] = 2
                STAT[b, _S_DIDX] = r
                STAT[b, _S_DSTEP] = k + 1
                STAT[b, _S_LAST] = k
                STATF[b, _F_DT] = t_new
                STATF[b, _F_DV] = v
                stopped += 1
                break
    return stopped


@nb.njit(cache=True)
def _substep_inputs(active, X, PP, TAUM, TD, PIN, n):
    for b in range(X.shape[0]):
        if active[b] != 0:
            _pin_inputs(X[b], PP[b], TD[b], TAUM[b], PIN[0, b], PIN[1, b], PIN[2, b], n)


# ---------------------------------------------------------------------- controllers
@nb.njit(cache=True, inline="always")
def _sign(x):
    if x > 0.0:
        return 1.0
    if x < 0.0:
        return -1.0
    if x == 0.0:
        return 0.0
    return x  # nan


@nb.njit(cache=True)
def _tde_estimate(t, qm, QH, L, t_thr, alpha_f, M_bar, ddq, fhat, TH, dt, n):
    """TimeDelayEstimator.estimate: f̂ = τ(t − LΔt) − M̃ q̈(t − LΔt); shifts the history."""
    if t > t_thr:
        for j in range(n):
            h0 = qm[j] if L - 1 == 0 else QH[L - 2, j]
            h1 = QH[L - 1, j]
            h2 = QH[L, j]
            raw = (h0 - 2.0 * h1 + h2) / (dt * dt)
            ddq[j] = ddq[j] + alpha_f * (raw - ddq[j])
    else:
        for j in range(n):
            ddq[j] = 0.0
    for i in range(L, 0, -1):
        for j in range(n):
            QH[i, j] = QH[i - 1, j]
    for j in range(n):
        QH[0, j] = qm[j]
    for j in range(n):
        fhat[j] = TH[L - 1, j] - M_bar[j] * ddq[j]


@nb.njit(cache=True)
def _tde_record(tau, TH, L, n):
    for i in range(L - 1, 0, -1):
        for j in range(n):
            TH[i, j] = TH[i - 1, j]
    for j in range(n):
        TH[0, j] = tau[j]


@nb.njit(cache=True)
def _law(code, t, qm, dqm, qr, dqr, ddqr, lo, hi, dlo, dhi, cp, csc, cst, QH, TH, L, t_thr,
         alpha_f, dt, tau, S_out, k1_out, fhat, scr, n):
    """One controller sample (same equations and order as cdm_arm/control/*.py)."""
    if code == 0:  # AST-MFTSM
        M_bar = cp[0]
        k3 = cp[1]
        varpi = cp[2]
        alpha = cp[3]
        k1_rate = csc[0]
        eps = csc[1]
        eta_q = csc[2]
        mu = csc[3]
        decoupled = csc[5] != 0.0
        z = cst[0]
        k1 = cst[1]
        eta_om = scr[0]
        gam = scr[1]
        ew = scr[2]
        S = S_out
        for j in range(n):
            e = qm[j] - qr[j]
            ew[j] = dqm[j] - dqr[j]
            lo_c = -BARRIER_CLAMP * lo[j]
            hi_c = BARRIER_CLAMP * hi[j]
            e = max(e, lo_c) if not math.isnan(e) else e
            e = min(e, hi_c) if not math.isnan(e) else e
            if math.isinf(hi[j]):
                eta = e
                deta_dh = 0.0
                deta_dl = 0.0
                g = 1.0
            else:
                h = hi[j]
                l_ = lo[j]
                dh = h - e
                dl = l_ + e
                eta = h * l_ * e / (dh * dl)
                deta_dh = -l_ * e * e / (dh * dh * dl)
                deta_dl = h * e * e / (dh * dl * dl)
                g = h * l_ * (e * e + h * l_) / (dh * dh * dl * dl)
            eta_om[j] = deta_dh * dhi[j] + deta_dl * dlo[j]
            gam[j] = g
            S[j] = eta + varpi[j] * ew[j]
        _tde_estimate(t, qm, QH, L, t_thr, alpha_f, M_bar, cst[2], fhat, TH, dt, n)
        nrm_all = 0.0
        if not decoupled:
            ss = 0.0
            for j in range(n):
                ss += S[j] * S[j]
            nrm_all = math.sqrt(ss)
        for j in range(n):
            nrm = abs(S[j]) if decoupled else nrm_all
            beta1 = eta_om[j] + gam[j] * ew[j] - alpha[j] * fhat[j] - varpi[j] * ddqr[j]
            if nrm > 0:
                xi1 = S[j] / math.sqrt(nrm) + k3[j] * S[j]
                xi2 = (0.5 * S[j] / nrm + 1.5 * k3[j] * S[j] / math.sqrt(nrm)
                       + k3[j] * k3[j] * S[j])
            else:
                xi1 = 0.0 + k3[j] * S[j]
                xi2 = 0.0 + k3[j] * k3[j] * S[j]
            k1j = k1[j]
            tau[j] = (-beta1 - k1j * xi1 + z[j]) / alpha[j]
            k2 = eta_q * k1j
            z[j] = z[j] - dt * k2 * xi2
            if k1j > mu:
                k1dot = k1_rate * nrm * _sign(nrm - eps)
            else:
                k1dot = mu
            k1_out[j] = k1j
            k1[j] = k1j + dt * k1dot
        _tde_record(tau, TH, L, n)
    elif code == 1:  # AST-NFTSM
        M_bar = cp[0]
        c1 = cp[1]
        c2 = cp[2]
        al = cp[3]
        Delta = cp[4]
        r1 = cp[5]
        r2 = cp[6]
        theta = csc[0]
        omega = csc[1]
        mu = csc[2]
        eta = csc[3]
        rho1_min = csc[4]
        rho1_max = csc[5]
        c4 = csc[7]
        vv = cst[0]
        rho1 = cst[1]
        de_a = scr[0]
        db_a = scr[1]
        s_a = S_out
        for j in range(n):
            e = qm[j] - qr[j]
            de = dqm[j] - dqr[j]
            abs_e = abs(e)
            sig_e = abs_e ** al[j] * _sign(e)
            s_bar = de + c1[j] * e + c2[j] * sig_e
            terminal = (s_bar == 0) or (abs_e >= Delta[j])
            safe_e = abs_e if abs_e > 0 else 1.0
            if terminal:
                beta = sig_e
                dbeta = (al[j] * safe_e ** (al[j] - 1) if abs_e > 0 else 0.0) * de
            else:
                beta = r1[j] * e + r2[j] * _sign(e) * e * e
                dbeta = (r1[j] + 2 * r2[j] * abs_e) * de
            s_a[j] = de + c1[j] * e + c2[j] * beta
            de_a[j] = de
            db_a[j] = dbeta
        _tde_estimate(t, qm, QH, L, t_thr, alpha_f, M_bar, cst[2], fhat, TH, dt, n)
        for j in range(n):
            s = s_a[j]
            r = rho1[j]
            tau[j] = M_bar[j] * (ddqr[j] - c1[j] * de_a[j] - c2[j] * db_a[j]
                                 - r * (math.sqrt(abs(s)) * _sign(s)) + vv[j]) + fhat[j]
            rho2 = 2 * theta * r + c4
            vv[j] = vv[j] - dt * rho2 * _sign(s)
            if r > rho1_min:
                rdot = omega * _sign(abs(s) - mu)
            else:
                rdot = eta
            k1_out[j] = r
            rho1[j] = min(r + dt * rdot, rho1_max)
        _tde_record(tau, TH, L, n)
    else:  # TDC
        M_bar = cp[0]
        Kp = cp[1]
        Kd = cp[2]
        _tde_estimate(t, qm, QH, L, t_thr, alpha_f, M_bar, cst[2], fhat, TH, dt, n)
        for j in range(n):
            e = qm[j] - qr[j]
            de = dqm[j] - dqr[j]
            tau[j] = M_bar[j] * (ddqr[j] - Kd[j] * de - Kp[j] * e) + fhat[j]
            S_out[j] = de + Kd[j] * e
            k1_out[j] = 0.0
        _tde_record(tau, TH, L, n)


@nb.njit(cache=True)
def _control(k, K, active, X, T, REF, ENV, code, uses_env, CP, CSC, CST, QH, TH, LS, TTHR,
             ALF, dt, DIST, DTAB, use_dtab, NOISE, NIDX, delayed, dropped, LIMIT, has_limit,
             TAUM, TD, PREV, PP, PIN, REC, record, ACC, LASTABOVE, thr, STAT, STATF, limit, SCR):
    """Sample k of simulate's loop for every active element: record, envelope check,
    measurement faults, the law, the torque check, the applied torque, the running metrics,
    and the Pinocchio inputs of the step. Returns the number of elements that stopped."""
    B = X.shape[0]
    n = X.shape[1] // 4
    t = T[k]
    qr = REF[k, 0]
    dqr = REF[k, 1]
    ddqr = REF[k, 2]
    lo = ENV[k, 0]
    hi = ENV[k, 1]
    dlo = ENV[k, 2]
    dhi = ENV[k, 3]
    qm = SCR[0]
    dqm = SCR[1]
    tau = SCR[2]
    S = SCR[3]
    k1d = SCR[4]
    fhat = SCR[5]
    law_scr = SCR[6:]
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
                REC[b, _R_Q, k, j] = x[j]
                REC[b, _R_DQ, k, j] = x[2 * n + j]
                REC[b, _R_E, k, j] = x[j] - qr[j]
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
            _law(code, t, qm, dqm, qr, dqr, ddqr, lo, hi, dlo, dhi, CP[b], CSC[b], CST[b],
                 QH[b], TH[b], LS[b], TTHR[b], ALF[b], dt, tau, S, k1d, fhat, law_scr, n)
            bad = -1
            for j in range(n):
                if not (abs(tau[j]) <= limit):
                    bad = j
                    break
            if bad >= 0:
                active[b] = 0
                STAT[b, _S_ACTIVE] = 0
                STAT[b, _S_DKIND] = 1
                STAT[b, _S_DIDX] = bad
                STAT[b, _S_DSTEP] = k
                STAT[b, _S_LAST] = max(k - 1, 0)
                STATF[b, _F_DT] = t
                STATF[b, _F_DV] = tau[bad]
                stopped += 1
                continue
            if not dropped[k]:
                for j in range(n):
                    v = tau[j]
                    if has_limit:
                        v = min(max(v, -LIMIT[b, j]), LIMIT[b, j])
                    TAUM[b, j] = v
        if record:
            for j in range(n):
                REC[b, _R_TAU, k, j] = TAUM[b, j]
                REC[b, _R_TD, k, j] = td[j]
                if not stop_here:
                    REC[b, _R_S, k, j] = S[j]
                    REC[b, _R_K1, k, j] = k1d[j]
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
# Every buffer lives in one float64 and one int64 workspace; a kernel call from Python passes
# (wf, wi, off, ...) only, since numba's dispatch costs grow with the number of arguments.
F_NAMES = ("HDR", "T", "REF", "ENV", "X", "XN", "XI", "F", "KS", "LU", "PP", "TAUM", "TD",
           "ACCA", "DFR", "PREV", "PIN", "CP", "CSC", "CST", "QH", "TH", "TTHR", "ALF", "DIST",
           "DTAB", "LIMIT", "NOISE", "REC", "ACC", "STATF", "TA", "TC", "TM", "OUT", "SCR")
I_NAMES = ("IHDR", "ACTIVE", "PIV", "PTRS", "STRD", "LS", "NIDX", "DELAYED", "DROPPED",
           "STAT", "LAB", "NEWEVAL", "ACCSEL", "NAT", "NFN")
(_HDR, _T, _REF, _ENV, _X, _XN, _XI, _F, _KS, _LU, _PP, _TAUM, _TD, _ACCA, _DFR, _PREV, _PIN,
 _CP, _CSC, _CST, _QH, _TH, _TTHR, _ALF, _DIST, _DTAB, _LIMIT, _NOISE, _REC, _ACC, _STATF,
 _TA, _TC, _TM, _OUT, _SCR) = range(len(F_NAMES))
_NF = len(F_NAMES)
(_IHDR, _ACTIVE, _PIV, _PTRS, _STRD, _LS, _NIDX, _DELAYED, _DROPPED, _STAT, _LAB,
 _NEWEVAL, _ACCSEL, _NAT, _NFN) = range(_NF, _NF + len(I_NAMES))
# Columns of NAT (per element, for the native calls): C++ model, C++ data, addresses of the
# inputs q, v, tau (PIN rows), of the derivatives' output (OUT row) and of q̈ in it.
(_N_MODEL, _N_DATA, _N_Q, _N_V, _N_TAU, _N_OUT, _N_DDQ) = range(7)
# float header: dt, h, gamma, threshold, divergence limit
# int header:
(_H_B, _H_N, _H_NS, _H_S, _H_LMAX, _H_ND, _H_BN, _H_NN, _H_BR, _H_NR, _H_CODE, _H_USEENV,
 _H_USEDTAB, _H_HASLIM, _H_RECORD, _H_ACCPTR, _H_K, _H_SUB) = range(18)
_NIHDR = 24


def _f_shapes(B, n, N, s, Lmax, Nd, Bn, Nn, Br, Nr):
    m = 4 * n
    return {
        "HDR": (16,), "T": (N,), "REF": (N, 3, n), "ENV": (N, 4, n), "X": (B, m),
        "XN": (B, m), "XI": (B, m), "F": (B, m), "KS": (B, s, m), "LU": (B, m, m),
        "PP": (B, _NPP, n), "TAUM": (B, n), "TD": (B, n), "ACCA": (B, n), "DFR": (B, n),
        "PREV": (B, 2, n), "PIN": (3, B, n), "CP": (B, 12, n), "CSC": (B, 8), "CST": (B, 3, n),
        "QH": (B, Lmax + 1, n), "TH": (B, Lmax, n), "TTHR": (B,), "ALF": (B,),
        "DIST": (B, 4, n), "DTAB": (Nd, n), "LIMIT": (B, n), "NOISE": (Bn, Nn, n),
        "REC": (Br, _NREC, Nr, n), "ACC": (B, _NACC, n), "STATF": (B, _NSTATF),
        "TA": (s, s), "TC": (s, s), "TM": (s,), "OUT": (B, n + 3 * n * n),
        "SCR": (9, n),  # scratch rows of the controller kernel (no allocation per sample)
    }


def _i_shapes(B, n, N, s):
    return {"IHDR": (_NIHDR,), "ACTIVE": (B,), "PIV": (B, 4 * n), "PTRS": (B, 4),
            "STRD": (B, 2), "LS": (B,), "NIDX": (B,), "DELAYED": (N,), "DROPPED": (N,),
            "STAT": (B, _NSTAT), "LAB": (B, n), "NEWEVAL": (s,), "ACCSEL": (B,),
            "NAT": (B, 7), "NFN": (2,)}


# The views are made from raw addresses (nb.carray), not by slicing the workspace: such arrays
# carry no reference count, so passing them between kernels costs no atomic inc/decrements
# (measured: about a third of a stage kernel's time). The Engine keeps the workspace alive.
@intrinsic
def _ptr_at(typingctx, w, k):  # noqa: ARG001 - numba intrinsic signature
    """Pointer to element k of the 1-D array w (typed by w's dtype)."""
    ptr_t = types.CPointer(w.dtype)
    sig = ptr_t(w, types.int64)

    def codegen(context, builder, signature, args):
        ary = context.make_array(signature.args[0])(context, builder, args[0])
        return builder.gep(ary.data, [args[1]])

    return sig, codegen


@nb.njit(cache=True, inline="always")
def _v1(w, off, i, d0):
    return nb.carray(_ptr_at(w, off[i]), (d0,))


@nb.njit(cache=True, inline="always")
def _v2(w, off, i, d0, d1):
    return nb.carray(_ptr_at(w, off[i]), (d0, d1))


@nb.njit(cache=True, inline="always")
def _v3(w, off, i, d0, d1, d2):
    return nb.carray(_ptr_at(w, off[i]), (d0, d1, d2))


@nb.njit(cache=True, inline="always")
def _v4(w, off, i, d0, d1, d2, d3):
    return nb.carray(_ptr_at(w, off[i]), (d0, d1, d2, d3))


@nb.njit(cache=True)
def _k_stage0(wf, wi, off):
    ih = _v1(wi, off, _IHDR, _NIHDR)
    B, n, s = ih[_H_B], ih[_H_N], ih[_H_S]
    m = 4 * n
    hdr = _v1(wf, off, _HDR, 16)
    _stage0(_v1(wi, off, _ACTIVE, B), _v2(wf, off, _X, B, m), _v2(wf, off, _XN, B, m),
            _v2(wf, off, _XI, B, m), _v3(wf, off, _KS, B, s, m), _v2(wf, off, _F, B, m),
            _v3(wf, off, _LU, B, m, m), _v2(wi, off, _PIV, B, m),
            _v3(wf, off, _PP, B, _NPP, n), _v2(wf, off, _TAUM, B, n), _v2(wf, off, _TD, B, n),
            _v3(wf, off, _PIN, 3, B, n), _v2(wi, off, _PTRS, B, 4), _v2(wi, off, _STRD, B, 2),
            _v2(wf, off, _DFR, B, n), _v2(wf, off, _TA, s, s), _v1(wf, off, _TM, s),
            hdr[2], hdr[1], n)


@nb.njit(cache=True)
def _k_stage(wf, wi, off, i, last):
    ih = _v1(wi, off, _IHDR, _NIHDR)
    B, n, s = ih[_H_B], ih[_H_N], ih[_H_S]
    m = 4 * n
    hdr = _v1(wf, off, _HDR, 16)
    ne = _v1(wi, off, _NEWEVAL, s)
    new_eval = ne[i] != 0
    next_eval = (ne[i + 1] != 0) if i + 1 < s else False
    _stage(i, new_eval, next_eval, last, _v1(wi, off, _ACTIVE, B), _v2(wf, off, _X, B, m),
           _v2(wf, off, _XN, B, m), _v2(wf, off, _XI, B, m), _v3(wf, off, _KS, B, s, m),
           _v2(wf, off, _F, B, m), _v3(wf, off, _LU, B, m, m), _v2(wi, off, _PIV, B, m),
           _v3(wf, off, _PP, B, _NPP, n), _v2(wf, off, _TAUM, B, n), _v2(wf, off, _TD, B, n),
           _v3(wf, off, _PIN, 3, B, n), _v2(wi, off, _PTRS, B, 4), _v2(wf, off, _ACCA, B, n),
           _v1(wi, off, _ACCSEL, B), _v2(wf, off, _TA, s, s), _v2(wf, off, _TC, s, s),
           _v1(wf, off, _TM, s), hdr[1], n)


@nb.njit(cache=True)
def _k_substep_inputs(wf, wi, off):
    ih = _v1(wi, off, _IHDR, _NIHDR)
    B, n = ih[_H_B], ih[_H_N]
    _substep_inputs(_v1(wi, off, _ACTIVE, B), _v2(wf, off, _X, B, 4 * n),
                    _v3(wf, off, _PP, B, _NPP, n), _v2(wf, off, _TAUM, B, n),
                    _v2(wf, off, _TD, B, n), _v3(wf, off, _PIN, 3, B, n), n)


@nb.njit(cache=True)
def _k_control(wf, wi, off, k):
    ih = _v1(wi, off, _IHDR, _NIHDR)
    B, n, N = ih[_H_B], ih[_H_N], ih[_H_NS]
    hdr = _v1(wf, off, _HDR, 16)
    Lmax = ih[_H_LMAX]
    return _control(
        k, ih[_H_K], _v1(wi, off, _ACTIVE, B), _v2(wf, off, _X, B, 4 * n), _v1(wf, off, _T, N),
        _v3(wf, off, _REF, N, 3, n), _v3(wf, off, _ENV, N, 4, n), ih[_H_CODE],
        ih[_H_USEENV] != 0, _v3(wf, off, _CP, B, 12, n), _v2(wf, off, _CSC, B, 8),
        _v3(wf, off, _CST, B, 3, n), _v3(wf, off, _QH, B, Lmax + 1, n),
        _v3(wf, off, _TH, B, Lmax, n), _v1(wi, off, _LS, B), _v1(wf, off, _TTHR, B),
        _v1(wf, off, _ALF, B), hdr[0], _v3(wf, off, _DIST, B, 4, n),
        _v2(wf, off, _DTAB, ih[_H_ND], n), ih[_H_USEDTAB] != 0,
        _v3(wf, off, _NOISE, ih[_H_BN], ih[_H_NN], n), _v1(wi, off, _NIDX, B),
        _v1(wi, off, _DELAYED, N), _v1(wi, off, _DROPPED, N), _v2(wf, off, _LIMIT, B, n),
        ih[_H_HASLIM] != 0, _v2(wf, off, _TAUM, B, n), _v2(wf, off, _TD, B, n),
        _v3(wf, off, _PREV, B, 2, n), _v3(wf, off, _PP, B, _NPP, n),
        _v3(wf, off, _PIN, 3, B, n), _v4(wf, off, _REC, ih[_H_BR], _NREC, ih[_H_NR], n),
        ih[_H_RECORD] != 0, _v3(wf, off, _ACC, B, _NACC, n), _v2(wi, off, _LAB, B, n),
        hdr[3], _v2(wi, off, _STAT, B, _NSTAT), _v2(wf, off, _STATF, B, _NSTATF), hdr[4],
        _v2(wf, off, _SCR, 9, n))


@nb.njit(cache=True)
def _k_after(wf, wi, off, k):
    ih = _v1(wi, off, _IHDR, _NIHDR)
    B, n, N = ih[_H_B], ih[_H_N], ih[_H_NS]
    hdr = _v1(wf, off, _HDR, 16)
    T = _v1(wf, off, _T, N)
    return _after_step(_v1(wi, off, _ACTIVE, B), _v2(wf, off, _X, B, 4 * n),
                       _v3(wf, off, _PP, B, _NPP, n), _v2(wf, off, _TAUM, B, n),
                       _v2(wf, off, _TD, B, n), _v3(wf, off, _PIN, 3, B, n),
                       _v2(wi, off, _STAT, B, _NSTAT), _v2(wf, off, _STATF, B, _NSTATF),
                       T[k] + hdr[0], k, hdr[4], n)


@nb.njit(cache=True)
def _k_final(wf, wi, off, i, k, control_next):
    """Last stage of the step from sample k, the divergence check, and (``control_next``)
    sample k+1 of the controller: one kernel call."""
    _k_stage(wf, wi, off, i, True)
    stopped = _k_after(wf, wi, off, k)
    if control_next:
        stopped += _k_control(wf, wi, off, k + 1)
    return stopped


@nb.njit(cache=True)
def _k_run(wf, wi, off, k0, k1, fuse_last):
    """Steps k0 .. k1-1 of every active element in one call, Pinocchio called through the
    native shim (``cdm_arm.native``): per step and element one ``computeABADerivatives`` and
    one ``aba`` per further stage evaluation, between the same kernels as
    :meth:`Engine.run`'s Python loop (the workspace views are made once per call, not per
    kernel). The controller of sample k1 runs when ``fuse_last``. Returns the first step not
    taken (k1, or earlier once no element is active)."""
    ih = _v1(wi, off, _IHDR, _NIHDR)
    B, n, N, s, substeps = ih[_H_B], ih[_H_N], ih[_H_NS], ih[_H_S], ih[_H_SUB]
    m = 4 * n
    Lmax = ih[_H_LMAX]
    hdr = _v1(wf, off, _HDR, 16)
    dt, h, gamma, thr, limit = hdr[0], hdr[1], hdr[2], hdr[3], hdr[4]
    active = _v1(wi, off, _ACTIVE, B)
    nat = _v2(wi, off, _NAT, B, 7)
    fn = _v1(wi, off, _NFN, 2)
    ne = _v1(wi, off, _NEWEVAL, s)
    X, XN, XI = _v2(wf, off, _X, B, m), _v2(wf, off, _XN, B, m), _v2(wf, off, _XI, B, m)
    KS, F = _v3(wf, off, _KS, B, s, m), _v2(wf, off, _F, B, m)
    LU, PIV = _v3(wf, off, _LU, B, m, m), _v2(wi, off, _PIV, B, m)
    PP, TAUM, TD = _v3(wf, off, _PP, B, _NPP, n), _v2(wf, off, _TAUM, B, n), _v2(wf, off, _TD,
                                                                                  B, n)
    PIN, PTRS = _v3(wf, off, _PIN, 3, B, n), _v2(wi, off, _PTRS, B, 4)
    STRD, DFR = _v2(wi, off, _STRD, B, 2), _v2(wf, off, _DFR, B, n)
    ACCA, ACCSEL = _v2(wf, off, _ACCA, B, n), _v1(wi, off, _ACCSEL, B)
    TA, TC, TM = _v2(wf, off, _TA, s, s), _v2(wf, off, _TC, s, s), _v1(wf, off, _TM, s)
    T = _v1(wf, off, _T, N)
    STAT, STATF = _v2(wi, off, _STAT, B, _NSTAT), _v2(wf, off, _STATF, B, _NSTATF)
    REF, ENV = _v3(wf, off, _REF, N, 3, n), _v3(wf, off, _ENV, N, 4, n)
    CP, CSC, CST = _v3(wf, off, _CP, B, 12, n), _v2(wf, off, _CSC, B, 8), _v3(wf, off, _CST,
                                                                               B, 3, n)
    QH, TH = _v3(wf, off, _QH, B, Lmax + 1, n), _v3(wf, off, _TH, B, Lmax, n)
    LS, TTHR, ALF = _v1(wi, off, _LS, B), _v1(wf, off, _TTHR, B), _v1(wf, off, _ALF, B)
    DIST, DTAB = _v3(wf, off, _DIST, B, 4, n), _v2(wf, off, _DTAB, ih[_H_ND], n)
    NOISE, NIDX = _v3(wf, off, _NOISE, ih[_H_BN], ih[_H_NN], n), _v1(wi, off, _NIDX, B)
    DELAYED, DROPPED = _v1(wi, off, _DELAYED, N), _v1(wi, off, _DROPPED, N)
    LIMIT, PREV = _v2(wf, off, _LIMIT, B, n), _v3(wf, off, _PREV, B, 2, n)
    REC = _v4(wf, off, _REC, ih[_H_BR], _NREC, ih[_H_NR], n)
    ACC, LAB = _v3(wf, off, _ACC, B, _NACC, n), _v2(wi, off, _LAB, B, n)
    SCR = _v2(wf, off, _SCR, 9, n)
    code, uses_env, use_dtab = ih[_H_CODE], ih[_H_USEENV] != 0, ih[_H_USEDTAB] != 0
    has_limit, record, K = ih[_H_HASLIM] != 0, ih[_H_RECORD] != 0, ih[_H_K]
    for k in range(k0, k1):
        for sub in range(substeps):
            if sub > 0:
                _substep_inputs(active, X, PP, TAUM, TD, PIN, n)
            for b in range(B):
                if active[b] != 0:
                    _c_call6(fn[1], nat[b, _N_MODEL], nat[b, _N_DATA], nat[b, _N_Q],
                             nat[b, _N_V], nat[b, _N_TAU], nat[b, _N_OUT])
            _stage0(active, X, XN, XI, KS, F, LU, PIV, PP, TAUM, TD, PIN, PTRS, STRD, DFR, TA,
                    TM, gamma, h, n)
            for i in range(1, s):
                new_eval = ne[i] != 0
                if new_eval:
                    for b in range(B):
                        if active[b] != 0:
                            _c_call6(fn[0], nat[b, _N_MODEL], nat[b, _N_DATA], nat[b, _N_Q],
                                     nat[b, _N_V], nat[b, _N_TAU], nat[b, _N_DDQ])
                last = i == s - 1
                if last and sub == substeps - 1:
                    break  # the step's last stage: below, with the divergence check
                next_eval = (ne[i + 1] != 0) if i + 1 < s else False
                _stage(i, new_eval, next_eval, last, active, X, XN, XI, KS, F, LU, PIV, PP,
                       TAUM, TD, PIN, PTRS, ACCA, ACCSEL, TA, TC, TM, h, n)
        # As _k_final: last stage, divergence check, then the controller of sample k+1.
        _stage(s - 1, ne[s - 1] != 0, False, True, active, X, XN, XI, KS, F, LU, PIV, PP,
               TAUM, TD, PIN, PTRS, ACCA, ACCSEL, TA, TC, TM, h, n)
        stopped = _after_step(active, X, PP, TAUM, TD, PIN, STAT, STATF, T[k] + dt, k, limit,
                              n)
        if k < k1 - 1 or fuse_last:
            stopped += _control(k + 1, K, active, X, T, REF, ENV, code, uses_env, CP, CSC, CST,
                                QH, TH, LS, TTHR, ALF, dt, DIST, DTAB, use_dtab, NOISE, NIDX,
                                DELAYED, DROPPED, LIMIT, has_limit, TAUM, TD, PREV, PP, PIN,
                                REC, record, ACC, LAB, thr, STAT, STATF, limit, SCR)
        if stopped > 0:
            alive = False
            for b in range(B):
                if active[b] != 0:
                    alive = True
                    break
            if not alive:
                return k + 1
    return k1


# ---------------------------------------------------------------------- sampling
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


def _disturbance_params(disturbance: Disturbance | Callable | None, n: int
                        ) -> np.ndarray | None:
    """(4, n) amplitude, omega, phase, offset of a cosine (or none) disturbance; None if the
    disturbance must be sampled by calling it."""
    if disturbance is None or type(disturbance) is NoDisturbance:
        return np.zeros((4, n))
    if type(disturbance) is CosineDisturbance:
        return np.stack([disturbance.amplitude, disturbance.omega, disturbance.phase,
                         disturbance.offset])
    return None


def controller_params(ctrl: Controller) -> tuple[int, np.ndarray, np.ndarray, dict[str, Any]]:
    """(code, per-joint params (12, n), scalar params (8,), TDE settings) of a controller."""
    n = ctrl.n
    cp = np.zeros((12, n))
    csc = np.zeros(8)
    if type(ctrl) is AstMftsm:
        code = 0
        cp[0], cp[1], cp[2], cp[3] = ctrl.M_bar, ctrl.k3, ctrl.varpi, ctrl._alpha
        csc[:6] = [ctrl.k1_rate, ctrl.epsilon, ctrl.eta_q, ctrl.mu, ctrl.k1_init,
                   float(ctrl.decoupled)]
    elif type(ctrl) is Nftsm:
        code = 1
        g = ctrl.gains
        cp[0], cp[1], cp[2], cp[3] = ctrl.M_bar, ctrl.k1, ctrl.k2, ctrl.alpha
        cp[4], cp[5], cp[6] = ctrl.Delta, ctrl.r1, ctrl.r2
        for name in ("theta", "omega", "mu", "eta", "rho1_min", "rho1_max", "rho1_init"):
            if np.ndim(getattr(g, name)) != 0:
                raise ScenarioError("the fast engine takes scalar NFTSM gains", key=name,
                                    value=getattr(g, name))
        csc[:8] = [g.theta, g.omega, g.mu, g.eta, g.rho1_min, g.rho1_max, g.rho1_init,
                   4 * g.theta**2]
    elif type(ctrl) is Tdc:
        code = 2
        cp[0], cp[1], cp[2] = ctrl.M_bar, ctrl.Kp, ctrl.Kd
    else:
        raise ScenarioError(f"the fast engine has no compiled law for {type(ctrl).__name__}",
                            key="controller", value=getattr(ctrl, "name", None))
    tde = ctrl.tde
    return code, cp, csc, {"L": tde.delay_steps, "startup": tde.startup,
                           "alpha_f": tde._alpha}


# ---------------------------------------------------------------------- the engine
@dataclass
class Element:
    """One run of a batch: its arm (plant), controller, disturbance, noise and q0."""

    arm: Arm
    controller: Controller
    disturbance: Any = None
    noise_std: Any = 0.0
    seed: int | None = None
    torque_limit: Any = None


class Engine:
    """B closed loops stepped in lockstep on a leading batch axis.

    Every element shares the reference, envelope, timing, controller *kind* and number of
    joints; each has its own arm (masses, transmission), gains, TDE delay, disturbance,
    noise and torque limit.

    Args:
        elements: The runs.
        reference, envelope, duration, dt, q0: As for :func:`simulate`.
        record: Keep the full trajectories (else only the running metrics).
        parallel: Stage ABAs by ``pinocchio.abaInParallel`` on a ModelPool (batch); False:
            ``pinocchio.aba`` per element (the single-run path, as FlexiblePlant).
        threads: Threads of ``abaInParallel``.
        method, substeps: Plant tableau and sub-steps (FlexiblePlant's).
        threshold: Convergence threshold of the running metrics [rad].
        dtab: Sampled disturbance (N, n) used by every element instead of cosines.
        delayed, dropped: Sample-fault indices (shared).
    """

    def __init__(self, elements: list[Element], reference: Quintic, envelope: Envelope,
                 duration: float, dt: float, q0: np.ndarray, record: bool = False,
                 parallel: bool = True, threads: int = 1, method: str = "rodas4",
                 substeps: int = 1, threshold: float = 1e-3, dtab: np.ndarray | None = None,
                 delayed: tuple[int, ...] = (), dropped: tuple[int, ...] = (),
                 native: bool | None = None) -> None:
        self.elements = elements
        B = self.B = len(elements)
        arm0 = elements[0].arm
        n = self.n = arm0.n_joints
        names = {type(e.controller) for e in elements}
        if len(names) != 1:
            raise ScenarioError("a batch runs one controller kind", key="controller")
        self.controller_name = elements[0].controller.label
        self.uses_envelope = elements[0].controller.uses_envelope
        self.duration, self.dt = float(duration), float(dt)
        K = self.K = int(round(duration / dt))
        N = self.N = K + 1
        self.threshold = float(threshold)
        self.record = record
        self.parallel = parallel and B > 1
        self.threads = threads
        self.plants = [FlexiblePlant(e.arm, method, substeps) for e in elements]
        self._native_models: dict[int, tuple[Any, Any]] = {}
        self.native = None if native is False else self._native_library()
        if native and self.native is None:
            raise RuntimeError(f"native Pinocchio calls requested but unavailable: "
                               f"{_native.status()}")
        tab: RosenbrockTableau = self.plants[0].tableau
        self.tab = tab
        self.new_eval = [tab.new_evaluation(i) for i in range(tab.stages)]
        self.substeps = substeps
        self.h = dt / substeps
        s = tab.stages
        ctrl_info = [controller_params(e.controller) for e in elements]
        Ls = [c[3]["L"] for c in ctrl_info]
        self.code = ctrl_info[0][0]
        Lmax = max(Ls)
        # Noise, drawn exactly as simulate does (rng.normal(size=(N, n)) * std).
        noise_rows = []
        nidx = np.full(B, -1, dtype=np.int64)
        for b, e in enumerate(elements):
            std = np.broadcast_to(np.asarray(e.noise_std, dtype=float), (n,))
            if np.any(std > 0):
                nidx[b] = len(noise_rows)
                noise_rows.append(np.random.default_rng(e.seed).normal(size=(N, n)) * std)
        Bn, Nn = (len(noise_rows), N) if noise_rows else (1, 1)
        Nd = N if dtab is not None else 1
        Br, Nr = (B, N) if record else (1, 1)
        fsh = _f_shapes(B, n, N, s, Lmax, Nd, Bn, Nn, Br, Nr)
        ish = _i_shapes(B, n, N, s)
        offs, tot = [], 0
        for name in F_NAMES:
            offs.append(tot)
            tot += int(np.prod(fsh[name]))
        self.wf = np.zeros(tot)
        itot = 0
        for name in I_NAMES:
            offs.append(itot)
            itot += int(np.prod(ish[name]))
        self.wi = np.zeros(itot, dtype=np.int64)
        self.off = np.array(offs, dtype=np.int64)
        for i, name in enumerate(F_NAMES):
            size = int(np.prod(fsh[name]))
            setattr(self, name, self.wf[offs[i]:offs[i] + size].reshape(fsh[name]))
        for i, name in enumerate(I_NAMES):
            size = int(np.prod(ish[name]))
            o = offs[len(F_NAMES) + i]
            setattr(self, name, self.wi[o:o + size].reshape(ish[name]))
        self.HDR[:5] = [dt, self.h, tab.gamma, self.threshold, DIVERGENCE_LIMIT]
        ih = self.IHDR
        ih[_H_B], ih[_H_N], ih[_H_NS], ih[_H_S], ih[_H_LMAX] = B, n, N, s, Lmax
        ih[_H_ND], ih[_H_BN], ih[_H_NN], ih[_H_BR], ih[_H_NR] = Nd, Bn, Nn, Br, Nr
        ih[_H_CODE], ih[_H_USEENV] = self.code, int(self.uses_envelope)
        ih[_H_USEDTAB] = int(dtab is not None)
        self.has_limit = any(e.torque_limit is not None for e in elements)
        ih[_H_HASLIM], ih[_H_RECORD] = int(self.has_limit), int(record)
        ih[_H_K] = K
        ih[_H_SUB] = substeps
        if self.native is not None:
            self.NFN[:] = [self.native.aba_address, self.native.derivatives_address]
        self.T[:] = np.arange(N) * dt
        self.REF[:] = sample_reference(reference, self.T)
        self.ENV[:] = sample_envelope(envelope, self.T)
        self.TA[:], self.TC[:], self.TM[:] = tab.a, tab.c, tab.m
        self.NEWEVAL[:] = self.new_eval
        self.LS[:] = Ls
        self.NIDX[:] = nidx
        if noise_rows:
            self.NOISE[:] = np.stack(noise_rows)
        if dtab is not None:
            self.DTAB[:] = dtab
        self.LIMIT[:] = np.inf
        self.use_dtab = dtab is not None
        for i in delayed:
            if i < N:
                self.DELAYED[i] = 1
        for i in dropped:
            if i < N:
                self.DROPPED[i] = 1
        self.models = [p._model for p in self.plants]
        self.datas = [p._data for p in self.plants]
        for b, (e, p) in enumerate(zip(elements, self.plants, strict=True)):
            self._set_plant(b, p)
            code, cp, csc, tde = ctrl_info[b]
            self.CP[b], self.CSC[b] = cp, csc
            self.TTHR[b] = tde["startup"] + 1e-12 * dt
            self.ALF[b] = tde["alpha_f"]
            dp = _disturbance_params(e.disturbance, n)
            if dp is None and dtab is None:
                raise ScenarioError("a batch element needs a cosine or no disturbance",
                                    key="disturbance")
            if dp is not None:
                self.DIST[b] = dp
            if e.torque_limit is not None:
                self.LIMIT[b] = np.broadcast_to(np.asarray(e.torque_limit, dtype=float), (n,))
        self.q0 = np.asarray(q0, dtype=float)
        # Groups of consecutive elements sharing one Pinocchio model: their stage ABAs go to
        # one abaInParallel call (a ModelPool holds one model per *thread*, so a group is
        # one model); singletons call pinocchio.aba (read through Data.ddq).
        self.groups: list[tuple[int, int, Any]] = []
        self.singles: list[int] = list(range(B))
        if self.parallel and self.native is None:
            self.singles = []
            b = 0
            while b < B:
                g1 = b + 1
                while g1 < B and self.models[g1] is self.models[b]:
                    g1 += 1
                if g1 - b > 1:
                    pool = pin.ModelPool(self.models[b], max(1, threads))
                    self.groups.append((b, g1, pool))
                    self.ACCSEL[b:g1] = 1
                else:
                    self.singles.append(b)
                b = g1
        self.reset()

    def _set_plant(self, b: int, plant: FlexiblePlant) -> None:
        self.plants[b] = plant
        self.models[b] = plant._model
        self.datas[b] = plant._data
        self.PP[b] = np.stack([plant._J, plant._dm, plant._ds, plant._ks, plant._Fv,
                               plant._Fc, plant._vs])
        if self.native is not None:
            self._set_native(b, plant)
            return
        d = plant._data
        arrs = [d.ddq_dq, d.ddq_dv, d.Minv, d.ddq]
        for i, a in enumerate(arrs):
            self.PTRS[b, i] = a.ctypes.data
        ref = arrs[0]
        self.STRD[b] = [ref.strides[0] // 8, ref.strides[1] // 8]
        for a in arrs[1:3]:
            if a.strides != ref.strides:
                raise RuntimeError("unexpected layout of Pinocchio's derivative matrices")
        self._keep = getattr(self, "_keep", {})
        self._keep[b] = arrs  # keep the views (and so the Data buffers) referenced

    def _native_library(self) -> Any:
        """The native shim if it loads and takes every plant's model, else None (the engine
        then calls Pinocchio from Python)."""
        lib = _native.load()
        if lib is None:
            return None
        try:
            for p in self.plants:
                self._native_model(lib, p)
        except _native.NativeUnavailable as exc:
            self._native_models.clear()
            warnings.warn(f"fast engine: Pinocchio called from Python ({exc})", stacklevel=3)
            return None
        return lib

    def _native_model(self, lib: Any, plant: FlexiblePlant) -> Any:
        """The C++ copy of the plant's link model, one per distinct model (kept with it)."""
        key = id(plant._model)
        if key not in self._native_models:
            self._native_models[key] = (plant._model, lib.model(plant._model))
        return self._native_models[key][1]

    def _set_native(self, b: int, plant: FlexiblePlant) -> None:
        """Element b calls the C++ copy of its plant's model (one per distinct model, one
        Data per element); Pinocchio's outputs land in OUT[b] = [q̈, ∂q̈/∂q, ∂q̈/∂q̇, M⁻¹]."""
        nmodel = self._native_model(self.native, plant)
        n, B = self.n, self.B
        base, ptr = self.wf.ctypes.data, lambda i: base + 8 * int(i)
        out = self.off[_OUT] + b * (n + 3 * n * n)
        self.PTRS[b] = [ptr(out + n), ptr(out + n + n * n), ptr(out + n + 2 * n * n), ptr(out)]
        self.STRD[b] = [n, 1]
        pin_rows = [self.off[_PIN] + (r * B + b) * n for r in range(3)]
        self.NAT[b] = [nmodel.handle, nmodel.new_data(), *map(ptr, pin_rows), ptr(out),
                       ptr(out)]

    def reset(self) -> None:
        n = self.n
        self.ACTIVE[:] = 1
        self.STAT[:] = 0
        self.STAT[:, _S_ACTIVE] = 1
        self.STAT[:, _S_VK] = -1
        self.STAT[:, _S_VJ] = -1
        self.STAT[:, _S_DSTEP] = -1
        self.STATF[:] = 0.0
        self.ACC[:] = 0.0
        self.ACC[:, _A_MARG] = np.inf
        self.LAB[:] = -1
        self.REC[:] = 0.0
        del n
        self.CST[:] = 0.0
        for b, (e, p) in enumerate(zip(self.elements, self.plants, strict=True)):
            st = p.equilibrium_state(self.q0)
            self.X[b] = st.x
            hold = p.holding_torque(self.q0)
            self.TAUM[b] = hold
            self.PREV[b, 0], self.PREV[b, 1] = st.q, st.dq
            L = int(self.LS[b])
            self.QH[b] = self.q0
            self.TH[b] = hold
            if self.code == 0:
                self.CST[b, 1] = e.controller.k1_init
            elif self.code == 1:
                self.CST[b, 1] = float(e.controller.gains.rho1_init)
            del L

    # ------------------------------------------------------------------ the loop
    def run(self, progress: Any = None, switches: list[tuple[float, list[FlexiblePlant]]]
            | None = None) -> float:
        """Run every element to its end; returns the wall time of the loop [s].

        Per sample: ``computeABADerivatives`` per element, then stage kernels with one
        ``aba`` (per element, or ``abaInParallel`` on the pool) before each stage that needs
        a new evaluation; the last stage's kernel also checks divergence and runs the
        controller of the next sample."""
        if self.native is not None:
            return self._run_native(progress, switches)
        K, T, dt = self.K, self.T, self.dt
        wf, wi, off = self.wf, self.wi, self.off
        active = self.ACTIVE
        stages, substeps = self.tab.stages, self.substeps
        new_eval = self.new_eval
        cad, aba = pin.computeABADerivatives, pin.aba
        models, datas = self.models, self.datas
        PQ, PV, PT = self.PIN[0], self.PIN[1], self.PIN[2]
        pq, pv, pt = list(PQ), list(PV), list(PT)
        threads = self.threads
        ACCA = self.ACCA
        groups = [(pool, PQ[g0:g1].T, PV[g0:g1].T, PT[g0:g1].T, ACCA[g0:g1].T)
                  for g0, g1, pool in self.groups]
        singles_all = set(self.singles)
        abap = pin.abaInParallel
        k_stage0, k_stage, k_final, k_control = _k_stage0, _k_stage, _k_final, _k_control
        k_sub = _k_substep_inputs
        switches = list(switches or [])
        last_stage = stages - 1
        wall0 = time.perf_counter()
        stopped = k_control(wf, wi, off, 0)
        idx = [b for b in range(self.B) if active[b]]
        sidx = [b for b in idx if b in singles_all]
        for k in range(K):
            if not idx:
                break
            for sub in range(substeps):
                if sub > 0:
                    k_sub(wf, wi, off)
                for b in idx:
                    cad(models[b], datas[b], pq[b], pv[b], pt[b])
                k_stage0(wf, wi, off)
                for i in range(1, stages):
                    if new_eval[i]:
                        for pool, gq, gv, gt, ga in groups:
                            abap(threads, pool, gq, gv, gt, ga)
                        for b in sidx:
                            aba(models[b], datas[b], pq[b], pv[b], pt[b])
                    if i < last_stage:
                        k_stage(wf, wi, off, i, False)
                    elif sub < substeps - 1:
                        k_stage(wf, wi, off, i, True)
            fuse = not switches
            stopped = k_final(wf, wi, off, last_stage, k, fuse)
            if not fuse:
                while switches and T[k + 1] >= switches[0][0] - 1e-12 * dt:
                    for b, plant in enumerate(switches.pop(0)[1]):
                        self._set_plant(b, plant)
                stopped += k_control(wf, wi, off, k + 1)
            if stopped:
                idx = [b for b in range(self.B) if active[b]]
                sidx = [b for b in idx if b in singles_all]
            if progress is not None and k % 200 == 0:
                progress(min(200, K - k))
        return time.perf_counter() - wall0

    def _run_native(self, progress: Any, switches: list[tuple[float, list[FlexiblePlant]]]
                    | None, chunk: int = 1000) -> float:
        """:meth:`run` with the whole time loop compiled (:func:`_k_run`), in chunks of
        ``chunk`` steps for the progress bar; a chunk ends at each scheduled plant switch."""
        K, T, dt = self.K, self.T, self.dt
        wf, wi, off = self.wf, self.wi, self.off
        switches = list(switches or [])
        wall0 = time.perf_counter()
        _k_control(wf, wi, off, 0)
        k = 0
        while k < K and self.ACTIVE.any():
            k1 = min(K, k + chunk)
            switch = False
            if switches:
                # The switch applies after the first step whose end time reaches it.
                t_sw = switches[0][0] - 1e-12 * dt
                k_sw = max(k, int(np.searchsorted(T[1:], t_sw, side="left")))
                if k_sw < k1:
                    k1, switch = k_sw + 1, True
            done = int(_k_run(wf, wi, off, k, k1, not switch))
            if switch and done == k1:
                while switches and T[k1] >= switches[0][0] - 1e-12 * dt:
                    for b, plant in enumerate(switches.pop(0)[1]):
                        self._set_plant(b, plant)
                _k_control(wf, wi, off, k1)
            if progress is not None:
                progress(done - k)
            k = done
        return time.perf_counter() - wall0

    # ------------------------------------------------------------------ results
    def violation(self, b: int) -> EnvelopeViolation | None:
        vk = int(self.STAT[b, _S_VK])
        if vk < 0:
            return None
        j = int(self.STAT[b, _S_VJ])
        return EnvelopeViolation(self.elements[b].arm.joint_names[j], float(self.T[vk]),
                                 float(self.STATF[b, _F_VE]), float(self.STATF[b, _F_VB]))

    def divergence(self, b: int) -> SimulationDiverged | None:
        kind = int(self.STAT[b, _S_DKIND])
        if kind == 0:
            return None
        names = self.elements[b].arm.joint_names
        i = int(self.STAT[b, _S_DIDX])
        if kind == 1:
            variable, joint = "tau_m", names[i]
        else:
            variable, joint = ("q", "theta", "dq", "dtheta")[i // self.n], names[i % self.n]
        return SimulationDiverged(variable, joint, float(self.STATF[b, _F_DT]),
                                  float(self.STATF[b, _F_DV]), step=int(self.STAT[b, _S_DSTEP]))

    def last(self, b: int) -> int:
        return int(self.STAT[b, _S_LAST])

    def result(self, b: int, wall: float, meta: dict[str, Any]) -> SimulationResult:
        """The full :class:`SimulationResult` of element b (``record=True``)."""
        if not self.record:
            raise RuntimeError("the engine did not record trajectories")
        sl = slice(0, self.last(b) + 1)
        rec = self.REC[b]
        div = self.divergence(b)
        arrs = {
            "q": rec[_R_Q, sl].copy(), "dq": rec[_R_DQ, sl].copy(),
            "q_ref": self.REF[sl, 0].copy(), "dq_ref": self.REF[sl, 1].copy(),
            "e": rec[_R_E, sl].copy(), "tau_m": rec[_R_TAU, sl].copy(),
            "tau_d": rec[_R_TD, sl].copy(), "env_low": self.ENV[sl, 0].copy(),
            "env_high": self.ENV[sl, 1].copy(), "S": rec[_R_S, sl].copy(),
            "k1": rec[_R_K1, sl].copy(),
        }
        if self.code == 2:
            arrs["k1"][:] = 0.0
        e = self.elements[b]
        return SimulationResult(
            t=self.T[sl].copy(), **arrs, joint_names=e.arm.joint_names,
            controller=self.controller_name, duration=self.duration, dt=self.dt,
            violation=self.violation(b), diverged=None if div is None else str(div),
            wall_time_s=wall, meta=meta,
        )

    def summary(self, b: int) -> dict[str, Any]:
        """The metrics of element b (keys of :meth:`SimulationResult.metrics`, without the
        wall time), from the running accumulators."""
        last = self.last(b)
        samples = last + 1
        acc = self.ACC[b]
        div = self.divergence(b)
        viol = self.violation(b)
        reached_end = div is None and samples == self.K + 1
        t = self.T
        conv = np.full(self.n, np.nan)
        if reached_end:
            for j in range(self.n):
                la = int(self.LAB[b, j])
                if la < 0:
                    conv[j] = t[0]
                elif la < last:
                    conv[j] = t[la + 1]
        span = float(t[last] - t[0])
        var = acc[_A_SDT] / span if span > 0 else np.zeros(self.n)

        def js(v: np.ndarray) -> list[float | None]:
            return [None if not math.isfinite(x) else float(x) for x in v]

        return {
            "controller": self.controller_name,
            "joint_names": list(self.elements[b].arm.joint_names),
            "completed": viol is None and div is None,
            "reached_end": reached_end,
            "simulated_time_s": float(t[last]),
            "samples": samples,
            "convergence_threshold": self.threshold,
            "rms_error": np.sqrt(acc[_A_SE2] / samples).tolist(),
            "max_abs_error": acc[_A_MAXE].tolist(),
            "final_abs_error": acc[_A_FINE].tolist(),
            "convergence_time": js(conv),
            "rms_torque": np.sqrt(acc[_A_ST2] / samples).tolist(),
            "peak_torque": acc[_A_MAXT].tolist(),
            "torque_variation": var.tolist(),
            "envelope_min_margin": js(acc[_A_MARG]),
            "envelope_violation": None if viol is None else viol.as_dict(),
            "diverged": None if div is None else str(div),
        }


# ---------------------------------------------------------------------- single run
def simulate_fast(
    arm: Arm,
    controller: Controller,
    reference: Quintic,
    envelope: Envelope | None = None,
    duration: float = 10.0,
    dt: float = 1e-3,
    disturbance: Disturbance | Callable[[float], np.ndarray] | None = None,
    q0: np.ndarray | None = None,
    plant: FlexiblePlant | None = None,
    progress: bool | None = None,
    meta: dict[str, Any] | None = None,
    faults: Faults | None = None,
) -> SimulationResult:
    """:func:`cdm_arm.simulate.simulate` on the fused engine: same arguments, same checks,
    same :class:`SimulationResult` (to round-off), same exceptions.

    ``plant`` only selects the tableau and sub-steps (``FlexiblePlant(arm, method, substeps)``).
    The controller must be one of the package's (AST-MFTSM, AST-NFTSM, TDC); it is not
    stepped itself (its gains are read), so its own state is left untouched.
    """
    check_run_inputs(arm, controller, duration, dt)
    n = arm.n_joints
    envelope = envelope or Envelope.unconstrained(n)
    faults = faults or Faults()
    q0 = reference(0.0).q.copy() if q0 is None else arm.check_q(q0, "q0")
    check_feasible(arm, reference, envelope, q0, duration, dt)
    _ensure_compiled(arm, dt, announce=progress is None or bool(progress))
    method, substeps = ("rodas4", 1) if plant is None else (plant.tableau.name, plant.substeps)
    K = int(round(duration / dt))
    dtab = None
    if _disturbance_params(disturbance, n) is None:
        t_arr = np.arange(K + 1) * dt
        dtab = np.array([np.asarray(disturbance(float(t)), dtype=float) for t in t_arr])
    el = Element(arm, controller, disturbance, faults.noise_std, faults.seed,
                 faults.torque_limit)
    eng = Engine([el], reference, envelope, duration, dt, q0, record=True, parallel=False,
                 method=method, substeps=substeps, dtab=dtab,
                 delayed=faults.delayed_samples, dropped=faults.dropped_samples)
    switches = [(t_event, [FlexiblePlant(a, method, substeps)])
                for t_event, a in faults.arm_schedule(arm)]
    bar = None
    if progress is None or progress:
        from tqdm import tqdm

        bar = tqdm(total=K, desc=f"{controller.label} on {arm.name} (fast)", unit="step",
                   delay=1.0, leave=False, mininterval=0.5)
    try:
        wall = eng.run(progress=None if bar is None else bar.update, switches=switches)
    finally:
        if bar is not None:
            bar.close()
    info = {"arm": arm.source, "n_joints": n, **(meta or {})}
    if faults.active:
        info["faults"] = faults.describe()
    result = eng.result(0, wall, info)
    div = eng.divergence(0)
    if div is not None:
        div.partial_result = result
        raise div
    return result


_COMPILED = False


def _ensure_compiled(arm: Arm, dt: float, announce: bool) -> None:
    """Compile (or load from numba's cache) every kernel once per process, before a timed run,
    so that no run's wall time and real-time factor include the compilation: a 20-sample run
    on the same arm (the kernels' types do not depend on the arm or the law)."""
    global _COMPILED
    if _COMPILED:
        return
    _COMPILED = True
    import sys

    from .control import make_controller

    if announce:
        print("cdm-arm: loading the fast engine (numba compiles it once, then caches it)",
              file=sys.stderr)
    n = arm.n_joints
    q0 = np.clip(np.zeros(n), arm.lower_limits, arm.upper_limits)
    try:
        simulate_fast(arm, make_controller("tdc", n, dt), Quintic(q0, q0, 0.0, 1.0, n=n),
                      None, 20 * dt, dt, progress=False)
    except (SimulationDiverged, ScenarioError):
        pass  # the warm-up only needs the kernels compiled, not a good run


def warmup() -> None:
    """Compile (or load from the numba cache) every kernel: a 20-sample run per law."""
    from pathlib import Path

    from .arm import load_arm
    from .control import make_controller
    from .envelope import ConstantBound

    urdf = Path(__file__).resolve().parent.parent / "urdf" / "cable_arm_2dof.urdf"
    if not urdf.is_file():
        return
    arm = load_arm(urdf)
    ref = Quintic(0.0, 0.5, 0.0, 1.0, n=2)
    env = Envelope(ConstantBound(0.5, 2), ConstantBound(0.5, 2))
    for name in CONTROLLER_CODES:
        ctrl = make_controller(name, 2, 1e-3)
        simulate_fast(arm, ctrl, ref, env, 0.02, 1e-3, progress=False)
