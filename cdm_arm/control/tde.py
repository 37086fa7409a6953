"""Time-delay estimation of the lumped dynamics (SPEC section 4, paper eqs. 13-16).

Lumped model M̃ q̈ + f = τ_m. L samples late, f̂(t) = τ_m(t − LΔt) − M̃ q̈(t − LΔt), with the
acceleration from the second difference of measured positions centred on t − LΔt::

    q̈(t − LΔt) = (q(t − (L−1)Δt) − 2 q(t − LΔt) + q(t − (L+1)Δt)) / Δt²
                 for t > T_s,   0 for t <= T_s                                    (15)

(L = 1 is the paper's form.) τ_m is the torque the *plant received* (after saturation and
dropped samples), not the command [fix, SPEC section 4: TDE integrates whatever it is fed].

Options:

* a first-order low-pass filter on the acceleration estimate (the paper's remedy for
  measurement noise), off by default;
* ``averaged``: f̂ = ½ (τ(t − LΔt) + τ(t − (L+1)Δt)) − M̃ q̈(t − LΔt), the torque averaged over
  the two periods the second difference spans [choice]. On a rigid joint under ZOH (r = M̃/M)
  the plain form has the estimator polynomial z^(L+1) − (1 − r/2) z + r/2 (SPEC section 4):
  a root at z = −1, the Nyquist frequency, for every M̃ when L is **even** (L = 2:
  (z + 1)(z² − z + r/2)); an odd L = 3 keeps a window on a rigid joint (and is mostly
  unstable on flexible joints, for another reason). The averaged form,
  z^(L+1) − ½ (1 − r)(z + 1), is stable for L = 1, 2, 3.

The estimator is written once, as compiled functions over a parameter block ``P`` and a
state block ``X`` (the layout below) that every TDE-based law places at the start of its own
parameters and state; :class:`TimeDelayEstimator` is the same code behind a small object.

Parameter block (``TDE_P0 + 3 n`` values): ``[L, averaged, t_threshold (n), filter_alpha (n),
M̃ (n)]`` (M̃ ends the block; start-up window and filter per joint: every gain takes
one number or one per joint). State block (``tde_state_size(n, L)`` values):
``[q̈ estimate (n), f̂ (n), q history (L+1, n), τ history (L+1, n)]`` with
``q_hist[i] = q(t − (i+1)Δt)`` and ``tau_hist[i] = τ(t − (i+1)Δt)`` before the current sample.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from ..errors import ScenarioError

__all__ = ["TimeDelayEstimator", "tde_params", "tde_state", "tde_estimate", "tde_record",
           "tde_applied",
           "tde_param_size", "tde_state_size", "TDE_P0"]

#: Scalars at the start of the parameter block (L, averaged), before the per-joint entries.
TDE_P0 = 2


@nb.njit(cache=True)
def tde_param_size(n: int) -> int:
    """Length of the TDE parameter block for ``n`` joints."""
    return TDE_P0 + 3 * n


@nb.njit(cache=True)
def tde_state_size(n: int, delay_steps: int) -> int:
    """Length of the TDE state block for ``n`` joints and delay L."""
    return 2 * n + 2 * (delay_steps + 1) * n


def tde_params(M_bar: np.ndarray, dt: float, startup: object = None,
               filter_hz: object = None, delay_steps: int = 1,
               averaged: bool = False) -> np.ndarray:
    """The parameter block, inputs validated.

    Args:
        M_bar: M̃, the constant diagonal inertia of the lumped model [kg·m²], shape ``(n,)``.
        dt: Δt, the control period [s].
        startup: T_s of eq. (15) [s], >= (L + 1) Δt (default (L + 1) Δt); one number or one
            per joint.
        filter_hz: Cut-off of the optional first-order low-pass filter on q̈ [Hz]
            (``None``: no filter); one number or one per joint.
        delay_steps: L, the delay in control periods (default 1, the paper's Δt).
        averaged: Average the torque over the two periods of the second difference.
    """
    M_bar = np.asarray(M_bar, dtype=float).ravel()
    n = M_bar.size
    if isinstance(delay_steps, bool) or not isinstance(delay_steps, int | np.integer) \
            or delay_steps < 1:
        raise ScenarioError(f"TDE delay must be an integer >= 1 control period, got "
                            f"{delay_steps!r}", key="tde_delay_steps", value=delay_steps)
    minimum = (delay_steps + 1) * dt
    t_s = np.full(n, minimum) if startup is None else _joints(startup, n, "tde_startup")
    if np.any(t_s < minimum * (1 - 1e-12)):
        raise ScenarioError(
            f"TDE start-up window must be >= {delay_steps + 1} control periods "
            f"({minimum} s), got {startup}",
            key="tde_startup", value=startup,
        )
    if filter_hz is None:
        alpha = np.ones(n)
    else:
        fc = _joints(filter_hz, n, "tde_filter_hz")
        if not np.all(np.isfinite(fc) & (fc > 0)):
            raise ScenarioError(f"filter cut-off must be > 0 [Hz], got {filter_hz!r}",
                                key="tde_filter_hz", value=filter_hz)
        # Discrete first-order filter y += a (x − y), a = Δt / (τ_f + Δt), τ_f = 1 / (2π f_c).
        alpha = dt / (1.0 / (2 * math.pi * fc) + dt)
    head = [float(delay_steps), 1.0 if averaged else 0.0]
    return np.concatenate([head, t_s + 1e-12 * dt, alpha, M_bar])


def _joints(value: object, n: int, key: str) -> np.ndarray:
    """One number or one per joint as an array of shape ``(n,)``."""
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 0:
        return np.full(n, float(arr))
    if arr.shape != (n,):
        raise ScenarioError(f"gain has {arr.size} values, the arm {n} joints", key=key,
                            value=arr.tolist())
    return arr.copy()


def tde_state(n: int, delay_steps: int, q0: np.ndarray, tau0: np.ndarray) -> np.ndarray:
    """The state block at rest at ``q0`` with the held command ``tau0``: every past position
    is ``q0``, every past torque ``tau0``, f̂ = ``tau0``."""
    L = int(delay_steps)
    X = np.zeros(tde_state_size(n, L))
    X[n:2 * n] = tau0
    X[2 * n:2 * n + (L + 1) * n] = np.tile(np.asarray(q0, dtype=float), L + 1)
    X[2 * n + (L + 1) * n:] = np.tile(np.asarray(tau0, dtype=float), L + 1)
    return X


@nb.njit(cache=True)
def tde_estimate(t, dt, q, P, X):
    """f̂(t) into ``X[n:2n]`` from the measured ``q`` at time ``t`` [s] (control period ``dt``
    [s]); shifts the position history. ``P``, ``X``: the TDE blocks (see the module docstring)."""
    n = q.shape[0]
    L = int(P[0])
    qh = 2 * n              # q history (L+1, n)
    th = 2 * n + (L + 1) * n  # τ history (L+1, n)
    for j in range(n):
        if t > P[TDE_P0 + j]:
            alpha = P[TDE_P0 + n + j]
            h0 = q[j] if L == 1 else X[qh + (L - 2) * n + j]
            h1 = X[qh + (L - 1) * n + j]
            h2 = X[qh + L * n + j]
            raw = (h0 - 2.0 * h1 + h2) / (dt * dt)
            X[j] = X[j] + alpha * (raw - X[j])
        else:
            X[j] = 0.0
    for i in range(L, 0, -1):
        for j in range(n):
            X[qh + i * n + j] = X[qh + (i - 1) * n + j]
    for j in range(n):
        X[qh + j] = q[j]
    averaged = P[1] != 0.0
    for j in range(n):
        tau = X[th + (L - 1) * n + j]
        if averaged:
            tau = 0.5 * (tau + X[th + L * n + j])
        X[n + j] = tau - P[TDE_P0 + 2 * n + j] * X[j]


@nb.njit(cache=True)
def tde_record(P, X, tau):
    """Store this sample's torque (the law's command, at the end of the law): it is
    τ(t − LΔt) L samples later. :func:`tde_applied` corrects it to what the plant received."""
    n = tau.shape[0]
    L = int(P[0])
    th = 2 * n + (L + 1) * n
    for i in range(L, 0, -1):
        for j in range(n):
            X[th + i * n + j] = X[th + (i - 1) * n + j]
    for j in range(n):
        X[th + j] = tau[j]


class TimeDelayEstimator:
    """f̂ from the delayed applied torque and a finite-difference acceleration (the compiled
    :func:`tde_estimate` / :func:`tde_record` behind an object). Arguments as
    :func:`tde_params`."""

    def __init__(self, M_bar: np.ndarray, dt: float, startup: float | None = None,
                 filter_hz: float | None = None, delay_steps: int = 1,
                 averaged: bool = False) -> None:
        self.M_bar = np.asarray(M_bar, dtype=float)
        self.dt = float(dt)
        self.P = tde_params(self.M_bar, dt, startup, filter_hz, delay_steps, averaged)
        self.delay_steps = int(delay_steps)
        n = self.M_bar.size
        #: T_s per joint [s].
        self.startup = self.P[TDE_P0:TDE_P0 + n] - 1e-12 * dt
        self.filter_hz = filter_hz
        self.averaged = bool(averaged)
        self.reset(np.zeros(self.M_bar.size), np.zeros(self.M_bar.size))

    def reset(self, q0: np.ndarray, tau0: np.ndarray) -> None:
        """At rest at ``q0`` with the held command ``tau0``: past positions are ``q0``."""
        self.X = tde_state(self.M_bar.size, self.delay_steps, q0, tau0)

    @property
    def acceleration(self) -> np.ndarray:
        """The (filtered) estimate of q̈(t − LΔt) used by the last :meth:`estimate` [rad/s²]."""
        return self.X[: self.M_bar.size].copy()

    def estimate(self, t: float, q: np.ndarray) -> np.ndarray:
        """f̂(t) [N·m] from the measured ``q`` at time ``t``; shifts the position history."""
        n = self.M_bar.size
        tde_estimate(float(t), self.dt, np.ascontiguousarray(q, dtype=float), self.P, self.X)
        return self.X[n:2 * n].copy()

    def record(self, tau: np.ndarray) -> None:
        """Store the torque of this sample: it is τ_m(t − LΔt) L samples later."""
        tde_record(self.P, self.X, np.ascontiguousarray(tau, dtype=float))

    def applied(self, tau: np.ndarray) -> None:
        """Correct this sample's record to the torque the plant received."""
        tde_applied(self.P, self.X, np.ascontiguousarray(tau, dtype=float))


