"""One run of a batch: :class:`Variation` (what changes from the scenario: payload, masses,
cable stiffness and damping, disturbance, measurement noise, TDE delay, gains) and
:func:`variation_inputs`, the arm, controller and disturbance of the scenario so varied.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..control import make_controller
from ..errors import (
    ScenarioError,
)
from ..experiment.scenario import Scenario
from ..model.arm import Arm
from ..signals.disturbance import CosineDisturbance, NoDisturbance

__all__ = ["Variation", "variation_inputs"]


@dataclass(frozen=True)
class Variation:
    """One variation of a scenario. ``None`` (or the neutral value) keeps the scenario's.

    Attributes:
        payload: Point mass at the end effector [kg].
        mass_scale: Factor on every link mass and inertia.
        stiffness_scale, damping_scale: Factors on the cable stiffness k_s and damping d_s.
        disturbance_amplitude: A [N·m] of τ_d = A cos(ω t) (scalar or per joint).
        disturbance_omega: ω [rad/s] (scalar or per joint).
        noise_std: Encoder noise on the measured q [rad] (scalar or per joint).
        tde_delay_steps: TDE delay L [control periods].
        gains: Controller gain overrides (names of the controller's gains dataclass).
        seed: Seed of the noise.
        tag: Free label kept with the result.
    """

    payload: float = 0.0
    mass_scale: float = 1.0
    stiffness_scale: float = 1.0
    damping_scale: float = 1.0
    disturbance_amplitude: Any = None
    disturbance_omega: Any = None
    noise_std: Any = 0.0
    tde_delay_steps: int | None = None
    gains: Mapping[str, Any] = field(default_factory=dict)
    seed: int | None = None
    tag: Any = None

    def __post_init__(self) -> None:
        """Every field checked (our error naming it), before any run."""
        def numbers(name: str, low: float, strict: bool) -> None:
            value = getattr(self, name)
            if type(value) in (float, int) and math.isfinite(value) and (
                    value > low if strict else value >= low):
                return  # the common case, without NumPy (a sweep builds a million)
            ok = _numeric(value)
            arr = np.asarray(value, dtype=float) if ok else None
            if arr is None or arr.ndim > 1 or not np.all(np.isfinite(arr)) or np.any(
                    arr <= low if strict else arr < low):
                what = "" if low == -math.inf else (" > " if strict else " >= ") + f"{low:g}"
                raise ScenarioError(f"Variation.{name} must be a finite number (or one per "
                                    f"joint){what}, got {value!r}", key=name, value=value)

        for name in ("payload", "noise_std"):
            numbers(name, 0.0, False)
        for name in ("mass_scale", "stiffness_scale", "damping_scale"):
            numbers(name, 0.0, True)
        for name in ("disturbance_amplitude", "disturbance_omega"):
            if getattr(self, name) is not None:
                numbers(name, -math.inf, False)
        for name in ("payload", "mass_scale", "stiffness_scale", "damping_scale"):
            if np.ndim(getattr(self, name)) != 0:
                raise ScenarioError(f"Variation.{name} takes one number, got "
                                    f"{getattr(self, name)!r}", key=name,
                                    value=getattr(self, name))
        for name, low in (("tde_delay_steps", 1), ("seed", 0)):
            value = getattr(self, name)
            if value is not None and (isinstance(value, bool) or not isinstance(
                    value, int | np.integer) or value < low):
                raise ScenarioError(f"Variation.{name} must be an integer >= {low} (or None), "
                                    f"got {value!r}", key=name, value=value)
        if not isinstance(self.gains, Mapping):
            raise ScenarioError(f"Variation.gains must be a mapping of gain names, got "
                                f"{self.gains!r}", key="gains", value=self.gains)

    def as_dict(self) -> dict[str, Any]:
        out = dataclasses.asdict(self)
        for k, v in out.items():
            if isinstance(v, np.ndarray):
                out[k] = v.tolist()
        out["gains"] = dict(self.gains)
        return out


def _numeric(value: object) -> bool:
    """A number or a (nested) list / array of numbers, no booleans or strings."""
    if isinstance(value, bool):
        return False
    if isinstance(value, int | float | np.integer | np.floating):
        return True
    if isinstance(value, list | tuple | np.ndarray):
        return all(_numeric(v) for v in np.asarray(value, dtype=object).ravel())
    return False


# ---------------------------------------------------------------------- building a variation
_ARMS: dict[tuple, Arm] = {}


def _base_arm(scenario: Scenario) -> Arm:
    key = ("base", scenario.arm, scenario.transmission)
    if key not in _ARMS:
        _ARMS[key] = scenario.build_arm()
    return _ARMS[key]


def _forget_variant_arms() -> None:
    """Drop the variations' models after a chunk (the base arms stay): a sweep drawing a
    new payload per run would otherwise keep one Pinocchio model per run in each worker."""
    for key in [k for k in _ARMS if k[0] != "base"]:
        del _ARMS[key]


def _variant_arm(scenario: Scenario, v: Variation) -> Arm:
    """The arm of a variation; variations with the same payload and mass scale share one
    Pinocchio model (so one abaInParallel group)."""
    base = _base_arm(scenario)
    mkey = ("model", scenario.arm, scenario.transmission, float(v.payload), float(v.mass_scale))
    if mkey not in _ARMS:
        _ARMS[mkey] = (base if (v.payload == 0.0 and v.mass_scale == 1.0)
                       else base.with_payload(float(v.payload), float(v.mass_scale)))
    arm = _ARMS[mkey]
    if v.stiffness_scale != 1.0 or v.damping_scale != 1.0:
        tr = arm.transmission
        arm = arm.with_transmission(tr.replace(
            cable_stiffness=tr.cable_stiffness * float(v.stiffness_scale),
            cable_damping=tr.cable_damping * float(v.damping_scale)))
    return arm


def variation_inputs(scenario: Scenario, controller: str, v: Variation) -> dict[str, Any]:
    """The arguments of :func:`~cdm_arm.simulation.closed_loop` (and ``simulate_fast``) that run
    variation ``v`` alone: ``arm``, ``controller``, ``reference``, ``envelope``, ``duration``,
    ``dt``, ``disturbance``, ``q0``, ``faults``."""
    from ..simulation.closed_loop import Faults

    arm = _variant_arm(scenario, v)
    n = arm.n_joints
    # Automatic gains (cdm_arm.control.tuning) are chosen once, on the nominal arm, and shared by
    # the variations, as a deployed controller's gains would be.
    tuning = scenario.tuning(controller)
    gains = (dict(tuning.gains) if tuning is not None
             else scenario.controller_gains(controller)[1])
    gains.update(v.gains)
    if v.tde_delay_steps is not None:
        gains["tde_delay_steps"] = int(v.tde_delay_steps)
    ctrl = make_controller(controller, n, scenario.control_period, gains,
                           key=f"controllers.{controller}")
    dist = scenario.build_disturbance(n)
    if v.disturbance_amplitude is not None or v.disturbance_omega is not None:
        if isinstance(dist, CosineDisturbance):
            amp, om, ph, off = dist.amplitude, dist.omega, dist.phase, dist.offset
        else:
            amp, om, ph, off = np.zeros(n), np.zeros(n), np.zeros(n), np.zeros(n)
        if v.disturbance_amplitude is not None:
            amp = np.broadcast_to(np.asarray(v.disturbance_amplitude, dtype=float), (n,))
        if v.disturbance_omega is not None:
            om = np.broadcast_to(np.asarray(v.disturbance_omega, dtype=float), (n,))
        dist = CosineDisturbance(amp, om, n, phase=ph, offset=off)
    elif isinstance(dist, NoDisturbance):
        dist = NoDisturbance(n)
    return {**scenario.simulation_inputs(controller), "arm": arm, "controller": ctrl,
            "plant": scenario.build_plant(arm),
            "disturbance": dist, "faults": Faults(noise_std=v.noise_std, seed=v.seed)}
