"""The cable-driven plant: equilibrium, energy, integrator accuracy and order, stiffness,
the rigid limit, divergence."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from cdm_arm import Arm, FlexiblePlant, ModelError, PlantState, SimulationDiverged
from cdm_arm.errors import StepSizeTooSmall
from cdm_arm.plant.flexible import DEFAULT_JACOBIAN_REUSE
from cdm_arm.plant.reference_solution import integrate_reference, sub_stepped_rk4
from cdm_arm.plant.stage_system import Linearisation
from cdm_arm.plant.step_control import StepControl
from cdm_arm.plant.tableaus import TABLEAUS

DT = 1e-3


def open_loop_torques(arm: Arm, q0: np.ndarray, amp: np.ndarray, duration: float) -> np.ndarray:
    """Smooth open-loop torques about the holding torque, sampled for ZOH at DT."""
    t = np.arange(round(duration / DT)) * DT
    return arm.gravity(q0) + amp * np.sin(2 * np.pi * 0.4 * t)[:, None]


def run(plant: FlexiblePlant, s: PlantState, taus: np.ndarray, dt: float = DT) -> np.ndarray:
    xs = [s.x]
    for tau in taus:
        s = plant.step(s, tau, dt)
        xs.append(s.x)
    return np.array(xs)


def passive(arm: Arm) -> Arm:
    """The arm with every damping and friction set to zero."""
    z = np.zeros(arm.n_joints)
    return arm.with_transmission(arm.transmission.replace(
        motor_damping=z, cable_damping=z, viscous_friction=z, coulomb_friction=z))


# ---------------------------------------------------------------------- equilibrium
@pytest.mark.parametrize("q0", [[0.0, 0.0], [0.4, -0.8]])
def test_equilibrium_holds_still(arm2: Arm, q0: list[float]) -> None:
    plant = FlexiblePlant(arm2)
    s = plant.equilibrium_state(q0)
    np.testing.assert_allclose(plant.cable_torque(s), arm2.gravity(q0), atol=1e-12)
    tau = plant.holding_torque(q0)
    for _ in range(500):
        s = plant.step(s, tau, DT)
    np.testing.assert_allclose(s.q, q0, atol=1e-9)
    np.testing.assert_allclose(s.dq, 0.0, atol=1e-9)
    assert s.t == pytest.approx(0.5)


# ---------------------------------------------------------------------- energy
@pytest.mark.parametrize(("method", "stiffness", "tol_joule"),
                         [("rodas4", None, 5e-5), ("rodas4", 1e3, 1e-6),
                          (None, None, 2e-4), (None, 1e3, 1e-3)])
def test_energy_conserved_without_damping(arm2: Arm, method: str | None,
                                          stiffness: float | None, tol_joule: float) -> None:
    """No damping, no friction, no torque: total energy (links kinetic + potential, motor
    kinetic, cable potential) is constant over 10 s; links and motors swing with over 1 J of
    kinetic energy. The physics (RODAS4, order 4, exact Jacobian): 5e-5 J with the paper's
    stiff cable (the L-stable integrator slightly damps the unresolved ~200 Hz cable mode;
    measured 3.8e-6 J), 1e-6 J with a soft cable whose mode is resolved (measured 3.0e-7 J).
    The default integrator (ROS34PW2, order 3 with an order-2 error estimate, at rtol = atol =
    1e-5) loses more to numerical damping: measured 7.6e-5 J (stiff) and 3.4e-4 J (soft
    cable), under 0.04 % of the kinetic energy; bounded here at 2e-4 and 1e-3 J."""
    arm = passive(arm2)
    if stiffness is not None:
        arm = arm.with_transmission(arm.transmission.replace(cable_stiffness=[stiffness] * 2))
    plant = FlexiblePlant(arm) if method is None else FlexiblePlant(arm, method)
    if method is None:
        assert plant.tableau.name == "ros34pw2"  # the default the bounds were measured for
    q0 = np.array([0.3, -0.5])
    s = PlantState.from_parts(0.0, q0, q0.copy(), np.zeros(2), np.zeros(2))
    e0 = plant.energy(s)
    drift, kinetic_max = 0.0, 0.0
    for _ in range(10_000):
        s = plant.step(s, np.zeros(2), DT)
        drift = max(drift, abs(plant.energy(s) - e0))
        kinetic_max = max(kinetic_max, arm.kinetic_energy(s.q, s.dq)
                          + 0.5 * float(np.sum(arm.transmission.motor_inertia * s.dtheta**2)))
    assert kinetic_max > 1.0  # the test is not trivially at rest
    assert drift < tol_joule


def test_energy_never_increases_with_damping(arm2: Arm) -> None:
    plant = FlexiblePlant(arm2)
    q0 = np.array([0.3, -0.5])
    s = PlantState.from_parts(0.0, q0, q0.copy(), np.zeros(2), np.zeros(2))
    e_prev = plant.energy(s)
    e_start = e_prev
    for _ in range(5000):
        s = plant.step(s, np.zeros(2), DT)
        e = plant.energy(s)
        assert e <= e_prev + 1e-9
        e_prev = e
    assert e_prev < e_start - 0.1  # and it does dissipate


def test_energy_balance_with_torque(arm2: Arm) -> None:
    """With torque and damping: E(T) − E(0) = ∫ (power in − dissipated power) dt."""
    plant = FlexiblePlant(arm2)
    tr = arm2.transmission
    q0 = np.array([-np.pi / 2, 0.0])
    taus = open_loop_torques(arm2, q0, np.array([1.0, 0.2]), 2.0)
    s = plant.equilibrium_state(q0)
    e0 = plant.energy(s)
    xs = run(plant, s, taus)
    n = 2
    dq, dth = xs[:, 2 * n : 3 * n], xs[:, 3 * n :]
    p_in = np.sum(taus * 0.5 * (dth[1:] + dth[:-1]), axis=1)
    rel = dth - dq
    p_diss = (np.sum(tr.motor_damping * dth**2 + tr.cable_damping * rel**2, axis=1)
              + np.sum(dq * plant.friction(dq), axis=1))
    p_diss_mid = 0.5 * (p_diss[1:] + p_diss[:-1])
    e_end = plant.energy(PlantState(2.0, xs[-1]))
    budget = np.sum(p_in - p_diss_mid) * DT
    assert abs(e_end - e0) > 0.05
    assert (e_end - e0) == pytest.approx(budget, abs=2e-3 * abs(e_end - e0) + 1e-4)


# ---------------------------------------------------------------------- accuracy
def test_accuracy_2dof_against_dop853(arm2: Arm) -> None:
    """Paper transmission, 5 s open loop, both joints move tens of degrees: max |q − q_ref|
    <= 1e-6 rad against DOP853 at rtol 1e-12 with the same ZOH torques."""
    plant = FlexiblePlant(arm2)
    q0 = np.array([-np.pi / 2, 0.0])
    taus = open_loop_torques(arm2, q0, np.array([1.0, 0.2]), 5.0)
    s = plant.equilibrium_state(q0)
    xs = run(plant, s, taus)
    ref = integrate_reference(arm2.model, arm2.transmission, s.x, taus, DT)
    motion = np.degrees(ref[:, :2].max(axis=0) - ref[:, :2].min(axis=0))
    assert np.all(motion > 20.0)
    err = np.abs(xs[:, :2] - ref[:, :2]).max()
    assert err <= 1e-6


def test_accuracy_ur5_default_transmission(ur5: Arm) -> None:
    plant = FlexiblePlant(ur5)
    q0 = np.array([0.0, -1.2, 1.0, -1.0, 0.5, 0.3])
    amp = 0.3 * np.diag(ur5.mass_matrix(q0))
    taus = open_loop_torques(ur5, q0, amp, 5.0)
    s = plant.equilibrium_state(q0)
    xs = run(plant, s, taus)
    ref = integrate_reference(ur5.model, ur5.transmission, s.x, taus, DT)
    motion = np.degrees(ref[:, :6].max(axis=0) - ref[:, :6].min(axis=0))
    assert np.all(motion > 10.0)
    assert np.abs(xs[:, :6] - ref[:, :6]).max() <= 1e-6


def observed_orders(arm: Arm, plant_of: object) -> tuple[list[float], np.ndarray]:
    """Errors at dt = 4, 2, 1 ms after 0.2 s of constant torque (a smooth problem) and the
    observed orders log2(e(2h) / e(h))."""
    q0 = np.array([-np.pi / 2, 0.0])
    tau = arm.gravity(q0) + np.array([1.0, 0.3])
    s0 = FlexiblePlant(arm).equilibrium_state(q0)
    ref = integrate_reference(arm.model, arm.transmission, s0.x, tau[None, :], 0.2)[-1]
    errs = []
    for dt in (4e-3, 2e-3, 1e-3):
        plant = plant_of()
        s = s0
        for _ in range(round(0.2 / dt)):
            s = plant.step(s, tau, dt)
        errs.append(np.abs(s.x[:4] - ref[:4]).max())
    return errs, np.log2(np.array(errs[:-1]) / np.array(errs[1:]))


@pytest.mark.parametrize("method", sorted(TABLEAUS))
def test_observed_order_of_convergence(arm2: Arm, method: str) -> None:
    """Halving dt divides the error by ~2^p: p >= 3 for the order-4 methods, >= 2.5 for the
    order-3 ones (stiff order reduction allowed). Checks the tableaus' coefficients."""
    errs, orders = observed_orders(arm2, lambda: FlexiblePlant(arm2, method=method, substeps=1,
                                                               jacobian_reuse=0))
    need = 3.0 if TABLEAUS[method].order == 4 else 2.5
    assert np.all(orders >= need), (errs, orders)


