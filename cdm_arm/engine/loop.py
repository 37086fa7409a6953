"""The fused engine's entry points: kernels called with the packed workspace (wf, wi, off)
only, and :func:`_k_run`, the whole time loop in one call with Pinocchio called through the
native shim. :meth:`cdm_arm.engine.Engine.run` drives them."""

from __future__ import annotations

import numba as nb

from ..plant.kernels.adams import _NMSI, _NMSV, _ms_period
from ..plant.kernels.layout import (
    _ACC,
    _ACCA,
    _ACCSEL,
    _ACTIVE,
    _DELAYED,
    _DFR,
    _DIST,
    _DONE,
    _DROPPED,
    _DTAB,
    _ECP,
    _ENV,
    _F,
    _H_B,
    _H_BN,
    _H_BR,
    _H_EC,
    _H_HASLIM,
    _H_K,
    _H_N,
    _H_ND,
    _H_NN,
    _H_NP,
    _H_NR,
    _H_NS,
    _H_NX,
    _H_RECORD,
    _H_S,
    _H_STOP,
    _H_SUB,
    _H_USEDTAB,
    _H_USEENV,
    _HB,
    _HDR,
    _IHDR,
    _JAGE,
    _JW,
    _KS,
    _LAB,
    _LAWFN,
    _LIMIT,
    _LP,
    _LSZ,
    _LU,
    _LX,
    _MSD,
    _MSG,
    _MSI,
    _MSM,
    _MSP,
    _MSU,
    _MSV,
    _MSW,
    _NACC,
    _NAT,
    _NEWEVAL,
    _NFN,
    _NIDX,
    _NIHDR,
    _NOISE,
    _NPP,
    _NREC,
    _NSCR,
    _NSTAT,
    _NSTATF,
    _PIN,
    _PIV,
    _PP,
    _PREV,
    _PTRS,
    _REC,
    _REF,
    _REJL,
    _SCR,
    _STAT,
    _STATF,
    _STEPM,
    _STRD,
    _SUBC,
    _T,
    _TA,
    _TAUM,
    _TC,
    _TD,
    _TM,
    _TMH,
    _X,
    _XI,
    _XN,
    MS_NODES,
)
from ..plant.kernels.pointers import _v1, _v2, _v3, _v4
from ..plant.kernels.rosenbrock import (
    _after_step,
    _ec_clip,
    _ec_decide,
    _ec_start,
    _stage,
    _stage0,
    _substep_inputs,
)
from .sample import _control


@nb.njit(cache=True, inline="always")
def _mask(wf, wi, off, stepping, B):
    """The elements a stage kernel works on: the active ones, or (error control) those still
    stepping in the current period."""
    return _v1(wi, off, _STEPM if stepping else _ACTIVE, B)


@nb.njit(cache=True)
def _k_stage0(wf, wi, off, stepping):
    ih = _v1(wi, off, _IHDR, _NIHDR)
    B, n, s = ih[_H_B], ih[_H_N], ih[_H_S]
    m = 4 * n
    hdr = _v1(wf, off, _HDR, 16)
    _stage0(_mask(wf, wi, off, stepping, B), _v2(wf, off, _X, B, m), _v2(wf, off, _XN, B, m),
            _v2(wf, off, _XI, B, m), _v3(wf, off, _KS, B, s, m), _v2(wf, off, _F, B, m),
            _v3(wf, off, _LU, B, 3 * n + 4, n), _v2(wi, off, _PIV, B, n),
            _v3(wf, off, _PP, B, _NPP, n), _v2(wf, off, _TAUM, B, n), _v2(wf, off, _TD, B, n),
            _v3(wf, off, _PIN, 3, B, n), _v2(wi, off, _PTRS, B, 4), _v2(wi, off, _STRD, B, 2),
            _v2(wf, off, _DFR, B, n), _v2(wi, off, _JAGE, B, 2), _v2(wf, off, _TA, s, s),
            _v1(wf, off, _TM, s), hdr[2], _v1(wf, off, _HB, B), n)


