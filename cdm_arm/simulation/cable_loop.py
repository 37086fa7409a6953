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

The per-joint loop's faults (noise, torque limits, dropped samples) are not offered here.
"""

from __future__ import annotations

import time
from collections.abc import Callable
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
from .closed_loop import check_feasible, check_run_inputs
from .result import TRAJECTORY_ARRAYS, SimulationResult

__all__ = ["simulate_cables"]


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
) -> SimulationResult:
    """Run the closed loop through the routing for ``duration`` [s] at period ``dt`` [s].

    Args: as :func:`~.closed_loop.simulate` (no faults, no progress bar; ``record_every``
        decimates at the end), and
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
    check_run_inputs(arm, controller, duration, dt, record_every, routed=True)
    routing = routing or (plant.routing if plant is not None else arm.routing)
    if routing is None:
        raise ScenarioError("the arm has no cable routing (a routing file as its "
                            "transmission) and none was given", key="routing")
    n = arm.n_joints
    envelope = envelope or Envelope.unconstrained(n)
    disturbance = disturbance or NoDisturbance(n)
    plant = plant or CablePlant(arm, routing)
    dist = TensionDistribution(routing)
    q0 = reference(0.0).q.copy() if q0 is None else arm.check_q(q0, "q0")
    check_feasible(arm, reference, envelope, q0, duration, dt)
    K = int(round(duration / dt))
    N = K + 1
    c, m = routing.n_cables, routing.n_motors
    buf = {name: np.zeros((N, n)) for name in TRAJECTORY_ARRAYS if name != "t"}
    tens, cmd = np.zeros((N, c)), np.zeros((N, c))
    slack, sat, motor = np.zeros((N, c), bool), np.zeros(N, bool), np.zeros((N, m))
    t_arr = np.arange(N) * dt
    hold = dist(arm.gravity(q0))
    state = plant.equilibrium_state(q0, hold.tensions)
    controller.reset(q0, hold.joint_torque)
    applied = hold
    violation, diverged, last, k = None, None, N - 1, 0
    substeps = [0, 0, 0]
    wall0 = time.perf_counter()
    try:
        for k in range(N):
            t = t_arr[k]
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
            tau = controller.compute(Observation(t, state.q, state.dq, ref, env))
            if not np.all(np.isfinite(tau)):
                j = int(np.flatnonzero(~np.isfinite(tau))[0])
                raise SimulationDiverged("tau_m", arm.joint_names[j], float(t), float(tau[j]),
                                         step=k)
            applied = dist(tau)
            controller.applied(applied.joint_torque)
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