@pytest.mark.parametrize("method", [m for m, t in TABLEAUS.items() if t.w_method])
def test_w_method_converges_with_its_jacobian_reused(arm2: Arm, method: str) -> None:
    """The W-methods' default (one Jacobian for up to DEFAULT_JACOBIAN_REUSE steps) still
    converges at order ~2 or more on the stiff plant in fixed steps (measured for ROS34PW2:
    1.90, 2.36; ROS3Pw 1.78, 2.17: stiff order reduction, the W-order conditions hold in the
    non-stiff limit),
    and the reuse is real: far fewer Jacobians than steps."""
    plants = []

    def plant_of() -> FlexiblePlant:
        plants.append(CountingJacobians(arm2, method))
        return plants[-1]

    errs, orders = observed_orders(arm2, plant_of)
    assert plants[-1].jacobian_reuse == DEFAULT_JACOBIAN_REUSE
    assert np.all(orders >= 1.7), (errs, orders)
    # 200 steps of 1 ms: new link derivatives every DEFAULT_JACOBIAN_REUSE steps.
    fresh = plants[-1].jacobians
    assert 200 // DEFAULT_JACOBIAN_REUSE <= fresh <= 200 // DEFAULT_JACOBIAN_REUSE + 1


class CountingJacobians(FlexiblePlant):
    """The NumPy plant in fixed steps, counting the steps that evaluate the link derivatives
    (the others reuse them)."""

    def __init__(self, arm: Arm, method: str) -> None:
        super().__init__(arm, method, substeps=1, backend="numpy")
        self.jacobians = 0

    def _linearise(self, x, tau_m, tau_d, links):  # type: ignore[no-untyped-def]
        self.jacobians += links is None
        return super()._linearise(x, tau_m, tau_d, links)


