"""Error envelopes −Ω_L(t) < e(t) < Ω_H(t) and the barrier transform (SPEC sections 2-3).

A bound is one side of the envelope for every joint: :class:`ExponentialBound`
(Ω = a e^(−b t) + c, the paper's form), :class:`ConstantBound`, or :class:`CallableBound`
(any user function returning the values and their time derivatives). An unconstrained joint
has both bounds infinite (SPEC eq. 11): its barrier is η = e.

The barrier functions are vectorised over joints; they must only be fed errors strictly inside
the envelope (:meth:`Envelope.inside`), where they are defined.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass

import numba as nb
import numpy as np

from ..errors import ScenarioError

__all__ = [
    "Bound", "ExponentialBound", "ConstantBound", "CallableBound", "Envelope", "EnvelopeSample",
    "barrier", "barrier_partials", "barrier_terms", "MIN_BOUND", "MAX_BOUND",
]


#: Narrowest envelope width accepted, the floor c of a bound [rad] (or [m]).
MIN_BOUND = 1e-8
#: Widest finite a and c accepted [rad]: the barrier multiplies Ω_H Ω_L e, which overflows far
#: beyond (``inf`` marks an unconstrained joint).
MAX_BOUND = 1e6


def _per_joint(value: object, n: int, key: str) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 0:
        arr = np.full(n, float(arr))
    if arr.shape != (n,):
        raise ScenarioError(f"expected a scalar or {n} values, got shape {arr.shape}", key=key,
                            value=value)
    if np.any(np.isnan(arr)):
        raise ScenarioError(f"NaN in {arr.tolist()}", key=key, value=value)
    return arr


class Bound(ABC):
    """One side of the envelope: ``values(t) -> (Ω(t), Ω̇(t))``, each of shape ``(n,)``,
    with Ω > 0 (``inf`` for an unconstrained joint)."""

    n: int

    @abstractmethod
    def values(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Ω(t) [rad] and Ω̇(t) [rad/s] per joint."""

    def describe(self) -> dict[str, object]:
        return {"kind": type(self).__name__}


