"""The fused engine's memory (and that of the plant's compiled step, a batch of one): every
buffer lives in one float64 and one int64 workspace, laid out by name; a kernel call from
Python passes (wf, wi, off, ...) only, since numba's dispatch costs grow with the number of
arguments. This module names the buffers, their shapes and the
indices of the channels inside them; and :func:`allocate` makes them.
"""

from __future__ import annotations

from typing import Any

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
# Scratch rows of the sample kernel: measured q, q̇, the command, and the law's diagnostics
# (S, adaptive gain: two consecutive rows, the law's (2, n) `diag`).
(_W_QM, _W_DQM, _W_TAU, _W_S, _W_K1) = range(5)
_NSCR = 5

F_NAMES = ("HDR", "T", "REF", "ENV", "X", "XN", "XI", "F", "KS", "LU", "PP", "TAUM", "TD",
           "ACCA", "DFR", "PREV", "PIN", "LP", "LX", "DIST", "DTAB", "LIMIT", "NOISE", "REC",
           "ACC", "STATF", "TA", "TC", "TM", "OUT", "SCR", "HB", "DONE", "TMH", "ECP", "JW",
           "MSG", "MSU", "MSD", "MSP", "MSW", "MSV")
I_NAMES = ("IHDR", "ACTIVE", "PIV", "PTRS", "STRD", "LSZ", "NIDX", "DELAYED", "DROPPED",
           "STAT", "LAB", "NEWEVAL", "ACCSEL", "NAT", "NFN", "LAWFN", "STEPM", "REJL", "SUBC",
           "JAGE", "MSI", "MSM")
(_HDR, _T, _REF, _ENV, _X, _XN, _XI, _F, _KS, _LU, _PP, _TAUM, _TD, _ACCA, _DFR, _PREV, _PIN,
 _LP, _LX, _DIST, _DTAB, _LIMIT, _NOISE, _REC, _ACC, _STATF, _TA, _TC, _TM, _OUT,
 _SCR, _HB, _DONE, _TMH, _ECP, _JW, _MSG, _MSU, _MSD, _MSP, _MSW, _MSV) = range(
    len(F_NAMES))
_NF = len(F_NAMES)
(_IHDR, _ACTIVE, _PIV, _PTRS, _STRD, _LSZ, _NIDX, _DELAYED, _DROPPED, _STAT, _LAB,
 _NEWEVAL, _ACCSEL, _NAT, _NFN, _LAWFN, _STEPM, _REJL, _SUBC, _JAGE, _MSI, _MSM) = range(
    _NF, _NF + len(I_NAMES))
# Columns of NAT (per element, for the native calls): C++ model, C++ data, addresses of the
# inputs q, v, tau (PIN rows), of the derivatives' output (OUT row) and of q̈ in it.
(_N_MODEL, _N_DATA, _N_Q, _N_V, _N_TAU, _N_OUT, _N_DDQ) = range(7)
# float header HDR: dt, h, gamma, threshold, divergence limit
# int header IHDR:
(_H_B, _H_N, _H_NS, _H_S, _H_NP, _H_ND, _H_BN, _H_NN, _H_BR, _H_NR, _H_NX, _H_USEENV,
 _H_USEDTAB, _H_HASLIM, _H_RECORD, _H_ACCPTR, _H_K, _H_SUB, _H_EC) = range(19)
# Signals (cdm_arm.plant.kernels.interrupt): the read end of the wakeup pipe plus one (0: not
# watched), the
# address of libc's read(), a signal seen (the loop returned mid-period), the sub-steps of the
# interrupted period already taken (fixed steps; 0 and the flag cleared: a fresh period),
# attempts since the last poll, and an 8-byte buffer for read().
(_H_SIGFD, _H_READFN, _H_STOP, _H_RESUME, _H_POLLN, _H_RBUF) = range(19, 25)
_NIHDR = 25
# Error control (plant.StepControl). ECP: its numbers and the step-size exponent −1/(p̂+1);
# SUBC per element: accepted and rejected sub-steps, most accepted in one period, accepted in
# the current period. HB: each element's step size, DONE: time done in the current period,
# STEPM: elements still stepping in the current period, REJL: last try rejected.
(_E_RTOL, _E_ATOL, _E_SAFE, _E_GROW, _E_SHRINK, _E_MIN, _E_EXP) = range(7)
_NECP = 7
(_C_ACC, _C_REJ, _C_MAX, _C_NOW) = range(4)
# Divergence kinds (STAT _S_DKIND): 1 torque, 2 state, 3 error-control floor.
# Reuse of the link derivatives ∂q̈/∂q, ∂q̈/∂q̇ (FlexiblePlant's `jacobian_reuse`; kept in
# OUT between computeABADerivatives calls): JAGE[b, _J_AGE] the steps since they were
# evaluated (0: evaluate at the next step), JAGE[b, _J_MAX] the most they may serve (0: new
# ones every step). Step size across periods (error control): JW[b, _J_CARRY] the first
# sub-step of the next period (0: the whole period).
(_J_CARRY,) = range(1)
(_J_AGE, _J_MAX) = range(2)
# The multistep method (kernels/adams.py): per element its history of MS_NODES nodes (MSG f,
# MSU / MSD the inputs f had, MSP those of the period ending at the node), scratch MSV,
# counters MSI (adams._M_*), the fallback's mask MSM; MSW the method's table
# (MultistepMethod.table).
MS_NODES = 6
# LAWFN: addresses of the controller's compiled law and of its `applied` (control.law).
(_L_LAW, _L_APPLIED) = range(2)


