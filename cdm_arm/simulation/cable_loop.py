"""The closed loop on a routed cable transmission (issue 26): any law computes joint torques
τ, the tension distribution (:class:`~cdm_arm.control.distribution.TensionDistribution`) turns
them into cable tensions and motor torques u = Bᵀ t, held over the period, and
:class:`~cdm_arm.plant.cables.CablePlant` integrates the slack-capable plant.

At each sample t_k = k Δt: measure q, q̇; evaluate reference and envelope; stop at an
envelope violation for a law that uses the envelope (as :func:`~.closed_loop.simulate`);
compute τ, distribute it, feed the torque the tensions make (Rᵀ t, which differs from τ only
when the distribution saturated) back to the law as the applied torque (its TDE memory),
record the cable tensions, slack flags and saturation, and step the plant.

The start (SPEC section 1's, through the cables): the arm at rest at q0, the cables carrying
the distribution of g(q0) (gravity balanced, the pretension in the null space), the motors
holding them; the law is reset with g(q0) as its held command.

Faults (:class:`~.closed_loop.Faults`), as the per-joint loop injects them: encoder noise on
the measured q (drawn as :func:`~.closed_loop.simulate` draws it), delayed samples (the law
sees the previous measurement), dropped samples (the drives hold the previous tensions; the
law runs and is told the held joint torque), ``torque_limit``, which bounds the law's
joint-torque command τ before the distribution (the cables' own limits are the tension
bounds), and the arm changes (:func:`arm_schedule`): a payload at the end effector, every
cable's stiffness k scaled, from the sample at their time on (the plant switches there and
its next period starts with a whole-period first sub-step, as a fresh plant does).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from ..control.base import Controller, Observation
from ..control.distribution import TensionDistribution
from ..errors import EnvelopeViolation, ScenarioError, SimulationDiverged, StepSizeTooSmall
from ..model.arm import Arm
from ..model.routing import CableRouting
from ..plant.cables import CablePlant
from ..signals.disturbance import Disturbance, NoDisturbance
from ..signals.envelope import Envelope
from ..signals.trajectory import Quintic
from .cable_record import CableRecord
from .closed_loop import Faults, check_faults, check_feasible, check_run_inputs
from .result import TRAJECTORY_ARRAYS, SimulationResult

__all__ = ["simulate_cables", "check_cable_faults", "CableRunInputs",
           "arm_schedule"]


def check_cable_faults(arm: Arm, faults: Faults | None) -> Faults:
    """``faults`` (default none) checked for the arm (:func:`~.closed_loop.check_faults`)."""
    if faults is None:
        return Faults()
    check_faults(arm, faults)
    return faults


def arm_schedule(arm: Arm, routing: CableRouting, faults: Faults
                 ) -> list[tuple[float, Arm, CableRouting]]:
    """The (arm, routing) pairs a routed plant switches to, in time order: ``[(t [s], arm,
    routing), ...]``; a payload change and a stiffness drop (every cable's k times the
    factor) compose when both happen (:meth:`Faults.arm_schedule`'s rule)."""
    out, a, r = [], arm, routing
    for t_event, kind, value in faults.events():
        if kind == "payload":
            a = a.with_payload(value)
        else:
            r = replace(r, stiffness=r.stiffness * value)
        out.append((t_event, a, r))
    return out


@dataclass(frozen=True)
class CableRunInputs:
    """A routed run's inputs checked and completed with their defaults (both cable loops
    start from :meth:`checked`)."""

    envelope: Envelope
    disturbance: Any
    plant: CablePlant
    distribution: TensionDistribution
    q0: np.ndarray
    faults: Faults
    routing: CableRouting

    @classmethod
    def checked(cls, arm: Arm, controller: Controller, reference: Quintic,
                envelope: Envelope | None, duration: float, dt: float, disturbance: Any,
                q0: np.ndarray | None, plant: CablePlant | None, routing: CableRouting | None,
                record_every: int, faults: Faults | None) -> CableRunInputs:
        """Raises :class:`ScenarioError` on bad inputs, before anything runs."""
        check_run_inputs(arm, controller, duration, dt, record_every, routed=True)
        faults = check_cable_faults(arm, faults)
        routing = routing or (plant.routing if plant is not None else arm.routing)
        if routing is None:
            raise ScenarioError("the arm has no cable routing (a routing file as its "
                                "transmission) and none was given", key="routing")
        n = arm.n_joints
        envelope = envelope or Envelope.unconstrained(n)
        q0 = reference(0.0).q.copy() if q0 is None else arm.check_q(q0, "q0")
        check_feasible(arm, reference, envelope, q0, duration, dt)
        return cls(envelope, disturbance or NoDisturbance(n), plant or CablePlant(arm, routing),
                   TensionDistribution(routing), q0, faults, routing)


def simulate_cables(
    arm: Arm,
    controller: Controller,
    reference: Quintic,
    envelope: Envelope | None = None,
    duration: float = 10.0,
    dt: float = 1e-3,
    disturbance: Disturbance | Callable[[float], np.ndarray] | None = None,
    q0: np.ndarray | None = None,
    plant: CablePlant | None = None,
    meta: dict[str, Any] | None = None,
    routing: CableRouting | None = None,
    record_every: int = 1,
    faults: Faults | None = None,
) -> SimulationResult:
    """Run the closed loop through the routing for ``duration`` [s] at period ``dt`` [s].

    Args: as :func:`~.closed_loop.simulate` (no progress bar; ``record_every`` decimates at
        the end; ``faults`` as the module docstring says), and
        plant: The plant (default ``CablePlant(arm, routing)``).
        routing: The cable routing (default ``arm.routing``, the arm's routing file).

    Raises:
        ScenarioError: bad inputs, before anything runs.
        SimulationDiverged: as :func:`simulate`, with the partial result attached as
            ``partial_result``.

    Returns:
        The :class:`SimulationResult`, its ``cables`` the :class:`CableRecord` (``tau_m``
        holds the joint torque Rᵀ t the commanded tensions make).
    """
    run = CableRunInputs.checked(arm, controller, reference, envelope, duration, dt,
                                 disturbance, q0, plant, routing, record_every, faults)
    envelope, disturbance, plant, dist, q0, faults, routing = (
        run.envelope, run.disturbance, run.plant, run.distribution, run.q0, run.faults,
        run.routing)
    n = arm.n_joints
    K = int(round(duration / dt))
    N = K + 1
    noise, limit, dropped, delayed = faults.sampled(n, N)
    c, m = routing.n_cables, routing.n_motors
    buf = {name: np.zeros((N, n)) for name in TRAJECTORY_ARRAYS if name != "t"}
    tens, cmd = np.zeros((N, c)), np.zeros((N, c))
    slack, sat, motor = np.zeros((N, c), bool), np.zeros(N, bool), np.zeros((N, m))
    t_arr = np.arange(N) * dt
    hold = dist(arm.gravity(q0))
    state = plant.equilibrium_state(q0, hold.tensions)
    controller.reset(q0, hold.joint_torque)
    applied = hold
    measured_prev = (state.q.copy(), state.dq.copy())
    switches = [(t_ev, CablePlant(a, r, plant.tableau.name, plant.control))
                for t_ev, a, r in arm_schedule(arm, routing, faults)]
    violation, diverged, last, k = None, None, N - 1, 0
    substeps = [0, 0, 0]
    wall0 = time.perf_counter()
    try:
        for k in range(N):
            t = t_arr[k]
            while switches and t >= switches[0][0] - 1e-12 * dt:
                plant = switches.pop(0)[1]
            ref, env = reference(t), envelope(t)
            e = state.q - ref.q
            buf["q"][k], buf["dq"][k] = state.q, state.dq
            buf["q_ref"][k], buf["dq_ref"][k], buf["e"][k] = ref.q, ref.dq, e
            buf["env_low"][k], buf["env_high"][k] = env.low, env.high
            tens[k], slack[k] = plant.tensions(state.x), plant.slack(state.x)
            inside = (e > -env.low) & (e < env.high)
            if violation is None and not inside.all():
                j = int(np.flatnonzero(~inside)[0])
                bound = float(env.high[j]) if e[j] >= env.high[j] else -float(env.low[j])
                violation = EnvelopeViolation(arm.joint_names[j], float(t), float(e[j]), bound)
                if controller.uses_envelope:
                    buf["tau_m"][k], buf["tau_d"][k] = applied.joint_torque, disturbance(t)
                    cmd[k], motor[k], sat[k] = applied.tensions, applied.motor_torque, \
                        applied.saturated
                    last = k
                    break
            measured = (state.q if noise is None else state.q + noise[k], state.dq)
            if k in delayed:
                measured, measured_prev = measured_prev, measured
            else:
                measured_prev = measured
            tau = controller.compute(Observation(t, measured[0], measured[1], ref, env))
            if not np.all(np.isfinite(tau)):
                j = int(np.flatnonzero(~np.isfinite(tau))[0])
                raise SimulationDiverged("tau_m", arm.joint_names[j], float(t), float(tau[j]),
                                         step=k)
            if k not in dropped:
                applied = dist(tau if limit is None else np.clip(tau, -limit, limit))
            controller.applied(applied.joint_torque)  # what the cables made (or held)
            tau_d = disturbance(t)
            buf["tau_m"][k], buf["tau_d"][k] = applied.joint_torque, tau_d
            cmd[k], motor[k], sat[k] = applied.tensions, applied.motor_torque, applied.saturated
            diag = controller.diagnostics()
            for name in ("S", "k1"):
                if name in diag:
                    buf[name][k] = diag[name]
            if k < K:
                try:
                    state, info = plant.step_info(state, applied.motor_torque, dt, tau_d)
                except StepSizeTooSmall as exc:
                    raise StepSizeTooSmall(exc.variable, exc.joint, exc.t, exc.h,
                                           exc.min_step, step=k + 1) from None
                except SimulationDiverged as exc:
                    raise SimulationDiverged(exc.variable, exc.joint, exc.t, exc.value,
                                             step=k + 1) from None
                substeps[0] += info.substeps
                substeps[1] = max(substeps[1], info.substeps)
                substeps[2] += info.rejected
    except SimulationDiverged as exc:
        diverged = exc
        last = max(exc.step - 1 if exc.step is not None else k - 1, 0)
    sl = slice(0, last + 1, int(record_every))
    info = {"arm": arm.source, "n_joints": n, "routing": routing.source,
            "integrator": {**plant.describe(), "substeps_total": substeps[0],
                           "substeps_max_per_period": substeps[1], "rejected": substeps[2]},
            **(meta or {})}
    if faults.active:
        info["faults"] = faults.describe()
    record = CableRecord(routing.cable_names, tens, cmd, slack, sat, motor,
                         np.array(routing.tension_min), np.array(routing.tension_max),
                         np.array(routing.open), np.array(routing.routing))
    result = SimulationResult(
        t=t_arr[sl].copy(), **{name: arr[sl].copy() for name, arr in buf.items()},
        joint_names=arm.joint_names, controller=controller.label, duration=float(duration),
        dt=float(dt), violation=violation, diverged=None if diverged is None else str(diverged),
        wall_time_s=time.perf_counter() - wall0, meta=info, record_every=int(record_every),
        cables=record.sliced(sl))
    if diverged is not None:
        diverged.partial_result = result  # type: ignore[attr-defined]
        raise diverged
    return result
