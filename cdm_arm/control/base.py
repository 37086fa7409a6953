"""The controller interface: a measurement in, a motor torque out, state owned and resettable.

Controllers see only what a real controller sees (:class:`Observation`): sampled q, q̇ at the
control period, the reference and the envelope. Never the plant's state or parameters.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any, ClassVar

import numpy as np

from ..errors import ScenarioError, did_you_mean
from ..signals.envelope import EnvelopeSample
from ..signals.trajectory import ReferenceSample

__all__ = ["Observation", "Controller", "Gains"]


@dataclass(frozen=True)
class Observation:
    """What the controller gets at each control sample.

    Attributes:
        t: Sample time [s].
        q: Measured link positions [rad], shape ``(n,)``.
        dq: Measured link velocities [rad/s], shape ``(n,)``.
        ref: Reference q_d, q̇_d, q̈_d at ``t``.
        env: Envelope Ω_L, Ω_H and derivatives at ``t``.
    """

    t: float
    q: np.ndarray
    dq: np.ndarray
    ref: ReferenceSample
    env: EnvelopeSample


@dataclass(frozen=True)
class Gains:
    """Base of the controllers' gain dataclasses: every field is a finite number (or a list of
    one number per joint); fields named in ``_positive`` must be > 0, in ``_nonnegative``
    >= 0. Validated in ``__post_init__``; unknown names are refused by :meth:`from_mapping`."""

    _positive: ClassVar[tuple[str, ...]] = ()
    _nonnegative: ClassVar[tuple[str, ...]] = ()
    _optional: ClassVar[tuple[str, ...]] = ()

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool):
                if isinstance(f.default, bool):
                    continue
                raise ScenarioError(f"expected a number, got boolean {str(value).lower()}",
                                    key=f.name, value=value)
            if isinstance(f.default, bool):
                raise ScenarioError(f"expected true or false (a switch), got {value!r}",
                                    key=f.name, value=value)
            if value is None and f.name in self._optional:
                continue
            arr = np.asarray(value, dtype=float) if _is_number_or_list(value) else None
            if arr is None or arr.ndim > 1:
                raise ScenarioError(
                    f"gain must be a number or a list of numbers, got {value!r}",
                    key=f.name, value=value,
                )
            if not np.all(np.isfinite(arr)):
                raise ScenarioError(f"gain is not finite: {value!r}", key=f.name, value=value)
            if f.name in self._positive and np.any(arr <= 0):
                raise ScenarioError(f"gain must be > 0, got {value!r}", key=f.name, value=value)
            if f.name in self._nonnegative and np.any(arr < 0):
                raise ScenarioError(f"gain must be >= 0, got {value!r}", key=f.name, value=value)

    @classmethod
    def from_mapping(cls, mapping: Mapping[str, Any], key: str = "gains") -> Gains:
        names = {f.name for f in fields(cls)}
        unknown = sorted(set(mapping) - names)
        if unknown:
            raise ScenarioError(
                f"unknown gain name(s) {unknown}{did_you_mean(unknown[0], names)}; "
                f"{cls.__name__} has {sorted(names)}",
                key=f"{key}.{unknown[0]}", value=unknown[0],
            )
        try:
            return cls(**mapping)
        except ScenarioError as exc:
            raise ScenarioError(exc.reason, key=f"{key}.{exc.key}",
                                value=exc.value) from None

    def as_dict(self) -> dict[str, Any]:
        out = {}
        for f in fields(self):
            v = getattr(self, f.name)
            out[f.name] = np.asarray(v).tolist() if not isinstance(v, bool | None) else v
        return out


def _is_number_or_list(value: object) -> bool:
    if isinstance(value, bool):
        return False
    if isinstance(value, int | float):
        return True
    if isinstance(value, list | tuple | np.ndarray):
        return all(isinstance(v, int | float | np.floating) and not isinstance(v, bool)
                   for v in np.asarray(value, dtype=object).ravel())
    return False


def per_joint(value: object, n: int, name: str) -> np.ndarray:
    """A gain as an array of shape ``(n,)``."""
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 0:
        return np.full(n, float(arr))
    if arr.shape != (n,):
        raise ScenarioError(f"gain has {arr.size} values, the arm {n} joints", key=name,
                            value=arr.tolist())
    return arr.copy()


class Controller(ABC):
    """A feedback law with explicit state.

    Args:
        n: Number of joints.
        dt: Control period [s].
    """

    name: ClassVar[str]
    #: The gains dataclass the constructor takes as its third argument (``None``: no gains).
    gains_class: ClassVar[type[Gains] | None] = None
    #: Whether the law uses the envelope (its barrier is undefined outside it): the simulation
    #: stops at the first violation for such a controller, and only measures it for others.
    uses_envelope: ClassVar[bool] = False

    def __init__(self, n: int, dt: float) -> None:
        if not (isinstance(n, int) and n >= 1):
            raise ScenarioError(f"n must be an integer >= 1, got {n!r}", key="n", value=n)
        if not (math.isfinite(dt) and dt > 0):
            raise ScenarioError(f"control period must be > 0 [s], got {dt!r}",
                                key="control_period", value=dt)
        self.n, self.dt = n, float(dt)
        #: Label of this controller in results (a scenario's variant name, else ``name``).
        self.label = self.name

    @abstractmethod
    def reset(self, q0: np.ndarray, tau0: np.ndarray) -> None:
        """Forget all state; start at rest at ``q0`` with the held command ``tau0`` [N·m]."""

    @abstractmethod
    def compute(self, obs: Observation) -> np.ndarray:
        """Motor torque τ_m [N·m] for this sample; advances the controller's own state."""

    def applied(self, tau: np.ndarray) -> None:  # noqa: B027 - optional hook, no-op default
        """The torque the plant actually received at this sample [N·m] (after saturation and
        dropped samples), told after :meth:`compute`. A law that remembers past torques (TDE)
        records this one, not its own command."""

    def diagnostics(self) -> dict[str, np.ndarray]:
        """Internal signals of the last :meth:`compute` (e.g. ``S``, ``k1``), each ``(n,)``."""
        return {}
