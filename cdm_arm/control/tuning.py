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

from __future__ import annotations

import functools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.linalg import expm

from ..errors import ScenarioError, did_you_mean
from ..signals.run_poses import MOVE_SAMPLES, envelope_horizon, move_poses

__all__ = [
    "JointModel", "OuterLoop", "discretise", "closed_loop_matrix", "spectral_radius",
    "stable_window", "pick_in_window", "outer_loops", "DF_SQRT", "DF_SIGN",
    "MARGIN", "JointWindow",
]

#: Describing-function constant of sig(x)^½ (gain 1.113 A^(−½) at amplitude A):
#: 2 Γ(5/4) / (√π Γ(7/4)).
DF_SQRT = 2.0 * math.gamma(1.25) / (math.sqrt(math.pi) * math.gamma(1.75))
#: Describing-function constant of sign(x) (gain 4 / (π A)).
DF_SIGN = 4.0 / math.pi
#: Multiplicative margin the chosen M̄ keeps to both window ends when the window allows it
#: (:func:`pick_in_window`).
MARGIN = 2.0
#: Scan range of M̄ relative to the joint's total inertia J + m.
_SCAN = (1e-7, 10.0)
#: A spectral radius below this is stable (the slow poles of the outer loop sit near 1).
_STABLE = 1.0 - 1e-12


