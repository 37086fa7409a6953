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
rate (explicit Euler), after the torque of the sample is computed.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from ..envelope import barrier_partials
from .base import Controller, Gains, Observation, per_joint
from .tde import TimeDelayEstimator

__all__ = ["AstMftsmGains", "AstMftsm", "xi1", "xi2", "BARRIER_CLAMP"]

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

    _positive: ClassVar[tuple[str, ...]] = (
        "M_bar", "k3", "epsilon", "eta_q", "varpi", "mu", "k1_init", "tde_startup",
        "tde_filter_hz", "tde_delay_steps")
    _nonnegative: ClassVar[tuple[str, ...]] = ("k1_rate",)
    _optional: ClassVar[tuple[str, ...]] = ("tde_startup", "tde_filter_hz")


def _norm(S: np.ndarray, decoupled: bool) -> np.ndarray:
    """‖S‖ broadcast to the joints: Euclidean over joints, or |S_i| when decoupled."""
    return np.abs(S) if decoupled else np.full_like(S, np.sqrt(S @ S))


def xi1(S: np.ndarray, k3: np.ndarray, decoupled: bool = False) -> np.ndarray:
    """ξ1(S) = S / ‖S‖^½ + k3 S (eq. 26); 0 at S = 0."""
    nrm = _norm(S, decoupled)
    safe = np.where(nrm > 0, nrm, 1.0)
    return np.where(nrm > 0, S / np.sqrt(safe), 0.0) + k3 * S


def xi2(S: np.ndarray, k3: np.ndarray, decoupled: bool = False) -> np.ndarray:
    """ξ2(S) = ½ S/‖S‖ + (3/2) k3 S/‖S‖^½ + k3² S = Dξ1(S) ξ1(S) (eq. 26, [fix]); 0 at S = 0."""
    nrm = _norm(S, decoupled)
    safe = np.where(nrm > 0, nrm, 1.0)
    singular = 0.5 * S / safe + 1.5 * k3 * S / np.sqrt(safe)
    return np.where(nrm > 0, singular, 0.0) + k3 * k3 * S


class AstMftsm(Controller):
    """AST-MFTSM (the paper's controller). See the module docstring for the law."""

    name: ClassVar[str] = "astmftsm"
    uses_envelope: ClassVar[bool] = True

    def __init__(self, n: int, dt: float, gains: AstMftsmGains | None = None) -> None:
        super().__init__(n, dt)
        self.gains = g = gains or AstMftsmGains()
        self.M_bar = per_joint(g.M_bar, n, "M_bar")
        self.k3 = per_joint(g.k3, n, "k3")
        self.varpi = per_joint(g.varpi, n, "varpi")
        self.k1_rate, self.epsilon = float(g.k1_rate), float(g.epsilon)
        self.eta_q, self.mu, self.k1_init = float(g.eta_q), float(g.mu), float(g.k1_init)
        self.decoupled = bool(g.decoupled)
        self.tde = TimeDelayEstimator(self.M_bar, dt, g.tde_startup, g.tde_filter_hz,
                                      g.tde_delay_steps)
        self._alpha = self.varpi / self.M_bar
        self.reset(np.zeros(n), np.zeros(n))

    def reset(self, q0: np.ndarray, tau0: np.ndarray) -> None:
        self.tde.reset(q0, tau0)
        self.z = np.zeros(self.n)
        # One adaptive gain (multivariable) or one per joint (decoupled), stored per joint.
        self.k1 = np.full(self.n, self.k1_init)
        self._diag = {"S": np.zeros(self.n), "k1": self.k1.copy(), "z": self.z.copy(),
                      "eta": np.zeros(self.n), "f_hat": np.array(tau0, dtype=float)}

    def compute(self, obs: Observation) -> np.ndarray:
        e = obs.q - obs.ref.q
        e_w = obs.dq - obs.ref.dq
        env = obs.env
        # The simulator stops when the true error leaves the envelope; a *measured* error
        # (noise, delay) can still fall outside, where the barrier is undefined. Never feed
        # it there: clamp to 99.9 % of the bound (no effect on a clean measurement inside).
        e = np.clip(e, -BARRIER_CLAMP * env.low, BARRIER_CLAMP * env.high)
        eta, deta_dh, deta_dl, gamma = barrier_partials(e, env.high, env.low)
        eta_omega = deta_dh * env.dhigh + deta_dl * env.dlow
        S = eta + self.varpi * e_w
        f_hat = self.tde.estimate(obs.t, obs.q)
        beta1 = eta_omega + gamma * e_w - self._alpha * f_hat - self.varpi * obs.ref.ddq
        k1 = self.k1
        tau = (-beta1 - k1 * xi1(S, self.k3, self.decoupled) + self.z) / self._alpha
        # State update at the control rate (explicit Euler).
        k2 = self.eta_q * k1
        self.z = self.z - self.dt * k2 * xi2(S, self.k3, self.decoupled)
        nrm = _norm(S, self.decoupled)
        k1_dot = np.where(k1 > self.mu, self.k1_rate * nrm * np.sign(nrm - self.epsilon),
                          self.mu)
        self.k1 = k1 + self.dt * k1_dot
        self.tde.record(tau)
        self._diag = {"S": S, "k1": k1, "z": self.z, "eta": eta, "f_hat": f_hat}
        return tau

    def diagnostics(self) -> dict[str, np.ndarray]:
        return self._diag
