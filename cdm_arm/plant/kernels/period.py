"""One control period of the plant for every active element, with Pinocchio called through the
native shim: fixed steps (``substeps`` equal Rosenbrock steps) or error-controlled sub-steps
(the rule of :meth:`cdm_arm.plant.flexible.FlexiblePlant.step_info`: each element its own step size,
accepted or rejected on the embedded estimate, until it reaches the end of the period). Used
by the time loop (:func:`cdm_arm.engine.loop._k_run`) and by the compiled plant
(:mod:`cdm_arm.plant.compiled_step`)."""

from __future__ import annotations

import numba as nb

from .interrupt import poll
from .layout import (
    _C_ACC,
    _C_MAX,
    _H_RESUME,
    _J_AGE,
    _N_DATA,
    _N_DDQ,
    _N_MODEL,
    _N_OUT,
    _N_Q,
    _N_TAU,
    _N_V,
)
from .pointers import _c_call6
from .rosenbrock import (
    _any,
    _ec_clip,
    _ec_decide,
    _ec_start,
    _jacobian_aged,
    _stage,
    _stage0,
    _substep_inputs,
)


@nb.njit(cache=True, inline="always")
def _attempt(mask, write_x, X, XN, XI, KS, F, LU, PIV, PP, TAUM, TD, PIN, PTRS, STRD, DFR,
             ACCA, ACCSEL, JAGE, TA, TC, TM, HB, nat, fn, ne, gamma, n):
    """One Rosenbrock step of size HB[b] for every element of ``mask``: its
    ``computeABADerivatives`` when its link derivatives are due (JAGE), else ``aba`` +
    ``computeMinverse`` (q̈ and M⁻¹ at the start), the stages with one ``aba`` before each new
    evaluation; x⁺ in XN (and in X when ``write_x``)."""
    B = X.shape[0]
    s = TM.shape[0]
    for b in range(B):
        if mask[b] != 0:
            if JAGE[b, _J_AGE] == 0:
                _c_call6(fn[1], nat[b, _N_MODEL], nat[b, _N_DATA], nat[b, _N_Q], nat[b, _N_V],
                         nat[b, _N_TAU], nat[b, _N_OUT])
            else:
                _c_call6(fn[2], nat[b, _N_MODEL], nat[b, _N_DATA], nat[b, _N_Q], nat[b, _N_V],
                         nat[b, _N_TAU], nat[b, _N_OUT])
    _stage0(mask, X, XN, XI, KS, F, LU, PIV, PP, TAUM, TD, PIN, PTRS, STRD, DFR, JAGE, TA, TM,
            gamma, HB, n)
    for i in range(1, s):
        new_eval = ne[i] != 0
        if new_eval:
            for b in range(B):
                if mask[b] != 0:
                    _c_call6(fn[0], nat[b, _N_MODEL], nat[b, _N_DATA], nat[b, _N_Q],
                             nat[b, _N_V], nat[b, _N_TAU], nat[b, _N_DDQ])
        next_eval = (ne[i + 1] != 0) if i + 1 < s else False
        _stage(i, new_eval, next_eval, write_x and i == s - 1, mask, X, XN, XI, KS, F, LU,
               PIV, PP, TAUM, TD, PIN, PTRS, ACCA, ACCSEL, TA, TC, TM, HB, n)


@nb.njit(cache=True)
def _period(ec, substeps, active, STEPM, X, XN, XI, KS, F, LU, PIV, PP, TAUM, TD, PIN, PTRS,
            STRD, DFR, ACCA, ACCSEL, JW, JAGE, TA, TC, TM, TMH, HB, DONE, REJL, SUBC, ECP,
            STAT, STATF, nat, fn, ne, gamma, t0, dt, k, limit, n, ih):
    """Advance every active element from t0 to t0 + dt with its inputs held (Pinocchio's
    inputs at X prepared by the caller). Error control (``ec``) may stop elements (the floor,
    or a diverged intermediate state): returns their number. The caller checks the final
    states (:func:`~cdm_arm.plant.kernels.rosenbrock._after_step`).

    ``ih``: the engine's int header; a signal (:func:`~cdm_arm.plant.kernels.interrupt.poll`) stops
    the period between two attempts with ``ih[_H_RESUME]`` recording where (1 + the fixed
    sub-steps taken, or 1 under error control, whose state carries its own progress): the
    next call resumes it there."""
    resume = ih[_H_RESUME]
    ih[_H_RESUME] = 0
    if ec:
        if resume == 0:
            _ec_start(active, STEPM, HB, DONE, REJL, SUBC, JW, dt)
        stopped = 0
        while _any(STEPM):
            if poll(ih):
                ih[_H_RESUME] = 1
                return stopped
            _ec_clip(STEPM, HB, DONE, dt)
            _attempt(STEPM, False, X, XN, XI, KS, F, LU, PIV, PP, TAUM, TD, PIN, PTRS, STRD,
                     DFR, ACCA, ACCSEL, JAGE, TA, TC, TM, HB, nat, fn, ne, gamma, n)
            stopped += _ec_decide(STEPM, active, X, XN, KS, TM, TMH, HB, DONE, REJL, SUBC,
                                  ECP, PP, TAUM, TD, PIN, STAT, STATF, JAGE, JW, t0, dt, k, limit,
                                  n)
        return stopped
    first = resume - 1 if resume > 0 else 0
    for sub in range(first, substeps):
        if poll(ih):
            ih[_H_RESUME] = 1 + sub
            return 0
        if sub > 0:
            _substep_inputs(active, X, PP, TAUM, TD, PIN, n)
        _attempt(active, True, X, XN, XI, KS, F, LU, PIV, PP, TAUM, TD, PIN, PTRS, STRD, DFR,
                 ACCA, ACCSEL, JAGE, TA, TC, TM, HB, nat, fn, ne, gamma, n)
        for b in range(X.shape[0]):
            if active[b] != 0:
                _jacobian_aged(b, True, JAGE)
    for b in range(X.shape[0]):
        if active[b] != 0:
            SUBC[b, _C_ACC] += substeps
            SUBC[b, _C_MAX] = substeps
    return 0