@nb.njit(cache=True)
def tde_applied(P, X, tau):
    """Replace this sample's recorded torque by the one the plant received (after saturation
    and dropped samples): the engines call it after every sample, through the law's
    ``applied``; a loop that never calls it keeps the command (no saturation: the same)."""
    n = tau.shape[0]
    th = 2 * n + (int(P[0]) + 1) * n
    for j in range(n):
        X[th + j] = tau[j]


# ---------------------------------------------------------------------- one estimator for all
#: A scenario's ``[tde]`` key -> the gain it sets on every TDE-based controller.
TDE_KEYS: dict[str, str] = {
    "delay_steps": "tde_delay_steps",
    "averaged": "tde_averaged",
    "filter_hz": "tde_filter_hz",
    "startup": "tde_startup",
}
#: The estimator a scenario gives every controller when it has no ``[tde]`` table: the
#: paper's form (plain, L = 1, no filter, start-up (L + 1) Δt), as :func:`tde_params`.
TDE_DEFAULTS: dict[str, object] = {"tde_delay_steps": 1, "tde_averaged": False,
                                   "tde_filter_hz": None, "tde_startup": None}


def uses_tde(gain_names: object) -> bool:
    """Whether a gains class with these field names has a TDE (every ``tde_*`` gain)."""
    names = set(gain_names)  # type: ignore[arg-type]
    return all(k in names for k in TDE_DEFAULTS)