def f_shapes(B: int, n: int, N: int, s: int, NP: int, NX: int, Nd: int, Bn: int, Nn: int,
             Br: int, Nr: int) -> dict[str, tuple[int, ...]]:
    """Shapes of the float buffers: B elements, n joints, N samples, s stages, NP / NX the
    longest law parameter / state vector, Nd disturbance rows, (Bn, Nn) noise, (Br, Nr)
    recording."""
    m = 4 * n
    return {
        "HDR": (16,), "T": (N,), "REF": (N, 3, n), "ENV": (N, 4, n), "X": (B, m),
        "XN": (B, m), "XI": (B, m), "F": (B, m), "KS": (B, s, m),
        "LU": (B, 3 * n + 4, n),  # the stage system's factors (kernels/schur.py)
        "PP": (B, _NPP, n), "TAUM": (B, n), "TD": (B, n), "ACCA": (B, n), "DFR": (B, n),
        "PREV": (B, 2, n), "PIN": (3, B, n), "LP": (B, NP), "LX": (B, NX),
        "DIST": (B, 4, n), "DTAB": (Nd, n), "LIMIT": (B, n), "NOISE": (Bn, Nn, n),
        "REC": (Br, _NREC, Nr, n), "ACC": (B, _NACC, n), "STATF": (B, _NSTATF),
        "TA": (s, s), "TC": (s, s), "TM": (s,), "OUT": (B, n + 3 * n * n),
        "SCR": (_NSCR, n),  # scratch rows of the sample kernel (no allocation per sample)
        "HB": (B,), "DONE": (B,), "TMH": (s,), "ECP": (_NECP,), "JW": (B, 1),
        "MSG": (B, MS_NODES, m), "MSU": (B, MS_NODES, n), "MSD": (B, MS_NODES, n),
        "MSP": (B, MS_NODES, 2 * n), "MSW": (7, MS_NODES), "MSV": (B, 8, m),
    }


def i_shapes(B: int, n: int, N: int, s: int) -> dict[str, tuple[int, ...]]:
    """Shapes of the int64 buffers."""
    return {"IHDR": (_NIHDR,), "ACTIVE": (B,), "PIV": (B, n), "PTRS": (B, 4),
            "STRD": (B, 2), "LSZ": (B, 2), "NIDX": (B,), "DELAYED": (N,), "DROPPED": (N,),
            "STAT": (B, _NSTAT), "LAB": (B, n), "NEWEVAL": (s,), "ACCSEL": (B,),
            "NAT": (B, 7), "NFN": (3,), "LAWFN": (2,), "STEPM": (B,), "REJL": (B,),
            "SUBC": (B, 4), "JAGE": (B, 2), "MSI": (B, 6), "MSM": (B,)}


def allocate(fsh: dict[str, tuple[int, ...]], ish: dict[str, tuple[int, ...]]
             ) -> tuple[Any, Any, Any, dict[str, Any]]:
    """The two workspaces for the shapes ``fsh`` (float buffers) and ``ish`` (int64 buffers):
    ``(wf, wi, off, views)``, ``off`` the offset of each buffer in the order of
    ``F_NAMES + I_NAMES`` (what the kernels index), ``views`` each buffer by name, shaped."""
    import numpy as np

    offs, views = [], {}
    spaces = []
    for names, shapes, dtype in ((F_NAMES, fsh, np.float64), (I_NAMES, ish, np.int64)):
        sizes = [int(np.prod(shapes[name])) for name in names]
        starts = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(int).tolist()
        w = np.zeros(sum(sizes), dtype=dtype)
        for name, o, size in zip(names, starts, sizes, strict=True):
            views[name] = w[o:o + size].reshape(shapes[name])
        offs += starts
        spaces.append(w)
    return spaces[0], spaces[1], np.array(offs, dtype=np.int64), views
