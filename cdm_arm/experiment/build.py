"""What a scenario builds from its tables: the arm, the reference trajectory, the envelope, the
disturbance, the faults, the plant and its integrator settings, the initial position
(:class:`ScenarioBuilders`, the methods of :class:`~.scenario.Scenario` that read its
``data``).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..errors import ModelError, ScenarioError
from ..model.arm import Arm, load_arm
from ..signals.disturbance import CosineDisturbance, Disturbance, NoDisturbance
from ..signals.envelope import Bound, ConstantBound, Envelope, ExponentialBound
from ..signals.trajectory import Quintic
from ..simulation.closed_loop import Faults
from .schema import _units

__all__ = ["ScenarioBuilders"]


class ScenarioBuilders:
    """The builders of :class:`~.scenario.Scenario` (a mixin: it reads ``self.data``,
    ``self.source`` and the scenario's timing; every bad value raises a :class:`ScenarioError`
    naming the file and the key)."""

    # ------------------------------------------------------------------ pieces
    def build_arm(self) -> Arm:
        """Load the arm (cached: every controller of a compare shares it)."""
        if not self._arm_cache:
            try:
                self._arm_cache.append(load_arm(self.arm, self.transmission))
            except ModelError as exc:
                raise ScenarioError(str(exc), source=self.source, key="arm") from exc
        return self._arm_cache[0]

    def _vec(self, value: object, n: int, key: str, scale: float = 1.0) -> np.ndarray:
        arr = np.asarray(value, dtype=float) * scale
        if arr.ndim == 0:
            return np.full(n, float(arr))
        if arr.shape != (n,):
            raise ScenarioError(f"has {arr.size} values, the arm has {n} joints",
                                source=self.source, key=key, value=value)
        return arr

    def _wrap(self, exc: ScenarioError, prefix: str) -> ScenarioError:
        key = exc.key if exc.key and exc.key.startswith(prefix) else (
            f"{prefix}.{exc.key}" if exc.key else prefix)
        msg = exc.reason
        return ScenarioError(msg, source=self.source, key=key, value=exc.value)

    def build_reference(self, n: int) -> Quintic:
        tr = self.data["trajectory"]
        s = _units(tr, "trajectory.", self.source)
        try:
            return Quintic(
                self._vec(tr["q0"], n, "trajectory.q0", s), self._vec(tr["q1"], n,
                                                                      "trajectory.q1", s),
                float(tr.get("t0", 0.0)), float(tr["t1"]),
                v0=self._vec(tr.get("v0", 0.0), n, "trajectory.v0", s),
                a0=self._vec(tr.get("a0", 0.0), n, "trajectory.a0", s), n=n,
            )
        except ScenarioError as exc:
            raise self._wrap(exc, "trajectory") from None

    def build_envelope(self, n: int) -> Envelope:
        env = self.data.get("envelope")
        if env is None:
            return Envelope.unconstrained(n)
        s = _units(env, "envelope.", self.source)
        bounds: list[Bound] = []
        for side in ("low", "high"):
            tab = env[side]
            key = f"envelope.{side}"
            kind = tab["kind"]
            try:
                if kind == "exponential":
                    bounds.append(ExponentialBound(
                        self._vec(tab["a"], n, f"{key}.a", s), self._vec(tab["b"], n, f"{key}.b"),
                        self._vec(tab["c"], n, f"{key}.c", s), n, key))
                elif kind == "constant":
                    bounds.append(ConstantBound(self._vec(tab["value"], n, f"{key}.value", s), n,
                                                key))
                else:
                    bounds.append(ConstantBound(np.inf, n, key))
            except ScenarioError as exc:
                raise self._wrap(exc, key) from None
        try:
            return Envelope(bounds[0], bounds[1])
        except ScenarioError as exc:
            raise self._wrap(exc, "envelope") from None

    def build_disturbance(self, n: int) -> Disturbance:
        d = self.data.get("disturbance")
        if d is None or d["kind"] == "none":
            return NoDisturbance(n)
        try:
            return CosineDisturbance(
                self._vec(d["amplitude"], n, "disturbance.amplitude"),
                self._vec(d["omega"], n, "disturbance.omega"), n,
                phase=self._vec(d.get("phase", 0.0), n, "disturbance.phase"),
                offset=self._vec(d.get("offset", 0.0), n, "disturbance.offset"),
            )
        except ScenarioError as exc:
            raise self._wrap(exc, "disturbance") from None

    def build_faults(self) -> Faults:
        f = self.data.get("faults")
        if f is None:
            return Faults()

        def pair(key: str) -> tuple[float, float] | None:
            if key not in f:
                return None
            v = f[key]
            if not isinstance(v, list) or len(v) != 2:
                raise ScenarioError("expected [time [s], value]", source=self.source,
                                    key=f"faults.{key}", value=v)
            return (float(v[0]), float(v[1]))

        def indices(key: str) -> tuple[int, ...]:
            v = f.get(key, [])
            v = v if isinstance(v, list) else [v]
            if any(not isinstance(k, int) or k < 0 for k in v):
                raise ScenarioError(f"expected sample indices (integers >= 0), got {v!r}",
                                    source=self.source, key=f"faults.{key}", value=v)
            return tuple(v)

        K = self.steps()
        for key in ("payload_change", "stiffness_drop"):
            at = pair(key)
            if at is not None and at[0] > self.duration:
                raise ScenarioError(
                    f"scheduled at t = {at[0]:g} s, after the end of the run "
                    f"(duration {self.duration:g} s)", source=self.source,
                    key=f"faults.{key}", value=f[key])
        for key in ("dropped_samples", "delayed_samples"):
            late = [k for k in indices(key) if k > K]
            if late:
                raise ScenarioError(
                    f"sample index {late[0]} is after the last sample of the run ({K})",
                    source=self.source, key=f"faults.{key}", value=late[0])
        seed = f.get("seed")
        if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int)
                                 or seed < 0):
            raise ScenarioError(f"expected an integer >= 0, got {seed!r}", source=self.source,
                                key="faults.seed", value=seed)
        try:
            return Faults(
                noise_std=f.get("noise_std", 0.0), seed=seed,
                torque_limit=f.get("torque_limit"), payload_change=pair("payload_change"),
                stiffness_drop=pair("stiffness_drop"), dropped_samples=indices("dropped_samples"),
                delayed_samples=indices("delayed_samples"),
            )
        except ScenarioError as exc:
            raise ScenarioError(exc.reason, source=self.source, key=exc.key,
                                value=exc.value) from None

    def integrator_settings(self) -> dict[str, Any]:
        """``method``, ``substeps``, ``control`` and ``jacobian_reuse`` of the plant's
        integrator ([integrator];
        FlexiblePlant's defaults for what the table leaves out)."""
        from ..plant.flexible import DEFAULT_METHOD, DEFAULT_SUBSTEPS
        from ..plant.step_control import StepControl

        t = self.data.get("integrator", {})
        sub = t.get("substeps", DEFAULT_SUBSTEPS)
        if sub is not None and (isinstance(sub, bool) or not isinstance(sub, int) or sub < 1):
            raise ScenarioError(f"expected an integer >= 1 (fixed steps per control period), "
                                f"got {sub!r}", source=self.source, key="integrator.substeps",
                                value=sub)
        if sub is not None and ("rtol" in t or "atol" in t):
            raise ScenarioError("rtol / atol set the error control; with substeps (fixed "
                                "steps) they would be ignored: give one or the other",
                                source=self.source, key="integrator.substeps", value=sub)
        try:
            control = StepControl(**{k: float(t[k]) for k in ("rtol", "atol") if k in t})
        except ModelError as exc:
            raise ScenarioError(str(exc).split(": ", 1)[-1], source=self.source,
                                key=f"integrator.{exc.field}", value=exc.value) from None
        return {"method": t.get("method", DEFAULT_METHOD), "substeps": sub, "control": control,
                "jacobian_reuse": t.get("jacobian_reuse")}

    def build_plant(self, arm: Arm) -> Any:
        """The :class:`~cdm_arm.plant.flexible.FlexiblePlant` of ``arm`` with this scenario's
        integrator ([integrator])."""
        from ..plant.flexible import FlexiblePlant

        settings = self.integrator_settings()
        try:
            return FlexiblePlant(arm, **settings)
        except ModelError as exc:
            raise ScenarioError(str(exc).split(": ", 1)[-1], source=self.source,
                                key=f"integrator.{exc.field}", value=exc.value) from None

    def initial_position(self, n: int) -> np.ndarray | None:
        if "q0" not in self.data:
            return None
        s = _units(self.data["trajectory"], "trajectory.", self.source)
        return self._vec(self.data["q0"], n, "q0", s)
