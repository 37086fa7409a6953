"""The integrator's step control and what it reports: :class:`StepControl` (error-controlled
sub-steps: tolerances, the step-size rule), the memory kept between control periods
(``_StepMemory``: link derivatives and their age, the carried first sub-step), and the
reports :class:`StepInfo` (one step) and :class:`Rollout` (many).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from ..errors import ModelError

if TYPE_CHECKING:
    from .flexible import PlantState

__all__ = ["StepControl", "StepInfo", "Rollout"]


@dataclass(frozen=True)
class StepControl:
    """Error control of the sub-steps inside one control period (the inputs held).

    A sub-step of size h is accepted when the RMS over the 4n state components of
    ``(x⁺ − x̂⁺) / (atol + rtol · max(|x|, |x⁺|))`` is at most 1 (x̂⁺ the embedded solution);
    the next size is h · min(max_growth, max(max_shrink, safety · err^(−1/(p̂+1)))), p̂ the
    embedded order, and no growth right after a rejection. A period starts with the size the
    last period's first sub-step proposed (at most dt; dt for a step that does not continue
    the last one).

    Attributes:
        rtol: Relative tolerance [-].
        atol: Absolute tolerance, in the state's units [rad] and [rad/s].
        safety: Safety factor on the predicted step size.
        max_growth: Largest factor between consecutive sub-steps.
        max_shrink: Smallest factor between consecutive sub-steps.
        min_step: Floor on the sub-step [s]; asking for less raises
            :class:`~cdm_arm.errors.StepSizeTooSmall`.
    """

    rtol: float = 1e-5
    atol: float = 1e-5
    safety: float = 0.9
    max_growth: float = 5.0
    max_shrink: float = 0.2
    min_step: float = 1e-8

    def __post_init__(self) -> None:
        for name, lo, hi in (("rtol", 0.0, 1.0), ("atol", 0.0, np.inf), ("safety", 0.0, 1.0),
                             ("max_shrink", 0.0, 1.0), ("min_step", 0.0, np.inf)):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and lo < v <= hi and np.isfinite(v)):
                raise ModelError(f"{name} must be a number in ({lo:g}, {hi:g}], got {v!r}",
                                 field=name, value=v)
        if not (isinstance(self.max_growth, int | float) and 1.0 < self.max_growth < np.inf):
            raise ModelError(f"max_growth must be a number > 1, got {self.max_growth!r}",
                             field="max_growth", value=self.max_growth)


@dataclass(frozen=True, eq=False)
class Rollout:
    """States of :meth:`FlexiblePlant.rollout`.

    Attributes:
        t: Times [s], shape ``(K + 1,)``.
        x: States [q, θ, q̇, θ̇] at those times, shape ``(K + 1, 4n)`` (row 0: the start).
        substeps: Accepted sub-steps in total.
        substeps_max: Most accepted sub-steps in one period.
        rejected: Rejected sub-steps in total.
    """

    t: np.ndarray
    x: np.ndarray
    substeps: int
    substeps_max: int
    rejected: int

    @property
    def q(self) -> np.ndarray:
        """Link positions [rad], shape ``(K + 1, n)``."""
        return self.x[:, : self.x.shape[1] // 4]

    @property
    def dq(self) -> np.ndarray:
        """Link velocities [rad/s], shape ``(K + 1, n)``."""
        n = self.x.shape[1] // 4
        return self.x[:, 2 * n : 3 * n]


@dataclass(frozen=True)
class StepInfo:
    """What one :meth:`FlexiblePlant.step_info` call took.

    Attributes:
        substeps: Accepted sub-steps (the fixed count in fixed-step mode).
        rejected: Rejected sub-steps (error control only).
        h_min: Smallest accepted sub-step [s].
    """

    substeps: int
    rejected: int
    h_min: float


class _StepMemory:
    """What the integrator keeps from one control period to the next, used only when the next
    :meth:`FlexiblePlant.step` starts where the last one ended (the same time and state, as
    in a simulation loop; any other start forgets it): the link derivatives ∂q̈/∂q, ∂q̈/∂q̇
    last evaluated (``links``) and the steps they have served (``age``; 0: evaluate at the
    next step), and (error control) the first sub-step of the next period (``carry``; 0: the
    whole period)."""

    def __init__(self) -> None:
        self.forget()

    def forget(self) -> None:
        self.age, self.carry = 0, 0.0
        self.links: tuple[np.ndarray, np.ndarray] | None = None
        self.x_end: np.ndarray | None = None
        self.t_end = math.nan

    def continue_from(self, state: PlantState) -> None:
        if not (state.t == self.t_end and np.array_equal(state.x, self.x_end)):
            self.forget()

    def ended(self, t: float, x: np.ndarray) -> None:
        self.t_end, self.x_end = t, x.copy()

    def aged(self, accepted: bool, reuse: int) -> None:
        """After a step (the kernels' ``_jacobian_aged``): an accepted step ages the link
        derivatives, due again once they have served ``reuse`` steps; a rejected one keeps
        those of its own start (the retry starts there) and drops older ones."""
        if accepted:
            self.age = 0 if self.age >= reuse else self.age + 1
        elif self.age > 1:
            self.age = 0
