"""The search space of ``cdm-arm optimize``: which gains of a controller are searched, over
which ranges, and how a point of the space maps back to gains. One rule for every controller
(:func:`search_space`)."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from ...control.tuning import TUNABLE
from ...errors import ScenarioError
from ...experiment.scenario import Scenario

__all__ = ["SPAN", "DIGITS", "GainParameter", "SearchSpace", "search_space"]

#: Every gain's range spans this ratio high / low (one decade), centred in log on the
#: scenario's value c: [c / √SPAN, c · √SPAN], log-uniform (the gains span decades between
#: arms and laws, and a relative change is what matters). The same for every controller.
SPAN = 10.0
#: Significant digits of a tuned gain: what is simulated is exactly what the scenario file
#: gets (the scenario's own gains, at the centre, are kept as they are).
DIGITS = 4


@dataclass(frozen=True)
class GainParameter:
    """One dimension of a search space: an Optuna parameter, log-uniform on [low, high].

    Attributes:
        name: The parameter's name in the study: ``"M_bar[j]"`` for M̄ of joint j, else the
            gain's name (then the parameter is a factor on the gain).
        gain: The gain it sets.
        joint: Joint index of a per-joint value (M̄); ``None``: a factor applied to the gain's
            value at every joint (the scenario's per-joint shape is kept).
        low, high: Bounds: of M̄ itself [kg·m²], or of the factor [1].
        center: The scenario's value (M̄ [kg·m²]) or 1 (a factor): the first trial.
        window: The stable window (M̄_lo, M̄_hi) [kg·m²] of :mod:`cdm_arm.tuning` the bounds
            were clipped to, or ``None`` (not M̄, no window, or no overlap with the decade).
    """

    name: str
    gain: str
    joint: int | None
    low: float
    high: float
    center: float
    window: tuple[float, float] | None = None

    def __post_init__(self) -> None:
        if not (0.0 < self.low <= self.center <= self.high and math.isfinite(self.high)):
            raise ScenarioError(f"search range of {self.name} must satisfy 0 < low <= centre "
                                f"<= high, got [{self.low:g}, {self.high:g}] around "
                                f"{self.center:g}", key=self.gain, value=self.center)

    def as_dict(self) -> dict[str, Any]:
        return {"name": self.name, "gain": self.gain, "joint": self.joint, "low": self.low,
                "high": self.high, "center": self.center,
                "window": None if self.window is None else list(self.window)}


def _sig(x: float) -> float:
    """``x`` rounded to :data:`DIGITS` significant digits."""
    return float(f"{x:.{DIGITS}g}")


@dataclass(frozen=True)
class SearchSpace:
    """The gains of one controller that a study searches, and how a point maps to gains.

    Attributes:
        controller: Controller name (a key of :data:`cdm_arm.tuning.TUNABLE`).
        center: The scenario's value of every searched gain (what ``cdm-arm run`` uses:
            the file's numbers, or the automatic gains of :mod:`cdm_arm.tuning`).
        source: ``"printed"`` when the file gives every searched gain, else ``"automatic"``.
        params: The dimensions, M̄ per joint first.
    """

    controller: str
    center: dict[str, Any]
    source: str
    params: tuple[GainParameter, ...]

    def distributions(self) -> dict[str, Any]:
        """The Optuna distributions (log-uniform floats), by parameter name."""
        from optuna.distributions import FloatDistribution

        return {p.name: FloatDistribution(p.low, p.high, log=True) for p in self.params}

    def center_params(self) -> dict[str, float]:
        """The point of the scenario's own gains (the first trial of every study)."""
        return {p.name: p.center for p in self.params}

    def gains(self, params: Mapping[str, float]) -> dict[str, Any]:
        """The searched gains at point ``params`` (a value equal to the centre keeps the
        scenario's gain exactly; any other is rounded to :data:`DIGITS` digits)."""
        out: dict[str, Any] = {}
        by_gain: dict[str, list[GainParameter]] = {}
        for p in self.params:
            by_gain.setdefault(p.gain, []).append(p)
        for gain, ps in by_gain.items():
            c = self.center[gain]
            if ps[0].joint is not None:  # one value per joint
                cj = np.broadcast_to(np.asarray(c, dtype=float), (len(ps),))
                vals = [float(cj[p.joint]) if params[p.name] == p.center
                        else _sig(float(params[p.name])) for p in ps]
                out[gain] = c if all(params[p.name] == p.center for p in ps) else vals
            else:
                f = float(params[ps[0].name])
                if f == 1.0:
                    out[gain] = c
                elif np.ndim(c):
                    out[gain] = [_sig(float(v) * f) for v in np.ravel(c)]
                else:
                    out[gain] = _sig(float(c) * f)
        return self._ordered(out)

    #: Ceilings a law requires to be at least another gain (checked when a law is built):
    #: a sampled ceiling below its gain is raised to it, so every trial is a valid law.
    ORDERED = (("mu", "k1_init"), ("k1_init", "k1_max"), ("rho1_min", "rho1_max"),
               ("rho1_init", "rho1_max"))  # in this order: k1_init is raised before k1_max

    def _ordered(self, out: dict[str, Any]) -> dict[str, Any]:
        for low, high in self.ORDERED:
            if high not in out or (low not in out and low not in self.center):
                continue
            lo = np.max(np.asarray(out.get(low, self.center[low]), dtype=float))
            hi = out[high]
            if np.ndim(hi):
                out[high] = [max(float(v), float(lo)) for v in np.ravel(hi)]
            elif hi is not None and float(hi) < lo:
                out[high] = float(lo)
        return out

    def describe(self) -> dict[str, Any]:
        """The space as JSON (what each study records and a resume must match)."""
        return {"controller": self.controller, "span": SPAN, "digits": DIGITS,
                "source": self.source, "center": plain(self.center),
                "params": [p.as_dict() for p in self.params]}


def plain(x: Any) -> Any:
    """JSON-ready copy (numpy arrays and scalars as lists and floats)."""
    if isinstance(x, dict):
        return {k: plain(v) for k, v in x.items()}
    if isinstance(x, list | tuple | np.ndarray):
        return [plain(v) for v in x]
    if isinstance(x, np.generic):
        return x.item()
    return x


def search_space(scenario: Scenario, controller: str) -> SearchSpace:
    """The search space of ``controller`` on ``scenario``: the gains of
    :data:`~cdm_arm.tuning.TUNABLE` (the same ones the automatic tuner chooses), around the
    gains the scenario runs with.

    * M̄, one parameter per joint j, log-uniform on [c_j / √SPAN, c_j · √SPAN] ∩ the joint's
      stable window at the scenario's other gains (:meth:`Scenario.check_gains`, the window
      of :func:`cdm_arm.tuning.stable_window`); the decade alone where there is no window
      or it misses the decade; always containing c_j.
    * Every other searched gain, one factor on all joints, log-uniform on
      [1 / √SPAN, √SPAN] (the multivariable laws use one k1, k3 for all joints).
    """
    if controller not in TUNABLE:
        raise ScenarioError(f"no search space for controller {controller!r}; choose from "
                            f"{sorted(TUNABLE)}", key="controllers", value=controller)
    tuning, _ = scenario.check_gains(controller)
    names = TUNABLE[controller]
    center = {g: plain(tuning.gains[g]) for g in names}
    source = "printed" if scenario.tuning(controller) is None else "automatic"
    n = scenario.build_arm().n_joints
    half = math.sqrt(SPAN)
    params: list[GainParameter] = []
    for gain in names:
        if gain != "M_bar":
            params.append(GainParameter(gain, gain, None, 1.0 / half, half, 1.0))
            continue
        cj = np.broadcast_to(np.asarray(center[gain], dtype=float), (n,))
        for j in range(n):
            c = float(cj[j])
            lo, hi, used = c / half, c * half, None
            w = tuning.windows[j].window if j < len(tuning.windows) else None
            if w is not None and max(lo, w[0]) < min(hi, w[1]):
                lo, hi, used = max(lo, w[0]), min(hi, w[1]), (float(w[0]), float(w[1]))
            params.append(GainParameter(f"M_bar[{j}]", gain, j, min(lo, c), max(hi, c), c,
                                        used))
    return SearchSpace(controller, center, source, tuple(params))


