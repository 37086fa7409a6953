"""AST-MFTSM made robust: the paper's law (:mod:`cdm_arm.control.astmftsm`, SPEC section 5)
with five changes, each switched by a gain so that every one can be ablated (issue 11).

The paper's law, for reference (S, α, β1, ξ1, ξ2 as printed, with SPEC's fixes)::

    S = η + ϖ e_ω,   τ_m = α⁻¹ (−β1 + v),   v = −k1 ξ1(S) + z,   ż = −k2 ξ2(S)
    k̇1 = k̄1 ‖S‖ sign(‖S‖ − ε) if k1 > μ, else μ;   k2 = η_q k1

With a perfect estimate the sliding variable obeys Ṡ = v + β2 (β2 = ϖ M̃⁻¹ (f̂ − f): the TDE
error), i.e. v is the super-twisting input of a first-order plant Ṡ = v.

Changes (h = Δt, the control period)
------------------------------------

1. **Bounded adaptive gain** [fix] (``k1_max``, ``None``: no ceiling, the paper's law):
   k1 ← min(k1 + h k̇1, k1_max). The paper's (27) has no ceiling: with noise or low cable
   damping ‖S‖ stays above ε and k1 grows without end until the loop's linearisation at the
   shoulder cable mode goes unstable (issue 11). :func:`cdm_arm.control.tuning.k1_ceiling`
   computes that critical gain k1_crit for an arm and a run (the sampled two-mass joint
   closed with the TDE and the describing-function linearisation of this law at the S
   amplitude of half the tightest envelope width). In a scenario, ``k1_max`` is derived
   (``"auto"``, or not given): k1_max = k1_crit / :data:`~cdm_arm.control.tuning.K1_MARGIN` (4, a
   12 dB gain margin: 6 dB lost the envelope on a softer arm than the nominal one, see
   K1_MARGIN) at the run's M̃ and estimator; on the paper's arm k1_crit = 37 (plain TDE, L =
   1; 66 averaged, L = 1; 116 averaged, L = 2; the plain form at L = 2 has no stable k1,
   issue 11's numbers). With the averaged estimator k1_max = 16.5 and k1(0) = 10 sits below
   it: k1 adapts both ways, up when ‖S‖ > ε (a disturbance that grows), down when ‖S‖ < ε
   (issue 20; tests/test_fair.py). Where the derived ceiling is below k1(0) (the paper's plain
   estimator: 37 / 4 = 9.3) or no k1 is stable (k1_crit = 0), no ceiling above k1(0) can be
   derived and k1_max = k1(0): k1 only adapts down. An automatic k1(0) within 6 dB of k1_crit
   starts at k1_max / :data:`~cdm_arm.control.tuning.K1_HEADROOM` instead (2: paper case at
   automatic gains, k1(0) = 2.4 under k1_max = 4.8, where the gain ladder's k1(0) = 20 sat at
   k1_crit = 19.2 and chattered). A controller built without a scenario takes the default 20
   [choice: about the paper arm's k1_crit / 2].
2. **Averaged TDE** (``tde_averaged``, off by default as for every controller: a scenario
   sets it for all in its ``[tde]`` table): f̂ = ½ (τ_{k−L} + τ_{k−L−1}) − M̃ q̈_{k−L}
   (:mod:`cdm_arm.control.tde`); on a rigid joint the plain form has a root at z = −1 for
   every M̃ when L is even.
3. **Semi-implicit discretization of the super-twisting terms** [fix] (``implicit``, default
   on; ``implicit_integral``, default off, makes it fully implicit). The explicit Euler form
   evaluates ξ1, ξ2 at S_k: S/‖S‖^½ has an infinite slope at 0, so the sampled loop chatters
   (paper case at the printed gains: shoulder torque variation 15.9 N·m/s, TDC's 1.65).

   *Semi-implicit* (the default; an implicit-explicit Euler split, derived here [choice]): the
   proportional term is backward Euler on the nominal loop's own step, the integral forward
   Euler driven by the measured S_k and added to v as it stands::

       S⁺ = S_k − h k1 ξ1(S⁺),   v = −k1 ξ1(S⁺) + z_k,   z_{k+1} = z_k − h k2 ξ2(S_k)

   ξ1 is S times a function of ‖S‖, so S⁺ is parallel to S_k and r = ‖S⁺‖^½ is the positive
   root of (1 + h k1 k3) r² + h k1 r = ‖S_k‖ (exactly, no iteration). The map
   S ↦ k1 ξ1(S⁺) = (S − S⁺) / h has slope at most 1/h (no infinite gain at 0), and the
   integral is untouched: under a constant perturbation β the fixed point is S = 0, z = −β
   (the continuous law's). First order (Lie splitting of the proportional and integral
   flows). Measured on the paper case at the printed gains (tests/test_fair.py,
   docs/fair_comparison.md): post-move RMS error 9.12e-7 / 2.33e-6 rad (the paper law's
   1.36e-6 / 2.21e-6), shoulder torque variation 6.11 N·m/s (15.9). [fix, issue 20: the
   step first solved S⁺ = S_k + h (−k1 ξ1(S⁺) + z_k), the proportional term at w = S_k + h z_k;
   its describing function v ≈ −N S + (1 − N h) z scales the integral by 1 − N h, which falls
   to 0 as S → 0 (N → 1/h): 3.7-5.4 % more mean RMS error over the runs every law kept, on
   each of the 11 sweeps of docs/fair_comparison.md
   (3.82 N·m/s at the shoulder on the paper case, 1.15e-6 / 2.53e-6 rad after the move).]
   The integral's sign term still steps z by ½ h k2 per sample: with k2 = η_q k1 large it
   chatters (the tuner keeps an automatic k1(0) 6 dB under k1_crit, above).
   The tuner linearises it at its describing-function gain (:func:`cdm_arm.control.tuning.
   semi_implicit_gain`), and, as S → 0, as the deadbeat v = −S/h (its small-signal loop,
   below) on the joints where that loop can be stable with the others.

   *Fully implicit* (``implicit_integral = true``): the implicit (backward) Euler
   discretization of the whole super-twisting algorithm, Brogliato-Polyakov-Efimov type (B.
   Brogliato, A. Polyakov, D. Efimov, "The implicit discretization of the supertwisting
   sliding-mode control algorithm", IEEE TAC 65(8), 2020; after V. Acary, B. Brogliato,
   Systems & Control Letters 59, 2010): v is chosen so that the *predicted* S⁺ = S_k + h v of
   the nominal loop Ṡ = v satisfies the law at S⁺ itself::

       S⁺ = S_k + h (−k1 ξ1(S⁺) + z⁺),   z⁺ = z_k − h k2 ξ2(S⁺),   v = −k1 ξ1(S⁺) + z⁺

   with the set-valued ½ S/‖S‖ ∈ ½ 𝔹 at S⁺ = 0 (Filippov's sign); r solves
   a r² + b r + c = ‖w‖, a = 1 + h k1 k3 + h² k2 k3², b = h k1 + (3/2) h² k2 k3, c = ½ h² k2.
   If ‖w‖ <= c, S⁺ = 0, z⁺ = −S_k / h and v = −S_k / h: a **one-step deadbeat** of the
   nominal loop (whatever k1), which removes the chattering but resets z each sample, so a
   TDE error β leaves S_{k+1} = h β: first order, O(h), near S = 0 (paper case: post-move
   error 2-3x the paper law's at the same M̃). Its small-signal loop ϖ u = −ė − S/h has its
   own, much narrower M̃ window, which :mod:`cdm_arm.control.tuning` models (case "implicit,
   S+ = 0") on the joints where that loop and the other cases share a window of M̄ (elsewhere,
   e.g. UR5's elbow, S leaves the set-valued region and the super-twisting cases apply:
   :meth:`cdm_arm.control.tuning.RunModel.loops`). It is *not* the modified-sliding-variable
   discretization of Seeber & Andritsch (Automatica 173 (2025) 112027).

   With k1 → 0 both are the explicit form. The multivariable (Euclidean-norm) form needs one k3
   for every joint (the vector S⁺ is then parallel to w); ``decoupled = true`` solves it per
   joint.
4. **Conditioned super-twisting integral** (``conditioned``, default off [choice], see
   below), against saturation and dropped samples. The conditioning technique (Hanus), as Seeber &
   Reichhartinger (Automatica 116 (2020) 108921) apply it to the super-twisting algorithm:
   the integrator is driven by the *realizable* sliding variable, the one for which the law
   would have produced exactly the input the plant received, so z cannot wind up while the
   actuator is clipped. For the scalar super-twisting algorithm u = sat(−k1 ⌈σ⌋^½ + v) this
   gives v̇ = −k2 sign(v − u). Here, told the applied torque τ_a (``applied``), the
   realizable input is v_a = α τ_a + β1 and the integral step is redone with S_r solving

       explicit:        k1 ξ1(S_r) = z_k − v_a,                  z⁺ = z_k − h k2 ξ2(S_r)
       semi-implicit:   k1 ξ1(X) = z_k − v_a,  S_r = X − h v_a,  z⁺ = z_k − h k2 ξ2(S_r)
       fully implicit:  h k1 ξ1(S_r) + h² k2 ξ2(S_r) ∋ h (z_k − v_a),   z⁺ = z_k − h k2 ξ2(S_r)

   (the last, the same quadratic in ‖S_r‖^½ without the 1 in ``a``; in the second, X is the
   S⁺ that gives v_a and S_r the measured S that gives that X). Without saturation v_a = v
   and S_r = S_k (explicit, semi-implicit) or S⁺ (fully implicit): the law is unchanged; the
   step is only redone when some joint received something else than its command.
   Why off by default (measured, docs/paper_case.md): once the TDE is fed the applied torque, f̂ is
   itself an integrator of what the plant received, so v_a ≈ the realised Ṡ; conditioning
   then drives z towards the realised Ṡ, i.e. against the error while the arm lags behind
   a clipped command, and the recovery after the saturation is slower. On
   ``paper_2dof_saturation.toml`` both keep the envelope with the same peak error (0.0065 /
   0.028 rad), but the conditioned integral doubles the RMS error (1.5e-3 / 6.2e-3 against
   6.9e-4 / 3.0e-3 rad).
5. **Cable-mode guard** [fix] (``guard``, default on, issue 20): the adaptive gain's
   ceiling is lowered online when the loop shows a growing oscillation. k1 above the arm's
   critical gain makes the sampled loop unstable at the closed-loop cable mode (30-50 Hz on
   the paper's arm with soft, weakly damped cables); the nominal model cannot tell which arm
   that is (an arm with cable damping x 0.37 and 0.26 kg of payload has k1_crit 6.7 against
   the nominal 66), and (27) raises k1 while ‖S‖ > ε, past k1_crit. The detector reads the
   law's own command in the units of v (α τ), band-passed: its second difference (which
   takes out the move and the disturbance, below 5 Hz) through two first-order low-passes at
   :data:`GUARD_LP_HZ` (which take out the sign terms' chatter near the Nyquist rate); the
   energy E of that, summed over the joints (per joint in the decoupled form, as ‖S‖), is
   averaged over :data:`GUARD_FAST_S` and :data:`GUARD_SLOW_S` (a plain mean of the
   samples seen while there are fewer, so that both start level). When the fast average
   stays above :data:`GUARD_RATIO` times the slow one for :data:`GUARD_HOLD_S` (an
   amplitude that grows by about 2 /s or faster for that long, up to twice sooner when it
   grows faster, :data:`GUARD_RUSH`; stationary noise, a step of the disturbance, the
   move's start or the start-up's rise do not), the
   ceiling becomes :data:`GUARD_BACK` times the k1 in use, divided by fast / (GUARD_RATIO
   slow) where that is above 1 (a faster growth, an arm further above its critical k1, cuts
   deeper [fix, sixth session: halving twice was too late for run 87 of seed 23, whose
   oscillation doubles every 50 ms]; never below μ), k1 with it, and the slow average
   restarts from the fast one. Once it has acted on a joint, that arm has
   shown a critical k1 within reach, and halving may land just under it, where the
   oscillation still grows, slowly: the ratio is then :data:`GUARD_RATIO_ARMED` (about 0.7
   /s of growth). The ceiling only falls. Measured
   (docs/fair_comparison.md): on the paper case, at printed or automatic gains, and on the
   disturbance-step benchmark it never acts (the same numbers bit for bit); on the wide
   sweeps it keeps the arms whose k1_crit is under k1(0).
6. ``barrier = false`` (also on :class:`~cdm_arm.control.astmftsm.AstMftsm`): η = e, γ = 1,
   η_Ω = 0, the ablation of the error envelope's barrier. The simulation still stops when
   the error leaves the envelope.

With ``k1_max = None``, ``tde_averaged``, ``implicit``, ``conditioned``, ``guard`` off, the law is
AST-MFTSM's to round-off (tests). Written once, :func:`astmftsm_robust_law`, compiled; both
engines run it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar

import numba as nb
import numpy as np

from ..errors import ScenarioError
from ..signals.envelope import barrier_terms
from .astmftsm import BARRIER_CLAMP, AstMftsmGains, adaptation_gains, sign, xi_terms
from .base import per_joint
from .layout import Layout, N, at, joints
from .tde import tde_applied, tde_estimate, tde_param_size, tde_state_size
from .tde_law import TdeController, TwistingState

__all__ = ["AstMftsmRobustGains", "AstMftsmRobust", "astmftsm_robust_law", "st_solve"]


@dataclass(frozen=True)
class AstMftsmRobustGains(AstMftsmGains):
    """Gains of the robust AST-MFTSM: AST-MFTSM's (Table 2 defaults) and the switches of
    the module docstring.

    Attributes:
        k1_max: Ceiling of k1 (``None``, or ``inf`` in a scenario file: none, the paper's law).
            In a scenario: derived, the critical k1 over :data:`~cdm_arm.control.tuning.K1_MARGIN`
            (module docstring, change 1); built directly: 20 [choice].
        tde_averaged: Averaged TDE form (off, as every controller's; a scenario's ``[tde]``
            sets it for all).
        implicit: Implicit (backward) Euler on the proportional term k1 ξ1 (default on; with
            ``implicit_integral`` off: the semi-implicit scheme of change 3).
        implicit_integral: The integral term ξ2 implicit too: the fully implicit
            (Brogliato-Polyakov-Efimov type) scheme, a one-step deadbeat near S = 0 (default
            off).
        conditioned: Conditioned super-twisting integral (default off: see the docstring).
        guard: The cable-mode guard: k1's ceiling halved when the band-passed command grows
            (default on; change 5 of the module docstring).
        barrier: The barrier transform of the envelope (off: η = e, γ = 1).
    """

    k1_max: Any = 20.0
    guard: bool = True
    tde_averaged: bool = False
    implicit: bool = True
    implicit_integral: bool = False
    conditioned: bool = False

    _positive: ClassVar[tuple[str, ...]] = (*AstMftsmGains._positive, "k1_max")
    _optional: ClassVar[tuple[str, ...]] = (*AstMftsmGains._optional, "k1_max")

    def __post_init__(self) -> None:
        if isinstance(self.k1_max, float) and self.k1_max == math.inf:  # TOML's `inf`: none
            object.__setattr__(self, "k1_max", None)
        super().__post_init__()
        if self.implicit_integral is True and self.implicit is False:
            raise ScenarioError("implicit_integral = true needs implicit = true (the fully "
                                "implicit step is the semi-implicit one with its integral "
                                "implicit too)", key="implicit_integral", value=True)


@nb.njit(cache=True, inline="always")
def st_solve(m, a, b, c):
    """(r, λ) with r >= 0 the root of a r² + b r + c = m (m >= 0, a, c >= 0, b > 0) and
    λ = 1; or, when m <= c, r = 0 and λ = m / c (the set-valued term's share of the ball)."""
    if m <= c:
        return 0.0, (m / c if c > 0.0 else 0.0)
    d = m - c
    return 2.0 * d / (b + math.sqrt(b * b + 4.0 * a * d)), 1.0


@nb.njit(cache=True)
def _implicit_step(w, k1, k2, k3, h, one, decoupled, S_out, xi2_out):
    """Solve one + h k1 ξ1 + h² k2 ξ2 ∋ w for S (``one`` = 1: the law's S⁺; 0: the
    conditioning's S_r) into ``S_out``, and ξ2 there (set-valued term included) into
    ``xi2_out``. Per joint if ``decoupled`` (k1, k3 per joint), else along w."""
    n = w.shape[0]
    if decoupled:
        for j in range(n):
            m = abs(w[j])
            kk = k3[j]
            a = one + h * k1[j] * kk + h * h * k2[j] * kk * kk
            b = h * k1[j] + 1.5 * h * h * k2[j] * kk
            r, lam = st_solve(m, a, b, 0.5 * h * h * k2[j])
            d = sign(w[j])
            S_out[j] = d * r * r
            xi2_out[j] = d * (0.5 * lam + 1.5 * kk * r + kk * kk * r * r)
        return
    m = math.sqrt(np.sum(w * w))
    kk = k3[0]
    a = one + h * k1[0] * kk + h * h * k2[0] * kk * kk
    b = h * k1[0] + 1.5 * h * h * k2[0] * kk
    r, lam = st_solve(m, a, b, 0.5 * h * h * k2[0])
    for j in range(n):
        d = w[j] / m if m > 0.0 else 0.0
        S_out[j] = d * r * r
        xi2_out[j] = d * (0.5 * lam + 1.5 * kk * r + kk * kk * r * r)


@nb.njit(cache=True)
def _explicit_realizable(u, k1, k3, decoupled, S_out):
    """S_r with k1 ξ1(S_r) = u (explicit conditioning): ξ1 is S times a function of ‖S‖,
    so S_r is parallel to u with k3 r² + r = ‖u‖ / k1, r = ‖S_r‖^½."""
    n = u.shape[0]
    if decoupled:
        for j in range(n):
            r, _ = st_solve(abs(u[j]) / k1[j], k3[j], 1.0, 0.0)
            S_out[j] = sign(u[j]) * r * r
        return
    m = math.sqrt(np.sum(u * u))
    r, _ = st_solve(m / k1[0], k3[0], 1.0, 0.0)
    for j in range(n):
        S_out[j] = (u[j] / m if m > 0.0 else 0.0) * r * r


#: Parameters after the TDE block: per joint k3, ϖ, α = ϖ/M̃, the adaptation's gains and
#: k1_max (inf: none), then the switches.
PARAMS = Layout(k3=N, varpi=N, alpha=N, k1_rate=N, epsilon=N, eta_q=N, mu=N, k1_max=N,
                decoupled=1, barrier=1, implicit=1, implicit_integral=1, conditioned=1,
                guard=1)
(K3, VARPI, ALPHA, K1_RATE, EPSILON, ETA_Q, MU, K1_MAX, DECOUPLED, BARRIER, IMPLICIT,
 IMPLICIT_INTEGRAL, CONDITIONED, GUARD) = PARAMS.slots
#: State after the TDE block: z, k1, then for the conditioning z_k, β1, the k1 used, and the
#: control period h (read by ``applied``); then the guard's: the last two commands α τ, the
#: two low-pass stages, the ceiling it sets, the fast and slow energies, the time held, and
#: the samples seen.
STATE = Layout(z=N, k1=N, z_k=N, beta1=N, k1_used=N, h=1, g1=N, g2=N, lp1=N, lp2=N, cap=N,
               gfast=N, gslow=N, ghold=N, gcount=1)
(Z, K1, Z_K, BETA1, K1_USED, H, G1, G2, LP1, LP2, CAP, GFAST, GSLOW, GHOLD,
 GCOUNT) = STATE.slots

#: The guard (change 5): the low-passes' corner [Hz]; the fast and slow averages of the
#: band-passed energy [s], each the plain mean of the samples seen while that is shorter
#: [fix: started from the first sample, a slow average lagging the start-up's rise acted on
#: 28 of seed 7's 100 arms that keep the envelope without the guard, most with encoder
#: noise]; the ratio between them, above which time counts, weighted by
#: (fast / slow − 1) / (ratio − 1) up to GUARD_RUSH, so that fast growth acts sooner; the
#: count, GUARD_HOLD_S [s], that lowers the ceiling to GUARD_BACK times the k1 in use (over
#: fast / (GUARD_RATIO slow) when that is above 1) [choices: the slowest growth it must
#: catch, about 2 /s; a plain 0.1 s hold acted on the paper case after the move, a plain
#: 0.2 s one lost arms whose k1 climbed to its ceiling first, GUARD_RUSH = 3 acted on the
#: faults scenario]; and GUARD_RATIO_ARMED once the
#: guard has acted on that joint [choice: on an arm whose k1_crit is 2.5, halving
#: 10 → 5.2 → 2.6 left a growth of 1.5 /s that 1.5 misses; 1.2 catches 0.7 /s]. Measured
#: on sweeps of 100 arms, docs/fair_comparison.md.
GUARD_LP_HZ = 80.0
GUARD_FAST_S = 0.05
GUARD_SLOW_S = 0.2
GUARD_RATIO = 1.5
GUARD_RATIO_ARMED = 1.2
GUARD_HOLD_S = 0.2
GUARD_RUSH = 2.0
GUARD_BACK = 0.5
#: The guard's ceiling before it acts: k1_max, with no ceiling (inf) the largest float.
_NO_CAP = float(np.finfo(np.float64).max)


@nb.njit(cache=True)
def astmftsm_robust_law(t, dt, q, dq, ref, env, P, X, tau, diag):
    """One sample of the robust AST-MFTSM (the module docstring's equations)."""
    n = q.shape[0]
    pb, xb = tde_param_size(n), tde_state_size(n, int(P[0]))
    k3, varpi, alpha = joints(P, K3, n, pb), joints(P, VARPI, n, pb), joints(P, ALPHA, n, pb)
    k1_rate, eps = joints(P, K1_RATE, n, pb), joints(P, EPSILON, n, pb)
    eta_q, mu = joints(P, ETA_Q, n, pb), joints(P, MU, n, pb)
    k1_max = joints(P, K1_MAX, n, pb)
    decoupled = P[at(DECOUPLED, n, pb)] != 0.0
    barrier = P[at(BARRIER, n, pb)] != 0.0
    implicit = P[at(IMPLICIT, n, pb)] != 0.0
    whole = implicit and P[at(IMPLICIT_INTEGRAL, n, pb)] != 0.0
    fhat = X[n:2 * n]
    z, k1 = joints(X, Z, n, xb), joints(X, K1, n, xb)
    z_k, beta1 = joints(X, Z_K, n, xb), joints(X, BETA1, n, xb)
    k1_used = joints(X, K1_USED, n, xb)
    S = diag[0]
    for j in range(n):
        e = q[j] - ref[0, j]
        ew = dq[j] - ref[1, j]
        if barrier:
            lo, hi = env[0, j], env[1, j]
            e = min(max(e, -BARRIER_CLAMP * lo), BARRIER_CLAMP * hi)
            if math.isnan(q[j]):
                e = q[j]
            eta, deta_dh, deta_dl, gamma = barrier_terms(e, hi, lo)
            S[j] = eta + varpi[j] * ew
            tau[j] = deta_dh * env[3, j] + deta_dl * env[2, j] + gamma * ew
        else:
            S[j] = e + varpi[j] * ew
            tau[j] = ew
    tde_estimate(t, dt, q, P, X)
    total = math.sqrt(np.sum(S * S))
    for j in range(n):
        beta1[j] = tau[j] - alpha[j] * fhat[j] - varpi[j] * ref[2, j]
        z_k[j] = z[j]
        k1_used[j] = k1[j]
    k2 = eta_q * k1_used
    if implicit:
        # Fully implicit: S⁺ = S + h (−k1 ξ1(S⁺) + z⁺), z⁺ solving its own step (k2 in the
        # quadratic). Semi-implicit: S⁺ = S − h k1 ξ1(S⁺), the integral added explicitly.
        w = S + dt * z if whole else S  # read only by _implicit_step
        S_plus = np.empty(n)
        xi2 = np.empty(n)
        _implicit_step(w, k1_used, k2 if whole else np.zeros(n), k3, dt, 1.0, decoupled,
                       S_plus, xi2)
        tot_p = math.sqrt(np.sum(S_plus * S_plus))
        for j in range(n):
            if whole:
                z[j] = z_k[j] - dt * k2[j] * xi2[j]
            x1, _ = xi_terms(S_plus[j], abs(S_plus[j]) if decoupled else tot_p, k3[j])
            tau[j] = (-beta1[j] - k1_used[j] * x1 + z[j]) / alpha[j]
    if not whole:  # explicit and semi-implicit: the integral from the measured S_k
        for j in range(n):
            x1, x2 = xi_terms(S[j], abs(S[j]) if decoupled else total, k3[j])
            if not implicit:
                tau[j] = (-beta1[j] - k1_used[j] * x1 + z[j]) / alpha[j]
            z[j] = z_k[j] - dt * k2[j] * x2
    for j in range(n):
        nrm = abs(S[j]) if decoupled else total
        k1j = k1_used[j]
        k1dot = k1_rate[j] * nrm * sign(nrm - eps[j]) if k1j > mu[j] else mu[j]
        diag[1, j] = k1j
        k1[j] = min(k1j + dt * k1dot, k1_max[j])
    if P[at(GUARD, n, pb)] != 0.0:
        cap = joints(X, CAP, n, xb)
        _guard(dt, tau, alpha, mu, k1_used, k1_max, decoupled, X, xb)
        for j in range(n):
            k1[j] = min(k1[j], cap[j])
    _record(P, X, tau)


@nb.njit(cache=True)
def _guard(dt, tau, alpha, mu, k1_used, k1_max, decoupled, X, xb):
    """The cable-mode guard (change 5) after one sample: the band-passed energy of α τ (per
    joint if ``decoupled``, else summed over the joints, as ‖S‖), its fast and slow averages,
    and the ceiling CAP lowered where the fast one stays above GUARD_RATIO (GUARD_RATIO_ARMED
    once CAP is under its start, ``k1_max`` or _NO_CAP: the guard has acted there) times the
    slow one for GUARD_HOLD_S (up to GUARD_RUSH times sooner for faster growth), to
    GUARD_BACK times k1 over the ratio's excess (module docstring, change 5)."""
    n = tau.shape[0]
    g1, g2 = joints(X, G1, n, xb), joints(X, G2, n, xb)
    lp1, lp2, cap = joints(X, LP1, n, xb), joints(X, LP2, n, xb), joints(X, CAP, n, xb)
    fast, slow, hold = joints(X, GFAST, n, xb), joints(X, GSLOW, n, xb), joints(X, GHOLD, n, xb)
    a = 1.0 - math.exp(-2.0 * math.pi * GUARD_LP_HZ * dt)
    total = 0.0
    for j in range(n):
        v = alpha[j] * tau[j]
        lp1[j] += a * ((v - 2.0 * g1[j] + g2[j]) - lp1[j])
        lp2[j] += a * (lp1[j] - lp2[j])
        total += lp2[j] * lp2[j]
        g2[j] = g1[j]
        g1[j] = v
    c = at(GCOUNT, n, xb)
    X[c] += 1.0
    if X[c] <= 2.0:  # no second difference yet
        return
    mean = 1.0 / (X[c] - 2.0)  # the weight of a plain mean of the samples so far (1 first)
    for j in range(n):
        energy = lp2[j] * lp2[j] if decoupled else total
        fast[j] += (energy - fast[j]) * min(1.0, max(dt / GUARD_FAST_S, mean))
        slow[j] += (energy - slow[j]) * min(1.0, max(dt / GUARD_SLOW_S, mean))
        ratio = GUARD_RATIO_ARMED if cap[j] < min(k1_max[j], _NO_CAP) else GUARD_RATIO
        if fast[j] > ratio * slow[j]:  # faster growth counts up to GUARD_RUSH times
            rise = (fast[j] / slow[j] - 1.0) / (ratio - 1.0) if slow[j] > 0.0 else GUARD_RUSH
            hold[j] += dt * min(rise, GUARD_RUSH)
        else:
            hold[j] = 0.0
        if hold[j] >= GUARD_HOLD_S:
            # the faster the growth (the further the ratio is above GUARD_RATIO), the deeper
            back = GUARD_BACK / max(1.0, fast[j] / (GUARD_RATIO * slow[j])) if (
                slow[j] > 0.0) else GUARD_BACK
            cap[j] = max(min(cap[j], back * k1_used[j]), mu[j])
            hold[j] = 0.0
            slow[j] = fast[j]


@nb.njit(cache=True)
def _record(P, X, tau):
    """:func:`~cdm_arm.control.tde.tde_record`, kept here so the conditioning can compare."""
    n = tau.shape[0]
    L = int(P[0])
    th = 2 * n + (L + 1) * n
    for i in range(L, 0, -1):
        for j in range(n):
            X[th + i * n + j] = X[th + (i - 1) * n + j]
    for j in range(n):
        X[th + j] = tau[j]


@nb.njit(cache=True)
def astmftsm_robust_applied(P, X, tau):
    """The TDE keeps the torque the plant received; the conditioned integral redoes this
    sample's z step with the realizable sliding variable when it differs from the command."""
    n = tau.shape[0]
    L = int(P[0])
    th = 2 * n + (L + 1) * n
    pb, xb = tde_param_size(n), tde_state_size(n, L)
    conditioned = P[at(CONDITIONED, n, pb)] != 0.0
    differs = False
    for j in range(n):
        if tau[j] != X[th + j]:
            differs = True
    tde_applied(P, X, tau)
    if not (conditioned and differs):
        return
    k3, alpha = joints(P, K3, n, pb), joints(P, ALPHA, n, pb)
    eta_q = joints(P, ETA_Q, n, pb)
    decoupled = P[at(DECOUPLED, n, pb)] != 0.0
    implicit = P[at(IMPLICIT, n, pb)] != 0.0
    whole = implicit and P[at(IMPLICIT_INTEGRAL, n, pb)] != 0.0
    z, z_k = joints(X, Z, n, xb), joints(X, Z_K, n, xb)
    beta1, k1_used = joints(X, BETA1, n, xb), joints(X, K1_USED, n, xb)
    h = X[at(H, n, xb)]
    k2 = eta_q * k1_used
    u = np.empty(n)
    for j in range(n):
        u[j] = z_k[j] - (alpha[j] * tau[j] + beta1[j])  # z_k − v_a
    S_r = np.empty(n)
    xi2 = np.empty(n)
    if whole:
        _implicit_step(h * u, k1_used, k2, k3, h, 0.0, decoupled, S_r, xi2)
    else:
        # k1 ξ1(X) = z_k − v_a at X = S_r (explicit) or at X = S⁺_r (semi-implicit, whose
        # S_r = S⁺_r + h k1 ξ1(S⁺_r) = S⁺_r + h (z_k − v_a): the measured S that gives it)
        _explicit_realizable(u, k1_used, k3, decoupled, S_r)
        if implicit:
            for j in range(n):
                S_r[j] += h * u[j]
        tot = math.sqrt(np.sum(S_r * S_r))
        for j in range(n):
            _, xi2[j] = xi_terms(S_r[j], abs(S_r[j]) if decoupled else tot, k3[j])
    for j in range(n):
        z[j] = z_k[j] - h * k2[j] * xi2[j]


class AstMftsmRobust(TdeController, TwistingState):
    """AST-MFTSM with a bounded gain, averaged TDE, semi-implicit (or fully implicit) and
    conditioned super-twisting terms (module docstring); every change switchable."""

    name: ClassVar[str] = "astmftsm_robust"
    gains_class = AstMftsmRobustGains
    uses_envelope: ClassVar[bool] = True
    law = astmftsm_robust_law
    applied_law = astmftsm_robust_applied
    param_layout, state_layout = PARAMS, STATE

    def __init__(self, n: int, dt: float, gains: AstMftsmRobustGains | None = None) -> None:
        super().__init__(n, dt, gains)
        g = self.gains
        self.k3 = per_joint(g.k3, n, "k3")
        self.varpi = per_joint(g.varpi, n, "varpi")
        if g.implicit and not g.decoupled and np.ptp(self.k3) != 0:
            raise ScenarioError("the implicit multivariable form needs one k3 for every "
                                "joint (or decoupled = true, or implicit = false)", key="k3",
                                value=self.k3.tolist())
        self.adaptation = adaptation_gains(g, n)
        self.k1_max = (np.full(n, math.inf) if g.k1_max is None
                       else per_joint(g.k1_max, n, "k1_max"))
        below = np.flatnonzero(self.k1_max < self.adaptation["k1_init"])
        if below.size:
            j = int(below[0])
            raise ScenarioError(
                f"k1_max = {self.k1_max[j]:g} is below k1_init = "
                f"{self.adaptation['k1_init'][j]:g} (joint {j}): the ceiling would override "
                "the initial gain; raise k1_max or lower k1_init", key="k1_max",
                value=g.k1_max)
        if g.implicit and not g.decoupled:
            for name, v in (*self.adaptation.items(), ("k1_max", self.k1_max)):
                if np.any(v != v[0]):
                    raise ScenarioError(
                        "the implicit multivariable form has one adaptive gain k1 for every "
                        f"joint: {name} must be the same on every joint (or decoupled = "
                        "true, or implicit = false)", key=name, value=v.tolist())
        self._setup()

    def law_params(self) -> dict[str, Any]:
        g, a = self.gains, self.adaptation
        return {"k3": self.k3, "varpi": self.varpi, "alpha": self.varpi / self.M_bar,
                "k1_rate": a["k1_rate"], "epsilon": a["epsilon"], "eta_q": a["eta_q"],
                "mu": a["mu"], "k1_max": self.k1_max, "decoupled": bool(g.decoupled),
                "barrier": bool(g.barrier), "implicit": bool(g.implicit),
                "implicit_integral": bool(g.implicit_integral),
                "conditioned": bool(g.conditioned), "guard": bool(g.guard)}

    def law_state(self, q0: np.ndarray, tau0: np.ndarray) -> dict[str, Any]:
        # z, k1, z_k, β1, k1 used, the control period (read by ``applied``), then the
        # guard's filters, its ceiling (k1_max; inf stored as the largest float) and averages.
        return {"z": 0.0, "k1": self.adaptation["k1_init"], "z_k": 0.0, "beta1": 0.0,
                "k1_used": 0.0, "h": self.dt, "g1": 0.0, "g2": 0.0, "lp1": 0.0, "lp2": 0.0,
                "cap": np.minimum(self.k1_max, _NO_CAP), "gfast": 0.0,
                "gslow": 0.0, "ghold": 0.0, "gcount": 0.0}
