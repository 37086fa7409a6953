"""The linear model the tuner analyses (SPEC section 1, docs/tuning.md): one joint's two-mass
plant (:class:`JointModel`), sampled with a zero-order hold (:func:`discretise`), closed with
the discrete TDE and each law linearised as an outer loop (:class:`OuterLoop`,
:func:`outer_loops`) into the matrix :func:`closed_loop_matrix`, stable when its
:func:`spectral_radius` is below 1; the describing-function constants of the non-smooth terms.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.linalg import expm

from ...errors import ScenarioError

__all__ = ["JointModel", "OuterLoop", "discretise", "closed_loop_matrix", "spectral_radius",
           "outer_loops", "semi_implicit_gain", "DF_SQRT", "DF_SIGN"]

#: Describing-function constant of sig(x)^½ (gain 1.113 A^(−½) at amplitude A):
#: 2 Γ(5/4) / (√π Γ(7/4)).
DF_SQRT = 2.0 * math.gamma(1.25) / (math.sqrt(math.pi) * math.gamma(1.75))


#: Describing-function constant of sign(x) (gain 4 / (π A)).
DF_SIGN = 4.0 / math.pi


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
        # A joint without an integral term (a mixed loop, RunModel.loops) keeps w = 0: its
        # row is zeroed, else w_{k+1} = w_k is a spurious pole at 1 that nothing excites.
        none = (np.diag(Kie) == 0) & (np.diag(Kid) == 0)
        A[off + n + np.flatnonzero(none)] = 0.0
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


# ---------------------------------------------------------------------- controller laws
def _arr(gains: Mapping[str, Any], name: str, n: int) -> np.ndarray:
    return np.broadcast_to(np.asarray(gains[name], dtype=float), (n,)).copy()


#: Label of the robust law's deadbeat case (its implicit step at S⁺ = 0), see
#: :meth:`RunModel.loops`.
IMPLICIT_CASE = "implicit, S+ = 0"


def semi_implicit_gain(k1: Any, k3: Any, h: float, amplitude: Any) -> np.ndarray:
    """Describing-function gain N [1/s] of the semi-implicit proportional term at amplitude
    ``amplitude`` of S (per joint): the static map S ↦ k1 ξ1(S⁺), S⁺ solving
    S⁺ + h k1 ξ1(S⁺) = S (:mod:`cdm_arm.control.astmftsm_robust`, change 3), i.e.
    (S − S⁺(S)) / h, averaged over one sine period (64-point Gauss-Legendre). 0 < N < 1/h:
    near 1/h (the deadbeat) when the amplitude is far below (h k1)², near
    k1 (k3 + DF_SQRT A^(−½)) / (1 + h k1 k3) (the explicit gain, its linear part taken
    backward) far above it."""
    k1, k3, A = np.broadcast_arrays(*(np.asarray(v, dtype=float) for v in (k1, k3, amplitude)))
    x, wq = np.polynomial.legendre.leggauss(64)
    th = 0.25 * math.pi * (x + 1.0)  # θ over [0, π/2]
    m = A[..., None] * np.sin(th)
    a = (1.0 + h * k1 * k3)[..., None]
    b = (h * k1)[..., None]
    r = 2.0 * m / (b + np.sqrt(b * b + 4.0 * a * m))
    f = (m - r * r) / h
    integral = (0.25 * math.pi * wq * f * np.sin(th)).sum(axis=-1)
    return 4.0 * integral / (math.pi * A)


def outer_loops(kind: str, gains: Mapping[str, Any], n: int, amplitude: Any,
                dt: float | None = None) -> list[OuterLoop]:
    """The linearised laws of controller ``kind`` with ``gains`` (every gain given), at
    S amplitude ``amplitude`` [rad] (per joint) for the non-smooth terms; one
    :class:`OuterLoop` per case of the adaptive gain (its floor and its start/ceiling).

    - TDC: u = q̈_d − K_D ė − K_P e (exact).
    - AST-MFTSM (S = η + ϖ e_ω, η ≈ e and γ ≈ 1 near e = 0, per-joint norm: the worst case of
      the Euclidean one): ϖ u = −ė − k1 ξ1(S) + z, ż = −η_q k1 ξ2(S), with
      ξ1 → (k3 + DF_SQRT A^(−½)) S and ξ2 → (k3² + 1.5 k3 DF_SQRT A^(−½) + ½ DF_SIGN / A) S;
      cases k1 = μ and k1 = max(k1(0), μ). The robust variant (``astmftsm_robust``, k1(0)
      capped by its ``k1_max``) with the control period ``dt`` [s] given is linearised as it
      runs. Semi-implicit (``implicit``, the default): v = z − k1 ξ1(S⁺(S)), whose
      proportional map has the describing-function gain N = :func:`semi_implicit_gain`
      (< 1/Δt), so v ≈ −N S + z: K_p = N/ϖ, K_d = N + 1/ϖ, the integral gains the explicit
      law's. As S → 0 both implicit forms' proportional terms are the deadbeat v = −S/Δt,
      i.e. ϖ u = −ė − S/Δt: K_p = 1/(ϖΔt), K_d = 1/ϖ + 1/Δt, no integral (case "implicit,
      S+ = 0", first; the semi-implicit form adds its integral there, whose sign term has no
      finite small-signal gain, so the case is its proportional part); for the fully implicit
      form (``implicit_integral``) that is the set-valued
      region ‖S + Δt z‖ <= ½ Δt² k2, and its other cases are the explicit law's. That window is
      far narrower than the explicit law's (paper shoulder: upper edge ≈ 0.06 against 0.30),
      which is why it must be modelled (issue 20). :meth:`RunModel.loops` keeps that case only
      on the joints where it can hold S = 0 at an M̄ the other cases also hold (a window
      overlap of :data:`GAIN_MARGIN`²); this function returns it for all.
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
        robust = kind == "astmftsm_robust" and dt is not None
        implicit = robust and bool(gains.get("implicit", True))
        whole = implicit and bool(gains.get("implicit_integral", False))
        if implicit:  # both implicit forms: v = −S/Δt as S → 0 (the small-signal loop)
            out.append(OuterLoop(1.0 / (varpi * dt), 1.0 / varpi + 1.0 / dt,
                                 label=IMPLICIT_CASE))
        for k1, label in ((mu, "k1 = mu"), (np.maximum(k1_0, mu), "k1 = k1_init")):
            g2 = eta_q * k1 * (k3 * k3 + 1.5 * k3 * sq + 0.5 * sg)
            if implicit and not whole:
                g1 = semi_implicit_gain(k1, k3, dt, A)  # v = −N S + z
                out.append(OuterLoop(g1 / varpi, g1 + 1.0 / varpi, g2 / varpi, g2,
                                     f"{label}, semi-implicit"))
                continue
            g1 = k1 * (k3 + sq)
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
