"""The cable-driven plant: motor side, cable spring-damper, rigid links (SPEC section 1).

State x = [q, θ, q̇, θ̇] (each of shape ``(n,)``)::

    J θ̈ + d_m θ̇ = τ_m − τ_s
    M(q) q̈ + C(q, q̇) q̇ + g(q) + f_r(q̇) + τ_d = τ_s          (links: Pinocchio ABA)
    τ_s = d_s (θ̇ − q̇) + k_s (θ − q),   f_r = F_v q̇ + F_c tanh(q̇ / v_s)

The cable makes the system stiff (poles near −5000 1/s on the paper's arm), so an explicit
method at the 1 ms control period diverges. :meth:`FlexiblePlant.step` uses a linearly implicit
Rosenbrock method with the Jacobian of the whole right-hand side: the cable, motor and friction
terms analytically, the link terms from Pinocchio (∂q̈/∂q, ∂q̈/∂q̇ and M⁻¹ from
``computeABADerivatives``). A Rosenbrock method keeps its order only with the exact Jacobian
(SPEC section 8); a W-method keeps it with an approximate one. The stage systems
(I/(hγ) − J) k = r are solved with the motor rows eliminated in closed form
(:mod:`cdm_arm.plant.stage_system`): one n × n LU per step instead of a 4n × 4n one.

Methods (:data:`~.tableaus.TABLEAUS`, measured in ``benchmarks/integrator_accuracy.py``): the
W-methods ROS34PW2 (Rang & Angermann: 4 stages, order 3, L-stable, stiffly accurate; the default)
and ROS3Pw, RODAS4 (Hairer & Wanner, 6 stages, order 4, L-stable), RODAS3 (4 stages, 3 evaluations,
order 3) and Shampine's ROS4. Each has an embedded solution of lower order, whose difference is the
local error estimate.

Jacobian reuse (W-methods, ``jacobian_reuse`` = N, default 50): the link derivatives ∂q̈/∂q,
∂q̈/∂q̇ (the Coriolis and gravity terms: not stiff) serve up to N steps; every step still
evaluates M⁻¹ at its start (``aba`` then ``computeMinverse``, which reuses that ABA: nearly
free) and the cable and friction slopes, the stiff terms. A rejected sub-step whose derivatives
are older than its start renews them. Reusing M⁻¹ as well loses 1e-6 rad unseen by the error
estimate (the benchmark's second table), so it is not reused.

Two modes. Fixed steps (``substeps=k``): k equal steps per control period. Error-controlled
(``substeps=None``): inside each period (inputs held) sub-steps are accepted or rejected on the
embedded error estimate against ``rtol``/``atol`` (:class:`~.step_control.StepControl`), with the
usual step-size rule; the first sub-step of a period is the size the last period's first sub-step
proposed (the inputs change at a period's start, so that sub-step is the hard one), the whole period
at the start. What is kept between periods (``step_control._StepMemory``) serves only a step that
starts where the last one ended; a step from any other state is a function of (state, inputs, dt)
alone. On the paper's arm with its Coulomb friction and the paper's disturbance switched on at t = 0
(the arm at rest, on the steep F_c tanh(q̇/v_s)), one RODAS4 step per period is 1.25e-5 rad off a
DOP853 reference within 1.3 s, almost all of it made in the first period; the error control takes
several sub-steps there and one in nearly every later period.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from ..errors import DIVERGENCE_LIMIT, ModelError, SimulationDiverged, StepSizeTooSmall
from ..model.arm import Arm
from .multistep import MULTISTEP
from .stage_system import CableDrive, Linearisation, StageSystem, dense_jacobian
from .step_control import Rollout, StepControl, StepInfo, _StepMemory
from .tableaus import TABLEAUS

__all__ = ["MAX_SUBSTEPS", "FlexiblePlant", "PlantState", "DIVERGENCE_LIMIT", "DEFAULT_METHOD",
           "DEFAULT_SUBSTEPS", "DEFAULT_JACOBIAN_REUSE"]

#: The default integrator (FlexiblePlant, the engines, scenario files): its tableau and its
#: mode (None: error-controlled sub-steps with :class:`StepControl`'s defaults).
DEFAULT_METHOD = "ros34pw2"
DEFAULT_SUBSTEPS: int | None = None
#: Most fixed sub-steps per control period. h = Δt / 1000 (1 µs at 1 kHz) is a hundred times
#: finer than explicit RK4 needs on the paper's stiff arm (10 sub-steps, SPEC section 8) and
#: the Rosenbrock tableaus need one or two; more sub-steps change nothing but the cost (each
#: is at least one ABA-derivative call: 1e9 of them per period is hours per simulated
#: millisecond). Error control (``substeps = None``) chooses its own.
MAX_SUBSTEPS = 1000
#: Steps one Jacobian serves in a W-method (FlexiblePlant's ``jacobian_reuse``) unless a
#: rejected sub-step asks for a new one first.
DEFAULT_JACOBIAN_REUSE = 50


@dataclass(frozen=True, eq=False)
class PlantState:
    """State of the plant at time ``t`` [s].

    Attributes:
        t: Simulated time [s].
        x: The stacked state [q, θ, q̇, θ̇], shape ``(4n,)`` (read-only).
    """

    t: float
    x: np.ndarray

    def __post_init__(self) -> None:
        x = np.array(self.x, dtype=float)
        if x.ndim != 1 or x.size % 4 != 0 or x.size == 0:
            raise ModelError(
                f"state vector should be flat with 4n entries [q, theta, dq, dtheta], "
                f"its shape is {x.shape}", field="x", value=x.shape,
            )
        x.setflags(write=False)
        object.__setattr__(self, "x", x)

    @classmethod
    def _trusted(cls, t: float, x: np.ndarray) -> PlantState:
        """A state from a flat read-only float array of 4n entries that this package made
        (the compiled step's result): kept as is, without the checks and the copy."""
        state = object.__new__(cls)
        object.__setattr__(state, "t", t)
        object.__setattr__(state, "x", x)
        return state

    @property
    def n(self) -> int:
        return self.x.size // 4

    @property
    def q(self) -> np.ndarray:
        """Link positions q [rad]."""
        return self.x[: self.n]

    @property
    def theta(self) -> np.ndarray:
        """Motor positions θ (reflected to the joint) [rad]."""
        return self.x[self.n : 2 * self.n]

    @property
    def dq(self) -> np.ndarray:
        """Link velocities q̇ [rad/s]."""
        return self.x[2 * self.n : 3 * self.n]

    @property
    def dtheta(self) -> np.ndarray:
        """Motor velocities θ̇ [rad/s]."""
        return self.x[3 * self.n :]

    @classmethod
    def from_parts(
        cls, t: float, q: np.ndarray, theta: np.ndarray, dq: np.ndarray, dtheta: np.ndarray
    ) -> PlantState:
        return cls(t, np.concatenate([q, theta, dq, dtheta]))


class FlexiblePlant:
    """Arm + per-joint cable transmission, integrated one control period at a time.

    Args:
        arm: The arm (its Pinocchio model and :attr:`Arm.transmission`).
        method: Rosenbrock tableau name (:data:`TABLEAUS`): ``"ros34pw2"`` (default),
            ``"ros3pw"``, ``"rodas4"``, ``"rodas3"``, ``"ros4"``; ``"abm6"`` (:mod:`.multistep`).
        substeps: Fixed-step mode: that many equal Rosenbrock steps per call of :meth:`step`
            (default 1). ``None``: error-controlled sub-steps (``control``).
        control: Tolerances and step-size rules of the error-controlled mode (default
            :class:`StepControl`'s); unused in fixed-step mode.
        backend: What :meth:`step` and :meth:`rollout` run: ``"compiled"`` (default) the
            fused engine's kernels (:mod:`cdm_arm.plant.compiled_step`, Pinocchio through the native
            shim; the NumPy step where the shim is unavailable), ``"numpy"`` the NumPy
            reference (:meth:`step_info`, which the reference engine uses). Equal to
            round-off.
        jacobian_reuse: Most steps the link derivatives of the Jacobian serve (W-methods
            only; default :data:`DEFAULT_JACOBIAN_REUSE` for them, 0 for the others: an exact
            Jacobian every step).
    """

    def __init__(self, arm: Arm, method: str = DEFAULT_METHOD,
                 substeps: int | None = DEFAULT_SUBSTEPS,
                 control: StepControl | None = None, backend: str = "compiled",
                 jacobian_reuse: int | None = None) -> None:
        if backend not in ("compiled", "numpy"):
            raise ModelError(f"backend must be 'compiled' or 'numpy', got {backend!r}",
                             field="backend", value=backend)
        self.backend = backend
        self._stepper: object = None  # the compiled plant, built on first use
        if method not in TABLEAUS and method not in MULTISTEP:
            raise ModelError(f"unknown integration method {method!r}; choose one of "
                             f"{sorted([*TABLEAUS, *MULTISTEP])}", field="method", value=method)
        if substeps is not None and (
            not isinstance(substeps, int) or isinstance(substeps, bool) or substeps < 1
        ):
            raise ModelError(f"substeps must be an integer >= 1 or None (error control), "
                             f"got {substeps!r}", field="substeps", value=substeps)
        if substeps is not None and substeps > MAX_SUBSTEPS:
            raise ModelError(
                f"substeps = {substeps} is more than {MAX_SUBSTEPS} per control period (h = "
                f"Δt / {MAX_SUBSTEPS} is already far finer than any of the tableaus needs; "
                "more only multiplies the cost): give at most that many, or none for error "
                "control", field="substeps", value=substeps)
        if control is not None and not isinstance(control, StepControl):
            raise ModelError(f"control should be a StepControl, got {type(control).__name__}",
                             field="control")
        self.control = control or StepControl()
        self.method, self.multistep = method, MULTISTEP.get(method)
        self.tableau = TABLEAUS[self.multistep.fallback if self.multistep else method]
        self.jacobian_reuse = self._check_reuse(self.tableau.name, jacobian_reuse)
        self.arm = arm
        self.substeps = substeps
        self.n = arm.n_joints
        self._model = arm.model
        self._data = arm.model.createData()
        tr = arm.transmission
        self._J = np.array(tr.motor_inertia)
        self._dm = np.array(tr.motor_damping)
        self._ds = np.array(tr.cable_damping)
        self._ks = np.array(tr.cable_stiffness)
        self._Fv = np.array(tr.viscous_friction)
        self._Fc = np.array(tr.coulomb_friction)
        self._vs = np.array(tr.coulomb_velocity)
        self._drive = CableDrive(self._J, self._dm, self._ds, self._ks)
        n = self.n
        self._zeros = np.zeros(n)
        self._memory = _StepMemory()

    @staticmethod
    def _check_reuse(method: str, reuse: int | None) -> int:
        if reuse is None:
            return DEFAULT_JACOBIAN_REUSE if TABLEAUS[method].w_method else 0
        if not isinstance(reuse, int) or isinstance(reuse, bool) or reuse < 0:
            raise ModelError(f"jacobian_reuse must be an integer >= 0 (steps a Jacobian "
                             f"serves; 0: a new one every step), got {reuse!r}",
                             field="jacobian_reuse", value=reuse)
        if reuse > 1 and not TABLEAUS[method].w_method:
            raise ModelError(f"jacobian_reuse = {reuse} needs a W-method (its order holds with "
                             f"an old Jacobian): {method} is not one; use "
                             + " or ".join(k for k, t in TABLEAUS.items() if t.w_method),
                             field="jacobian_reuse", value=reuse)
        return reuse

    # ------------------------------------------------------------------ model pieces
    def friction(self, dq: np.ndarray) -> np.ndarray:
        """Link friction f_r(q̇) = F_v q̇ + F_c tanh(q̇ / v_s) [N·m]."""
        return self._Fv * dq + self._Fc * np.tanh(dq / self._vs)

    def cable_torque(self, state: PlantState) -> np.ndarray:
        """Cable torque τ_s = d_s (θ̇ − q̇) + k_s (θ − q) [N·m]."""
        return self._ds * (state.dtheta - state.dq) + self._ks * (state.theta - state.q)

    def derivative(self, x: np.ndarray, tau_m: np.ndarray, tau_d: np.ndarray) -> np.ndarray:
        """Right-hand side ẋ = f(x) with τ_m and τ_d held constant."""
        n = self.n
        q, th, v, w = x[:n], x[n : 2 * n], x[2 * n : 3 * n], x[3 * n :]
        tau_s = self._ds * (w - v) + self._ks * (th - q)
        ddq = pin.aba(self._model, self._data, q, v, tau_s - self.friction(v) - tau_d,
                      pin.Convention.WORLD)
        ddth = (tau_m - tau_s - self._dm * w) / self._J
        return np.concatenate([v, w, ddq, ddth])

    def jacobian(
        self, x: np.ndarray, tau_m: np.ndarray, tau_d: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """(∂f/∂x, f(x)): the exact Jacobian of :meth:`derivative` (4n × 4n, assembled from
        the blocks the step uses: :func:`cdm_arm.plant.stage_system.dense_jacobian`), and f(x)."""
        lin, f, _ = self._linearise(x, tau_m, tau_d, None)
        return dense_jacobian(lin, self._drive), f

    def _linearise(
        self, x: np.ndarray, tau_m: np.ndarray, tau_d: np.ndarray,
        links: tuple[np.ndarray, np.ndarray] | None,
    ) -> tuple[Linearisation, np.ndarray, tuple[np.ndarray, np.ndarray]]:
        """(the link blocks of ∂f/∂x, f(x), (∂q̈/∂q, ∂q̈/∂q̇)). With ``links`` (the link
        derivatives of an earlier point) those serve and only q̈ and M⁻¹ are evaluated at x
        (``aba`` then ``computeMinverse``, which reuses its factorisation): the cable and
        friction terms, the stiff ones, stay exact."""
        n = self.n
        q, th, v, w = x[:n], x[n : 2 * n], x[2 * n : 3 * n], x[3 * n :]
        tau_s = self._ds * (w - v) + self._ks * (th - q)
        tanh = np.tanh(v / self._vs)
        tau = tau_s - (self._Fv * v + self._Fc * tanh) - tau_d
        if links is None:
            ddq_dq, ddq_dv, minv = pin.computeABADerivatives(self._model, self._data, q, v,
                                                             tau)
            links = (np.array(ddq_dq), np.array(ddq_dv))
        else:
            pin.aba(self._model, self._data, q, v, tau, pin.Convention.WORLD)
            minv = pin.computeMinverse(self._model, self._data)
        slope_v = self._ds + self._Fv + self._Fc * (1.0 - tanh * tanh) / self._vs
        lin = Linearisation(links[0], links[1], np.array(minv), slope_v)
        ddth = (tau_m - tau_s - self._dm * w) / self._J
        f = np.concatenate([v, w, self._data.ddq, ddth])
        return lin, f, links

    def energy(self, state: PlantState) -> float:
        """Total mechanical energy [J]: link kinetic + gravity potential, motor kinetic,
        cable potential ½ k_s (θ − q)²."""
        q, dq = state.q, state.dq
        links = self.arm.kinetic_energy(q, dq) + self.arm.potential_energy(q)
        motor = 0.5 * float(np.sum(self._J * state.dtheta**2))
        cable = 0.5 * float(np.sum(self._ks * (state.theta - q) ** 2))
        return links + motor + cable

    def power_in(self, state: PlantState, tau_m: np.ndarray, tau_d: np.ndarray) -> float:
        """Power delivered by the motor torque and the disturbance [W] (τ_d opposes q̇)."""
        return float(np.dot(tau_m, state.dtheta) - np.dot(tau_d, state.dq))

    # ------------------------------------------------------------------ states
    def holding_torque(self, q0: object) -> np.ndarray:
        """Motor torque that holds the arm at rest at ``q0``: g(q0) [N·m]."""
        return self.arm.gravity(q0)

    def equilibrium_state(self, q0: object, t: float = 0.0) -> PlantState:
        """At rest at ``q0``, the cable pre-tensioned to carry gravity (SPEC section 1, Start):
        θ0 = q0 + k_s⁻¹ g(q0), all velocities zero. Held by τ_m = :meth:`holding_torque`."""
        q0 = self.arm.check_q(q0, "q0")
        theta0 = q0 + self.arm.gravity(q0) / self._ks
        return PlantState.from_parts(t, q0, theta0, self._zeros, self._zeros)

    # ------------------------------------------------------------------ integration
    def _check_inputs(
        self, state: PlantState, tau_m: object, tau_d: object, dt: float
    ) -> tuple[np.ndarray, np.ndarray]:
        if not isinstance(state, PlantState):
            raise ModelError(f"state should be a PlantState, got {type(state).__name__}",
                             field="state")
        if state.n != self.n:
            raise ModelError(
                f"state has {state.n} joints, the plant {self.n}", field="state", value=state.n
            )
        if not (isinstance(dt, int | float) and math.isfinite(dt) and dt > 0):
            raise ModelError(f"dt must be a finite number > 0 [s], got {dt!r}", field="dt",
                             value=dt)
        return self._vector(tau_m, "tau_m"), self._zeros if tau_d is None else self._vector(
            tau_d, "tau_d")

    def _vector(self, v: object, name: str) -> np.ndarray:
        """A finite float array of shape (n,): as is when it already is one (the hot path of
        a Python loop), else through :meth:`Arm.check_q` (its errors)."""
        if (type(v) is np.ndarray and v.shape == (self.n,) and v.dtype == np.float64
                and math.isfinite(v @ v)):  # NaN and ±inf propagate (an overflow: checked)
            return v
        return self.arm.check_q(v, name)

    def _rosenbrock_step(
        self, x: np.ndarray, tau_m: np.ndarray, tau_d: np.ndarray, h: float
    ) -> tuple[np.ndarray, np.ndarray]:
        """One step of size h: (x⁺, x⁺ − x̂⁺), the new state and the local error estimate.
        The Jacobian's link derivatives ∂q̈/∂q, ∂q̈/∂q̇ are evaluated here when the memory
        says they are due, else those kept there serve (M⁻¹ and the friction slope are always
        of x); the engine's kernels do the same."""
        tab = self.tableau
        mem = self._memory
        lin, f0, links = self._linearise(x, tau_m, tau_d, None if mem.age == 0 else mem.links)
        if mem.age == 0:
            mem.links, mem.age = links, 1
        system = self._stage_system(lin, h * tab.gamma)
        return tab.step(x, f0, h, lambda xi: self.derivative(xi, tau_m, tau_d), system.solve)

    def _stage_system(self, lin: Linearisation, hg: float) -> StageSystem:
        """(I/(hγ) − ∂f/∂x) of one step, factored with the motor rows eliminated
        (:class:`~cdm_arm.plant.stage_system.StageSystem`)."""
        return StageSystem(lin, self._drive, hg)

    @property
    def error_controlled(self) -> bool:
        """Whether :meth:`step` chooses its sub-steps by error control (``substeps=None``)."""
        return self.substeps is None

    def describe(self) -> dict[str, object]:
        """The integrator settings, for a run's metadata."""
        out: dict[str, object] = {"method": self.method, "jacobian_reuse": self.jacobian_reuse,
                                  **({"fallback": self.tableau.name} if self.multistep else {})}
        if self.substeps is None:
            out.update(mode="error-controlled", rtol=self.control.rtol, atol=self.control.atol)
        else:
            out.update(mode="fixed", substeps=self.substeps)
        return out

    def _check_state(self, x: np.ndarray, t: float) -> None:
        bad = ~np.isfinite(x) | (np.abs(x) > DIVERGENCE_LIMIT)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            variable = ("q", "theta", "dq", "dtheta")[i // self.n]
            raise SimulationDiverged(variable, self.arm.joint_names[i % self.n], t, float(x[i]))

    def step(
        self, state: PlantState, tau_m: object, dt: float, tau_d: object = None
    ) -> PlantState:
        """Advance by ``dt`` [s] with ``tau_m`` [N·m] (motor torque) and ``tau_d`` [N·m]
        (link-side disturbance, default zero) held constant over the step (zero-order hold).

        Raises:
            ModelError: a state, torque or ``dt`` of the wrong shape or non-finite.
            SimulationDiverged: the new state is non-finite or larger than
                :data:`DIVERGENCE_LIMIT`; names the variable, joint and time.
            StepSizeTooSmall: (error control) a sub-step below ``control.min_step`` needed.
        """
        stepper = self._stepper or self._compiled()
        if stepper is None:
            return self.step_info(state, tau_m, dt, tau_d)[0]
        tau_m, tau_d = self._check_inputs(state, tau_m, tau_d, dt)
        x = stepper.step(state.t, state.x, tau_m, tau_d, float(dt))
        return PlantState._trusted(state.t + dt, x)

    def rollout(
        self, state: PlantState, tau_m: object, dt: float, tau_d: object = None
    ) -> Rollout:
        """Replay a torque sequence in one call: ``tau_m`` of shape ``(K, n)`` [N·m] (and
        ``tau_d`` likewise, default zero), each held over one period of ``dt`` [s], from
        ``state``. Runs the compiled plant (``backend="compiled"``) or :meth:`step_info`.

        Raises:
            ModelError: inputs of the wrong shape or non-finite.
            SimulationDiverged, StepSizeTooSmall: as :meth:`step`.
        """
        taus = np.array(tau_m, dtype=float)
        if taus.ndim != 2 or taus.shape[1] != self.n or not np.all(np.isfinite(taus)):
            raise ModelError(f"tau_m should be a finite array of shape (K, {self.n}), its "
                             f"shape is {taus.shape}", field="tau_m", value=taus.shape)
        tds = np.zeros_like(taus) if tau_d is None else np.array(tau_d, dtype=float)
        if tds.shape != taus.shape or not np.all(np.isfinite(tds)):
            raise ModelError(f"tau_d should be a finite array of shape {taus.shape}, its "
                             f"shape is {tds.shape}", field="tau_d", value=tds.shape)
        self._check_inputs(state, self._zeros, None, dt)
        t = state.t + np.arange(len(taus) + 1) * dt
        stepper = self._compiled()
        if stepper is not None:
            xs, (total, most, rejected) = stepper.rollout(state.t, np.array(state.x), taus,
                                                          tds, float(dt))
            return Rollout(t, xs, total, most, rejected)
        xs = np.empty((len(taus) + 1, state.x.size))
        xs[0] = state.x
        total = most = rejected = 0
        for k in range(len(taus)):
            state, info = self.step_info(state, taus[k], dt, tds[k])
            xs[k + 1] = state.x
            total, most = total + info.substeps, max(most, info.substeps)
            rejected += info.rejected
        return Rollout(t, xs, total, most, rejected)

    def _compiled(self) -> object:
        """The compiled plant (built once), or None for the NumPy step."""
        if self.backend != "compiled":
            return None
        if self._stepper is None:
            from . import compiled_step as stepper

            lib = stepper.native_library()
            self._stepper = False if lib is None else stepper.CompiledStepper(self, lib)
        return self._stepper or None

    def step_info(
        self, state: PlantState, tau_m: object, dt: float, tau_d: object = None
    ) -> tuple[PlantState, StepInfo]:
        """:meth:`step`, and the sub-steps it took (:class:`StepInfo`)."""
        tau_m, tau_d = self._check_inputs(state, tau_m, tau_d, dt)
        x = np.array(state.x)
        t_new = state.t + dt
        mem = self._memory
        mem.continue_from(state)
        if self.substeps is not None:
            h = dt / self.substeps
            for _ in range(self.substeps):
                x = self._rosenbrock_step(x, tau_m, tau_d, h)[0]
                mem.aged(True, self.jacobian_reuse)
            self._check_state(x, t_new)
            mem.ended(t_new, x)
            return PlantState(t_new, x), StepInfo(self.substeps, 0, h)
        ctl = self.control
        exponent = -1.0 / (self.tableau.embedded_order + 1)
        h = mem.carry if 0.0 < mem.carry <= dt else float(dt)
        done, h_min = 0.0, np.inf
        accepted = rejected = 0
        rejected_last = False
        while True:
            last = h >= (dt - done) * (1.0 - 1e-12)
            if last:
                h = dt - done
            x_new, err = self._rosenbrock_step(x, tau_m, tau_d, h)
            scale = ctl.atol + ctl.rtol * np.maximum(np.abs(x), np.abs(x_new))
            ratio = err / scale
            acc = 0.0
            for r in ratio.tolist():  # summed in index order, as the compiled kernel does, so
                acc += r * r  # that both take the same accept / reject decisions
            norm = math.sqrt(acc / ratio.size)
            if not np.isfinite(norm):
                factor = ctl.max_shrink
            elif norm == 0.0:
                factor = ctl.max_growth
            else:
                factor = min(ctl.max_growth, max(ctl.max_shrink, ctl.safety * norm**exponent))
            ok = bool(np.isfinite(norm) and norm <= 1.0)
            mem.aged(ok, self.jacobian_reuse)
            if ok:
                if accepted == 0:
                    mem.carry = h * factor  # the next period's first sub-step
                accepted += 1
                h_min = min(h_min, h)
                x = x_new
                if last:
                    break
                done += h
                self._check_state(x, state.t + done)
                h *= min(factor, 1.0) if rejected_last else factor
                rejected_last = False
            else:
                rejected += 1
                rejected_last = True
                h *= min(factor, 1.0)
                if h < ctl.min_step:
                    mem.forget()
                    i = int(np.nanargmax(np.abs(np.where(np.isfinite(ratio), ratio, np.inf))))
                    raise StepSizeTooSmall(("q", "theta", "dq", "dtheta")[i // self.n],
                                           self.arm.joint_names[i % self.n], state.t + done,
                                           h, ctl.min_step)
        self._check_state(x, t_new)
        mem.ended(t_new, x)
        return PlantState(t_new, x), StepInfo(accepted, rejected, h_min)