def estimator(gains: object) -> dict[str, object] | None:
    """The TDE settings of a controller's gains (a mapping), or ``None`` if it has none:
    ``{"tde_delay_steps", "tde_averaged", "tde_filter_hz", "tde_startup"}`` with the
    defaults of :data:`TDE_DEFAULTS` for what the gains leave out."""
    from collections.abc import Mapping

    if not isinstance(gains, Mapping) or not any(k in gains for k in TDE_DEFAULTS):
        return None
    out = {}
    for k, default in TDE_DEFAULTS.items():
        v = gains.get(k, default)
        if k == "tde_delay_steps":
            v = int(v or 1)
        elif k == "tde_averaged":
            v = bool(v)
        elif v is not None:
            v = float(v)
        out[k] = v
    return out


def describe_estimator(est: dict[str, object]) -> str:
    """One phrase for a TDE setting: ``plain, L = 1`` / ``averaged, L = 2, low-pass 50 Hz,
    start-up 0.01 s``."""
    parts = ["averaged" if est["tde_averaged"] else "plain", f"L = {est['tde_delay_steps']}"]
    if est.get("tde_filter_hz") is not None:
        parts.append(f"low-pass {est['tde_filter_hz']:g} Hz")
    if est.get("tde_startup") is not None:
        parts.append(f"start-up {est['tde_startup']:g} s")
    return ", ".join(parts)


def unequal_estimators(by_label: dict[str, object]) -> str | None:
    """``"unequal estimators: astmftsm_robust (averaged, L = 1); astmftsm, nftsm (plain,
    L = 1)"`` when the controllers of a run (label -> gains mapping) do not all share the same
    TDE settings, else ``None``. Controllers without a TDE are left out."""
    groups: dict[str, list[str]] = {}
    for label, gains in by_label.items():
        est = estimator(gains)
        if est is not None:
            groups.setdefault(describe_estimator(est), []).append(label)
    if len(groups) <= 1:
        return None
    return "unequal estimators: " + "; ".join(
        f"{', '.join(labels)} ({desc})" for desc, labels in groups.items())


__all__ += ["TDE_KEYS", "TDE_DEFAULTS", "uses_tde", "estimator", "describe_estimator",
            "unequal_estimators"]