@nb.njit(cache=True)
def _k_stage(wf, wi, off, i, last, stepping):
    ih = _v1(wi, off, _IHDR, _NIHDR)
    B, n, s = ih[_H_B], ih[_H_N], ih[_H_S]
    m = 4 * n
    ne = _v1(wi, off, _NEWEVAL, s)
    new_eval = ne[i] != 0
    next_eval = (ne[i + 1] != 0) if i + 1 < s else False
    _stage(i, new_eval, next_eval, last, _mask(wf, wi, off, stepping, B),
           _v2(wf, off, _X, B, m),
           _v2(wf, off, _XN, B, m), _v2(wf, off, _XI, B, m), _v3(wf, off, _KS, B, s, m),
           _v2(wf, off, _F, B, m), _v3(wf, off, _LU, B, 3 * n + 4, n),
           _v2(wi, off, _PIV, B, n),
           _v3(wf, off, _PP, B, _NPP, n), _v2(wf, off, _TAUM, B, n), _v2(wf, off, _TD, B, n),
           _v3(wf, off, _PIN, 3, B, n), _v2(wi, off, _PTRS, B, 4), _v2(wf, off, _ACCA, B, n),
           _v1(wi, off, _ACCSEL, B), _v2(wf, off, _TA, s, s), _v2(wf, off, _TC, s, s),
           _v1(wf, off, _TM, s), _v1(wf, off, _HB, B), n)


@nb.njit(cache=True)
def _k_ec_start(wf, wi, off):
    """Error control, start of a period (Python-call path); returns the stepping mask."""
    ih = _v1(wi, off, _IHDR, _NIHDR)
    B = ih[_H_B]
    hdr = _v1(wf, off, _HDR, 16)
    JW = _v2(wf, off, _JW, B, 1)
    _ec_start(_v1(wi, off, _ACTIVE, B), _v1(wi, off, _STEPM, B), _v1(wf, off, _HB, B),
              _v1(wf, off, _DONE, B), _v1(wi, off, _REJL, B), _v2(wi, off, _SUBC, B, 4), JW,
              hdr[0])
    _ec_clip(_v1(wi, off, _STEPM, B), _v1(wf, off, _HB, B), _v1(wf, off, _DONE, B), hdr[0])


@nb.njit(cache=True)
def _k_ec_decide(wf, wi, off, k):
    """Error control, after a try (Python-call path): accept or reject, clip the next try.
    Returns the number of elements stopped."""
    ih = _v1(wi, off, _IHDR, _NIHDR)
    B, n, N, s = ih[_H_B], ih[_H_N], ih[_H_NS], ih[_H_S]
    m = 4 * n
    hdr = _v1(wf, off, _HDR, 16)
    T = _v1(wf, off, _T, N)
    stepm = _v1(wi, off, _STEPM, B)
    stopped = _ec_decide(
        stepm, _v1(wi, off, _ACTIVE, B), _v2(wf, off, _X, B, m), _v2(wf, off, _XN, B, m),
        _v3(wf, off, _KS, B, s, m), _v1(wf, off, _TM, s), _v1(wf, off, _TMH, s),
        _v1(wf, off, _HB, B), _v1(wf, off, _DONE, B), _v1(wi, off, _REJL, B),
        _v2(wi, off, _SUBC, B, 4), _v1(wf, off, _ECP, 7), _v3(wf, off, _PP, B, _NPP, n),
        _v2(wf, off, _TAUM, B, n), _v2(wf, off, _TD, B, n), _v3(wf, off, _PIN, 3, B, n),
        _v2(wi, off, _STAT, B, _NSTAT), _v2(wf, off, _STATF, B, _NSTATF),
        _v2(wi, off, _JAGE, B, 2), _v2(wf, off, _JW, B, 1), T[k], hdr[0], k, hdr[4], n)
    _ec_clip(stepm, _v1(wf, off, _HB, B), _v1(wf, off, _DONE, B), hdr[0])
    return stopped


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
    return _control(
        k, ih[_H_K], _v1(wi, off, _ACTIVE, B), _v2(wf, off, _X, B, 4 * n), _v1(wf, off, _T, N),
        _v3(wf, off, _REF, N, 3, n), _v3(wf, off, _ENV, N, 4, n), ih[_H_USEENV] != 0,
        _v1(wi, off, _LAWFN, 2), _v2(wf, off, _LP, B, ih[_H_NP]),
        _v2(wf, off, _LX, B, ih[_H_NX]), _v2(wi, off, _LSZ, B, 2), hdr[0],
        _v3(wf, off, _DIST, B, 4, n), _v2(wf, off, _DTAB, ih[_H_ND], n), ih[_H_USEDTAB] != 0,
        _v3(wf, off, _NOISE, ih[_H_BN], ih[_H_NN], n), _v1(wi, off, _NIDX, B),
        _v1(wi, off, _DELAYED, N), _v1(wi, off, _DROPPED, N), _v2(wf, off, _LIMIT, B, n),
        ih[_H_HASLIM] != 0, _v2(wf, off, _TAUM, B, n), _v2(wf, off, _TD, B, n),
        _v3(wf, off, _PREV, B, 2, n), _v3(wf, off, _PP, B, _NPP, n),
        _v3(wf, off, _PIN, 3, B, n), _v4(wf, off, _REC, ih[_H_BR], _NREC, ih[_H_NR], n),
        ih[_H_RECORD], _v3(wf, off, _ACC, B, _NACC, n), _v2(wi, off, _LAB, B, n),
        hdr[3], _v2(wi, off, _STAT, B, _NSTAT), _v2(wf, off, _STATF, B, _NSTATF), hdr[4],
        _v2(wf, off, _SCR, _NSCR, n))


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
def _k_final(wf, wi, off, i, k, control_next, stepped):
    """Last stage of the step from sample k (unless already ``stepped``: error control), the
    divergence check, and (``control_next``) sample k+1 of the controller: one kernel call."""
    if not stepped:
        _k_stage(wf, wi, off, i, True, False)
    stopped = _k_after(wf, wi, off, k)
    if control_next:
        stopped += _k_control(wf, wi, off, k + 1)
    return stopped