class ExponentialBound(Bound):
    """Ω(t) = a e^(−b t) + c per joint (the paper's form, Section IV) [rad].

    Args:
        a: Amplitude [rad], >= 0. b: Decay rate [1/s], >= 0. c: Floor [rad], > 0 (``inf``
        marks the joint unconstrained). Each a scalar or one value per joint.
        n: Number of joints.
        key: Key path used in error messages.
    """

    def __init__(self, a: object, b: object, c: object, n: int, key: str = "bound") -> None:
        self.n = n
        self.a = _per_joint(a, n, f"{key}.a")
        self.b = _per_joint(b, n, f"{key}.b")
        self.c = _per_joint(c, n, f"{key}.c")
        for name, arr, strict in (("a", self.a, False), ("b", self.b, False), ("c", self.c, True)):
            bad = arr <= 0 if strict else arr < 0
            if np.any(bad):
                raise ScenarioError(
                    f"must be {'> 0' if strict else '>= 0'} for every joint, got {arr.tolist()}",
                    key=f"{key}.{name}", value=arr.tolist(),
                )
        unbounded = np.isinf(self.c)
        for name, arr, top in (("a", self.a, MAX_BOUND), ("b", self.b, math.inf),
                               ("c", self.c, MAX_BOUND)):
            bad = ~np.isfinite(arr) | (arr > top)
            if name == "c":
                bad &= ~unbounded  # c = inf: the joint is unconstrained
            elif name == "a":
                bad &= ~unbounded  # no width to add to an unconstrained joint
            if np.any(bad):
                what = "finite" if top == math.inf else f"finite and at most {top:g}"
                raise ScenarioError(f"must be {what} for every joint (c = inf alone marks a "
                                    f"joint unconstrained), got {arr.tolist()}",
                                    key=f"{key}.{name}", value=arr.tolist())
        narrow = np.flatnonzero(self.c < MIN_BOUND)
        if narrow.size:
            raise ScenarioError(
                f"the envelope's width must be at least {MIN_BOUND:g} rad (MIN_BOUND: the "
                "integrator resolves errors to its atol, 1e-5 by default, and the barrier's "
                f"products underflow for tiny widths), got {self.c.tolist()}",
                key=f"{key}.c", value=self.c.tolist())
        self._finite = np.isfinite(self.c)
        self.a = np.where(self._finite, self.a, 0.0)

    def values(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        decay = self.a * np.exp(-self.b * t)
        return decay + self.c, -self.b * decay

    def describe(self) -> dict[str, object]:
        return {"kind": "exponential", "a": self.a.tolist(), "b": self.b.tolist(),
                "c": self.c.tolist()}


class ConstantBound(ExponentialBound):
    """Ω(t) = c per joint [rad] (``inf``: unconstrained)."""

    def __init__(self, value: object, n: int, key: str = "bound") -> None:
        try:
            super().__init__(0.0, 0.0, value, n, key)
        except ScenarioError as exc:  # the user gave `value`, not c
            raise ScenarioError(exc.reason.replace("c = inf", "value = inf"),
                                key=f"{key}.value", value=exc.value) from None

    def describe(self) -> dict[str, object]:
        return {"kind": "constant", "value": self.c.tolist()}


class CallableBound(Bound):
    """A user bound: ``fn(t) -> (Ω, Ω̇)``, each a scalar or one value per joint.

    The caller guarantees Ω is twice differentiable and Ω̇ its derivative; the values are
    checked (shape, Ω > 0) each time they are asked for.
    """

    def __init__(self, fn: Callable[[float], tuple[object, object]], n: int,
                 key: str = "bound") -> None:
        self.fn, self.n, self.key = fn, n, key

    def values(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        omega, domega = self.fn(t)
        omega = _per_joint(omega, self.n, self.key)
        domega = _per_joint(domega, self.n, self.key + " (derivative)")
        if np.any(omega <= 0):
            raise ScenarioError(f"bound must be > 0, got {omega.tolist()} at t = {t}",
                                key=self.key, value=omega.tolist())
        return omega, domega

    def describe(self) -> dict[str, object]:
        return {"kind": "callable", "fn": getattr(self.fn, "__name__", repr(self.fn))}


@dataclass(frozen=True)
class EnvelopeSample:
    """Envelope at one time: Ω_L, Ω_H [rad] and their derivatives [rad/s], shape ``(n,)``."""

    low: np.ndarray
    high: np.ndarray
    dlow: np.ndarray
    dhigh: np.ndarray


class Envelope:
    """The envelope −Ω_L(t) < e(t) < Ω_H(t), per joint (SPEC eq. 7).

    A joint is either constrained on both sides (both bounds finite) or unconstrained (both
    infinite); a one-sided joint is refused.
    """

    def __init__(self, low: Bound, high: Bound) -> None:
        if low.n != high.n:
            raise ScenarioError(f"low bound has {low.n} joints, high bound {high.n}",
                                key="envelope")
        self.low, self.high, self.n = low, high, low.n
        lo0, _ = low.values(0.0)
        hi0, _ = high.values(0.0)
        one_sided = np.isfinite(lo0) != np.isfinite(hi0)
        if np.any(one_sided):
            j = int(np.flatnonzero(one_sided)[0])
            raise ScenarioError(
                f"joint {j} is constrained on one side only; make both bounds finite, or both "
                "infinite for an unconstrained joint", key="envelope", value=j,
            )
        self.constrained = np.isfinite(lo0)

    @classmethod
    def unconstrained(cls, n: int) -> Envelope:
        return cls(ConstantBound(np.inf, n), ConstantBound(np.inf, n))

    def __call__(self, t: float) -> EnvelopeSample:
        lo, dlo = self.low.values(t)
        hi, dhi = self.high.values(t)
        return EnvelopeSample(lo, hi, dlo, dhi)

    def sample(self, t: np.ndarray) -> np.ndarray:
        """Ω_L, Ω_H, Ω̇_L, Ω̇_H at every time of ``t`` at once, shape ``(len(t), 4, n)``
        (vectorised for exponential and constant bounds, one call per time otherwise)."""
        t = np.asarray(t, dtype=float)
        out = np.zeros((len(t), 4, self.n))
        for side, (iv, idv) in ((self.low, (0, 2)), (self.high, (1, 3))):
            if isinstance(side, ExponentialBound):
                decay = side.a * np.exp(-side.b * t[:, None])
                out[:, iv], out[:, idv] = decay + side.c, -side.b * decay
            else:
                for i, ti in enumerate(t):
                    out[i, iv], out[i, idv] = side.values(float(ti))
        return out

    @staticmethod
    def inside(e: np.ndarray, env: EnvelopeSample) -> np.ndarray:
        """Boolean per joint: −Ω_L < e < Ω_H (strictly)."""
        return (e > -env.low) & (e < env.high)

    @staticmethod
    def margin(e: np.ndarray, env: EnvelopeSample) -> np.ndarray:
        """Distance to the nearer bound [rad], min(Ω_H − e, e + Ω_L); negative outside."""
        return np.minimum(env.high - e, e + env.low)

    def describe(self) -> dict[str, object]:
        return {"low": self.low.describe(), "high": self.high.describe()}


def barrier(e: np.ndarray, high: np.ndarray, low: np.ndarray) -> np.ndarray:
    """η = Ω_H Ω_L e / ((Ω_H − e)(Ω_L + e)) (SPEC eq. 9/12); η = e where unconstrained."""
    finite = np.isfinite(high)
    h = np.where(finite, high, 1.0)
    lo = np.where(finite, low, 1.0)
    eta = h * lo * e / ((h - e) * (lo + e))
    return np.where(finite, eta, e)


def barrier_partials(
    e: np.ndarray, high: np.ndarray, low: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(η, ∂η/∂Ω_H, ∂η/∂Ω_L, γ = ∂η/∂e) per joint (SPEC section 3, eqs. 19-20).

    Unconstrained joints (infinite bounds) get the limit values (e, 0, 0, 1).
    """
    finite = np.isfinite(high)
    h = np.where(finite, high, 1.0)
    lo = np.where(finite, low, 1.0)
    dh, dl = h - e, lo + e
    eta = h * lo * e / (dh * dl)
    deta_dh = -lo * e * e / (dh * dh * dl)
    deta_dl = h * e * e / (dh * dl * dl)
    gamma = h * lo * (e * e + h * lo) / (dh * dh * dl * dl)
    zero = np.zeros_like(e)
    return (
        np.where(finite, eta, e),
        np.where(finite, deta_dh, zero),
        np.where(finite, deta_dl, zero),
        np.where(finite, gamma, 1.0),
    )


@nb.njit(cache=True, inline="always")
def barrier_terms(e, high, low):
    """:func:`barrier_partials` of one joint, compiled (the form the control laws call):
    (η, ∂η/∂Ω_H, ∂η/∂Ω_L, γ); an unconstrained joint (``high = inf``) gives (e, 0, 0, 1)."""
    if math.isinf(high):
        return e, 0.0, 0.0, 1.0
    dh = high - e
    dl = low + e
    eta = high * low * e / (dh * dl)
    deta_dh = -low * e * e / (dh * dh * dl)
    deta_dl = high * e * e / (dh * dl * dl)
    gamma = high * low * (e * e + high * low) / (dh * dh * dl * dl)
    return eta, deta_dh, deta_dl, gamma
