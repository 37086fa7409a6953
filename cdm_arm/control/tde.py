"""Time-delay estimation of the lumped dynamics (SPEC section 4, paper eqs. 13-16).

Lumped model M̃ q̈ + f = τ_m. One sample late, f̂(t) = τ_m(t − Δt) − M̃ q̈(t − Δt), with the
acceleration from a central second difference of measured positions::

    q̈(t − Δt) = (q(t) − 2 q(t − Δt) + q(t − 2Δt)) / Δt²   for t > T_s,   0 for t <= T_s  (15)

Optionally a first-order low-pass filter on that acceleration estimate (the paper's remedy for
measurement noise), off by default.
"""

from __future__ import annotations

import math

import numpy as np

from ..errors import ScenarioError

__all__ = ["TimeDelayEstimator"]


class TimeDelayEstimator:
    """f̂ from the delayed command and a finite-difference acceleration.

    Args:
        M_bar: M̃, the constant diagonal inertia of the lumped model [kg·m²], shape ``(n,)``.
        dt: Δt, the control period [s].
        startup: T_s, the start-up window of eq. (15) [s], >= (L + 1) Δt (default (L + 1) Δt,
            i.e. 2 Δt for the paper's one-sample delay).
        filter_hz: Cut-off of the optional first-order low-pass filter on q̈ [Hz]
            (``None``: no filter).
        delay_steps: L, the delay in control periods (default 1, the paper's Δt). With L > 1,
            f̂(t) = τ_m(t − LΔt) − M̃ q̈(t − LΔt), the acceleration from the second difference
            centred on t − LΔt.
    """

    def __init__(self, M_bar: np.ndarray, dt: float, startup: float | None = None,
                 filter_hz: float | None = None, delay_steps: int = 1) -> None:
        self.M_bar = np.asarray(M_bar, dtype=float)
        self.dt = float(dt)
        if isinstance(delay_steps, bool) or not isinstance(delay_steps, int) or delay_steps < 1:
            raise ScenarioError(f"TDE delay must be an integer >= 1 control period, got "
                                f"{delay_steps!r}", key="tde_delay_steps", value=delay_steps)
        self.delay_steps = delay_steps
        minimum = (delay_steps + 1) * dt
        self.startup = minimum if startup is None else float(startup)
        if self.startup < minimum * (1 - 1e-12):
            raise ScenarioError(
                f"TDE start-up window must be >= {delay_steps + 1} control periods "
                f"({minimum} s), got {startup}",
                key="tde_startup", value=startup,
            )
        if filter_hz is not None and not (math.isfinite(filter_hz) and filter_hz > 0):
            raise ScenarioError(f"filter cut-off must be > 0 [Hz], got {filter_hz!r}",
                                key="tde_filter_hz", value=filter_hz)
        self.filter_hz = filter_hz
        # Discrete first-order filter y += a (x − y), a = Δt / (τ_f + Δt), τ_f = 1 / (2π f_c).
        self._alpha = 1.0 if filter_hz is None else dt / (1.0 / (2 * math.pi * filter_hz) + dt)
        n = self.M_bar.size
        self.reset(np.zeros(n), np.zeros(n))

    def reset(self, q0: np.ndarray, tau0: np.ndarray) -> None:
        """At rest at ``q0`` with the held command ``tau0``: past positions are ``q0``."""
        L = self.delay_steps
        q0 = np.array(q0, dtype=float)
        # _q[i] = q(t − (i + 1) Δt) before the current sample is added; _tau[i] likewise.
        self._q = [q0.copy() for _ in range(L + 1)]
        self._tau = [np.array(tau0, dtype=float) for _ in range(L)]
        self._ddq = np.zeros_like(q0)

    @property
    def acceleration(self) -> np.ndarray:
        """The (filtered) estimate of q̈(t − LΔt) used by the last :meth:`estimate` [rad/s²]."""
        return self._ddq

    def estimate(self, t: float, q: np.ndarray) -> np.ndarray:
        """f̂(t) [N·m] from the measured ``q`` at time ``t``; shifts the position history."""
        L = self.delay_steps
        q = np.array(q, dtype=float)
        hist = [q, *self._q]  # hist[i] = q(t − i Δt)
        if t > self.startup + 1e-12 * self.dt:
            raw = (hist[L - 1] - 2.0 * hist[L] + hist[L + 1]) / (self.dt * self.dt)
            self._ddq = self._ddq + self._alpha * (raw - self._ddq)
        else:
            self._ddq = np.zeros_like(q)
        self._q = hist[: L + 1]
        return self._tau[L - 1] - self.M_bar * self._ddq

    def record(self, tau: np.ndarray) -> None:
        """Store the command applied now: it is τ_m(t − LΔt) L samples later."""
        self._tau = [np.array(tau, dtype=float), *self._tau[: self.delay_steps - 1]]
