"""The paper's controller: TDE-based adaptive super-twisting multivariable fast terminal sliding
mode with the barrier transform of the error envelope (SPEC section 5, eqs. 21-28)::

    S  = η + ϖ e_ω                                                    (21)
    α  = ϖ M̃⁻¹,   β1 = η_Ω + γ ∘ e_ω − ϖ M̃⁻¹ f̂ − ϖ q̈_d                  (24)
    τ_m = α⁻¹ (−β1 − k1 ξ1(S) + z),   ż = −k2 ξ2(S)                      (25)
    ξ1(S) = S / ‖S‖^½ + k3 S
    ξ2(S) = ½ S / ‖S‖ + (3/2) k3 S / ‖S‖^½ + k3² S  (= Dξ1(S) ξ1(S))     (26)
    k̇1 = k̄1 ‖S‖ sign(‖S‖ − ε) if k1 > μ, else μ;   k2 = η_q k1         (27)

‖·‖ is the Euclidean norm over the joints (multivariable, the default) or |·| per joint
(``decoupled = true``: one adaptive gain per joint). z and k1 are integrated at the control
rate (explicit Euler), after the torque of the sample is computed. The law is written once,
:func:`astmftsm_law`, compiled; both engines run it.

A measured error (noise, delay) can fall outside the envelope while the true one is inside
(the simulator stops when the true error leaves it); the barrier is undefined there, so the
measured error is clamped to ``BARRIER_CLAMP`` of the bound first (no effect on a clean
measurement inside).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar

import numba as nb
import numpy as np

from ..errors import ScenarioError
from ..signals.envelope import barrier_terms
from .base import Gains, per_joint
from .layout import Layout, N, at, joints
from .tde import tde_estimate, tde_param_size, tde_record, tde_state_size
from .tde_law import TdeController, TwistingState

__all__ = ["AstMftsmGains", "AstMftsm", "xi1", "xi2", "xi_terms", "astmftsm_law",
           "BARRIER_CLAMP", "sign", "ADAPTATION", "adaptation_gains"]

#: Fraction of the envelope a measured error is clamped to before the barrier transform.
BARRIER_CLAMP = 0.999


@dataclass(frozen=True)
class AstMftsmGains(Gains):
    """Gains of AST-MFTSM; defaults from the paper's Table 2 (SPEC section 5).

    Attributes:
        M_bar: M̃ of the lumped model [kg·m²] (Table 2: 0.12).
        k3: k_q3 of ξ1, ξ2 (Table 2: 8).
        k1_rate: k̄1, the adaptation rate of k1 (Table 2's "k_q1 = 10").
        epsilon: ε of the adaptive law (Table 2: ε_2 = 0.01).
        eta_q: η_q = k2 / k1 (Table 2: 1).
        varpi: ϖ, weight of e_ω in S [s] (Table 2: 2).
        mu: μ, the floor of k1 (Table 2: 0.2).
        k1_init: k1(0), not given by the paper: 10 [choice, SPEC section 5].
        decoupled: Per-joint norms instead of the Euclidean norm over joints.
        tde_startup: T_s of eq. (15) [s] (None: 2 Δt).
        tde_filter_hz: Low-pass cut-off on the TDE acceleration [Hz] (None: off).
        tde_delay_steps: TDE delay L in control periods (1: the paper's Δt).
        tde_averaged: Torque averaged over the second difference's two periods
            (:mod:`cdm_arm.control.tde`; off: the paper's form).
        barrier: The barrier transform of the envelope (default); ``false``: η = e, γ = 1,
            η_Ω = 0, the ablation of the barrier (the run still stops outside the envelope).
    """

    M_bar: Any = 0.12
    k3: Any = 8.0
    k1_rate: Any = 10.0
    epsilon: Any = 0.01
    eta_q: Any = 1.0
    varpi: Any = 2.0
    mu: Any = 0.2
    k1_init: Any = 10.0
    decoupled: bool = False
    tde_startup: Any = None
    tde_filter_hz: Any = None
    tde_delay_steps: Any = 1
    tde_averaged: bool = False
    barrier: bool = True

    _positive: ClassVar[tuple[str, ...]] = (
        "M_bar", "k3", "epsilon", "eta_q", "varpi", "mu", "k1_init", "tde_startup",
        "tde_filter_hz", "tde_delay_steps")
    _nonnegative: ClassVar[tuple[str, ...]] = ("k1_rate",)
    _optional: ClassVar[tuple[str, ...]] = ("tde_startup", "tde_filter_hz")


#: The gains of the adaptive law (27), one number or one per joint each.
ADAPTATION = ("k1_rate", "epsilon", "eta_q", "mu", "k1_init")


def adaptation_gains(g: AstMftsmGains, n: int) -> dict[str, np.ndarray]:
    """The adaptive law's gains (:data:`ADAPTATION`) as arrays of shape ``(n,)``; μ (the floor
    of k1) must not exceed k1(0) on any joint (SPEC section 5: k1 starts above its floor)."""
    out = {name: per_joint(getattr(g, name), n, name) for name in ADAPTATION}
    above = np.flatnonzero(out["mu"] > out["k1_init"])
    if above.size:
        j = int(above[0])
        raise ScenarioError(
            f"mu = {out['mu'][j]:g} (the floor of k1) is above k1_init = "
            f"{out['k1_init'][j]:g} (joint {j}): k1 would start below its floor",
            key="mu", value=g.mu)
    return out


@nb.njit(cache=True, inline="always")
def sign(x):
    """sign(x) with sign(0) = 0 and sign(nan) = nan (as ``numpy.sign``)."""
    if x > 0.0:
        return 1.0
    if x < 0.0:
        return -1.0
    if x == 0.0:
        return 0.0
    return x


@nb.njit(cache=True, inline="always")
def xi_terms(s, nrm, k3):
    """(ξ1, ξ2) of one joint with component ``s`` of S, ``nrm`` = ‖S‖ (eq. 26); the singular
    terms vanish at ‖S‖ = 0."""
    if nrm > 0:
        root = math.sqrt(nrm)
        return (s / root + k3 * s,
                0.5 * s / nrm + 1.5 * k3 * s / root + k3 * k3 * s)
    return 0.0 + k3 * s, 0.0 + k3 * k3 * s


@nb.njit(cache=True)
def _xi(S, k3, decoupled):
    n = S.shape[0]
    out = np.zeros((2, n))
    total = math.sqrt(np.sum(S * S))
    for j in range(n):
        out[0, j], out[1, j] = xi_terms(S[j], abs(S[j]) if decoupled else total, k3[j])
    return out


def xi1(S: np.ndarray, k3: np.ndarray, decoupled: bool = False) -> np.ndarray:
    """ξ1(S) = S / ‖S‖^½ + k3 S (eq. 26); 0 at S = 0 (the law's :func:`xi_terms`)."""
    return _xi(np.asarray(S, dtype=float), np.asarray(k3, dtype=float), decoupled)[0]


def xi2(S: np.ndarray, k3: np.ndarray, decoupled: bool = False) -> np.ndarray:
    """ξ2(S) = Dξ1(S) ξ1(S) (eq. 26, [fix]); 0 at S = 0 (the law's :func:`xi_terms`)."""
    return _xi(np.asarray(S, dtype=float), np.asarray(k3, dtype=float), decoupled)[1]


#: Parameters after the TDE block: per joint k3, ϖ, α = ϖ/M̃ and the adaptation's gains,
#: then the switches.
PARAMS = Layout(k3=N, varpi=N, alpha=N, k1_rate=N, epsilon=N, eta_q=N, mu=N, decoupled=1,
                barrier=1)
K3, VARPI, ALPHA, K1_RATE, EPSILON, ETA_Q, MU, DECOUPLED, BARRIER = PARAMS.slots
#: State after the TDE block: the super-twisting integral and the adaptive gain.
STATE = Layout(z=N, k1=N)
Z, K1 = STATE.slots


@nb.njit(cache=True)
def astmftsm_law(t, dt, q, dq, ref, env, P, X, tau, diag):
    """One sample of AST-MFTSM (the module docstring's equations, in their order)."""
    n = q.shape[0]
    pb, xb = tde_param_size(n), tde_state_size(n, int(P[0]))
    k3, varpi, alpha = joints(P, K3, n, pb), joints(P, VARPI, n, pb), joints(P, ALPHA, n, pb)
    k1_rate, eps = joints(P, K1_RATE, n, pb), joints(P, EPSILON, n, pb)
    eta_q, mu = joints(P, ETA_Q, n, pb), joints(P, MU, n, pb)
    decoupled = P[at(DECOUPLED, n, pb)] != 0.0
    barrier = P[at(BARRIER, n, pb)] != 0.0
    fhat = X[n:2 * n]
    z, k1 = joints(X, Z, n, xb), joints(X, K1, n, xb)
    S = diag[0]
    for j in range(n):
        ew = dq[j] - ref[1, j]
        if not barrier:  # the ablation: η = e, γ = 1, η_Ω = 0
            S[j] = q[j] - ref[0, j] + varpi[j] * ew
            tau[j] = ew
            continue
        lo, hi = env[0, j], env[1, j]
        e = min(max(q[j] - ref[0, j], -BARRIER_CLAMP * lo), BARRIER_CLAMP * hi)
        if math.isnan(q[j]):
            e = q[j]
        eta, deta_dh, deta_dl, gamma = barrier_terms(e, hi, lo)
        S[j] = eta + varpi[j] * ew
        # η_Ω + γ e_ω, the start of β1, kept in tau until f̂ is known.
        tau[j] = deta_dh * env[3, j] + deta_dl * env[2, j] + gamma * ew
    tde_estimate(t, dt, q, P, X)
    total = math.sqrt(np.sum(S * S))
    for j in range(n):
        nrm = abs(S[j]) if decoupled else total
        beta1 = tau[j] - alpha[j] * fhat[j] - varpi[j] * ref[2, j]
        x1, x2 = xi_terms(S[j], nrm, k3[j])
        k1j = k1[j]
        tau[j] = (-beta1 - k1j * x1 + z[j]) / alpha[j]
        k2 = eta_q[j] * k1j
        z[j] = z[j] - dt * k2 * x2
        k1dot = k1_rate[j] * nrm * sign(nrm - eps[j]) if k1j > mu[j] else mu[j]
        diag[1, j] = k1j
        k1[j] = k1j + dt * k1dot
    tde_record(P, X, tau)


class AstMftsm(TdeController, TwistingState):
    """AST-MFTSM (the paper's controller). See the module docstring for the law."""

    name: ClassVar[str] = "astmftsm"
    gains_class = AstMftsmGains
    uses_envelope: ClassVar[bool] = True
    law = astmftsm_law
    param_layout, state_layout = PARAMS, STATE

    def __init__(self, n: int, dt: float, gains: AstMftsmGains | None = None) -> None:
        super().__init__(n, dt, gains)
        self.k3 = per_joint(self.gains.k3, n, "k3")
        self.varpi = per_joint(self.gains.varpi, n, "varpi")
        self.adaptation = adaptation_gains(self.gains, n)
        self._setup()

    def law_params(self) -> dict[str, Any]:
        g, a = self.gains, self.adaptation
        return {"k3": self.k3, "varpi": self.varpi, "alpha": self.varpi / self.M_bar,
                "k1_rate": a["k1_rate"], "epsilon": a["epsilon"], "eta_q": a["eta_q"],
                "mu": a["mu"], "decoupled": bool(g.decoupled), "barrier": bool(g.barrier)}

    def law_state(self, q0: np.ndarray, tau0: np.ndarray) -> dict[str, Any]:
        return {"z": 0.0, "k1": self.adaptation["k1_init"]}
