"""What a scenario builds from its tables: the arm, the reference trajectory, the envelope, the
disturbance, the faults, the plant and its integrator settings, the initial position
(:class:`ScenarioBuilders`, the methods of :class:`~.scenario.Scenario` that read its
``data``).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from ..errors import ModelError, ScenarioError
from ..model.arm import Arm, load_arm
from ..model.link_inertia import InertiaOptions
from ..model.transmission import Transmission
from ..signals.disturbance import CosineDisturbance, Disturbance, NoDisturbance
from ..signals.envelope import Bound, ConstantBound, Envelope, ExponentialBound
from ..signals.run_poses import inertia_over, move_poses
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
                arm = load_arm(self.arm, self.transmission, inertia=self.inertia_options())
            except ModelError as exc:
                raise ScenarioError(str(exc), source=self.source, key="arm") from exc
            if arm.transmission.source == "default":
                # The default rule at the largest link inertia of the run's poses, not at the
                # neutral pose (an arm upright at q = 0 folds during the move).
                n = arm.n_joints
                # (the raw arm's revolute joints scale degrees: this arm is not cached yet)
                poses = move_poses(self.build_reference(n, revolute=arm.revolute),
                                   self.initial_position(n, revolute=arm.revolute))
                arm = arm.with_transmission(Transmission.default_for(
                    arm.joint_names, inertia_over(arm, poses)[1],
                    source="default (rule at the largest M_ii over the scenario's poses)"))
            self._arm_cache.append(arm)
        return self._arm_cache[0]

    def inertia_options(self) -> InertiaOptions:
        """The [inertia] table: how link inertias are made physical
        (:class:`~cdm_arm.link_inertia.InertiaOptions`)."""
        table = self.data.get("inertia", {})
        try:
            return InertiaOptions(**{k: v for k, v in (
                ("repair", table.get("repair")), ("from_geometry", table.get("from_geometry")),
                ("density", table.get("density"))) if v is not None})
        except ModelError as exc:
            key = {"repair_inertia": "repair", "inertia_from_geometry": "from_geometry"}.get(
                exc.field, exc.field)
            raise ScenarioError(str(exc).rsplit(": ", 1)[-1], source=self.source,
                                key=f"inertia.{key}", value=exc.value) from None

    def _vec(self, value: object, n: int, key: str, scale: Any = 1.0) -> np.ndarray:
        """One number or one per joint as shape ``(n,)``, times ``scale`` (a number, or the
        per-joint factor of :meth:`_scale`)."""
        arr = np.asarray(value, dtype=float)
        if arr.ndim == 0:
            arr = np.full(n, float(arr))
        if arr.shape != (n,):
            raise ScenarioError(f"has {arr.size} values, the arm has {n} joints",
                                source=self.source, key=key, value=value)
        return arr * scale

    def _scale(self, table: Mapping[str, Any], path: str, n: int,
               revolute: np.ndarray | None = None) -> Any:
        """The factor of ``table``'s ``units`` to SI, per joint: degrees apply to revolute
        joints only (a prismatic joint's values are metres whatever the units). ``revolute``:
        which joints are, if known (else from :meth:`build_arm`)."""
        s = _units(table, path, self.source)
        if s == 1.0:
            return 1.0
        if revolute is None:
            revolute = self.build_arm().revolute
        if revolute.shape != (n,):
            return s
        return np.where(revolute, s, 1.0)

    def _wrap(self, exc: ScenarioError, prefix: str) -> ScenarioError:
        key = exc.key if exc.key and exc.key.startswith(prefix) else (
            f"{prefix}.{exc.key}" if exc.key else prefix)
        msg = exc.reason
        return ScenarioError(msg, source=self.source, key=key, value=exc.value)

    def build_reference(self, n: int, revolute: np.ndarray | None = None) -> Quintic:
        tr = self.data["trajectory"]
        s = self._scale(tr, "trajectory.", n, revolute)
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
        s = self._scale(env, "envelope.", n)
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
        from ..plant.flexible import DEFAULT_METHOD, DEFAULT_SUBSTEPS, MAX_SUBSTEPS
        from ..plant.step_control import StepControl

        t = self.data.get("integrator", {})
        sub = t.get("substeps", DEFAULT_SUBSTEPS)
        if sub is not None and (isinstance(sub, bool) or not isinstance(sub, int) or sub < 1):
            raise ScenarioError(f"expected an integer >= 1 (fixed steps per control period), "
                                f"got {sub!r}", source=self.source, key="integrator.substeps",
                                value=sub)
        if sub is not None and sub > MAX_SUBSTEPS:
            raise ScenarioError(
                f"{sub} fixed steps per control period is more than the {MAX_SUBSTEPS} "
                f"allowed (h = control_period / {MAX_SUBSTEPS} is already far finer than any "
                "tableau needs; more only multiplies the cost): give at most that many, or "
                "leave substeps out for error control", source=self.source,
                key="integrator.substeps", value=sub)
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

    def build_cable_plant(self, arm: Arm) -> Any:
        """The :class:`~cdm_arm.plant.cables.CablePlant` of a routed ``arm`` (its ``routing``)
        with this scenario's [integrator]: ``rtol``, ``atol`` and ``method`` (default the
        cable plant's, RODAS4). The cable plant is error-controlled and kink-locating with an
        exact Jacobian every sub-step, so ``substeps`` and ``jacobian_reuse`` are refused
        rather than ignored."""
        from ..plant.cables import CablePlant

        t = self.data.get("integrator", {})
        for key in ("substeps", "jacobian_reuse"):
            if key in t:
                raise ScenarioError(
                    f"a routed arm's cable plant is error-controlled and kink-locating, "
                    f"with an exact Jacobian every sub-step: {key} does not apply to it "
                    "(rtol, atol and method do)", source=self.source,
                    key=f"integrator.{key}", value=t[key])
        control = self.integrator_settings()["control"]
        try:
            return CablePlant(arm, arm.routing, control=control,
                              **({"method": t["method"]} if "method" in t else {}))
        except ModelError as exc:
            raise ScenarioError(str(exc).split(": ", 1)[-1], source=self.source,
                                key=f"integrator.{exc.field}", value=exc.value) from None

    def initial_position(self, n: int, revolute: np.ndarray | None = None
                         ) -> np.ndarray | None:
        if "q0" not in self.data:
            return None
        s = self._scale(self.data["trajectory"], "trajectory.", n, revolute)
        return self._vec(self.data["q0"], n, "q0", s)
