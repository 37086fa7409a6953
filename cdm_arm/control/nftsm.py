"""Baseline: TDE-based adaptive super-twisting nonsingular fast terminal sliding mode
(AST-NFTSM, the paper's reference [24]; SPEC section 6, a [choice] of the standard forms).

Per joint, with sig(x)^a = |x|^a sign(x)::

    s̄ = ė + k1 e + k2 sig(e)^α
    β(e) = sig(e)^α if s̄ = 0 or |e| >= Δ,  else r1 e + r2 sign(e) e²,
           r1 = (2 − α) Δ^(α−1),  r2 = (α − 1) Δ^(α−2)
    s  = ė + k1 e + k2 β(e)
    τ_m = M̄ (q̈_d − k1 ė − k2 β̇(e) − ρ1 sig(s)^½ + v) + f̂,    v̇ = −ρ2 sign(s)
    ρ̇1 = ω sign(|s| − μ) if ρ1 > ρ1min, else η;   ρ1 <= ρ1max;   ρ2 = 2θ ρ1 + 4θ²

This law has no envelope: it does not use the barrier.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from .base import Controller, Gains, Observation, per_joint
from .tde import TimeDelayEstimator

__all__ = ["NftsmGains", "Nftsm"]


@dataclass(frozen=True)
class NftsmGains(Gains):
    """Gains of AST-NFTSM, defaults as printed in the paper (SPEC section 6).

    Attributes:
        M_bar: M̄ [kg·m²] (0.12). k1, k2: surface gains (1.4, 1.4). alpha: α (0.8).
        Delta: Δ, the switching width of β [rad] (0.1). eta: η, growth of ρ1 at its floor (0.2).
        omega: ω, adaptation rate of ρ1 (20). mu: μ, the |s| threshold (0.003).
        rho1_min, rho1_max: bounds of ρ1 (2, 30). theta: θ of ρ2 = 2θρ1 + 4θ² (0.04).
        rho1_init: ρ1(0), not printed: ρ1min [choice].
        tde_startup, tde_filter_hz, tde_delay_steps: as for AST-MFTSM.
    """

    M_bar: Any = 0.12
    k1: Any = 1.4
    k2: Any = 1.4
    alpha: Any = 0.8
    Delta: Any = 0.1
    eta: Any = 0.2
    omega: Any = 20.0
    mu: Any = 0.003
    rho1_min: Any = 2.0
    rho1_max: Any = 30.0
    theta: Any = 0.04
    rho1_init: Any = 2.0
    tde_startup: Any = None
    tde_filter_hz: Any = None
    tde_delay_steps: Any = 1

    _positive: ClassVar[tuple[str, ...]] = (
        "M_bar", "alpha", "Delta", "rho1_max", "tde_startup", "tde_filter_hz",
        "tde_delay_steps")
    _nonnegative: ClassVar[tuple[str, ...]] = (
        "k1", "k2", "eta", "omega", "mu", "rho1_min", "theta", "rho1_init")
    _optional: ClassVar[tuple[str, ...]] = ("tde_startup", "tde_filter_hz")


def _sig(x: np.ndarray, a: float | np.ndarray) -> np.ndarray:
    return np.abs(x) ** a * np.sign(x)


class Nftsm(Controller):
    """AST-NFTSM baseline. See the module docstring for the law."""

    name: ClassVar[str] = "nftsm"

    def __init__(self, n: int, dt: float, gains: NftsmGains | None = None) -> None:
        super().__init__(n, dt)
        self.gains = g = gains or NftsmGains()
        self.M_bar = per_joint(g.M_bar, n, "M_bar")
        self.k1, self.k2 = per_joint(g.k1, n, "k1"), per_joint(g.k2, n, "k2")
        self.alpha, self.Delta = per_joint(g.alpha, n, "alpha"), per_joint(g.Delta, n, "Delta")
        self.r1 = (2 - self.alpha) * self.Delta ** (self.alpha - 1)
        self.r2 = (self.alpha - 1) * self.Delta ** (self.alpha - 2)
        self.tde = TimeDelayEstimator(self.M_bar, dt, g.tde_startup, g.tde_filter_hz,
                                      g.tde_delay_steps)
        self.reset(np.zeros(n), np.zeros(n))

    def reset(self, q0: np.ndarray, tau0: np.ndarray) -> None:
        self.tde.reset(q0, tau0)
        self.v = np.zeros(self.n)
        self.rho1 = np.full(self.n, float(self.gains.rho1_init))
        self._diag = {"S": np.zeros(self.n), "k1": self.rho1.copy(), "v": self.v.copy()}

    def compute(self, obs: Observation) -> np.ndarray:
        g = self.gains
        e = obs.q - obs.ref.q
        de = obs.dq - obs.ref.dq
        abs_e = np.abs(e)
        s_bar = de + self.k1 * e + self.k2 * _sig(e, self.alpha)
        terminal = (s_bar == 0) | (abs_e >= self.Delta)
        safe_e = np.where(abs_e > 0, abs_e, 1.0)
        beta = np.where(terminal, _sig(e, self.alpha), self.r1 * e + self.r2 * np.sign(e) * e * e)
        dbeta = np.where(
            terminal,
            np.where(abs_e > 0, self.alpha * safe_e ** (self.alpha - 1), 0.0) * de,
            (self.r1 + 2 * self.r2 * abs_e) * de,
        )
        s = de + self.k1 * e + self.k2 * beta
        f_hat = self.tde.estimate(obs.t, obs.q)
        rho1 = self.rho1
        tau = self.M_bar * (obs.ref.ddq - self.k1 * de - self.k2 * dbeta
                            - rho1 * _sig(s, 0.5) + self.v) + f_hat
        rho2 = 2 * g.theta * rho1 + 4 * g.theta**2
        self.v = self.v - self.dt * rho2 * np.sign(s)
        rho1_dot = np.where(rho1 > g.rho1_min, g.omega * np.sign(np.abs(s) - g.mu), g.eta)
        self.rho1 = np.minimum(rho1 + self.dt * rho1_dot, g.rho1_max)
        self.tde.record(tau)
        self._diag = {"S": s, "k1": rho1, "v": self.v}
        return tau

    def diagnostics(self) -> dict[str, np.ndarray]:
        return self._diag
