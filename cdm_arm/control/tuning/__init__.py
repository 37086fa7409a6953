"""Gains that follow the arm: the stable window of M̄ per joint, and auto gains inside it.

The model (derived, not guessed). Per joint i, the two-mass joint of SPEC section 1 with the link
inertia m (M_ii(q), or the whole M(q) for the coupled check) held constant::

    J θ̈ + d_m θ̇ = τ_m − τ_s,    m q̈ + F_v q̇ + τ_d = τ_s,    τ_s = d_s (θ̇ − q̇) + k_s (θ − q)

sampled with a zero-order hold at the control period Δt (exact: a matrix exponential), and
closed with the discrete TDE exactly as :mod:`cdm_arm.control.tde` computes it (delay L
samples, second difference of q centred on t − LΔt, optional first-order low-pass)::

    τ_k = τ_{k−L} − M̄ â_k + M̄ u_k,    â_k = â_{k−1} + a (q̈_raw,k − â_{k−1})

and each controller's law linearised about e = 0 as an outer loop on the acceleration command::

    u_k = −K_p e_k − K_d ė_k + w_k,    w_{k+1} = w_k − Δt (K_ie e_k + K_id ė_k)

The non-smooth terms of the sliding-mode laws (sig(S)^½, sign(S)) have no slope at S = 0; they
enter by their describing-function gain at a stated amplitude A of S (``sig^½``: 1.113 A^(−½),
``sign``: 4 / (π A)). If the loop linearised at amplitude A is stable, a chattering limit cycle
can only have an amplitude below A (the gains grow as A shrinks); A is taken as half the
tightest envelope width the run asks for, so that chattering stays inside the envelope.

The closed loop is a linear map z_{k+1} = A_cl z_k; it is stable when the spectral radius of
A_cl is below 1. Its stable M̄ form a window [M̄_lo, M̄_hi] per joint: too small a M̄ and the TDE
loop (an integrator of gain M̄ / ((J + m) Δt)) is too slow for the outer loop (rigid limit:
M̄_lo ≈ (J + m) Δt K_p / K_d); too large and it excites the cable mode. The window is found by a
scan on a log grid refined by bisection, for every inertia the reference visits; the chosen M̄
is inside the intersection with a multiplicative margin (:func:`pick_in_window`).
"""

from .loop_model import (
    DF_SIGN,
    DF_SQRT,
    JointModel,
    OuterLoop,
    closed_loop_matrix,
    discretise,
    outer_loops,
    spectral_radius,
)
from .run_model import UNCONSTRAINED_AMPLITUDE, RunModel, k1_ceiling
from .tune import (
    AUTO,
    GAIN_SCALES,
    K1_HEADROOM,
    K1_MARGIN,
    TUNABLE,
    Tuning,
    disturbance_problems,
    evaluate,
    is_auto,
    tune,
)
from .windows import GAIN_MARGIN, MARGIN, JointWindow, joint_windows, pick_in_window, stable_window

__all__ = [
    "JointModel", "OuterLoop", "discretise", "closed_loop_matrix", "spectral_radius",
    "stable_window", "pick_in_window", "outer_loops", "DF_SQRT", "DF_SIGN",
    "MARGIN", "JointWindow", "joint_windows", "RunModel", "Tuning", "tune", "evaluate",
    "disturbance_problems", "is_auto", "TUNABLE", "AUTO", "GAIN_MARGIN", "K1_MARGIN", "K1_HEADROOM",
    "GAIN_SCALES", "k1_ceiling", "UNCONSTRAINED_AMPLITUDE",
]
