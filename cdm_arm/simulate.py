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

from .arm import Arm
from .control.base import Controller, Observation
from .disturbance import Disturbance, NoDisturbance
from .envelope import Envelope
from .errors import EnvelopeViolation, ScenarioError, SimulationDiverged
from .plant import DIVERGENCE_LIMIT, FlexiblePlant
from .reference import Quintic

__all__ = ["simulate", "SimulationResult", "check_feasible", "DEFAULT_CONVERGENCE_THRESHOLD",
           "TRAJECTORY_ARRAYS"]

#: |e| threshold [rad] of the convergence time metric.
DEFAULT_CONVERGENCE_THRESHOLD = 1e-3

#: Arrays of trajectory.npz, time along the first axis.
TRAJECTORY_ARRAYS = ("t", "q", "dq", "q_ref", "dq_ref", "e", "tau_m", "tau_d", "env_low",
                     "env_high", "S", "k1")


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

    # ------------------------------------------------------------------ checks
    @property
    def completed(self) -> bool:
        """The run reached its duration without divergence and kept its envelope."""
        return self.violation is None and self.diverged is None

    @property
    def reached_end(self) -> bool:
        """The run reached its duration (it may have left the envelope on the way)."""
        return self.diverged is None and len(self.t) == int(round(self.duration / self.dt)) + 1

    def inside_envelope(self) -> np.ndarray:
        """Boolean ``(N, n)``: −Ω_L < e < Ω_H at each sample."""
        return (self.e > -self.env_low) & (self.e < self.env_high)

    def envelope_margin(self) -> np.ndarray:
        """min(Ω_H − e, e + Ω_L) [rad] at each sample, ``(N, n)``; negative outside."""
        return np.minimum(self.env_high - self.e, self.e + self.env_low)

    # ------------------------------------------------------------------ metrics
    def convergence_time(self, threshold: float = DEFAULT_CONVERGENCE_THRESHOLD) -> np.ndarray:
        """Per joint, the first time after which |e| stays below ``threshold`` [rad] until the
        end of the run; ``nan`` if it never does (or the run stopped early)."""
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

    def metrics(self, threshold: float = DEFAULT_CONVERGENCE_THRESHOLD) -> dict[str, Any]:
        """The metrics of ``metrics.json`` (per-joint values as lists)."""
        e, tau = self.e, self.tau_m
        span = float(self.t[-1] - self.t[0]) if len(self.t) > 1 else 0.0
        variation = (np.sum(np.abs(np.diff(tau, axis=0)), axis=0) / span
                     if span > 0 else np.zeros(tau.shape[1]))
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
            "envelope_min_margin": [_jsonable(x) for x in margin],
            "envelope_violation": None if self.violation is None else self.violation.as_dict(),
            "diverged": self.diverged,
            "wall_time_s": self.wall_time_s,
            "real_time_factor": simulated / self.wall_time_s if self.wall_time_s > 0 else None,
        }

    # ------------------------------------------------------------------ files
    def arrays(self) -> dict[str, np.ndarray]:
        return {name: getattr(self, name) for name in TRAJECTORY_ARRAYS}

    def save(self, out_dir: str | Path, threshold: float = DEFAULT_CONVERGENCE_THRESHOLD) -> Path:
        """Write ``metrics.json`` and ``trajectory.npz`` (plus ``joint_names``) to ``out_dir``."""
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        np.savez(out / "trajectory.npz", joint_names=np.array(self.joint_names),
                 **self.arrays())
        metrics = self.metrics(threshold)
        metrics["meta"] = self.meta
        metrics["dt"] = self.dt
        metrics["duration"] = self.duration
        (out / "metrics.json").write_text(json.dumps(metrics, indent=2, allow_nan=False) + "\n")
        return out

    @classmethod
    def load(cls, run_dir: str | Path) -> SimulationResult:
        """Read a run folder written by :meth:`save`."""
        run_dir = Path(run_dir)
        metrics = json.loads((run_dir / "metrics.json").read_text())
        with np.load(run_dir / "trajectory.npz") as z:
            arrays = {name: np.array(z[name]) for name in TRAJECTORY_ARRAYS}
            names = tuple(str(s) for s in z["joint_names"])
        v = metrics.get("envelope_violation")
        return cls(
            **arrays, joint_names=names, controller=metrics["controller"],
            duration=metrics["duration"], dt=metrics["dt"],
            violation=None if v is None else EnvelopeViolation(**v),
            diverged=metrics.get("diverged"), wall_time_s=metrics["wall_time_s"],
            meta=metrics.get("meta", {}),
        )