@dataclass(frozen=True)
class JointModel:
    """The linear two-mass model of the joints (arrays of shape ``(n,)``; ``M`` is ``(n, n)``).

    Attributes:
        J: Motor inertia [kg·m²]. M: Link inertia matrix [kg·m²] (diagonal for one joint).
        k_s: Cable stiffness [N·m/rad]. d_s: Cable damping [N·m·s/rad].
        d_m: Motor damping [N·m·s/rad]. f_v: Link viscous friction [N·m·s/rad].
    """

    J: np.ndarray
    M: np.ndarray
    k_s: np.ndarray
    d_s: np.ndarray
    d_m: np.ndarray
    f_v: np.ndarray

    @classmethod
    def single(cls, J: float, m: float, k_s: float, d_s: float, d_m: float = 0.0,
               f_v: float = 0.0) -> JointModel:
        """One joint with link inertia ``m``."""
        return cls(*(np.atleast_1d(np.asarray(v, dtype=float)) for v in (J, m, k_s, d_s, d_m,
                                                                            f_v)))

    def __post_init__(self) -> None:
        object.__setattr__(self, "M", np.atleast_2d(np.asarray(self.M, dtype=float)))

    @property
    def n(self) -> int:
        return int(np.size(self.J))

    def continuous(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(A, B, E) of ẋ = A x + B τ_m + E τ_d, x = [θ, θ̇, q, q̇] (blocks of n)."""
        n = self.n
        Z, eye = np.zeros((n, n)), np.eye(n)
        Ji = np.diag(1.0 / self.J)
        Mi = np.linalg.inv(self.M)
        Ks, Ds, Dm, Fv = (np.diag(v) for v in (self.k_s, self.d_s, self.d_m, self.f_v))
        A = np.block([
            [Z, eye, Z, Z],
            [-Ji @ Ks, -Ji @ (Dm + Ds), Ji @ Ks, Ji @ Ds],
            [Z, Z, Z, eye],
            [Mi @ Ks, Mi @ Ds, -Mi @ Ks, -Mi @ (Ds + Fv)],
        ])
        B = np.vstack([Z, Ji, Z, Z])
        E = np.vstack([Z, Z, Z, -Mi])
        return A, B, E


def discretise(model: JointModel, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Exact zero-order-hold sampling at ``dt`` [s]: (A_d, B_d, E_d)."""
    if model.n == 1:  # the window scans reuse the same joints: cache them (read-only)
        key = (*(float(np.asarray(v).ravel()[0]) for v in (
            model.J, model.M, model.k_s, model.d_s, model.d_m, model.f_v)), float(dt))
        return _discretise_one(key)
    return _discretise(model, dt)


@functools.lru_cache(maxsize=4096)
def _discretise_one(key: tuple[float, ...]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    out = _discretise(JointModel.single(*key[:6]), key[6])
    for a in out:
        a.setflags(write=False)
    return out


def _discretise(model: JointModel, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    A, B, E = model.continuous()
    nx, nu = A.shape[0], B.shape[1] + E.shape[1]
    big = np.zeros((nx + nu, nx + nu))
    big[:nx, :nx] = A * dt
    big[:nx, nx:] = np.hstack([B, E]) * dt
    ex = expm(big)
    Ad, BE = ex[:nx, :nx], ex[:nx, nx:]
    return Ad, BE[:, : B.shape[1]], BE[:, B.shape[1]:]


@dataclass(frozen=True)
class OuterLoop:
    """A controller's law linearised about e = 0 (arrays of shape ``(n,)`` or scalars):
    u = −K_p e − K_d ė + w,  w_{k+1} = w_k − Δt (K_ie e + K_id ė).

    Attributes:
        kp [1/s²], kd [1/s], ki_e [1/s³], ki_d [1/s²]. label: what case this is.
    """

    kp: Any
    kd: Any
    ki_e: Any = 0.0
    ki_d: Any = 0.0
    label: str = ""


def _filter_gain(dt: float, filter_hz: Any) -> Any:
    """a of â += a (raw − â), as in :class:`~cdm_arm.control.tde.TimeDelayEstimator` (one
    cut-off [Hz] or one per joint: a number or an array)."""
    if filter_hz is None:
        return 1.0
    return dt / (1.0 / (2 * math.pi * np.asarray(filter_hz, dtype=float)) + dt)


def _joint_filter(filter_hz: Any, idx: int | Sequence[int]) -> Any:
    """The TDE filter cut-off of joint ``idx`` (or of the joints ``idx``): ``None``, one
    number for every joint, or the entries of a per-joint list."""
    if filter_hz is None or np.ndim(filter_hz) == 0:
        return filter_hz
    arr = np.asarray(filter_hz, dtype=float)
    return float(arr[idx]) if isinstance(idx, int | np.integer) else arr[list(idx)]


def closed_loop_matrix(model: JointModel, M_bar: Any, outer: OuterLoop, dt: float,
                       delay: int = 1, filter_hz: float | None = None,
                       sampled: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
                       averaged: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The sampled closed loop z_{k+1} = A_cl z_k + E_cl τ_d,k, and C with q_k = C z_k.

    State z = [x (4n), q_{k−1} … q_{k−L−1} ((L+1) n), τ_{k−1} … τ_{k−L} (L n; to τ_{k−L−1}
    when ``averaged``), â_{k−1} (n), w (n, only when the law has an integral term)].
    ``sampled``: (A_d, B_d, E_d) from :func:`discretise`, to reuse. ``averaged``: the TDE's
    torque averaged over the two periods of the second difference (``tde_averaged``).
    """
    n, L = model.n, int(delay)
    Ad, Bd, Ed = sampled if sampled is not None else discretise(model, dt)
    Mb = np.diag(np.broadcast_to(np.asarray(M_bar, dtype=float), (n,)))
    diag = [np.diag(np.broadcast_to(np.asarray(v, dtype=float), (n,)))
            for v in (outer.kp, outer.kd, outer.ki_e, outer.ki_d)]
    Kp, Kd, Kie, Kid = diag
    a = np.broadcast_to(_filter_gain(dt, filter_hz), (n,))[:, None]
    ix = slice(0, 4 * n)
    off = 4 * n
    iqh = [slice(off + i * n, off + (i + 1) * n) for i in range(L + 1)]
    off += (L + 1) * n
    Lt = L + 1 if averaged else L  # torques remembered
    ith = [slice(off + i * n, off + (i + 1) * n) for i in range(Lt)]
    off += Lt * n
    # Without an integral term w stays 0: leave it out (it would be a spurious pole at 1).
    integral = bool(np.any(np.asarray(outer.ki_e) != 0) or np.any(np.asarray(outer.ki_d) != 0))
    ia, iw = slice(off, off + n), slice(off + n, off + 2 * n)
    dim = off + (2 if integral else 1) * n
    Cq = np.zeros((n, dim))
    Cq[:, 2 * n: 3 * n] = np.eye(n)
    Cdq = np.zeros((n, dim))
    Cdq[:, 3 * n: 4 * n] = np.eye(n)

    def hist(i: int) -> np.ndarray:  # q(t − iΔt) as a row block of z
        if i == 0:
            return Cq
        out = np.zeros((n, dim))
        out[:, iqh[i - 1]] = np.eye(n)
        return out

    raw = (hist(L - 1) - 2.0 * hist(L) + hist(L + 1)) / (dt * dt)
    a_prev = np.zeros((n, dim))
    a_prev[:, ia] = np.eye(n)
    a_hat = (1.0 - a) * a_prev + a * raw
    w = np.zeros((n, dim))
    if integral:
        w[:, iw] = np.eye(n)
    tau_old = np.zeros((n, dim))
    if averaged:
        tau_old[:, ith[L - 1]] = 0.5 * np.eye(n)
        tau_old[:, ith[L]] = 0.5 * np.eye(n)
    else:
        tau_old[:, ith[L - 1]] = np.eye(n)
    T = tau_old - Mb @ a_hat + Mb @ (-Kp @ Cq - Kd @ Cdq + w)

    A = np.zeros((dim, dim))
    A[ix, ix] = Ad
    A[ix] += Bd @ T
    A[iqh[0]] = Cq
    for i in range(1, L + 1):
        A[iqh[i], iqh[i - 1]] = np.eye(n)
    A[ith[0]] = T
    for i in range(1, Lt):
        A[ith[i], ith[i - 1]] = np.eye(n)
    A[ia] = a_hat
    if integral:
        A[iw] = w - dt * (Kie @ Cq + Kid @ Cdq)
    E = np.zeros((dim, n))
    E[ix] = Ed
    return A, E, Cq


def spectral_radius(A: np.ndarray) -> float:
    """max |λ(A)|."""
    return float(np.max(np.abs(np.linalg.eigvals(A))))


class _Affine:
    """A_cl(M̄) = A0 + M̄ A1 of a one-joint loop (the law is affine in M̄): one build, then
    one small eigenvalue problem per M̄."""

    def __init__(self, model: JointModel, outer: OuterLoop, dt: float, delay: int,
                 filter_hz: float | None, averaged: bool = False) -> None:
        sampled = discretise(model, dt)
        self.A0 = closed_loop_matrix(model, 0.0, outer, dt, delay, filter_hz, sampled,
                                     averaged)[0]
        self.A1 = closed_loop_matrix(model, 1.0, outer, dt, delay, filter_hz, sampled,
                                     averaged)[0] - self.A0

    def radius(self, M_bar: float) -> float:
        return spectral_radius(self.A0 + M_bar * self.A1)

    def radii(self, M_bars: np.ndarray) -> np.ndarray:
        """Spectral radii at every M̄ of ``M_bars`` (one batched eigenvalue call)."""
        stack = self.A0[None] + np.asarray(M_bars, dtype=float)[:, None, None] * self.A1[None]
        return np.abs(np.linalg.eigvals(stack)).max(axis=1)

    def stable(self, M_bar: float) -> bool:
        return self.radius(M_bar) < _STABLE


def stable_window(model: JointModel, outer: OuterLoop, dt: float, delay: int = 1,
                  filter_hz: float | None = None, points: int = 40,
                  rtol: float = 1e-3, averaged: bool = False) -> tuple[float, float] | None:
    """[M̄_lo, M̄_hi] [kg·m²] of the one-joint ``model``: the widest interval (in log) of M̄
    whose closed loop is stable, ``None`` if none is. Scan ``points`` values on a log grid
    of (1e-7 .. 10) (J + m) (a factor 1.6 apart), then bisect both ends to relative precision
    ``rtol``."""
    if model.n != 1:
        raise ValueError("stable_window takes a one-joint model")
    loop = _Affine(model, outer, dt, delay, filter_hz, averaged)
    total = float(model.J[0] + model.M[0, 0])
    grid = total * np.geomspace(*_SCAN, points)
    ok = loop.radii(grid) < _STABLE
    if not ok.any():
        return None
    # widest run of consecutive stable points
    best, start = (0, 0), None
    for i, s in enumerate([*ok, False]):
        if s and start is None:
            start = i
        elif not s and start is not None:
            if i - start > best[1] - best[0]:
                best = (start, i)
            start = None
    i0, i1 = best[0], best[1] - 1

    def edge(inside: float, outside: float) -> float:
        # Batched bisection: 15 points between the last stable and first unstable M̄.
        while abs(math.log(outside / inside)) > rtol:
            pts = inside * (outside / inside) ** np.linspace(0.0, 1.0, 17)[1:-1]
            ok_pts = loop.radii(pts) < _STABLE
            k = int(np.argmin(ok_pts)) if not ok_pts.all() else len(pts)
            inside = float(pts[k - 1]) if k > 0 else inside
            outside = float(pts[k]) if k < len(pts) else outside
        return inside

    lo = grid[i0] if i0 == 0 else edge(float(grid[i0]), float(grid[i0 - 1]))
    hi = grid[i1] if i1 == len(grid) - 1 else edge(float(grid[i1]), float(grid[i1 + 1]))
    return float(lo), float(hi)


def pick_in_window(lo: float, hi: float, margin: float = MARGIN) -> float:
    """M̄ in [lo, hi] keeping the multiplicative margin ``min(margin, √(hi/lo))`` to both ends,
    as close to the top as that allows (the top gives the fastest TDE).

    Both ends are limits on a ratio (M̄ against the inertia the TDE loop drives), so a margin
    is a factor; the geometric mean √(lo hi) maximises the smaller of the two factors, and is
    the choice when the window is narrower than ``margin²``. In a wide window the geometric
    mean would throw away TDE bandwidth (tracking and disturbance rejection) for margin nobody
    needs: there M̄ = hi / margin, half the top with the default margin 2 (6 dB, the classical
    gain margin). Measured on the issue's acceptance scenarios (benchmarks/any_arm.py): hi / 4
    kept less of the envelope on every 6-7 joint arm than hi / 2 (Z1 TDC: 3.8 vs 4.7 mrad of
    5.5; talos_arm's arm_left_5 left it under TDC at hi / 4).
    """
    if not 0 < lo <= hi:
        raise ValueError(f"not a window: [{lo}, {hi}]")
    return hi / min(margin, math.sqrt(hi / lo))


# ---------------------------------------------------------------------- controller laws
def _arr(gains: Mapping[str, Any], name: str, n: int) -> np.ndarray:
    return np.broadcast_to(np.asarray(gains[name], dtype=float), (n,)).copy()


#: Label of the robust law's deadbeat case (its implicit step at S⁺ = 0), see
#: :meth:`RunModel.loops`.
IMPLICIT_CASE = "implicit, S+ = 0"


def outer_loops(kind: str, gains: Mapping[str, Any], n: int, amplitude: Any,
                dt: float | None = None) -> list[OuterLoop]:
    """The linearised laws of controller ``kind`` with ``gains`` (every gain given), at
    S amplitude ``amplitude`` [rad] (per joint) for the non-smooth terms; one
    :class:`OuterLoop` per case of the adaptive gain (its floor and its start/ceiling).

    - TDC: u = q̈_d − K_D ė − K_P e (exact).
    - AST-MFTSM (S = η + ϖ e_ω, η ≈ e and γ ≈ 1 near e = 0, per-joint norm: the worst case of
      the Euclidean one): ϖ u = −ė − k1 ξ1(S) + z, ż = −η_q k1 ξ2(S), with
      ξ1 → (k3 + DF_SQRT A^(−½)) S and ξ2 → (k3² + 1.5 k3 DF_SQRT A^(−½) + ½ DF_SIGN / A) S;
      cases k1 = μ and k1 = max(k1(0), μ). The robust variant (``astmftsm_robust``) is
      linearised as the same law (k1(0) capped by its ``k1_max``) for its large-amplitude
      behaviour, and, with its implicit step on (``implicit``, the default) and the control
      period ``dt`` [s] given, as it runs near S = 0: there the implicit Euler step is a
      one-step deadbeat (S⁺ = 0, z⁺ = −S/Δt, v = −S/Δt, whatever k1), i.e. the linear law
      ϖ u = −ė − S/Δt: K_p = 1/(ϖΔt), K_d = 1/ϖ + 1/Δt, no integral (case "implicit, S⁺ = 0",
      first). Its window is far narrower than the explicit law's (paper shoulder: upper edge
      ≈ 0.13 against 0.60), which is why it must be modelled: linearising the explicit law
      there picked an M̄ at which the implicit law chatters (issue 20). :meth:`RunModel.loops`
      keeps that case only on the joints where it can hold S = 0 at an M̄ the explicit cases
      also hold (a window overlap of :data:`GAIN_MARGIN`²); this function returns it for all.
    - AST-NFTSM (|e| < Δ: β ≈ r1 e, s = ė + λ e, λ = k1 + k2 r1): u = −λ ė − ρ1 sig(s)^½ + v,
      v̇ = −ρ2 sign(s), ρ2 = 2θρ1 + 4θ²; cases ρ1 = ρ1min and ρ1 = ρ1max.
    """
    A = np.broadcast_to(np.asarray(amplitude, dtype=float), (n,))
    sq = DF_SQRT / np.sqrt(A)
    sg = DF_SIGN / A
    if kind == "tdc":
        return [OuterLoop(_arr(gains, "Kp", n), _arr(gains, "Kd", n), label="tdc")]
    if kind in ("astmftsm", "astmftsm_robust"):
        k3, varpi = _arr(gains, "k3", n), _arr(gains, "varpi", n)
        mu, k1_0, eta_q = (_arr(gains, k, n) for k in ("mu", "k1_init", "eta_q"))
        if gains.get("k1_max") is not None:  # the robust variant's ceiling
            k1_0 = np.minimum(k1_0, _arr(gains, "k1_max", n))
        out = []
        if kind == "astmftsm_robust" and dt is not None and bool(gains.get("implicit", True)):
            out.append(OuterLoop(1.0 / (varpi * dt), 1.0 / varpi + 1.0 / dt,
                                 label=IMPLICIT_CASE))
        for k1, label in ((mu, "k1 = mu"), (np.maximum(k1_0, mu), "k1 = k1_init")):
            g1 = k1 * (k3 + sq)
            g2 = eta_q * k1 * (k3 * k3 + 1.5 * k3 * sq + 0.5 * sg)
            out.append(OuterLoop(g1 / varpi, g1 + 1.0 / varpi, g2 / varpi, g2, label))
        return out
    if kind == "nftsm":
        k1, k2 = _arr(gains, "k1", n), _arr(gains, "k2", n)
        alpha, Delta = _arr(gains, "alpha", n), _arr(gains, "Delta", n)
        theta = _arr(gains, "theta", n)
        lam = k1 + k2 * (2 - alpha) * Delta ** (alpha - 1)
        out = []
        for key in ("rho1_min", "rho1_max"):
            rho1 = _arr(gains, key, n)
            g1 = rho1 * sq
            g2 = (2 * theta * rho1 + 4 * theta**2) * sg
            out.append(OuterLoop(g1 * lam, lam + g1, g2 * lam, g2, f"rho1 = {key}"))
        return out
    raise ScenarioError(f"unknown controller {kind!r}", key="controller", value=kind)


@dataclass(frozen=True)
class JointWindow:
    """The stable window of one joint, over the cases of its law and the inertias it sees.

    Attributes:
        joint: Joint name. inertia: (min, max) of J + M_ii over the poses [kg·m²].
        window: (M̄_lo, M̄_hi) [kg·m²], the intersection over cases and poses; ``None`` if empty.
        cases: Per case label, its own window (``None``: no stable M̄).
        ends: (largest lower edge, smallest upper edge) over the cases: the window, or when
            the cases' windows do not overlap, the gap between them (lo > hi); ``None`` if a
            case has no window at all.
    """

    joint: str
    inertia: tuple[float, float]
    window: tuple[float, float] | None
    cases: dict[str, tuple[float, float] | None] = field(default_factory=dict)
    ends: tuple[float, float] | None = None

    def contains(self, M_bar: float) -> bool:
        return self.window is not None and self.window[0] <= M_bar <= self.window[1]


def joint_windows(names: Sequence[str], J: np.ndarray, m_range: np.ndarray, k_s: np.ndarray,
                  d_s: np.ndarray, d_m: np.ndarray, f_v: np.ndarray,
                  loops: Sequence[OuterLoop], dt: float, delay: int = 1,
                  filter_hz: float | None = None, averaged: bool = False
                  ) -> list[JointWindow]:
    """Per joint i, the window of M̄ stable for every outer-loop case and the link inertias
    ``m_range[i] = (m_free, m_held_min, m_held_max)`` [kg·m²] (or ``(m_min, m_max)``: both
    ends for both edges).

    The lower edge is a rigid-body limit (the TDE loop too slow for the outer loop, at the low
    frequencies where every other joint is held by its own controller): it is taken over the
    held inertias M_ii. The upper edge is the cable mode's, at frequencies where the other
    links swing on their own cables: it is taken over all three, the free inertia
    1 / (M⁻¹)_ii included.
    """
    out = []
    for i, name in enumerate(names):
        cases: dict[str, tuple[float, float] | None] = {}
        lo, hi, some_none = 0.0, math.inf, False
        ms = np.asarray(m_range[i], dtype=float).tolist()
        low_edge = set(ms[1:]) if len(ms) == 3 else set(ms)
        for loop in loops:
            one = _joint_loop(loop, i)
            for m in sorted(set(ms)):
                model = JointModel.single(J[i], m, k_s[i], d_s[i], d_m[i], f_v[i])
                w = stable_window(model, one, dt, delay, _joint_filter(filter_hz, i),
                                  averaged=averaged)
                label = f"{loop.label}, m = {m:.3g}" if loop.label else f"m = {m:.3g}"
                cases[label] = w
                if w is None:
                    some_none = True
                else:
                    lo = max(lo, w[0]) if m in low_edge else lo
                    hi = min(hi, w[1])
        held = ms[1:] if len(ms) == 3 else ms
        inertia = (float(J[i] + min(held)), float(J[i] + max(held)))
        ends = None if some_none else (lo, hi)
        out.append(JointWindow(name, inertia, (lo, hi) if ends and lo <= hi else None, cases,
                               ends))
    return out


__all__ += ["joint_windows"]


# ---------------------------------------------------------------------- the arm and its run
#: Gains that :func:`tune` may choose, per controller (any other gain is taken as given or as
#: the controller's default).
TUNABLE: dict[str, tuple[str, ...]] = {
    "astmftsm": ("M_bar", "k1_init", "k3"),
    "astmftsm_robust": ("M_bar", "k1_init", "k3", "k1_max"),
    "nftsm": ("M_bar", "rho1_max", "k1", "k2"),
    "tdc": ("M_bar", "Kp", "Kd"),
}
#: The robust AST-MFTSM's automatic k1 ceiling is the critical k1 of its linearised loop
#: (:func:`cdm_arm.control.astmftsm_robust.k1_ceiling`) divided by this factor: 2, the same
#: 6 dB gain margin as :data:`GAIN_MARGIN` keeps on M̄.
K1_MARGIN = 2.0
#: The word that asks for an automatic gain in a scenario file.
AUTO = "auto"
#: Smallest multiplicative margin (both window ends) the auto gains must leave M̄: 2, i.e.
#: the classical 6 dB gain margin (the ratio hi / lo of the window is at least 4).
GAIN_MARGIN = 2.0
#: S amplitude [rad] of the describing-function gains for a joint without an envelope.
UNCONSTRAINED_AMPLITUDE = 1e-3
#: One rule for every law (issue 20): its automatic gains are the fastest of the same ladder
#: of multiples of its own printed / default gains, from GAIN_SCALES[0] = 4x above down to
#: 1/20, that leaves the margin :data:`GAIN_MARGIN` (else the candidate with the largest
#: margin). No law is capped at its default while another may rise: TDC's natural frequency
#: ω (K_P = ω², K_D = 2ω) from 4 x 10 rad/s, AST-NFTSM's ρ1max from 4 x 30 and its surface
#: gains k1 = k2 from 4 x 1.4 (per joint), AST-MFTSM's (k1(0), k3) from 4 x Table 2's
#: (10, 8). [choice] 4x: the largest rise the earlier NFTSM surface ladder allowed (6 / 1.4).
GAIN_SCALES = (4.0, 2.0, 1.0, 0.5, 0.2, 0.1, 0.05)
_MFTSM_CANDIDATES = tuple((10.0 * f, 8.0 * f) for f in GAIN_SCALES)
_NFTSM_CANDIDATES = tuple(30.0 * f for f in GAIN_SCALES)
_TDC_CANDIDATES = tuple(10.0 * f for f in GAIN_SCALES)
_NFTSM_SURFACE = tuple(1.4 * f for f in GAIN_SCALES)


@dataclass(frozen=True)
class RunModel:
    """What the tuning needs to know of an arm and a run.

    Attributes:
        joint_names: Joint names. J, k_s, d_s, d_m, f_v: Transmission arrays ``(n,)``.
        m_range: ``(n, 3)``: per joint the link inertias the reference visits [kg·m²]: the
            min over poses of 1 / (M⁻¹)_ii (the other links free), and the min and max of
            M_ii (the other links held); see :func:`joint_windows`.
        poses: The sampled poses ``(P, n)`` [rad]; M: their mass matrices ``(P, n, n)``.
        amplitude: S amplitude per joint [rad] of the describing-function gains: half the
            tightest envelope width of the run (:data:`UNCONSTRAINED_AMPLITUDE` if none).
        width: Tightest envelope width per joint, min over the run of min(Ω_L, Ω_H) [rad]
            (``inf`` for an unconstrained joint).
        dt: Control period [s].
    """

    joint_names: tuple[str, ...]
    J: np.ndarray
    k_s: np.ndarray
    d_s: np.ndarray
    d_m: np.ndarray
    f_v: np.ndarray
    m_range: np.ndarray
    poses: np.ndarray
    M: np.ndarray
    amplitude: np.ndarray
    width: np.ndarray
    dt: float
    _sampled: dict[int, tuple[JointModel, tuple]] = field(default_factory=dict, repr=False,
                                                         compare=False)

    @classmethod
    def of(cls, arm: Any, reference: Any, envelope: Any, duration: float, dt: float,
           poses: int = MOVE_SAMPLES, q0: np.ndarray | None = None) -> RunModel:
        """From an :class:`~cdm_arm.model.arm.Arm`, a reference q_d(t), an envelope (or ``None``),
        the run's duration [s] and control period [s]: ``poses`` poses of the move and the
        start pose ``q0`` (:func:`cdm_arm.signals.run_poses.move_poses`: the same whatever the
        duration); the envelope's tightest width up to :func:`~cdm_arm.signals.run_poses.
        envelope_horizon` (the duration, or the time the envelope settles)."""
        Q = move_poses(reference, q0, poses)
        Ms = np.array([arm.mass_matrix(q) for q in Q])
        diag = np.diagonal(Ms, axis1=1, axis2=2)
        free = 1.0 / np.diagonal(np.linalg.inv(Ms), axis1=1, axis2=2)
        m_range = np.stack([free.min(axis=0), diag.min(axis=0), diag.max(axis=0)], axis=1)
        n = arm.n_joints
        if envelope is None:
            width = np.full(n, np.inf)
        else:
            horizon = envelope_horizon(envelope, duration)
            tt = np.linspace(0.0, horizon, max(2, min(2001, round(horizon / dt) + 1)))
            env = envelope.sample(tt)  # (N, 2, n): low, high
            width = np.minimum(env[:, 0], env[:, 1]).min(axis=0)
        amplitude = np.where(np.isfinite(width), 0.5 * width, UNCONSTRAINED_AMPLITUDE)
        tr = arm.transmission
        return cls(tuple(arm.joint_names), np.array(tr.motor_inertia),
                   np.array(tr.cable_stiffness), np.array(tr.cable_damping),
                   np.array(tr.motor_damping), np.array(tr.viscous_friction), m_range, Q, Ms,
                   amplitude, width, float(dt))

    @property
    def n(self) -> int:
        return len(self.joint_names)

    def loops(self, kind: str, gains: Mapping[str, Any],
              joints: Sequence[int] | None = None) -> list[OuterLoop]:
        """:func:`outer_loops` of ``kind`` for this run, with the robust law's deadbeat case
        ("implicit, S+ = 0") kept only on the joints where its implicit step can hold S = 0:
        those (of ``joints``, default all) whose deadbeat window of M̄ and the explicit cases'
        window overlap by at least :data:`GAIN_MARGIN`² (an M̄ with the margin to both). On the
        others that case is replaced by the "k1 = k1_init" one.

        Why (issue 20 regression): the deadbeat loop ϖ u = −ė − S/h does not depend on k1, k3,
        and on a stiff-inertia joint (UR5 elbow, J + M_ii = 1.69 kg·m² at h = 1 ms) its window
        lies below the explicit law's (0.0008 .. 0.011 against 0.017 .. 0.14). Required on every
        joint it made every candidate fail, the gains fell to the ladder's bottom and M̄ to an
        unstable compromise. It is only the law's small-signal loop inside the set-valued
        region ‖S + h z‖ <= ½ h² k2; where it cannot be stable with the explicit cases, S
        leaves that region and the implicit step runs on its super-twisting branch, which
        the explicit cases linearise (the law as it ran before the deadbeat case was added,
        commit 11b7349: UR5 and Panda kept the envelope)."""
        loops = outer_loops(kind, gains, self.n, self.amplitude, self.dt)
        if not loops or loops[0].label != IMPLICIT_CASE:
            return loops
        idx = list(range(self.n)) if joints is None else list(joints)

        def win(cases: Sequence[OuterLoop]) -> list[JointWindow]:
            return joint_windows([self.joint_names[i] for i in idx], self.J[idx],
                                 self.m_range[idx], self.k_s[idx], self.d_s[idx],
                                 self.d_m[idx], self.f_v[idx],
                                 [_joint_subset(c, idx) for c in cases], self.dt,
                                 _delay(gains), gains.get("tde_filter_hz"),
                                 bool(gains.get("tde_averaged", False)))

        holds = np.zeros(self.n, dtype=bool)
        for i, a, b in zip(idx, win(loops[:1]), win(loops[1:]), strict=True):
            if a.window is not None and b.window is not None:
                lo, hi = max(a.window[0], b.window[0]), min(a.window[1], b.window[1])
                holds[i] = hi >= GAIN_MARGIN ** 2 * lo
        if holds.all():
            return loops
        dead, start = loops[0], loops[-1]

        def mix(x: Any, y: Any) -> np.ndarray:
            return np.where(holds, np.broadcast_to(np.asarray(x, dtype=float), (self.n,)),
                            np.broadcast_to(np.asarray(y, dtype=float), (self.n,)))

        return [OuterLoop(mix(dead.kp, start.kp), mix(dead.kd, start.kd),
                          mix(dead.ki_e, start.ki_e), mix(dead.ki_d, start.ki_d),
                          dead.label), *loops[1:]]

    def windows(self, kind: str, gains: Mapping[str, Any],
                joints: Sequence[int] | None = None) -> list[JointWindow]:
        """Per joint (all, or those of ``joints``), the stable window of M̄ of the one-joint
        model for the law ``kind`` with every gain given, over the inertias the reference
        visits (:func:`joint_windows`)."""
        idx = list(range(self.n)) if joints is None else list(joints)
        loops = self.loops(kind, gains, idx)
        return joint_windows([self.joint_names[i] for i in idx], self.J[idx],
                             self.m_range[idx], self.k_s[idx], self.d_s[idx],
                             self.d_m[idx],
                             self.f_v[idx], [_joint_subset(loop, idx) for loop in loops],
                             self.dt, _delay(gains),
                             _joint_filter(gains.get("tde_filter_hz"), idx),
                             bool(gains.get("tde_averaged", False)))

    def _pose(self, k: int) -> tuple[JointModel, tuple]:
        """The coupled linear model at sampled pose ``k`` and its sampling (cached)."""
        if k not in self._sampled:
            model = JointModel(self.J, self.M[k], self.k_s, self.d_s, self.d_m, self.f_v)
            self._sampled[k] = (model, discretise(model, self.dt))
        return self._sampled[k]

    def coupled_radius(self, kind: str, gains: Mapping[str, Any],
                       poses: Sequence[int] | None = None) -> float:
        """Largest spectral radius of the coupled linear loop (the full M(q) of each sampled
        pose, every joint with its M̄ and law) over the poses (all, or the indices ``poses``)
        and the adaptive-gain cases."""
        loops = self.loops(kind, gains)
        worst = 0.0
        for k in range(len(self.M)) if poses is None else poses:
            model, sampled = self._pose(k)
            for loop in loops:
                A, _, _ = closed_loop_matrix(model, gains["M_bar"], loop, self.dt,
                                             _delay(gains), gains.get("tde_filter_hz"), sampled,
                                             bool(gains.get("tde_averaged", False)))
                worst = max(worst, spectral_radius(A))
        return worst

    def error_gain(self, kind: str, gains: Mapping[str, Any], omega: np.ndarray) -> np.ndarray:
        """Per joint, |e / τ_d| [rad/(N·m)] of the one-joint linear loop to a disturbance at
        ``omega`` [rad/s]: the law as it starts (AST-MFTSM at k1(0), AST-NFTSM at ρ1min, TDC
        as given; the stability cases' floor of k1 is not where the law runs), the worst of
        the held inertias M_ii the reference visits."""
        loops = self.loops(kind, gains)
        nominal = loops[-1] if kind in ("astmftsm", "astmftsm_robust") else loops[0]
        Mb = np.broadcast_to(np.asarray(gains["M_bar"], dtype=float), (self.n,))
        out = np.zeros(self.n)
        for i in range(self.n):
            for loop in (nominal,):
                one = _joint_loop(loop, i)
                for m in self.m_range[i, 1:]:
                    model = JointModel.single(self.J[i], m, self.k_s[i], self.d_s[i],
                                              self.d_m[i], self.f_v[i])
                    A, E, C = closed_loop_matrix(model, Mb[i], one, self.dt, _delay(gains),
                                                 _joint_filter(gains.get("tde_filter_hz"), i),
                                                 None,
                                                 bool(gains.get("tde_averaged", False)))
                    if spectral_radius(A) >= _STABLE:
                        out[i] = np.inf
                        continue
                    z = np.exp(1j * float(omega[i]) * self.dt)
                    g = C @ np.linalg.solve(z * np.eye(A.shape[0]) - A, E)
                    out[i] = max(out[i], float(np.abs(g[0, 0])))
        return out


def _delay(gains: Mapping[str, Any]) -> int:
    return int(gains.get("tde_delay_steps", 1) or 1)


def _joint_subset(loop: OuterLoop, idx: Sequence[int]) -> OuterLoop:
    def pick(v: Any) -> Any:
        return np.asarray(v, dtype=float)[list(idx)] if np.ndim(v) else v
    return OuterLoop(pick(loop.kp), pick(loop.kd), pick(loop.ki_e), pick(loop.ki_d), loop.label)


def _joint_loop(loop: OuterLoop, i: int) -> OuterLoop:
    def pick(v: Any) -> float:
        return float(np.asarray(v, dtype=float).reshape(-1)[i]) if np.ndim(v) else float(v)
    return OuterLoop(pick(loop.kp), pick(loop.kd), pick(loop.ki_e), pick(loop.ki_d), loop.label)


@dataclass(frozen=True)
class Tuning:
    """The gains of one controller for one arm and run, and the evidence for them.

    Attributes:
        controller: Controller type (``"astmftsm"``, ``"nftsm"``, ``"tdc"``).
        gains: Every gain of the controller, as numbers (what the controller is built with).
        auto: Names of the gains chosen here (the others were given).
        windows: Per joint, the stable window of M̄ for these gains.
        coupled_radius: Spectral radius of the coupled linear loop (< 1: stable).
        amplitude: The S amplitude [rad] per joint of the describing-function gains.
    """

    controller: str
    gains: dict[str, Any]
    auto: tuple[str, ...]
    windows: list[JointWindow]
    coupled_radius: float
    amplitude: np.ndarray

    def problems(self, dt: float) -> list[str]:
        """One line per joint whose M̄ is outside its stable window (empty: none)."""
        Mb = np.broadcast_to(np.asarray(self.gains["M_bar"], dtype=float), (len(self.windows),))
        out = []
        for w, m in zip(self.windows, Mb, strict=True):
            inertia = (f"J + M_ii = {w.inertia[0]:.3g}" if w.inertia[1] <= 1.005 * w.inertia[0]
                       else f"J + M_ii = {w.inertia[0]:.3g} .. {w.inertia[1]:.3g}")
            if w.window is None:
                plain_delay = (_delay(self.gains) > 1
                               and not bool(self.gains.get("tde_averaged", False)))
                even = _delay(self.gains) % 2 == 0
                hint = (("with an even tde_delay_steps the plain estimator has a pole at "
                         "z = -1 for every M_bar" if even else
                         "with tde_delay_steps > 1 the plain estimator is mostly unstable on "
                         "a flexible joint") + ": set tde_averaged = true ([tde] averaged = "
                        "true, for every controller)" if plain_delay else
                        "no M_bar fits: a transmission whose motor inertia J is nearer the "
                        "link inertia, a shorter control_period or lower gains"
                        if "M_bar" in self.auto else
                        "lower the gains or use M_bar = \"auto\"")
                out.append(f"joint {w.joint}: no M_bar is stable for {self.controller} with "
                           f"these gains ({inertia} at dt = {dt:g} s); {hint}")
            elif not w.contains(float(m)):
                out.append(f"joint {w.joint}: M_bar {m:.3g} is outside the stable window "
                           f"[{w.window[0]:.2g}, {w.window[1]:.2g}] for {inertia} at "
                           f"dt = {dt:g} s; M_bar = \"auto\" picks {pick_in_window(*w.window):.2g}")
        if self.coupled_radius >= 1.0 and not out:
            out.append(f"the coupled arm's linear loop is unstable (spectral radius "
                       f"{self.coupled_radius:.6f}) although every joint is inside its window")
        return out

    def summary(self, label: str | None = None) -> list[str]:
        """Lines for ``cdm-arm check``: the automatic gains (to pin them) and each joint's
        M̄ against its stable window."""
        label = label or self.controller
        head = (f"{label}: automatic gains ({', '.join(self.auto)}); pin them in "
                f"[controllers.{label}] to keep them:" if self.auto else
                f"{label}: gains as given:")
        lines = [head]
        others = [k for k in self.auto if k != "M_bar"]
        if others:
            lines.append("  " + ", ".join(f"{k} = {_fmt(self.gains[k])}" for k in others))
        Mb = np.broadcast_to(np.asarray(self.gains["M_bar"], dtype=float), (len(self.windows),))
        lines.append("  M_bar = " + _fmt(Mb.tolist()))
        for w, m in zip(self.windows, Mb, strict=True):
            win = "none" if w.window is None else f"[{w.window[0]:.2g}, {w.window[1]:.2g}]"
            lines.append(f"    {w.joint}: M_bar {m:.3g}, stable window {win}, J + M_ii "
                         f"{w.inertia[0]:.3g} .. {w.inertia[1]:.3g} kg·m²")
        lines.append(f"  coupled arm, linear loop: spectral radius {self.coupled_radius:.6f}"
                     f" ({'stable' if self.coupled_radius < 1 else 'UNSTABLE'})")
        return lines

    def describe(self) -> dict[str, Any]:
        """A JSON-able summary: gains, which were automatic, windows and margins."""
        Mb = np.broadcast_to(np.asarray(self.gains["M_bar"], dtype=float), (len(self.windows),))
        return {
            "controller": self.controller,
            "auto": list(self.auto),
            "coupled_spectral_radius": self.coupled_radius,
            "amplitude": np.asarray(self.amplitude).tolist(),
            "joints": [{
                "joint": w.joint, "M_bar": float(m), "inertia": list(w.inertia),
                "window": None if w.window is None else list(w.window),
            } for w, m in zip(self.windows, Mb, strict=True)],
        }


def _fmt(value: Any) -> str:
    """A gain for a message: 3 significant digits, lists in brackets."""
    if np.ndim(value):
        return "[" + ", ".join(f"{float(v):.3g}" for v in np.ravel(value)) + "]"
    return f"{float(value):.3g}"


def is_auto(value: object) -> bool:
    return isinstance(value, str) and value.strip().lower() == AUTO


def _candidates(kind: str, auto: set[str], given: Mapping[str, Any]) -> list[dict[str, Any]]:
    """Gain overrides to try, most aggressive first (only the gains in ``auto``)."""
    out: list[dict[str, Any]] = []
    if kind in ("astmftsm", "astmftsm_robust") and auto & {"k1_init", "k3"}:
        # k1(0) never below its floor μ, never above the robust law's ceiling k1_max.
        floor = float(np.max(given.get("mu", 0.0)))
        top = given.get("k1_max")
        top = math.inf if top is None else float(np.min(top))
        for k1, k3 in _MFTSM_CANDIDATES:
            k1 = min(max(k1, floor), top)
            c = {k: v for k, v in (("k1_init", k1), ("k3", k3)) if k in auto}
            if c not in out:
                out.append(c)
    elif kind == "nftsm" and auto & {"rho1_max"}:
        # ρ1max never below ρ1min nor ρ1(0).
        floor = float(max(np.max(given["rho1_min"]), np.max(given.get("rho1_init", 0.0))))
        for r in _NFTSM_CANDIDATES:
            c = {"rho1_max": max(r, floor)}
            if c not in out:
                out.append(c)
    elif kind == "tdc" and auto & {"Kp", "Kd"}:
        if "Kp" not in auto:  # K_D for a critically damped loop
            out.append({"Kd": 2.0 * np.sqrt(np.asarray(given["Kp"], dtype=float)).tolist()})
        elif "Kd" not in auto:
            out.append({"Kp": (np.asarray(given["Kd"], dtype=float) ** 2 / 4.0).tolist()})
        else:
            out.extend({"Kp": w * w, "Kd": 2.0 * w} for w in _TDC_CANDIDATES)
    return out or [{}]


def _margin(windows: list[JointWindow], M_bar: Any) -> float:
    """The smallest multiplicative margin over joints: of a given M̄ to its window's ends, or
    (M̄ to be chosen) the geometric mean's, √(hi / lo). Below 1 when the cases' windows do not
    overlap (how far apart they are) or a given M̄ is outside; 0 if a case has no window."""
    worst = math.inf
    Mb = None if M_bar is None else np.broadcast_to(np.asarray(M_bar, dtype=float),
                                                      (len(windows),))
    for i, w in enumerate(windows):
        if w.ends is None:
            return 0.0
        lo, hi = w.ends
        if Mb is None:
            worst = min(worst, math.sqrt(hi / lo))
        else:
            m = float(Mb[i])
            worst = min(worst, min(m / lo, hi / m))
    return worst


def _least_unstable(run: RunModel, kind: str, gains: Mapping[str, Any], i: int) -> float:
    """M̄ of joint ``i`` minimising the worst spectral radius (over cases and inertias) on the
    scan grid: the choice when no M̄ is stable."""
    loops = run.loops(kind, gains)
    affines = [_Affine(JointModel.single(run.J[i], m, run.k_s[i], run.d_s[i], run.d_m[i],
                                         run.f_v[i]), _joint_loop(loop, i), run.dt,
                       _delay(gains), _joint_filter(gains.get("tde_filter_hz"), i),
                       bool(gains.get("tde_averaged", False)))
               for loop in loops for m in run.m_range[i]]
    grid = (run.J[i] + run.m_range[i, 0]) * np.geomspace(*_SCAN, 60)
    radii = np.max([a.radii(grid) for a in affines], axis=0)
    return float(grid[int(np.argmin(radii))])


def tune(kind: str, run: RunModel, given: Mapping[str, Any] | None = None) -> Tuning:
    """The gains of controller ``kind`` for ``run``: those ``given`` (numbers) are kept, the
    tunable ones (:data:`TUNABLE`) given as ``"auto"`` or not given at all are chosen.

    Rule, the same for every controller (:data:`GAIN_SCALES`): the candidates are the law's
    printed / default gains times 4, 2, 1, 0.5, 0.2, 0.1, 0.05 (:data:`_MFTSM_CANDIDATES`
    etc.), tried fastest first; the first whose every joint has a window of M̄ leaving the margin
    :data:`GAIN_MARGIN` (to the given M̄, or to the one to be chosen) is taken, else the one
    with the largest margin (a candidate is dropped at its first joint that cannot beat the
    best so far). An automatic M̄ is :func:`pick_in_window` of the joint's window, raised
    where the coupled arm allows (:func:`_raise_on_coupled`). TDC's K_P, K_D (per-joint
    gains) are chosen joint by joint, and made faster where M̄ was raised.
    """
    from . import CONTROLLERS  # the controllers' own defaults

    if kind not in TUNABLE:
        raise ScenarioError(f"unknown controller {kind!r}; choose one of {sorted(TUNABLE)}",
                            key="controller", value=kind)
    given = dict(given or {})
    for key, value in given.items():
        if isinstance(value, str) and not is_auto(value):
            raise ScenarioError(f"expected a number, a list of numbers or \"auto\", got "
                                f"{value!r}", key=key, value=value)
        if is_auto(value) and key not in TUNABLE[kind]:
            raise ScenarioError(f"\"auto\" is available for {list(TUNABLE[kind])} of {kind}",
                                key=key, value=value)
    fixed = {k: v for k, v in given.items() if not is_auto(v)}
    gains_cls = CONTROLLERS[kind].gains_class
    defaults = gains_cls().as_dict()
    unknown = sorted(set(fixed) - set(defaults))
    if unknown:
        raise ScenarioError(f"unknown gain name(s) {unknown}"
                            f"{did_you_mean(unknown[0], defaults)}; {gains_cls.__name__} has "
                            f"{sorted(defaults)}", key=unknown[0], value=unknown[0])
    gains_cls(**fixed)  # types and signs, as the controller will check them
    for k, v in fixed.items():
        if np.ndim(v) == 1 and len(v) != run.n:
            raise ScenarioError(f"gain has {len(v)} values, the arm {run.n} joints", key=k,
                                value=v)
    auto = {k for k in TUNABLE[kind] if k not in fixed}
    base = {**defaults, **fixed}
    M_fixed = None if "M_bar" in auto else np.broadcast_to(
        np.asarray(base["M_bar"], dtype=float), (run.n,))
    best: tuple[float, dict[str, Any]] | None = None
    order = list(range(run.n))  # the joint that failed last is tried first
    chosen = None

    def fixed_at(i: int) -> Any:
        return None if M_fixed is None else M_fixed[i:i + 1]

    if kind == "tdc" and {"Kp", "Kd"} <= auto:
        # K_P, K_D are per joint and a joint's window depends on its own gains only: each
        # joint takes the fastest ω that leaves it the margin (or its best one).
        chosen = {**base, "Kp": [], "Kd": []}
        for i in range(run.n):
            pick: tuple[float, dict[str, Any]] | None = None
            for cand in _candidates(kind, auto, base):
                margin = _margin(run.windows(kind, {**base, **cand}, [i]), fixed_at(i))
                if pick is None or margin > pick[0]:
                    pick = (margin, cand)
                if margin >= GAIN_MARGIN:
                    pick = (margin, cand)
                    break
            assert pick is not None
            chosen["Kp"].append(float(pick[1]["Kp"]))
            chosen["Kd"].append(float(pick[1]["Kd"]))
    for cand in _candidates(kind, auto, base) if chosen is None else ():
        gains = {**base, **cand}
        margin = math.inf
        for i in list(order):
            w = run.windows(kind, gains, [i])
            margin = min(margin, _margin(w, fixed_at(i)))
            if margin < GAIN_MARGIN:
                order.remove(i)
                order.insert(0, i)
                if best is not None and margin <= best[0]:
                    break  # cannot beat the best so far
        if best is None or margin > best[0]:
            best = (margin, gains)
        if margin >= GAIN_MARGIN:
            chosen = gains
            break
    if chosen is None:
        assert best is not None
    gains = chosen if chosen is not None else best[1]
    if kind == "nftsm" and {"k1", "k2"} <= auto:
        gains = _nftsm_surface(run, gains, fixed_at)
    windows = run.windows(kind, gains)
    if "M_bar" in auto:
        # No window: the middle of the gap between the cases' windows (each end as far,
        # in ratio, from the M̄ it needs), or, if a case has none, the least unstable M̄.
        Mb = np.array([pick_in_window(*w.window) if w.window is not None
                       else math.sqrt(w.ends[0] * w.ends[1]) if w.ends is not None
                       else _least_unstable(run, kind, gains, i)
                       for i, w in enumerate(windows)])
        gains["M_bar"] = Mb.tolist()
        windows = _raise_on_coupled(run, kind, gains, windows)
        if kind == "tdc" and {"Kp", "Kd"} <= auto:
            windows = _faster_where_raised(run, gains, windows, base)
    if kind == "astmftsm_robust" and "k1_max" in auto:
        # No stable k1 at all (the linearised loop is unstable for every k1: e.g. an envelope
        # far tighter than the law can hold), or a derived ceiling below the k1(0) the file
        # pins: no ceiling above k1(0) can be derived; k1 is held at its start and only adapts
        # down (k1_max = k1(0), the bound k1_init <= k1_max kept).
        crit = k1_ceiling(run, gains, rtol=0.02)
        start = max(float(np.max(gains["k1_init"])), float(np.max(gains["mu"])))
        gains["k1_max"] = crit / K1_MARGIN if crit / K1_MARGIN >= start else start
    radius = run.coupled_radius(kind, gains)
    return Tuning(kind, gains, tuple(k for k in TUNABLE[kind] if k in auto), windows, radius,
                  run.amplitude)


def _nftsm_surface(run: RunModel, gains: dict[str, Any], fixed_at: Any) -> dict[str, Any]:
    """AST-NFTSM: per joint, the fastest surface k1 = k2 of :data:`_NFTSM_SURFACE` whose
    window (with the ρ1 chosen) leaves the margin :data:`GAIN_MARGIN`; the printed 1.4 if
    none does."""
    k1 = []
    for i in range(run.n):
        pick = 1.4
        for k in _NFTSM_SURFACE:
            if _margin(run.windows("nftsm", {**gains, "k1": k, "k2": k}, [i]),
                       fixed_at(i)) >= GAIN_MARGIN:
                pick = k
                break
        k1.append(pick)
    return {**gains, "k1": k1, "k2": list(k1)}


def _faster_where_raised(run: RunModel, gains: dict[str, Any], windows: list[JointWindow],
                         base: Mapping[str, Any]) -> list[JointWindow]:
    """TDC: a joint whose M̄ the coupled check raised takes the fastest ω whose lower edge
    still leaves that M̄ the margin :data:`GAIN_MARGIN` (the raise moved M̄ away from it).
    Updates ``gains``."""
    out = list(windows)
    for i, w in enumerate(windows):
        if "coupled arm" not in w.cases:
            continue
        m = float(gains["M_bar"][i])
        for cand in _candidates("tdc", {"Kp", "Kd"}, base):
            one = run.windows("tdc", {**base, **cand}, [i])[0]
            if one.ends is not None and m >= GAIN_MARGIN * one.ends[0]:
                if cand["Kp"] > gains["Kp"][i]:
                    gains["Kp"][i], gains["Kd"][i] = float(cand["Kp"]), float(cand["Kd"])
                    top = w.window[1] if w.window is not None else one.ends[1]
                    out[i] = JointWindow(w.joint, w.inertia, (one.ends[0], top),
                                         {**one.cases, "coupled arm": (one.ends[0], top)},
                                         (one.ends[0], top))
                break
    return out


def _raise_on_coupled(run: RunModel, kind: str, gains: dict[str, Any],
                      windows: list[JointWindow], steps: int = 3) -> list[JointWindow]:
    """Raise an automatic M̄ the free inertia held down, where the coupled arm allows it.

    A joint's upper edge is taken at the smallest inertia it may see, 1 / (M⁻¹)_ii (the other
    links free), which on some arms is far below what the coupled arm tolerates (the other
    links are held by their own cables and TDE). For each joint whose window over the held
    inertias M_ii alone would pick a larger M̄, try that M̄ (then ``steps`` values between it
    and the current one): take the first whose coupled linear loop at every sampled pose
    stays stable with M̄ × :data:`GAIN_MARGIN` on that joint (the margin kept on the coupled
    arm). Its window is widened to what the coupled check proved. Updates ``gains``."""
    Mb = np.array(gains["M_bar"], dtype=float)
    held = joint_windows(run.joint_names, run.J, run.m_range[:, 1:], run.k_s, run.d_s,
                         run.d_m, run.f_v, run.loops(kind, gains),
                         run.dt, _delay(gains), gains.get("tde_filter_hz"),
                         bool(gains.get("tde_averaged", False)))
    out = list(windows)
    for i, (w, h) in enumerate(zip(windows, held, strict=True)):
        if w.window is None or h.window is None:
            continue
        target = pick_in_window(*h.window)
        if target <= 1.05 * Mb[i]:
            continue
        for m in np.geomspace(target, Mb[i], steps + 1)[:-1]:
            trial = Mb.copy()
            trial[i] = m * GAIN_MARGIN
            if run.coupled_radius(kind, {**gains, "M_bar": trial.tolist()}) < 1.0:
                Mb[i] = m
                top = max(w.window[1], m * GAIN_MARGIN)
                out[i] = JointWindow(w.joint, w.inertia, (w.window[0], top),
                                     {**w.cases, "coupled arm": (w.window[0], top)},
                                     (w.window[0], top))
                break
    gains["M_bar"] = Mb.tolist()
    return out


def disturbance_problems(tuning: Tuning, run: RunModel, amplitude: np.ndarray,
                         omega: np.ndarray) -> list[str]:
    """One line per joint whose cosine disturbance (``amplitude`` [N·m] at ``omega``
    [rad/s]) exceeds what the joint can take inside its envelope.

    Criterion: the linear loop of :meth:`RunModel.error_gain` (the joint's inertia J + M_ii, its
    cable, the TDE and the law) turns a disturbance of amplitude A into a steady error of
    amplitude |G(e^(jωΔt))| A. That must stay below half the tightest envelope width c of the
    run (the other half for the transient of the move and the sliding-mode terms the linear
    model leaves out): the joint takes at most A_max = c / (2 |G|).
    """
    amplitude = np.abs(np.broadcast_to(np.asarray(amplitude, dtype=float), (run.n,)))
    omega = np.broadcast_to(np.asarray(omega, dtype=float), (run.n,))
    gain = run.error_gain(tuning.controller, tuning.gains, omega)
    out = []
    for i, w in enumerate(tuning.windows):
        c = run.width[i]
        if not np.isfinite(c) or amplitude[i] == 0 or not np.isfinite(gain[i]):
            continue
        a_max = c / (2.0 * gain[i])
        if amplitude[i] > a_max:
            out.append(f"joint {w.joint}: disturbance amplitude {amplitude[i]:.3g} N·m at "
                       f"{omega[i]:.3g} rad/s exceeds what it can take inside the envelope "
                       f"with {tuning.controller}: predicted error amplitude "
                       f"{gain[i] * amplitude[i]:.2g} rad against the tightest envelope width "
                       f"{c:.2g} rad (at most {a_max:.2g} N·m for J + M_ii = "
                       f"{w.inertia[1]:.3g} kg·m²)")
    return out


def evaluate(kind: str, run: RunModel, gains: Mapping[str, Any]) -> Tuning:
    """The windows and coupled check of gains as given (no choice made): what
    ``cdm-arm check`` reports for a scenario that pins its gains."""
    from . import CONTROLLERS

    full = {**CONTROLLERS[kind].gains_class().as_dict(), **gains}
    windows = run.windows(kind, full)
    return Tuning(kind, full, (), windows, run.coupled_radius(kind, full), run.amplitude)


__all__ += ["RunModel", "Tuning", "tune", "evaluate", "disturbance_problems", "is_auto",
            "TUNABLE", "AUTO", "GAIN_MARGIN", "K1_MARGIN", "GAIN_SCALES", "k1_ceiling"]


def k1_ceiling(run: Any, gains: Mapping[str, Any] | None = None, k1_hi: float = 1e3,
               rtol: float = 1e-2) -> float:
    """The largest k1 at which the linearised explicit law (:func:`outer_loops` with k1 held)
    is stable on every joint and inertia of ``run`` (a :class:`RunModel`) at the given M̃ and
    TDE form; 0 if none is: the critical gain of the adaptive laws
    (:mod:`cdm_arm.control.astmftsm_robust`, issue 11)."""
    from .astmftsm import AstMftsmGains

    g = {**AstMftsmGains().as_dict(), **dict(gains or {})}
    n = run.n
    Mb = np.broadcast_to(np.asarray(g["M_bar"], dtype=float), (n,))

    def stable(k1: float) -> bool:
        loop = outer_loops("astmftsm", {**g, "k1_init": k1, "mu": k1}, n, run.amplitude)[1]
        for i in range(n):
            for m in run.m_range[i]:
                model = JointModel.single(run.J[i], m, run.k_s[i], run.d_s[i], run.d_m[i],
                                          run.f_v[i])
                A, _, _ = closed_loop_matrix(model, Mb[i], _joint_loop(loop, i), run.dt,
                                             _delay(g), _joint_filter(g.get("tde_filter_hz"), i),
                                             averaged=bool(g.get("tde_averaged")))
                if spectral_radius(A) >= 1.0 - 1e-12:
                    return False
        return True

    lo, hi = 1e-3, k1_hi
    if not stable(lo):
        return 0.0
    if stable(hi):
        return hi
    while hi / lo > 1 + rtol:
        mid = math.sqrt(lo * hi)
        lo, hi = (mid, hi) if stable(mid) else (lo, mid)
    return lo
