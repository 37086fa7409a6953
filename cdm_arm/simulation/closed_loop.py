"""The closed loop: plant + controller + reference + envelope + disturbance, sampled at a
fixed control period with zero-order hold on the motor torque; and the result it returns,
which computes its own metrics.

At each sample t_k = k Δt: measure q, q̇; evaluate reference and envelope; if the error has
left the envelope, stop there (the barrier transform is no longer defined, SPEC section 3);
else compute τ_m, hold it and the disturbance τ_d(t_k) over [t_k, t_k+1) and step the plant.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..control.base import Controller, Observation
from ..errors import EnvelopeViolation, ScenarioError, SimulationDiverged
from ..model.arm import Arm
from ..plant.flexible import DIVERGENCE_LIMIT, FlexiblePlant
from ..signals.disturbance import Disturbance, NoDisturbance
from ..signals.envelope import Envelope
from ..signals.trajectory import Quintic

__all__ = [
    "simulate",
    "Faults",
    "SimulationResult",
    "check_feasible",
    "DEFAULT_CONVERGENCE_THRESHOLD",
    "TRAJECTORY_ARRAYS",
    "CONVERGENCE_LEVELS",
    "POST_MOVE_MARGIN",
]

#: |e| threshold [rad] of the convergence time metric (a scenario's `convergence_threshold`).
DEFAULT_CONVERGENCE_THRESHOLD = 1e-4

#: Arrays of trajectory.npz, time along the first axis.
TRAJECTORY_ARRAYS = (
    "t",
    "q",
    "dq",
    "q_ref",
    "dq_ref",
    "e",
    "tau_m",
    "tau_d",
    "env_low",
    "env_high",
    "S",
    "k1",
)


#: Convergence times are also reported at these multiples of the run's threshold (the arm
#: starts on the reference, so one threshold only compares the peak error of the move with
#: it: at 1e-4 rad one law may look sooner, at 2e-5 rad another; issue 20).
CONVERGENCE_LEVELS = (10.0, 1.0, 0.2, 0.1)
#: Post-move metrics start this long after the reference settles (the end t1 of the move,
#: ``meta["reference_settles_at"]``) [s]: the same second as the compare report's hold phase.
POST_MOVE_MARGIN = 1.0


def _jsonable(x: float) -> float | None:
    return None if not math.isfinite(x) else float(x)


@dataclass
class SimulationResult:
    """Arrays of one run (time along the first axis) and the metrics computed from them.

    Attributes:
        t: Sample times [s], shape ``(N,)``.
        q, dq: Link positions [rad] and velocities [rad/s], ``(N, n)``.
        q_ref, dq_ref: Reference [rad], [rad/s], ``(N, n)``.
        e: Tracking error q − q_ref [rad], ``(N, n)``.
        tau_m: Motor torque applied from each sample on [N·m], ``(N, n)``. At a violating
            last sample (no law evaluated there) it is the held previous command.
        tau_d: Disturbance torque [N·m], ``(N, n)``.
        env_low, env_high: Ω_L, Ω_H [rad], ``(N, n)`` (``inf``: unconstrained).
        S, k1: Controller diagnostics: sliding variable and adaptive gain, ``(N, n)``
            (zeros where a controller has none).
        joint_names: Joint names, in the order of the columns.
        controller: Controller name.
        duration: Requested simulated duration [s].
        dt: Control period [s].
        violation: The first envelope violation, or ``None``.
        diverged: Message of the divergence that stopped the run, or ``None``.
        wall_time_s: Wall-clock time of the loop [s].
        meta: Free-form description (arm source, scenario...).
    """

    t: np.ndarray
    q: np.ndarray
    dq: np.ndarray
    q_ref: np.ndarray
    dq_ref: np.ndarray
    e: np.ndarray
    tau_m: np.ndarray
    tau_d: np.ndarray
    env_low: np.ndarray
    env_high: np.ndarray
    S: np.ndarray
    k1: np.ndarray
    joint_names: tuple[str, ...]
    controller: str
    duration: float
    dt: float
    violation: EnvelopeViolation | None = None
    diverged: str | None = None
    wall_time_s: float = 0.0
    meta: dict[str, Any] = field(default_factory=dict)
    record_every: int = 1

    # ------------------------------------------------------------------ checks
    @property
    def completed(self) -> bool:
        """The run reached its duration without divergence and kept its envelope."""
        return self.violation is None and self.diverged is None

    @property
    def reached_end(self) -> bool:
        """The run reached its duration (it may have left the envelope on the way)."""
        steps = int(round(self.duration / self.dt))
        return self.diverged is None and len(self.t) == steps // self.record_every + 1

    def inside_envelope(self) -> np.ndarray:
        """Boolean ``(N, n)``: −Ω_L < e < Ω_H at each sample."""
        return (self.e > -self.env_low) & (self.e < self.env_high)

    def envelope_margin(self) -> np.ndarray:
        """min(Ω_H − e, e + Ω_L) [rad] at each sample, ``(N, n)``; negative outside."""
        return np.minimum(self.env_high - self.e, self.e + self.env_low)

    # ------------------------------------------------------------------ metrics
    def _own_threshold(self, threshold: float | None) -> float:
        """``threshold``, else the run's own (``meta["convergence_threshold"]``, set by
        :func:`~cdm_arm.experiment.scenario.run_scenario` from the scenario), else the default."""
        if threshold is not None:
            return float(threshold)
        return float(self.meta.get("convergence_threshold", DEFAULT_CONVERGENCE_THRESHOLD))

    def convergence_time(self, threshold: float | None = None) -> np.ndarray:
        """Per joint, the first time after which |e| stays below ``threshold`` [rad] until the
        end of the run; ``nan`` if it never does (or the run stopped early). Default: the
        run's own threshold (its scenario's, ``meta["convergence_threshold"]``), else
        :data:`DEFAULT_CONVERGENCE_THRESHOLD`."""
        threshold = self._own_threshold(threshold)
        out = np.full(self.e.shape[1], np.nan)
        if not self.reached_end:
            return out
        above = np.abs(self.e) >= threshold
        for j in range(self.e.shape[1]):
            idx = np.flatnonzero(above[:, j])
            if idx.size == 0:
                out[j] = self.t[0]
            elif idx[-1] < len(self.t) - 1:
                out[j] = self.t[idx[-1] + 1]
        return out

    def post_move(self) -> np.ndarray | None:
        """Boolean ``(N,)``: the samples after the reference settled plus
        :data:`POST_MOVE_MARGIN` (``meta["reference_settles_at"]``, the end of the move, set
        by :func:`~cdm_arm.scenario.run_scenario`); ``None`` when the run does not say when
        its reference settles, or stopped before."""
        settles = self.meta.get("reference_settles_at")
        if settles is None:
            return None
        mask = self.t > float(settles) + POST_MOVE_MARGIN
        return mask if mask.any() else None

    def metrics(self, threshold: float | None = None) -> dict[str, Any]:
        """The metrics of ``metrics.json`` (per-joint values as lists); ``threshold`` as for
        :meth:`convergence_time` (default: the run's own).

        Beside the whole-run numbers: ``post_move_rms_error`` and ``post_move_max_abs_error``
        [rad], over the samples of :meth:`post_move` (from ``post_move_from`` [s]; ``None``
        if unknown or not reached), and ``convergence_times`` [s], one list per threshold of
        ``convergence_thresholds`` [rad] (:data:`CONVERGENCE_LEVELS` times the run's
        threshold). ``torque_variation`` is the total variation of τ_m per second
        [N·m/s], Σ|τ_{k+1} − τ_k| / (t_end − t_0), per joint."""
        threshold = self._own_threshold(threshold)
        post = self.post_move()
        levels = [threshold * f for f in CONVERGENCE_LEVELS]
        e, tau = self.e, self.tau_m
        span = float(self.t[-1] - self.t[0]) if len(self.t) > 1 else 0.0
        variation = (
            np.sum(np.abs(np.diff(tau, axis=0)), axis=0) / span
            if span > 0
            else np.zeros(tau.shape[1])
        )
        margin = self.envelope_margin().min(axis=0)
        simulated = float(self.t[-1]) if len(self.t) else 0.0
        return {
            "controller": self.controller,
            "joint_names": list(self.joint_names),
            "completed": self.completed,
            "reached_end": self.reached_end,
            "simulated_time_s": simulated,
            "samples": int(len(self.t)),
            "convergence_threshold": threshold,
            "rms_error": np.sqrt(np.mean(e**2, axis=0)).tolist(),
            "max_abs_error": np.abs(e).max(axis=0).tolist(),
            "final_abs_error": np.abs(e[-1]).tolist(),
            "convergence_time": [_jsonable(x) for x in self.convergence_time(threshold)],
            "rms_torque": np.sqrt(np.mean(tau**2, axis=0)).tolist(),
            "peak_torque": np.abs(tau).max(axis=0).tolist(),
            "torque_variation": variation.tolist(),
            "post_move_from": (None if post is None else
                               float(self.meta["reference_settles_at"]) + POST_MOVE_MARGIN),
            "post_move_rms_error": (None if post is None else
                                    np.sqrt(np.mean(e[post] ** 2, axis=0)).tolist()),
            "post_move_max_abs_error": (None if post is None else
                                        np.abs(e[post]).max(axis=0).tolist()),
            "convergence_thresholds": levels,
            "convergence_times": [[_jsonable(x) for x in self.convergence_time(level)]
                                  for level in levels],
            "envelope_min_margin": [_jsonable(x) for x in margin],
            "envelope_violation": None if self.violation is None else self.violation.as_dict(),
            "diverged": self.diverged,
            "wall_time_s": self.wall_time_s,
            "real_time_factor": simulated / self.wall_time_s if self.wall_time_s > 0 else None,
        }

    # ------------------------------------------------------------------ files
    def arrays(self) -> dict[str, np.ndarray]:
        return {name: getattr(self, name) for name in TRAJECTORY_ARRAYS}

    def save(self, out_dir: str | Path, threshold: float | None = None) -> Path:
        """Write ``metrics.json`` and ``trajectory.npz`` (plus ``joint_names``) to ``out_dir``.

        Each file is written to a temporary file and renamed into place (a reader never sees
        half a file; a symlink under either name is replaced, not followed). Unbounded values
        (an ``inf`` torque limit, envelope or threshold) are written as the strings ``"inf"``
        / ``"-inf"`` (``"nan"`` for NaN), which :meth:`load` reads back as floats; per-joint
        metrics that have no finite value (a convergence time never reached, the margin of
        an unconstrained joint) are ``null``."""
        from ..outdir import atomic_open, atomic_write, dumps

        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        metrics = self.metrics(threshold)
        metrics["meta"] = self.meta
        metrics["dt"] = self.dt
        metrics["duration"] = self.duration
        metrics["record_every"] = self.record_every
        text = dumps(metrics) + "\n"  # before any file: an unencodable value writes nothing
        with atomic_open(out / "trajectory.npz") as fh:
            np.savez(fh, joint_names=np.array(self.joint_names), **self.arrays())
        atomic_write(out / "metrics.json", text)
        return out

    @classmethod
    def load(cls, run_dir: str | Path) -> SimulationResult:
        """Read a run folder written by :meth:`save`."""
        from ..outdir import json_restore

        run_dir = Path(run_dir)
        metrics = json.loads((run_dir / "metrics.json").read_text(encoding="utf-8"))
        with np.load(run_dir / "trajectory.npz", allow_pickle=False) as z:
            arrays = {name: np.array(z[name]) for name in TRAJECTORY_ARRAYS}
            names = tuple(str(s) for s in z["joint_names"])
        v = metrics.get("envelope_violation")
        return cls(
            **arrays,
            joint_names=names,
            controller=metrics["controller"],
            duration=float(json_restore(metrics["duration"])),
            dt=float(json_restore(metrics["dt"])),
            violation=None if v is None else EnvelopeViolation(**v),
            diverged=metrics.get("diverged"),
            wall_time_s=metrics["wall_time_s"],
            meta=json_restore(metrics.get("meta", {}), _TEXT_KEYS),
            record_every=int(metrics.get("record_every", 1)),
        )


#: Keys of ``meta`` whose values are text (never read back as inf / nan).
_TEXT_KEYS = ("scenario", "scenario_file", "arm", "arm_source", "controller", "description",
              "kind", "tag", "name", "units")


def check_run_inputs(arm: Arm, controller: Controller, duration: object, dt: object,
                     record_every: object = 1) -> None:
    """Duration > 0, 0 < dt <= duration, a controller for the arm's joint count, and a
    recording stride that is an integer >= 1."""
    if isinstance(record_every, bool) or not isinstance(record_every, int | np.integer) \
            or record_every < 1:
        raise ScenarioError(f"expected an integer >= 1, got {record_every!r}",
                            key="record_every", value=record_every)
    if not (isinstance(duration, int | float) and math.isfinite(duration) and duration > 0):
        raise ScenarioError(
            f"duration must be > 0 [s], got {duration!r}", key="duration", value=duration
        )
    if not (isinstance(dt, int | float) and math.isfinite(dt) and 0 < dt <= duration):
        raise ScenarioError(
            f"control period must satisfy 0 < dt <= duration ({duration} s), got {dt!r}",
            key="control_period",
            value=dt,
        )
    if controller.n != arm.n_joints:
        raise ScenarioError(
            f"controller is for {controller.n} joints, the arm has {arm.n_joints}",
            key="controller",
            value=controller.n,
        )


def check_feasible(
    arm: Arm, reference: Quintic, envelope: Envelope, q0: np.ndarray, duration: float, dt: float
) -> None:
    """Input checks before any simulation (SPEC section 2): the initial error strictly inside
    the envelope; q_d − Ω_L and q_d + Ω_H within the joint limits at every sample."""
    env0 = envelope(0.0)
    e0 = q0 - reference(0.0).q
    inside = Envelope.inside(e0, env0)
    if not np.all(inside):
        j = int(np.flatnonzero(~inside)[0])
        raise ScenarioError(
            f"initial error of joint '{arm.joint_names[j]}' is outside the envelope: "
            f"e(0) = {e0[j]:.6g} rad, envelope ({-env0.low[j]:.6g}, {env0.high[j]:.6g})",
            key="envelope",
            value=float(e0[j]),
        )
    times = np.linspace(0.0, duration, max(2, min(2001, round(duration / dt) + 1)))
    qd = reference.sample(times)[:, 0] if isinstance(reference, Quintic) else np.array(
        [reference(float(t)).q for t in times])
    env = envelope.sample(times)
    with np.errstate(invalid="ignore"):  # inf bounds of unconstrained joints
        low_edge = np.where(envelope.constrained, qd - env[:, 0], qd)
        high_edge = np.where(envelope.constrained, qd + env[:, 1], qd)
    bad = (low_edge < arm.lower_limits) | (high_edge > arm.upper_limits)
    if np.any(bad):
        k, j = (int(i) for i in np.argwhere(bad)[0])
        raise ScenarioError(
            f"envelope infeasible for the joint limits of '{arm.joint_names[j]}' at "
            f"t = {times[k]:.6g} s: [q_d − Ω_L, q_d + Ω_H] = [{low_edge[k, j]:.6g}, "
            f"{high_edge[k, j]:.6g}] rad, limits [{arm.lower_limits[j]:.6g}, "
            f"{arm.upper_limits[j]:.6g}] rad",
            key="envelope",
            value=[float(low_edge[k, j]), float(high_edge[k, j])],
        )


@dataclass(frozen=True)
class Faults:
    """Measurement noise and faults injected into a run (all optional, all seeded).

    Attributes:
        noise_std: Standard deviation of Gaussian encoder noise on the measured q [rad],
            scalar or per joint (the controller sees q + noise; q̇ is measured clean). The
            recorded q and e are the true ones.
        seed: Seed of the noise generator (``numpy.random.default_rng``).
        torque_limit: Saturation of the applied motor torque [N·m] per joint (``None``: none).
            The controller's command is clipped before it reaches the plant; ``tau_m`` records
            the applied torque.
        payload_change: ``(t, mass)``: from time t [s] on, a point payload of ``mass`` [kg] at
            the end effector.
        stiffness_drop: ``(t, factor)``: from time t [s] on, every cable stiffness is
            multiplied by ``factor`` (e.g. 0.5).
        dropped_samples: Sample indices at which the command is lost: the drive holds the
            previous torque (the controller still runs and its state advances).
        delayed_samples: Sample indices at which the measurement arrives one period late: the
            controller sees the previous sample's q, q̇.
    """

    noise_std: Any = 0.0
    seed: int | None = None
    torque_limit: Any = None
    payload_change: tuple[float, float] | None = None
    stiffness_drop: tuple[float, float] | None = None
    dropped_samples: tuple[int, ...] = ()
    delayed_samples: tuple[int, ...] = ()

    def __post_init__(self) -> None:
        std = np.asarray(self.noise_std, dtype=float)
        if not np.all(np.isfinite(std)) or np.any(std < 0):
            raise ScenarioError(
                f"must be finite and >= 0 [rad], got {self.noise_std!r}",
                key="faults.noise_std",
                value=self.noise_std,
            )
        if self.torque_limit is not None:
            lim = np.asarray(self.torque_limit, dtype=float)
            if np.any(np.isnan(lim)) or np.any(lim <= 0):
                raise ScenarioError(
                    f"must be > 0 [N·m], got {self.torque_limit!r}",
                    key="faults.torque_limit",
                    value=self.torque_limit,
                )
        for name in ("payload_change", "stiffness_drop"):
            v = getattr(self, name)
            if v is None:
                continue
            if len(v) != 2 or not all(math.isfinite(float(x)) for x in v) or v[0] < 0:
                raise ScenarioError(
                    f"expected (time >= 0 [s], value), got {v!r}", key=f"faults.{name}", value=v
                )
        if self.payload_change is not None and self.payload_change[1] < 0:
            raise ScenarioError(
                "payload mass must be >= 0 [kg]",
                key="faults.payload_change",
                value=self.payload_change,
            )
        if self.stiffness_drop is not None and self.stiffness_drop[1] <= 0:
            raise ScenarioError(
                "stiffness factor must be > 0",
                key="faults.stiffness_drop",
                value=self.stiffness_drop,
            )
        for name in ("dropped_samples", "delayed_samples"):
            v = getattr(self, name)
            if any(isinstance(k, bool) or not isinstance(k, int | np.integer) or k < 0 for k in v):
                raise ScenarioError(
                    f"expected sample indices (integers >= 0), got {v!r}",
                    key=f"faults.{name}",
                    value=v,
                )

    def arm_schedule(self, arm: Arm) -> list[tuple[float, Arm]]:
        """The arms the plant switches to, in time order: ``[(t [s], arm from t on), ...]``
        (payload change and stiffness drop compose when both happen)."""
        events = []
        if self.payload_change is not None:
            events.append((float(self.payload_change[0]), "payload"))
        if self.stiffness_drop is not None:
            events.append((float(self.stiffness_drop[0]), "stiffness"))
        schedule, current = [], arm
        for t_event, kind in sorted(events):
            if kind == "payload":
                current = current.with_payload(self.payload_change[1])  # type: ignore[index]
            else:
                tr = current.transmission
                factor = self.stiffness_drop[1]  # type: ignore[index]
                current = current.with_transmission(
                    tr.replace(cable_stiffness=tr.cable_stiffness * factor))
            schedule.append((t_event, current))
        return schedule

    @property
    def active(self) -> bool:
        return bool(
            np.any(np.asarray(self.noise_std) > 0)
            or self.torque_limit is not None
            or self.payload_change
            or self.stiffness_drop
            or self.dropped_samples
            or self.delayed_samples
        )

    def describe(self) -> dict[str, Any]:
        return {
            "noise_std": np.asarray(self.noise_std).tolist(),
            "seed": self.seed,
            "torque_limit": None
            if self.torque_limit is None
            else np.asarray(self.torque_limit).tolist(),
            "payload_change": self.payload_change,
            "stiffness_drop": self.stiffness_drop,
            "dropped_samples": list(self.dropped_samples),
            "delayed_samples": list(self.delayed_samples),
        }


def simulate(
    arm: Arm,
    controller: Controller,
    reference: Quintic,
    envelope: Envelope | None = None,
    duration: float = 10.0,
    dt: float = 1e-3,
    disturbance: Disturbance | Callable[[float], np.ndarray] | None = None,
    q0: np.ndarray | None = None,
    plant: FlexiblePlant | None = None,
    progress: bool | None = None,
    meta: dict[str, Any] | None = None,
    faults: Faults | None = None,
    record_every: int = 1,
) -> SimulationResult:
    """Run the closed loop for ``duration`` [s] at control period ``dt`` [s].

    Args:
        arm: The arm (with its transmission).
        controller: The feedback law; it is :meth:`~Controller.reset` here.
        reference: Joint reference q_d(t).
        envelope: Error envelope (default: unconstrained).
        duration: Simulated time [s] > 0.
        dt: Control period [s], 0 < dt <= duration (default 1 ms).
        disturbance: τ_d(t) [N·m] (default none).
        q0: Initial position [rad] (default q_d(0)); the arm starts at rest, held
            (SPEC section 1, Start).
        plant: The plant to use (default ``FlexiblePlant(arm)``).
        progress: Show a progress bar (default: yes, once the run has lasted a second).
        meta: Description stored with the result.
        faults: Measurement noise and faults (:class:`Faults`, default none).
        record_every: Keep every N-th sample in the result (samples 0, N, 2N, ...); its
            metrics are those of the kept samples. (This engine decimates at the end; the
            fused engine records only the kept rows.)

    Raises:
        ScenarioError: bad duration or period, initial error outside the envelope, or an
            envelope the joint limits make infeasible, before anything runs.
        SimulationDiverged: the state or torque became non-finite or > 1e10; the partial
            result is attached as ``partial_result``.

    Returns:
        The :class:`SimulationResult`. ``result.violation`` is the first sample where the
        error left the envelope; a controller that uses the envelope (its barrier is undefined
        outside) stops there, the others run on and the envelope is only measured.
    """
    check_run_inputs(arm, controller, duration, dt, record_every)
    n = arm.n_joints
    envelope = envelope or Envelope.unconstrained(n)
    disturbance = disturbance or NoDisturbance(n)
    plant = plant or FlexiblePlant(arm)
    faults = faults or Faults()
    q0 = reference(0.0).q.copy() if q0 is None else arm.check_q(q0, "q0")
    check_feasible(arm, reference, envelope, q0, duration, dt)

    K = int(round(duration / dt))
    N = K + 1
    buf = {name: np.zeros((N, n)) for name in TRAJECTORY_ARRAYS if name != "t"}
    t_arr = np.arange(N) * dt
    state = plant.equilibrium_state(q0)
    tau_hold = plant.holding_torque(q0)
    controller.reset(q0, tau_hold)

    # Faults: the plant may switch at given times; noise and sample faults are precomputed.
    switches = [(t_event, FlexiblePlant(a, plant.tableau.name, plant.substeps, plant.control,
                                        jacobian_reuse=plant.jacobian_reuse))
                for t_event, a in faults.arm_schedule(arm)]
    noise_std = np.broadcast_to(np.asarray(faults.noise_std, dtype=float), (n,))
    noise = (
        np.random.default_rng(faults.seed).normal(size=(N, n)) * noise_std
        if np.any(noise_std > 0)
        else None
    )
    limit = (
        None
        if faults.torque_limit is None
        else np.broadcast_to(np.asarray(faults.torque_limit, dtype=float), (n,))
    )
    dropped, delayed = set(faults.dropped_samples), set(faults.delayed_samples)

    bar = None
    if progress is None or progress:
        from tqdm import tqdm

        bar = tqdm(
            total=K,
            desc=f"{controller.label} on {arm.name}",
            unit="step",
            delay=1.0,
            leave=False,
            mininterval=0.5,
        )
    violation: EnvelopeViolation | None = None
    diverged: SimulationDiverged | None = None
    interrupted: KeyboardInterrupt | None = None
    last = N - 1
    substeps = [0, 0, 0]  # sub-steps: accepted, most in one period, rejected
    k = 0
    applied = tau_hold
    measured_prev = (state.q.copy(), state.dq.copy())
    wall0 = time.perf_counter()
    try:
        for k in range(N):
            t = t_arr[k]
            while switches and t >= switches[0][0] - 1e-12 * dt:
                plant = switches.pop(0)[1]
            ref = reference(t)
            env = envelope(t)
            e = state.q - ref.q
            buf["q"][k], buf["dq"][k] = state.q, state.dq
            buf["q_ref"][k], buf["dq_ref"][k], buf["e"][k] = ref.q, ref.dq, e
            buf["env_low"][k], buf["env_high"][k] = env.low, env.high
            inside = (e > -env.low) & (e < env.high)
            if violation is None and not inside.all():
                j = int(np.flatnonzero(~inside)[0])
                bound = float(env.high[j]) if e[j] >= env.high[j] else -float(env.low[j])
                violation = EnvelopeViolation(arm.joint_names[j], float(t), float(e[j]), bound)
                if controller.uses_envelope:
                    # The barrier is undefined outside the envelope: stop at this sample.
                    buf["tau_m"][k] = applied
                    buf["tau_d"][k] = disturbance(t)
                    last = k
                    break
            q_meas = state.q if noise is None else state.q + noise[k]
            measured = (q_meas, state.dq)
            if k in delayed:
                measured, measured_prev = measured_prev, measured
            else:
                measured_prev = measured
            tau = controller.compute(Observation(t, measured[0], measured[1], ref, env))
            bad = ~np.isfinite(tau) | (np.abs(tau) > DIVERGENCE_LIMIT)
            if bad.any():
                j = int(np.flatnonzero(bad)[0])
                raise SimulationDiverged(
                    "tau_m", arm.joint_names[j], float(t), float(tau[j]), step=k
                )
            if k not in dropped:
                applied = tau if limit is None else np.clip(tau, -limit, limit)
            controller.applied(applied)  # what the plant received (saturated, or held)
            tau_d = disturbance(t)
            buf["tau_m"][k], buf["tau_d"][k] = applied, tau_d
            diag = controller.diagnostics()
            if "S" in diag:
                buf["S"][k] = diag["S"]
            if "k1" in diag:
                buf["k1"][k] = diag["k1"]
            if k < K:
                try:
                    if hasattr(plant, "step_info"):
                        state, sinfo = plant.step_info(state, applied, dt, tau_d)
                        substeps[0] += sinfo.substeps
                        substeps[1] = max(substeps[1], sinfo.substeps)
                        substeps[2] += sinfo.rejected
                    else:  # a plant without sub-step counts (plant_reference.ReferencePlant)
                        state = plant.step(state, applied, dt, tau_d)
                except SimulationDiverged as exc:
                    raise SimulationDiverged(
                        exc.variable, exc.joint, exc.t, exc.value, step=k + 1
                    ) from None
            if bar is not None and k % 200 == 0:
                bar.update(min(200, K - bar.n))
    except SimulationDiverged as exc:
        diverged = exc
        last = max(exc.step - 1 if exc.step is not None else k - 1, 0)
    except KeyboardInterrupt as exc:
        # Ctrl-C / SIGTERM: samples 0 .. k-1 are complete; they go with the interruption.
        interrupted = exc
        last = k - 1
    finally:
        if bar is not None:
            bar.close()
    wall = time.perf_counter() - wall0
    sl = slice(0, last + 1, int(record_every))
    info = {"arm": arm.source, "n_joints": n, **(meta or {})}
    if hasattr(plant, "describe"):
        info["integrator"] = {**plant.describe(), "substeps_total": substeps[0],
                              "substeps_max_per_period": substeps[1], "rejected": substeps[2]}
    if faults.active:
        info["faults"] = faults.describe()
    result = SimulationResult(
        t=t_arr[sl].copy(),
        **{name: arr[sl].copy() for name, arr in buf.items()},
        joint_names=arm.joint_names,
        controller=controller.label,
        duration=float(duration),
        dt=float(dt),
        violation=violation,
        diverged=None if diverged is None else str(diverged),
        wall_time_s=wall,
        meta=info,
        record_every=int(record_every),
    )
    if interrupted is not None:
        result.meta["interrupted"] = True
        interrupted.partial_result = result  # type: ignore[attr-defined]
        raise interrupted
    if diverged is not None:
        diverged.partial_result = result
        raise diverged
    return result