def check_feasible(arm: Arm, reference: Quintic, envelope: Envelope, q0: np.ndarray,
                   duration: float, dt: float) -> None:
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
            key="envelope", value=float(e0[j]),
        )
    times = np.linspace(0.0, duration, max(2, min(2001, round(duration / dt) + 1)))
    for t in times:
        qd = reference(t).q
        env = envelope(t)
        low_edge = np.where(envelope.constrained, qd - env.low, qd)
        high_edge = np.where(envelope.constrained, qd + env.high, qd)
        bad = (low_edge < arm.lower_limits) | (high_edge > arm.upper_limits)
        if np.any(bad):
            j = int(np.flatnonzero(bad)[0])
            raise ScenarioError(
                f"envelope infeasible for the joint limits of '{arm.joint_names[j]}' at "
                f"t = {t:.6g} s: [q_d − Ω_L, q_d + Ω_H] = [{low_edge[j]:.6g}, {high_edge[j]:.6g}]"
                f" rad, limits [{arm.lower_limits[j]:.6g}, {arm.upper_limits[j]:.6g}] rad",
                key="envelope", value=[float(low_edge[j]), float(high_edge[j])],
            )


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
        progress: Show a progress bar (default: when the run lasts over a second).
        meta: Description stored with the result.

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
    if not (isinstance(duration, int | float) and math.isfinite(duration) and duration > 0):
        raise ScenarioError(f"duration must be > 0 [s], got {duration!r}", key="duration",
                            value=duration)
    if not (isinstance(dt, int | float) and math.isfinite(dt) and 0 < dt <= duration):
        raise ScenarioError(
            f"control period must satisfy 0 < dt <= duration ({duration} s), got {dt!r}",
            key="control_period", value=dt,
        )
    if controller.n != arm.n_joints:
        raise ScenarioError(f"controller is for {controller.n} joints, the arm has "
                            f"{arm.n_joints}", key="controller", value=controller.n)
    n = arm.n_joints
    envelope = envelope or Envelope.unconstrained(n)
    disturbance = disturbance or NoDisturbance(n)
    plant = plant or FlexiblePlant(arm)
    q0 = reference(0.0).q.copy() if q0 is None else arm.check_q(q0, "q0")
    check_feasible(arm, reference, envelope, q0, duration, dt)

    K = int(round(duration / dt))
    N = K + 1
    buf = {name: np.zeros((N, n)) for name in TRAJECTORY_ARRAYS if name != "t"}
    t_arr = np.arange(N) * dt
    state = plant.equilibrium_state(q0)
    tau_hold = plant.holding_torque(q0)
    controller.reset(q0, tau_hold)

    bar = None
    show = progress if progress is not None else True
    if show:
        from tqdm import tqdm

        bar = tqdm(total=K, desc=f"{controller.name} on {arm.name}", unit="step", delay=1.0,
                   leave=False, mininterval=0.5)
    violation: EnvelopeViolation | None = None
    diverged: SimulationDiverged | None = None
    last = N - 1
    wall0 = time.perf_counter()
    try:
        for k in range(N):
            t = t_arr[k]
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
                    buf["tau_m"][k] = buf["tau_m"][k - 1] if k > 0 else tau_hold
                    buf["tau_d"][k] = disturbance(t)
                    last = k
                    break
            tau = controller.compute(Observation(t, state.q, state.dq, ref, env))
            bad = ~np.isfinite(tau) | (np.abs(tau) > DIVERGENCE_LIMIT)
            if bad.any():
                j = int(np.flatnonzero(bad)[0])
                raise SimulationDiverged("tau_m", arm.joint_names[j], float(t), float(tau[j]),
                                         step=k)
            tau_d = disturbance(t)
            buf["tau_m"][k], buf["tau_d"][k] = tau, tau_d
            diag = controller.diagnostics()
            if "S" in diag:
                buf["S"][k] = diag["S"]
            if "k1" in diag:
                buf["k1"][k] = diag["k1"]
            if k < K:
                try:
                    state = plant.step(state, tau, dt, tau_d)
                except SimulationDiverged as exc:
                    raise SimulationDiverged(exc.variable, exc.joint, exc.t, exc.value,
                                             step=k + 1) from None
            if bar is not None and k % 200 == 0:
                bar.update(min(200, K - bar.n))
    except SimulationDiverged as exc:
        diverged = exc
        last = max(exc.step - 1 if exc.step is not None else k, 0)
        last = min(last, k)
    finally:
        if bar is not None:
            bar.close()
    wall = time.perf_counter() - wall0
    sl = slice(0, last + 1)
    result = SimulationResult(
        t=t_arr[sl].copy(), **{name: arr[sl].copy() for name, arr in buf.items()},
        joint_names=arm.joint_names, controller=controller.name, duration=float(duration),
        dt=float(dt), violation=violation, diverged=None if diverged is None else str(diverged),
        wall_time_s=wall,
        meta={"arm": arm.source, "n_joints": n, **(meta or {})},
    )
    if diverged is not None:
        diverged.partial_result = result
        raise diverged
    return result
