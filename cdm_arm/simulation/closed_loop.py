"""The closed loop: plant + controller + reference + envelope + disturbance, sampled at a
fixed control period with zero-order hold on the motor torque (:func:`simulate`), its input
checks and :class:`Faults`; the result it returns is :mod:`.result`.

At each sample t_k = k Δt: measure q, q̇; evaluate reference and envelope; if the error has
left the envelope, stop there (the barrier transform is no longer defined, SPEC section 3);
else compute τ_m, hold it and the disturbance τ_d(t_k) over [t_k, t_k+1) and step the plant.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..control.base import Controller, Observation
from ..errors import EnvelopeViolation, ScenarioError, SimulationDiverged, is_numeric
from ..model.arm import Arm
from ..plant.flexible import DIVERGENCE_LIMIT, FlexiblePlant
from ..signals.disturbance import Disturbance, NoDisturbance
from ..signals.envelope import Envelope
from ..signals.trajectory import Quintic
from .result import TRAJECTORY_ARRAYS, SimulationResult

__all__ = [
    "simulate",
    "Faults",
    "check_feasible",
]


def check_run_inputs(arm: Arm, controller: Controller, duration: object, dt: object,
                     record_every: object = 1, routed: bool = False) -> None:
    """Duration > 0, 0 < dt <= duration, a controller for the arm's joint count, a
    recording stride that is an integer >= 1, and (unless ``routed``: the cable loop's call)
    no routed transmission other than one closed cable per joint, which this loop and the
    fused engine do not model (they would run its per-joint equivalent)."""
    routing = getattr(arm, "routing", None)
    if not routed and routing is not None and not routing.is_identity_closed:
        raise ScenarioError(
            f"the arm's transmission is a cable routing ({routing.n_cables} cables, "
            f"{int(routing.open.sum())} open) from {routing.source}: run it with "
            "cdm_arm.simulation.cable_loop.simulate_cables (the per-joint loop and the fused "
            "engine model one closed cable per joint only)", key="arm", value=routing.source)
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


def check_faults(arm: Arm, faults: object) -> None:
    """``faults`` a :class:`Faults` whose per-joint values (noise, torque limit) have one
    number or one per joint of ``arm``."""
    if not isinstance(faults, Faults):
        raise ScenarioError(f"faults must be a Faults, got {type(faults).__name__}",
                            key="faults", value=faults)
    for name in ("noise_std", "torque_limit"):
        v = getattr(faults, name)
        if v is not None and np.ndim(v) == 1 and np.size(v) != arm.n_joints:
            raise ScenarioError(f"has {np.size(v)} values, the arm has {arm.n_joints} joints",
                                key=f"faults.{name}", value=v)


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
    if isinstance(reference, Quintic) and reference.t0 < duration:
        # The move itself densely, and the quintic's extrema exactly (roots of q̇_d): a fast
        # move cannot pass its joint limits between two samples.
        move_end = min(reference.t1, duration)
        times = np.union1d(times, np.concatenate([
            np.linspace(max(reference.t0, 0.0), move_end, 2001),
            reference.extremum_times(move_end)]))
        times = times[(times >= 0.0) & (times <= duration)]
    qd = reference.sample(times)[:, 0] if isinstance(reference, Quintic) else np.array(
        [reference(float(t)).q for t in times])
    env = envelope.sample(times)
    with np.errstate(invalid="ignore"):  # inf bounds of unconstrained joints
        low_edge = np.where(envelope.constrained, qd - env[:, 0], qd)
        high_edge = np.where(envelope.constrained, qd + env[:, 1], qd)
    bad = (low_edge < arm.lower_limits) | (high_edge > arm.upper_limits)
    if np.any(bad):
        k, j = (int(i) for i in np.argwhere(bad)[0])
        if not envelope.constrained[j]:
            raise ScenarioError(
                f"the reference leaves the joint limits of '{arm.joint_names[j]}' at "
                f"t = {times[k]:.6g} s: q_d = {qd[k, j]:.6g}, limits "
                f"[{arm.lower_limits[j]:.6g}, {arm.upper_limits[j]:.6g}] (checked at the "
                "quintic's extrema)", key="trajectory", value=float(qd[k, j]))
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
        for name in ("noise_std", "torque_limit"):
            v = getattr(self, name)
            if not (v is None and name == "torque_limit") and (not is_numeric(v)
                                                                or np.ndim(v) > 1):
                raise ScenarioError(f"expected a number or one per joint, got {v!r}",
                                    key=f"faults.{name}", value=v)
        if self.seed is not None and (isinstance(self.seed, bool) or not isinstance(
                self.seed, int | np.integer) or self.seed < 0):
            raise ScenarioError(f"seed must be an integer >= 0 (or None: fresh noise), got "
                                f"{self.seed!r}", key="faults.seed", value=self.seed)
        for name in ("payload_change", "stiffness_drop"):
            v = getattr(self, name)
            if v is not None and (not isinstance(v, list | tuple) or not is_numeric(v)):
                raise ScenarioError(f"expected (time >= 0 [s], value), got {v!r}",
                                    key=f"faults.{name}", value=v)
        for name in ("dropped_samples", "delayed_samples"):
            if not isinstance(getattr(self, name), list | tuple | range):
                raise ScenarioError(f"expected a list of sample indices, got "
                                    f"{getattr(self, name)!r}", key=f"faults.{name}",
                                    value=getattr(self, name))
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

    def events(self) -> list[tuple[float, str, float]]:
        """The plant's switches in time order: ``[(t [s], "payload" | "stiffness", payload
        [kg] | stiffness factor), ...]``."""
        events = []
        if self.payload_change is not None:
            events.append((float(self.payload_change[0]), "payload", self.payload_change[1]))
        if self.stiffness_drop is not None:
            events.append((float(self.stiffness_drop[0]), "stiffness", self.stiffness_drop[1]))
        return sorted(events, key=lambda e: (e[0], e[1]))

    def arm_schedule(self, arm: Arm) -> list[tuple[float, Arm]]:
        """The arms the plant switches to, in time order: ``[(t [s], arm from t on), ...]``
        (payload change and stiffness drop compose when both happen)."""
        schedule, current = [], arm
        for t_event, kind, value in self.events():
            if kind == "payload":
                current = current.with_payload(value)
            else:
                tr = current.transmission
                current = current.with_transmission(
                    tr.replace(cable_stiffness=tr.cable_stiffness * value))
            schedule.append((t_event, current))
        return schedule

    def sampled(self, n: int, N: int) -> tuple[np.ndarray | None, np.ndarray | None,
                                                set[int], set[int]]:
        """What the loops apply per sample, for ``n`` joints and ``N`` samples: (encoder
        noise (N, n), seeded, or None; torque limit (n,) or None; dropped, delayed samples)."""
        std = np.broadcast_to(np.asarray(self.noise_std, dtype=float), (n,))
        noise = (np.random.default_rng(self.seed).normal(size=(N, n)) * std
                 if np.any(std > 0) else None)
        limit = (None if self.torque_limit is None
                 else np.broadcast_to(np.asarray(self.torque_limit, dtype=float), (n,)))
        return noise, limit, set(self.dropped_samples), set(self.delayed_samples)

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
    if faults is not None:
        check_faults(arm, faults)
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
    switches = [(t_event, FlexiblePlant(a, plant.method, plant.substeps, plant.control,
                                        jacobian_reuse=plant.jacobian_reuse))
                for t_event, a in faults.arm_schedule(arm)]
    noise, limit, dropped, delayed = faults.sampled(n, N)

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