class PerturbedJacobian(FlexiblePlant):
    """A plant whose Rosenbrock steps see the q̈ rows of the Jacobian 20 % off (the NumPy
    step: the compiled one does not call :meth:`_linearise`)."""

    def __init__(self, arm: Arm, method: str, substeps: int) -> None:
        super().__init__(arm, method, substeps, backend="numpy", jacobian_reuse=0)

    def _linearise(self, x, tau_m, tau_d, links):  # type: ignore[no-untyped-def]
        lin, f, links = super()._linearise(x, tau_m, tau_d, links)
        # Every entry of the q̈ rows of ∂f/∂x is linear in these three blocks.
        return Linearisation(1.2 * lin.ddq_dq, 1.2 * lin.ddq_dv, 1.2 * lin.minv,
                             lin.slope_v), f, links


def test_w_method_keeps_its_order_with_an_approximate_jacobian(arm2: Arm) -> None:
    """ROS34PW2 is a W-method: with the link rows of the Jacobian 20 % off it still converges
    at order > 2 on the stiff plant, where RODAS4 (not a W-method) drops to order ~1 (SPEC
    section 8: a Rosenbrock method needs the exact Jacobian). Measured: 2.3 and 1.2-1.3;
    ROS3Pw, also a W-method in the non-stiff limit, drops to ~1.3 here (h ΔJ is not small)."""
    errs, orders = observed_orders(arm2, lambda: PerturbedJacobian(arm2, "ros34pw2", 1))
    assert np.all(orders >= 2.0), (errs, orders)
    errs, orders = observed_orders(arm2, lambda: PerturbedJacobian(arm2, "rodas4", 1))
    assert np.all(orders < 1.6), (errs, orders)


