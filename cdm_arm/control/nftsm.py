"""Baseline: TDE-based adaptive super-twisting nonsingular fast terminal sliding mode
(AST-NFTSM, the paper's reference [24]; SPEC section 6, a [choice] of the standard forms).

Per joint, with sig(x)^a = |x|^a sign(x)::

    s̄ = ė + k1 e + k2 sig(e)^α
    β(e) = sig(e)^α if s̄ = 0 or |e| >= Δ,  else r1 e + r2 sign(e) e²,
           r1 = (2 − α) Δ^(α−1),  r2 = (α − 1) Δ^(α−2)
    s  = ė + k1 e + k2 β(e)
    τ_m = M̄ (q̈_d − k1 ė − k2 β̇(e) − ρ1 sig(s)^½ + v) + f̂,    v̇ = −ρ2 sign(s)
    ρ̇1 = ω sign(|s| − μ) if ρ1 > ρ1min, else η;   ρ1 <= ρ1max;   ρ2 = 2θ ρ1 + 4θ²

This law has no envelope: it does not use the barrier. Written once, :func:`nftsm_law`,
compiled; both engines run it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar

import numba as nb
import numpy as np

from ..errors import ScenarioError
from .astmftsm import sign
from .base import Gains, per_joint
from .layout import Layout, N, joints
from .tde import tde_estimate, tde_param_size, tde_record, tde_state_size
from .tde_law import TdeController

__all__ = ["NftsmGains", "Nftsm", "nftsm_law"]

#: The gains of the adaptation of ρ1, one number or one per joint each.
_PER_JOINT = ("theta", "omega", "mu", "eta", "rho1_min", "rho1_max", "rho1_init")


@dataclass(frozen=True)
class NftsmGains(Gains):
    """Gains of AST-NFTSM, defaults as printed in the paper (SPEC section 6).

    Attributes:
        M_bar: M̄ [kg·m²] (0.12). k1, k2: surface gains (1.4, 1.4). alpha: α (0.8).
        Delta: Δ, the switching width of β [rad] (0.1). eta: η, growth of ρ1 at its floor (0.2).
        omega: ω, adaptation rate of ρ1 (20). mu: μ, the |s| threshold (0.003).
        rho1_min, rho1_max: bounds of ρ1 (2, 30). theta: θ of ρ2 = 2θρ1 + 4θ² (0.04).
        rho1_init: ρ1(0), not printed: ρ1min [choice].
        tde_startup, tde_filter_hz, tde_delay_steps, tde_averaged: as for AST-MFTSM.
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
    tde_averaged: bool = False

    _positive: ClassVar[tuple[str, ...]] = (
        "M_bar", "alpha", "Delta", "rho1_max", "tde_startup", "tde_filter_hz",
        "tde_delay_steps")
    _nonnegative: ClassVar[tuple[str, ...]] = (
        "k1", "k2", "eta", "omega", "mu", "rho1_min", "theta", "rho1_init")
    _optional: ClassVar[tuple[str, ...]] = ("tde_startup", "tde_filter_hz")


#: Parameters after the TDE block, each per joint (c4 = 4θ²).
PARAMS = Layout(k1=N, k2=N, alpha=N, Delta=N, r1=N, r2=N, theta=N, omega=N, mu=N, eta=N,
                rho1_min=N, rho1_max=N, c4=N)
(C1, C2, AL, DELTA, R1, R2, THETA, OMEGA, MU, ETA, RHO1_MIN, RHO1_MAX,
 C4) = PARAMS.slots
#: State after the TDE block: the super-twisting integral v and the adaptive gain ρ1.
STATE = Layout(v=N, rho1=N)
V, RHO1 = STATE.slots