@nb.njit(cache=True)
def _k_run(wf, wi, off, k0, k1, fuse_last):
    """Steps k0 .. k1-1 of every active element in one call, Pinocchio called through the
    native shim (``cdm_arm.plant.native``): per Rosenbrock step and element one
    ``computeABADerivatives`` and one ``aba`` per further stage evaluation
    (:func:`~cdm_arm.plant.kernels.period._period`: fixed steps or error-controlled sub-steps),
    between the same kernels as :meth:`Engine.run`'s Python loop (the workspace views are
    made once per call, not per kernel). The controller of sample k1 runs when
    ``fuse_last``. Returns the first step not taken (k1, or earlier once no element is
    active, or the period a signal interrupted: ``_H_STOP`` set, see
    :mod:`cdm_arm.plant.kernels.interrupt`)."""
    ih = _v1(wi, off, _IHDR, _NIHDR)
    B, n, N, s, substeps = ih[_H_B], ih[_H_N], ih[_H_NS], ih[_H_S], ih[_H_SUB]
    ec = ih[_H_EC] != 0
    m = 4 * n
    hdr = _v1(wf, off, _HDR, 16)
    dt, gamma, thr, limit = hdr[0], hdr[2], hdr[3], hdr[4]
    active, stepm = _v1(wi, off, _ACTIVE, B), _v1(wi, off, _STEPM, B)
    nat = _v2(wi, off, _NAT, B, 7)
    fn = _v1(wi, off, _NFN, 3)
    ne = _v1(wi, off, _NEWEVAL, s)
    X, XN, XI = _v2(wf, off, _X, B, m), _v2(wf, off, _XN, B, m), _v2(wf, off, _XI, B, m)
    KS, F = _v3(wf, off, _KS, B, s, m), _v2(wf, off, _F, B, m)
    LU, PIV = _v3(wf, off, _LU, B, 3 * n + 4, n), _v2(wi, off, _PIV, B, n)
    PP, TAUM, TD = _v3(wf, off, _PP, B, _NPP, n), _v2(wf, off, _TAUM, B, n), _v2(wf, off, _TD,
                                                                                  B, n)
    PIN, PTRS = _v3(wf, off, _PIN, 3, B, n), _v2(wi, off, _PTRS, B, 4)
    STRD, DFR = _v2(wi, off, _STRD, B, 2), _v2(wf, off, _DFR, B, n)
    ACCA, ACCSEL = _v2(wf, off, _ACCA, B, n), _v1(wi, off, _ACCSEL, B)
    TA, TC, TM = _v2(wf, off, _TA, s, s), _v2(wf, off, _TC, s, s), _v1(wf, off, _TM, s)
    TMH, HB, DONE = _v1(wf, off, _TMH, s), _v1(wf, off, _HB, B), _v1(wf, off, _DONE, B)
    REJL, SUBC, ECP = _v1(wi, off, _REJL, B), _v2(wi, off, _SUBC, B, 4), _v1(wf, off, _ECP, 7)
    T = _v1(wf, off, _T, N)
    STAT, STATF = _v2(wi, off, _STAT, B, _NSTAT), _v2(wf, off, _STATF, B, _NSTATF)
    REF, ENV = _v3(wf, off, _REF, N, 3, n), _v3(wf, off, _ENV, N, 4, n)
    LAWFN, LSZ = _v1(wi, off, _LAWFN, 2), _v2(wi, off, _LSZ, B, 2)
    LP, LX = _v2(wf, off, _LP, B, ih[_H_NP]), _v2(wf, off, _LX, B, ih[_H_NX])
    DIST, DTAB = _v3(wf, off, _DIST, B, 4, n), _v2(wf, off, _DTAB, ih[_H_ND], n)
    NOISE, NIDX = _v3(wf, off, _NOISE, ih[_H_BN], ih[_H_NN], n), _v1(wi, off, _NIDX, B)
    DELAYED, DROPPED = _v1(wi, off, _DELAYED, N), _v1(wi, off, _DROPPED, N)
    LIMIT, PREV = _v2(wf, off, _LIMIT, B, n), _v3(wf, off, _PREV, B, 2, n)
    REC = _v4(wf, off, _REC, ih[_H_BR], _NREC, ih[_H_NR], n)
    ACC, LAB = _v3(wf, off, _ACC, B, _NACC, n), _v2(wi, off, _LAB, B, n)
    SCR = _v2(wf, off, _SCR, _NSCR, n)
    JW, JAGE = _v2(wf, off, _JW, B, 1), _v2(wi, off, _JAGE, B, 2)
    MSG, MSU = _v3(wf, off, _MSG, B, MS_NODES, m), _v3(wf, off, _MSU, B, MS_NODES, n)
    MSD, MSW = _v3(wf, off, _MSD, B, MS_NODES, n), _v2(wf, off, _MSW, 7, MS_NODES)
    MSV, MSI = _v3(wf, off, _MSV, B, _NMSV, m), _v2(wi, off, _MSI, B, _NMSI)
    MSM, MSP = _v1(wi, off, _MSM, B), _v3(wf, off, _MSP, B, MS_NODES, 2 * n)
    uses_env, use_dtab = ih[_H_USEENV] != 0, ih[_H_USEDTAB] != 0
    has_limit, every, K = ih[_H_HASLIM] != 0, ih[_H_RECORD], ih[_H_K]
    for k in range(k0, k1):
        stopped = _ms_period(MSG, MSU, MSD, MSP, MSW, MSV, MSI, MSM, ec, substeps, active,
                             stepm, X, XN, XI, KS, F, LU, PIV, PP, TAUM, TD, PIN, PTRS, STRD,
                             DFR, ACCA, ACCSEL, JW, JAGE, TA, TC, TM, TMH, HB, DONE, REJL, SUBC,
                             ECP, STAT, STATF, nat, fn, ne, gamma, T[k], dt, k, limit, n, ih)
        if ih[_H_STOP] != 0:  # a signal: back to Python, period k to be resumed
            return k
        # The divergence check, then the controller of sample k+1.
        stopped += _after_step(active, X, PP, TAUM, TD, PIN, STAT, STATF, T[k] + dt, k, limit,
                               n)
        if k < k1 - 1 or fuse_last:
            stopped += _control(k + 1, K, active, X, T, REF, ENV, uses_env, LAWFN, LP, LX, LSZ,
                                dt, DIST, DTAB, use_dtab, NOISE, NIDX, DELAYED, DROPPED, LIMIT,
                                has_limit, TAUM, TD, PREV, PP, PIN, REC, every, ACC, LAB, thr,
                                STAT, STATF, limit, SCR)
        if stopped > 0:
            alive = False
            for b in range(B):
                if active[b] != 0:
                    alive = True
                    break
            if not alive:
                return k + 1
    return k1