# ---------------------------------------------------------------------- error control
def disturbed_problem(arm: Arm, duration: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Issue 12's problem: from rest hanging down, the open-loop torques above and the paper's
    disturbance 0.5 cos(5 t_k) N·m held over each period."""
    q0 = np.array([-np.pi / 2, 0.0])
    taus = open_loop_torques(arm, q0, np.array([1.0, 0.2]), duration)
    t = np.arange(len(taus)) * DT
    return q0, taus, 0.5 * np.cos(5.0 * t)[:, None] * np.ones(2)


def test_error_control_meets_1e6_where_one_step_does_not(arm2: Arm) -> None:
    """With friction and the disturbance (switched on at t = 0, the arm at rest on the steep
    F_c tanh(q̇/v_s)), one RODAS4 step per period is 1e-5 rad off DOP853 by t = 1.3 s; the
    default error control takes a few sub-steps in the first period and stays within 1e-6."""
    q0, taus, tds = disturbed_problem(arm2, 1.3)
    fixed = FlexiblePlant(arm2, substeps=1)
    x0 = fixed.equilibrium_state(q0).x
    ref = integrate_reference(arm2.model, arm2.transmission, x0, taus, DT, tau_d=tds,
                              rtol=1e-11, atol=1e-12)
    assert np.degrees(np.ptp(ref[:, :2], axis=0)).min() > 20.0
    errors, infos = {}, {}
    for name, plant in (("fixed", fixed), ("ec", FlexiblePlant(arm2, substeps=None))):
        s = plant.equilibrium_state(q0)
        xs, steps = [s.x], []
        for tau, td in zip(taus, tds, strict=True):
            s, info = plant.step_info(s, tau, DT, td)
            xs.append(s.x)
            steps.append(info)
        errors[name] = np.abs(np.array(xs)[:, :2] - ref[:, :2]).max()
        infos[name] = steps
    assert errors["fixed"] > 5e-6
    assert errors["ec"] <= 1e-6
    ec = infos["ec"]
    assert ec[0].substeps > 2 and ec[0].h_min < DT / 2
    assert sum(i.substeps for i in ec) < 1.05 * len(ec)  # one step in almost every period
    assert all(i.substeps == 1 and i.rejected == 0 for i in infos["fixed"])


def test_error_control_floor_raises_our_error(arm2: Arm) -> None:
    plant = FlexiblePlant(arm2, substeps=None,
                          control=StepControl(rtol=1e-12, atol=1e-12, min_step=2e-4))
    q0, taus, tds = disturbed_problem(arm2, 0.01)
    s = plant.equilibrium_state(q0)
    with pytest.raises(StepSizeTooSmall) as info:
        plant.step(s, taus[0], DT, tds[0])
    err = info.value
    assert isinstance(err, SimulationDiverged)
    assert err.joint in arm2.joint_names and err.h < 2e-4 and err.min_step == 2e-4
    assert "min_step" in str(err) and err.joint in str(err)


@pytest.mark.parametrize(("field", "value"), [("rtol", 0.0), ("atol", -1.0), ("safety", 1.5),
                                              ("max_growth", 1.0), ("max_shrink", 0.0),
                                              ("min_step", float("nan")), ("rtol", "1e-5")])
def test_bad_step_control_names_the_field(field: str, value: object) -> None:
    with pytest.raises(ModelError, match=field):
        StepControl(**{field: value})


@pytest.mark.parametrize("substeps", [0, -1, 1.5, True])
def test_bad_substeps(arm2: Arm, substeps: object) -> None:
    with pytest.raises(ModelError, match="substeps"):
        FlexiblePlant(arm2, substeps=substeps)  # type: ignore[arg-type]


# ---------------------------------------------------------------------- stiffness
def test_explicit_rk4_at_control_period_diverges(arm2: Arm) -> None:
    """Why the implicit method: classical RK4 with one step per 1 ms sample blows up."""
    q0 = np.array([-np.pi / 2, 0.0])
    taus = open_loop_torques(arm2, q0, np.array([1.0, 0.2]), 0.2)
    s = FlexiblePlant(arm2).equilibrium_state(q0)
    with np.errstate(all="ignore"):
        xs = sub_stepped_rk4(arm2.model, arm2.transmission, s.x, taus, DT, substeps=1)
    assert not np.all(np.isfinite(xs)) or np.abs(xs).max() > 1e6


@pytest.mark.parametrize("stiffness", [1e5, 1e6])
def test_stiff_cable_stable_and_accurate(arm2: Arm, stiffness: float) -> None:
    arm = arm2.with_transmission(arm2.transmission.replace(cable_stiffness=[stiffness] * 2))
    plant = FlexiblePlant(arm)
    q0 = np.array([-np.pi / 2, 0.0])
    taus = open_loop_torques(arm, q0, np.array([1.0, 0.2]), 0.5)
    s = plant.equilibrium_state(q0)
    xs = run(plant, s, taus)
    ref = integrate_reference(arm.model, arm.transmission, s.x, taus, DT, method="Radau",
                              rtol=1e-10, atol=1e-12)
    assert np.abs(xs[:, :2] - ref[:, :2]).max() <= 1e-6


# ---------------------------------------------------------------------- rigid limit
def test_rigid_limit(arm2: Arm) -> None:
    """As the cable stiffens, the links follow the rigid arm (M + J) q̈ + C q̇ + g + f_r +
    d_m q̇ = τ_m driven by the same torque."""
    tr = arm2.transmission
    q0 = np.array([-np.pi / 2, 0.0])
    taus = open_loop_torques(arm2, q0, np.array([1.0, 0.2]), 1.0)

    def rigid(_t: float, y: np.ndarray, tau: np.ndarray) -> np.ndarray:
        q, dq = y[:2], y[2:]
        M = arm2.mass_matrix(q) + np.diag(tr.motor_inertia)
        f = (arm2.nonlinear_effects(q, dq) + tr.viscous_friction * dq
             + tr.coulomb_friction * np.tanh(dq / tr.coulomb_velocity) + tr.motor_damping * dq)
        return np.concatenate([dq, np.linalg.solve(M, tau - f)])

    y = np.concatenate([q0, np.zeros(2)])
    q_rigid = [q0]
    for tau in taus:
        y = solve_ivp(rigid, (0, DT), y, args=(tau,), rtol=1e-11, atol=1e-12,
                      method="DOP853").y[:, -1]
        q_rigid.append(y[:2])
    q_rigid = np.array(q_rigid)
    errors = []
    for k in (1e4, 1e5, 1e6):
        arm = arm2.with_transmission(tr.replace(cable_stiffness=[k, k]))
        plant = FlexiblePlant(arm)
        xs = run(plant, plant.equilibrium_state(q0), taus)
        errors.append(np.abs(xs[:, :2] - q_rigid).max())
    assert errors[0] > errors[1] > errors[2]
    assert errors[2] < 1e-3 * np.abs(q_rigid - q0).max()


# ---------------------------------------------------------------------- divergence
def test_divergence_names_joint_and_time(arm2: Arm) -> None:
    plant = FlexiblePlant(arm2)
    s = plant.equilibrium_state([0.0, 0.0])
    with pytest.raises(SimulationDiverged) as info:
        for _ in range(100):
            s = plant.step(s, np.array([0.0, 1e12]), DT)
    err = info.value
    assert err.joint in arm2.joint_names and err.t > 0
    assert "t = " in str(err) and err.joint in str(err)