@nb.njit(cache=True)
def nftsm_law(t, dt, q, dq, ref, env, P, X, tau, diag):  # noqa: ARG001 - no envelope
    """One sample of AST-NFTSM (the module docstring's equations, in their order)."""
    n = q.shape[0]
    tp, xb = tde_param_size(n), tde_state_size(n, int(P[0]))
    c1, c2, al = joints(P, C1, n, tp), joints(P, C2, n, tp), joints(P, AL, n, tp)
    Delta, r1, r2 = joints(P, DELTA, n, tp), joints(P, R1, n, tp), joints(P, R2, n, tp)
    theta, omega = joints(P, THETA, n, tp), joints(P, OMEGA, n, tp)
    mu, eta = joints(P, MU, n, tp), joints(P, ETA, n, tp)
    rho1_min, rho1_max = joints(P, RHO1_MIN, n, tp), joints(P, RHO1_MAX, n, tp)
    c4 = joints(P, C4, n, tp)
    fhat = X[n:2 * n]
    v, rho1 = joints(X, V, n, xb), joints(X, RHO1, n, xb)
    s_a = diag[0]
    for j in range(n):
        e = q[j] - ref[0, j]
        de = dq[j] - ref[1, j]
        abs_e = abs(e)
        sig_e = abs_e ** al[j] * sign(e)
        s_bar = de + c1[j] * e + c2[j] * sig_e
        if (s_bar == 0) or (abs_e >= Delta[j]):
            beta = sig_e
            dbeta = (al[j] * abs_e ** (al[j] - 1) if abs_e > 0 else 0.0) * de
        else:
            beta = r1[j] * e + r2[j] * sign(e) * e * e
            dbeta = (r1[j] + 2 * r2[j] * abs_e) * de
        s_a[j] = de + c1[j] * e + c2[j] * beta
        # The feedforward and surface terms, kept in tau until f̂ is known.
        tau[j] = ref[2, j] - c1[j] * de - c2[j] * dbeta
    tde_estimate(t, dt, q, P, X)
    M_bar = P[tp - n:tp]  # M̃ ends the TDE block
    for j in range(n):
        s = s_a[j]
        r = rho1[j]
        tau[j] = M_bar[j] * (tau[j] - r * (math.sqrt(abs(s)) * sign(s)) + v[j]) + fhat[j]
        rho2 = 2 * theta[j] * r + c4[j]
        v[j] = v[j] - dt * rho2 * sign(s)
        rdot = omega[j] * sign(abs(s) - mu[j]) if r > rho1_min[j] else eta[j]
        diag[1, j] = r
        rho1[j] = min(r + dt * rdot, rho1_max[j])
    tde_record(P, X, tau)


class Nftsm(TdeController):
    """AST-NFTSM baseline. See the module docstring for the law."""

    name: ClassVar[str] = "nftsm"
    gains_class = NftsmGains
    law = nftsm_law
    param_layout, state_layout = PARAMS, STATE

    def __init__(self, n: int, dt: float, gains: NftsmGains | None = None) -> None:
        super().__init__(n, dt, gains)
        g = self.gains
        self.k1, self.k2 = per_joint(g.k1, n, "k1"), per_joint(g.k2, n, "k2")
        self.alpha, self.Delta = per_joint(g.alpha, n, "alpha"), per_joint(g.Delta, n, "Delta")
        self.r1 = (2 - self.alpha) * self.Delta ** (self.alpha - 1)
        self.r2 = (self.alpha - 1) * self.Delta ** (self.alpha - 2)
        if np.any(self.alpha >= 1.0):
            raise ScenarioError(f"alpha (the terminal exponent α) must be in (0, 1), got "
                                f"{g.alpha!r}", key="alpha", value=g.alpha)
        self.rho = {name: per_joint(getattr(g, name), n, name) for name in _PER_JOINT}
        for low, high in (("rho1_min", "rho1_max"), ("rho1_init", "rho1_max")):
            bad = np.flatnonzero(self.rho[low] > self.rho[high])
            if bad.size:
                j = int(bad[0])
                raise ScenarioError(
                    f"{low} = {self.rho[low][j]:g} is above {high} = {self.rho[high][j]:g} "
                    f"(joint {j}): ρ1 must satisfy rho1_min <= rho1_max and start at or "
                    "below its ceiling", key=low, value=getattr(g, low))
        self._setup()

    def law_params(self) -> dict[str, Any]:
        r = self.rho
        return {"k1": self.k1, "k2": self.k2, "alpha": self.alpha, "Delta": self.Delta,
                "r1": self.r1, "r2": self.r2, **{k: r[k] for k in (
                    "theta", "omega", "mu", "eta", "rho1_min", "rho1_max")},
                "c4": 4 * r["theta"] ** 2}

    def law_state(self, q0: np.ndarray, tau0: np.ndarray) -> dict[str, Any]:
        return {"v": 0.0, "rho1": self.rho["rho1_init"]}
