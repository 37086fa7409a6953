"""Scenario files: arm, trajectory, envelope, disturbance, timing and controller gains in TOML.

The schema is validated before anything runs: an unknown key, a wrong type or a missing field
is a :class:`ScenarioError` naming the file and the key path (``envelope.low.a``). Paths in the
file are relative to the file. Layout (see ``benchmarks/paper_2dof.toml``)::

    name = "paper_2dof"
    arm = "../urdf/cable_arm_2dof.urdf"     # a URDF path or an example-robot-data name
    duration = 20.0                          # [s]
    control_period = 0.001                   # [s]
    [trajectory]   units = "deg", t0, t1, q0, q1 (scalars or one value per joint)
    [envelope.low] kind = "exponential", a, b, c     (or kind = "constant", value; "none")
    [envelope.high] ...
    [disturbance]  kind = "cosine", amplitude, omega [rad/s], phase, offset   (or "none")
    [controllers.astmftsm]  gain = value ...         (overrides of the defaults)
    [controllers.filtered]  type = "astmftsm", tde_filter_hz = 50.0   (a labelled variant)
    [faults]       noise_std [rad], seed, torque_limit [N·m], payload_change = [t, kg],
                   stiffness_drop = [t, factor], dropped_samples, delayed_samples
    [integrator]   method = "ros34pw2", rtol, atol [rad, rad/s] (error control), or
                   substeps = N (N fixed steps per control period); jacobian_reuse = N
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

from ..control import CONTROLLERS, Controller, is_path_spec, make_controller
from ..control.tde import TDE_DEFAULTS, TDE_KEYS, unequal_estimators, uses_tde
from ..control.tuning import (
    RunModel,
    Tuning,
)
from ..errors import CdmArmError, ScenarioError, did_you_mean, read_toml
from ..model.arm import Arm
from ..simulation.closed_loop import check_feasible, simulate
from ..simulation.result import DEFAULT_CONVERGENCE_THRESHOLD, TRAJECTORY_ARRAYS, SimulationResult
from .build import ScenarioBuilders
from .gain_gaps import GapReport
from .gains import ScenarioGains, TuningNotice, UnstableGainsWarning
from .memory import MEMORY_FRACTION, _bytes, available_memory, engine_records_every
from .schema import (
    _BOUND,
    _DIST,
    _ENV,
    _FAULTS,
    _INERTIA,
    _INTEGRATOR,
    _REPORT,
    _TDE,
    _TOP,
    _TRAJ,
    _check_gain_types,
    _check_names,
    _check_table,
    _check_tde,
    _kind,
    _units,
)

__all__ = ["Scenario", "TuningNotice", "UnstableGainsWarning", "load_scenario", "run_scenario"]


@dataclass(frozen=True)
class Scenario(ScenarioBuilders, ScenarioGains):
    """A validated scenario. Build its pieces with the ``build_*`` methods.

    Attributes:
        name: Scenario name. source: The file it came from (or ``None``).
        arm: URDF path (resolved against the file) or robot name.
        transmission: Transmission file path, or ``None`` (sidecar or default).
        duration: Simulated time [s]. control_period: Δt [s].
        convergence_threshold: |e| threshold of the convergence-time metric [rad].
        data: The raw, validated TOML tables.
        record_every: Record every N-th sample (1: all; needs an engine that decimates).
    """

    name: str
    arm: str
    duration: float
    control_period: float
    convergence_threshold: float
    data: dict[str, Any]
    transmission: str | None = None
    source: Path | None = None
    description: str = ""
    record_every: int = 1
    _arm_cache: list[Arm] = field(default_factory=list, repr=False, compare=False)
    _tuning_cache: dict[str, Tuning | None] = field(default_factory=dict, repr=False,
                                                    compare=False)
    _run_cache: list[RunModel] = field(default_factory=list, repr=False, compare=False)
    _gap_cache: dict[str, GapReport] = field(default_factory=dict, repr=False, compare=False)
    _warned: set[str] = field(default_factory=set, repr=False, compare=False)

    def __repr__(self) -> str:
        """One line: name, arm, timing, controllers, file (``data`` holds the full tables)."""
        arm = Path(self.arm).name if self.arm.endswith((".urdf", ".xml")) else self.arm
        where = f", source='{self.source}'" if self.source is not None else ""
        return (f"Scenario('{self.name}', arm='{arm}', {self.duration:g} s at "
                f"{1.0 / self.control_period:g} Hz, controllers={self.controller_names()}"
                f"{where})")

    @property
    def paper_claims(self) -> bool:
        """The compare report checks the paper's claims (``[report] paper_claims = true``:
        the paper's case and its variants)."""
        return bool(self.data.get("report", {}).get("paper_claims", False))

    def controller_names(self) -> list[str]:
        """Controllers of a ``compare``: those with a table in the file, else all known."""
        named = list(self.data.get("controllers", {}))
        return named or list(CONTROLLERS)

    def tde_gains(self) -> dict[str, Any]:
        """The scenario's estimator as gains (``tde_delay_steps``, ``tde_averaged``,
        ``tde_filter_hz``, ``tde_startup``): its ``[tde]`` table, the paper's form
        (:data:`~cdm_arm.control.tde.TDE_DEFAULTS`: plain, L = 1) for what it leaves out."""
        table = self.data.get("tde", {})
        return {**TDE_DEFAULTS, **{TDE_KEYS[k]: v for k, v in table.items()}}

    def controller_gains(self, name: str) -> tuple[str, dict[str, Any]]:
        """(controller type, gains as the file gives them) of label ``name``, the scenario's
        estimator (:meth:`tde_gains`) filled in for a TDE-based controller whose table does
        not set a ``tde_*`` gain itself (an explicit override, see :meth:`tde_overrides`)."""
        gains = dict(self.data.get("controllers", {}).get(name, {}))
        kind = gains.pop("type", name)
        cls = CONTROLLERS.get(kind) if isinstance(kind, str) else None
        if cls is not None and cls.gains_class is not None and uses_tde(
                f.name for f in fields(cls.gains_class)):
            for k, v in self.tde_gains().items():
                gains.setdefault(k, v)
            gains = {k: v for k, v in gains.items() if v is not None or k not in TDE_DEFAULTS}
        return kind, gains

    def with_tde(self, table: object, source: object = None) -> Scenario:
        """This scenario with its ``[tde]`` replaced by ``table`` (validated; errors name
        ``source``, default this scenario's file): a sweep's one estimator."""
        where = self.source if source is None else source
        if not isinstance(table, dict):
            raise ScenarioError("expected a table (the keys of a scenario's [tde])",
                                source=where, key="tde", value=table)
        _check_table(table, _TDE, "tde.", where)
        _check_tde(table, self.duration, self.control_period, where)
        return dataclasses.replace(self, data={**self.data, "tde": dict(table)},
                                   _arm_cache=list(self._arm_cache), _tuning_cache={},
                                   _run_cache=list(self._run_cache))

    def tde_overrides(self) -> dict[str, dict[str, Any]]:
        """Per controller label whose table sets a ``tde_*`` gain (overriding the scenario's
        ``[tde]`` on purpose), those gains; empty when every controller shares it."""
        out = {}
        for name, table in self.data.get("controllers", {}).items():
            own = {k: v for k, v in table.items() if k in TDE_DEFAULTS}
            if own:
                out[name] = own
        return out

    def unequal_estimators(self, labels: Sequence[str] | None = None) -> str | None:
        """``"unequal estimators: ..."`` when the controllers ``labels`` (default: those of
        :meth:`controller_names`) do not share one TDE setting (a ``tde_*`` override in a
        controller's table), naming each group and the overrides; ``None`` when they do."""
        labels = self.controller_names() if labels is None else list(labels)
        line = unequal_estimators({c: self.controller_gains(c)[1] for c in labels})
        if line is None:
            return None
        own = self.tde_overrides()
        marked = [f"[controllers.{c}] sets {', '.join(f'{k} = {v}' for k, v in own[c].items())}"
                  for c in labels if c in own]
        return line + (f" (overrides of [tde]: {'; '.join(marked)})" if marked else "")

    def build_controller(self, name: str, n: int) -> Controller:
        """The controller of label ``name``: a known controller, or a variant table of the
        file (``[controllers.<label>]`` with ``type = "<controller>"``)."""
        table = self.data.get("controllers", {})
        if name not in table and name not in CONTROLLERS and not is_path_spec(name):
            known = sorted(set(CONTROLLERS) | set(table))
            raise ScenarioError(f"unknown controller {name!r}{did_you_mean(name, known)}; "
                                f"choose one of {known}", source=self.source, key="controller",
                                value=name)
        kind, gains = self.controller_gains(name)
        prefix = f"controllers.{name}" if name in table else "controller"
        self._check_timing_gains(gains, prefix)
        tuning = self.tuning(name)
        if tuning is not None:
            gains = tuning.gains
        try:
            ctrl = make_controller(kind, n, self.control_period, gains, key=prefix)
        except ScenarioError as exc:
            key = exc.key
            if key and not key.startswith(("controllers.", "controller")):
                key = f"{prefix}.{key}"  # a per-joint length error names the bare gain
            raise ScenarioError(exc.reason,
                                source=self.source, key=key, value=exc.value) from None
        # A controller given by path on the command line is labelled by its own name.
        ctrl.label = ctrl.name if is_path_spec(name) and name not in table else name
        return ctrl

    def settles_at(self) -> float:
        """When the reference settles [s]: the end t1 of the move (q_d held at q1 after it);
        the post-move metrics of
        :meth:`~cdm_arm.simulation.closed_loop.SimulationResult.metrics` start after it."""
        return float(self.data["trajectory"]["t1"])

    def steps(self) -> int:
        """Control steps of the run: duration / control_period (an integer, checked)."""
        return int(round(self.duration / self.control_period))

    def simulation_inputs(self, controller: str) -> dict[str, Any]:
        """The keyword arguments of :func:`~cdm_arm.simulation.closed_loop` (and of
        ``simulate_fast``) for ``controller`` on this scenario: ``arm``, ``controller``,
        ``reference``, ``envelope``, ``duration``, ``dt``, ``disturbance``, ``q0``, ``faults``,
        ``plant`` (the integrator of [integrator])."""
        arm = self.build_arm()
        n = arm.n_joints
        return {
            "plant": self.build_plant(arm),
            "arm": arm, "controller": self.build_controller(controller, n),
            "reference": self.build_reference(n), "envelope": self.build_envelope(n),
            "duration": self.duration, "dt": self.control_period,
            "disturbance": self.build_disturbance(n), "q0": self.initial_position(n),
            "faults": self.build_faults(),
        }

    def validate(self, record_every: int | None = None) -> None:
        """Build every piece once (arm, reference, envelope, disturbance, controllers) so that
        a bad scenario fails before any run; check that the run's recording fits in memory
        (:meth:`check_memory`)."""
        arm = self.build_arm()
        n = arm.n_joints
        self.check_memory(n, record_every)
        reference = self.build_reference(n)
        with np.errstate(all="ignore"):  # an overflow is reported below, not warned about
            sampled = reference.sample(np.linspace(0.0, self.duration, 64))
        if not np.all(np.isfinite(sampled)):
            raise ScenarioError("the reference overflows (non-finite q_d, q̇_d or q̈_d): q0, "
                                "q1, v0 or a0 far too large", source=self.source,
                                key="trajectory")
        envelope = self.build_envelope(n)
        self.build_disturbance(n)
        q0 = self.initial_position(n)
        try:
            check_feasible(arm, reference, envelope, reference(0.0).q if q0 is None else q0,
                           self.duration, self.control_period)
        except ScenarioError as exc:
            raise ScenarioError(exc.reason, source=self.source, key=exc.key,
                                value=exc.value) from None
        for name in self.data.get("controllers", {}):
            self.build_controller(name, n)
        self.build_plant(arm)
        if _routed(arm):
            self.build_cable_plant(arm)
        faults = self.build_faults()
        for key in ("noise_std", "torque_limit"):
            value = getattr(faults, key)
            if value is not None and np.ndim(value) == 1:
                self._vec(value, n, f"faults.{key}")

    def run_bytes(self, n: int, record_every: int | None = None) -> tuple[int, int]:
        """Memory [bytes] a recorded run of ``n`` joints needs, as (per-step part, recording):
        the engine's per-sample buffers (time, reference, envelope, sample-fault flags and
        noise: 8 + 8 n float64 per sample, whatever the recording), and the recorded samples
        of :data:`~cdm_arm.simulation.closed_loop.TRAJECTORY_ARRAYS` (``t`` and eleven of width
        n) twice (the engine's buffers and the result's copy)."""
        every = self.record_every if record_every is None else record_every
        steps = self.steps()
        per_step = (steps + 1) * (3 + 8 * n) * 8
        recorded = 2 * (steps // every + 1) * (1 + (len(TRAJECTORY_ARRAYS) - 1) * n) * 8
        return per_step, recorded

    def check_memory(self, n: int, record_every: int | None = None) -> None:
        """Refuse a run that needs more memory than the machine has available (a fraction
        :data:`MEMORY_FRACTION` of ``MemAvailable``), and a ``record_every`` longer than the
        run; the message gives the estimate and the way out."""
        every = self.record_every if record_every is None else record_every
        steps = self.steps()
        if every > max(steps, 1):
            raise ScenarioError(f"record_every = {every} is more than the run's {steps} "
                                "steps", source=self.source, key="record_every", value=every)
        per_step, recorded = self.run_bytes(n, every)
        have = available_memory()
        if have is None or per_step + recorded <= MEMORY_FRACTION * have:
            return
        limit = MEMORY_FRACTION * have
        samples = steps // every + 1
        head = (f"the run of {steps + 1:.4g} samples for {n} joints would need about "
                f"{_bytes(per_step + recorded)} ({_bytes(recorded)} to record {samples:.4g} "
                f"samples of {len(TRAJECTORY_ARRAYS)} arrays), more than the "
                f"{_bytes(have)} of memory available; ")
        if per_step < limit and engine_records_every():
            per_sample = recorded / samples
            fit = max(every + 1, math.ceil(steps / max((limit - per_step) / per_sample - 1,
                                                       1.0)))
            way = (f"record fewer samples (record_every = {fit} or more in the scenario, or "
                   f"--record-every {fit}), or shorten the duration or raise control_period")
        else:
            way = "shorten the duration or raise control_period"
        raise ScenarioError(head + way, source=self.source, key="duration",
                            value=self.duration)


def _parse(data: dict[str, Any], source: Path | None) -> Scenario:
    _check_table(data, _TOP, "", source)
    _check_names(data, source)
    _check_table(data["trajectory"], _TRAJ, "trajectory.", source)
    _units(data["trajectory"], "trajectory.", source)
    if "envelope" in data:
        _check_table(data["envelope"], _ENV, "envelope.", source)
        _units(data["envelope"], "envelope.", source)
        for side in ("low", "high"):
            _kind(data["envelope"][side], _BOUND, f"envelope.{side}.", source)
    if "disturbance" in data:
        _kind(data["disturbance"], _DIST, "disturbance.", source)
    for name, gains in data.get("controllers", {}).items():
        if not isinstance(gains, dict):
            raise ScenarioError("expected a table of gains", source=source,
                                key=f"controllers.{name}", value=gains)
        kind = gains.get("type", name)
        if isinstance(kind, str) and is_path_spec(kind):
            # A controller defined in a file: the path is relative to the scenario file.
            file, _, cls_name = kind.rpartition(":")
            base = source.parent if source is not None else Path.cwd()
            gains["type"] = f"{(base / file).resolve()}:{cls_name}"
            if name in CONTROLLERS:
                raise ScenarioError(
                    f"label {name!r} is the name of another controller but the table runs "
                    f"{kind!r}; give it a label of its own", source=source,
                    key=f"controllers.{name}.type", value=kind)
            continue
        if kind not in CONTROLLERS:
            what = "controller type" if "type" in gains else "controller"
            raise ScenarioError(
                f"unknown {what} {kind!r}; choose from {sorted(CONTROLLERS)} (a variant "
                "table needs type = \"<controller>\")",
                source=source, key=f"controllers.{name}" + (".type" if "type" in gains else ""),
                value=kind,
            )
        if name in CONTROLLERS and kind != name:
            raise ScenarioError(
                f"label {name!r} is the name of another controller but the table runs "
                f"{kind!r}; give the variant a label of its own", source=source,
                key=f"controllers.{name}.type", value=kind)
        _check_gain_types(name, gains, kind, source)
    if "faults" in data:
        _check_table(data["faults"], _FAULTS, "faults.", source)
    if "report" in data:
        _check_table(data["report"], _REPORT, "report.", source)
    if "integrator" in data:
        _check_table(data["integrator"], _INTEGRATOR, "integrator.", source)
    if "tde" in data:
        _check_table(data["tde"], _TDE, "tde.", source)
    if "inertia" in data:
        _check_table(data["inertia"], _INERTIA, "inertia.", source)
    duration = float(data["duration"])
    dt = float(data.get("control_period", 1e-3))
    if not (math.isfinite(duration) and duration > 0):
        raise ScenarioError(f"must be > 0 [s], got {duration}", source=source, key="duration",
                            value=duration)
    if not (math.isfinite(dt) and 0 < dt <= duration):
        raise ScenarioError(f"must satisfy 0 < control_period <= duration ({duration} s), "
                            f"got {dt}", source=source, key="control_period", value=dt)
    steps = duration / dt
    if abs(round(steps) * dt - duration) > 1e-9 * duration:
        raise ScenarioError(
            f"control_period {dt:g} s does not divide duration {duration:g} s (the run would "
            f"end at {math.floor(steps + 1e-9) * dt:g} s or step past the end); choose a "
            "period that divides it", source=source, key="control_period", value=dt)
    every = data.get("record_every", 1)
    if not (isinstance(every, int) and not isinstance(every, bool) and every >= 1):
        raise ScenarioError(f"expected an integer >= 1 (record every N-th sample), got "
                            f"{every!r}", source=source, key="record_every", value=every)
    if "tde" in data:
        _check_tde(data["tde"], duration, dt, source)
    threshold = float(data.get("convergence_threshold", DEFAULT_CONVERGENCE_THRESHOLD))
    if not threshold > 0:
        raise ScenarioError(f"must be > 0 [rad], got {threshold}", source=source,
                            key="convergence_threshold", value=threshold)
    base = source.parent if source is not None else Path.cwd()
    arm = data["arm"]
    if arm.endswith((".urdf", ".xml")) or "/" in arm:
        arm = str((base / arm).resolve())
    transmission = data.get("transmission")
    if transmission is not None:
        transmission = str((base / transmission).resolve())
    return Scenario(
        name=data["name"], arm=arm, duration=duration, control_period=dt,
        convergence_threshold=threshold, data=data, transmission=transmission, source=source,
        description=data.get("description", ""), record_every=every,
    )


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario file (the schema only; :meth:`Scenario.validate` also
    builds the arm and every piece)."""
    path = Path(path)
    return _parse(read_toml(path, "scenario", ScenarioError), path)


def scenario_from_mapping(data: dict[str, Any]) -> Scenario:
    """A scenario from an in-memory mapping (same schema; paths relative to the cwd)."""
    return _parse(data, None)


ENGINES = ("fast", "reference")


def run_scenario(scenario: Scenario | str | Path, controller: str,
                 progress: bool | None = None,
                 engine: str = "fast", record_every: int | None = None
                 ) -> SimulationResult:
    """Run ``controller`` (a label of the scenario, a registered name, or
    ``path/to/file.py:ClassName``) on the scenario (a :class:`Scenario`, or a file path:
    loaded and validated); input errors are raised before the run, as our
    :class:`ScenarioError` naming the argument.

    ``engine``: ``"fast"`` (the default, as the CLI: :func:`cdm_arm.engine.simulate_fast`, the
    equations fused and compiled with numba; a controller without a compiled law runs in the
    reference engine, with a notice) or ``"reference"`` (:func:`cdm_arm.simulation.closed_loop`,
    the plain NumPy loop, the definition; agrees to round-off, ~50x slower).
    ``record_every``: keep every N-th sample (default: the scenario's ``record_every``, 1).
    """
    if isinstance(scenario, str | Path):
        scenario = load_scenario(scenario)
        scenario.validate(record_every)
    if not isinstance(scenario, Scenario):
        raise ScenarioError(f"scenario must be a Scenario (load_scenario) or a scenario file "
                            f"path, got {type(scenario).__name__} {scenario!r}",
                            key="scenario", value=scenario)
    if not isinstance(controller, str):
        raise ScenarioError(f"controller must be a controller name or label (a string), got "
                            f"{type(controller).__name__} {controller!r}", key="controller",
                            value=controller)
    if progress is not None and not isinstance(progress, bool):
        raise ScenarioError(f"progress must be true, false or None, got {progress!r}",
                            key="progress", value=progress)
    if engine not in ENGINES:
        raise ScenarioError(f"unknown engine {engine!r}; choose one of {list(ENGINES)}",
                            key="engine", value=engine)
    every = scenario.record_every if record_every is None else record_every
    if isinstance(every, bool) or not isinstance(every, int) or every < 1:
        raise ScenarioError(f"expected an integer >= 1, got {every!r}", key="record_every",
                            value=every)
    extra: dict[str, Any] = {}
    if every != 1:
        if not engine_records_every():
            raise ScenarioError("recording decimation (record_every > 1) needs an engine "
                                "that supports it; this build records every sample",
                                source=scenario.source, key="record_every", value=every)
        extra["record_every"] = every
    inputs = scenario.simulation_inputs(controller)
    scenario.check_memory(inputs["arm"].n_joints, every)
    scenario.warn_unstable_gains([controller])
    report = scenario.gain_report(controller)
    if _routed(inputs["arm"]):
        inputs["plant"] = scenario.build_cable_plant(inputs["arm"])
        run = _cable_runner(engine)
    elif engine == "fast":
        from ..engine import simulate_fast as run
    else:
        run = simulate
    try:
        return run(
            **inputs, **extra, progress=progress,
            meta={"scenario": scenario.name,
                  "scenario_file": str(scenario.source) if scenario.source else None,
                  "arm_source": scenario.arm, "gains": ctrl_gains(inputs["controller"]),
                  "gains_auto": _tuning_meta(scenario.tuning(controller)),
                  "gains_stability": None if report is None else report.describe(),
                  "arm_inertia": dataclasses.asdict(scenario.inertia_options()),
                  "convergence_threshold": scenario.convergence_threshold,
                  "reference_settles_at": scenario.settles_at(),
                  "envelope": inputs["envelope"].describe(),
                  "disturbance": inputs["disturbance"].describe()},
        )
    except ScenarioError as exc:
        if exc.source is None:
            raise ScenarioError(exc.reason,
                                source=scenario.source, key=exc.key, value=exc.value) from None
        raise


def _routed(arm: Arm) -> bool:
    """Whether the arm's transmission is a cable routing other than one closed cable per
    joint (which is today's transmission and runs today's plant)."""
    return arm.routing is not None and not arm.routing.is_identity_closed


def _cable_runner(engine: str) -> Any:
    """The run of a routed arm: :func:`~cdm_arm.engine.cables.simulate_cables_fast` (engine
    ``"fast"``) or :func:`~cdm_arm.simulation.cable_loop.simulate_cables` (``"reference"``)
    with the inputs they take (faults included: docs/cables.md; ``plant`` the scenario's
    :meth:`~.build.ScenarioBuilders.build_cable_plant`)."""
    from ..engine.cables import simulate_cables_fast
    from ..simulation.cable_loop import simulate_cables

    loop = simulate_cables_fast if engine == "fast" else simulate_cables

    def run(**kw: Any) -> SimulationResult:
        kw.pop("progress", None)
        return loop(**kw)

    return run


def _tuning_meta(tuning: Tuning | None) -> dict[str, Any] | None:
    """metrics.json's ``meta.gains_auto``: which gains were chosen and the windows behind M̄
    (``None``: the file gave every tunable gain)."""
    return None if tuning is None else tuning.describe()


def ctrl_gains(ctrl: Controller) -> dict[str, Any]:
    gains = getattr(ctrl, "gains", None)
    return gains.as_dict() if gains is not None else {}


__all__ += ["scenario_from_mapping", "CdmArmError"]
