"""Dynamics consistency of the Pinocchio model on the 2-DOF arm, UR5 and Panda."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cdm_arm import Arm, DefaultTransmissionWarning, load_arm

from .conftest import ARM_2DOF, load_quiet


def random_q(arm: Arm, rng: np.random.Generator) -> np.ndarray:
    lo = np.maximum(arm.lower_limits, -np.pi)
    hi = np.minimum(arm.upper_limits, np.pi)
    return rng.uniform(lo, hi)


def test_joint_counts(arm2: Arm, ur5: Arm, panda: Arm) -> None:
    assert arm2.n_joints == 2 and arm2.joint_names == ("shoulder", "elbow")
    assert ur5.n_joints == 6
    assert panda.n_joints == 7
    assert all("finger" not in j for j in panda.joint_names)
    assert set(panda.locked_joints) == {"panda_finger_joint1", "panda_finger_joint2"}
    for arm in (arm2, ur5, panda):
        assert arm.lower_limits.shape == arm.upper_limits.shape == (arm.n_joints,)
        assert np.all(arm.lower_limits < arm.upper_limits)
        for field in ("motor_inertia", "cable_stiffness", "coulomb_velocity"):
            assert getattr(arm.transmission, field).shape == (arm.n_joints,)


def test_paper_transmission_loaded_from_sidecar(arm2: Arm) -> None:
    tr = arm2.transmission
    np.testing.assert_array_equal(tr.motor_inertia, [0.5, 0.2])
    np.testing.assert_array_equal(tr.motor_damping, [0.1, 0.02])
    np.testing.assert_array_equal(tr.cable_damping, [50.0, 40.0])
    np.testing.assert_array_equal(tr.cable_stiffness, [2e4, 1e4])


def test_default_transmission_warns_and_follows_rule() -> None:
    with pytest.warns(DefaultTransmissionWarning, match="default rule"):
        arm = load_arm("ur5")
    tr = arm.transmission
    m = np.maximum(np.diag(arm.mass_matrix(arm.neutral())), 1e-3)
    m_r = tr.motor_inertia * m / (tr.motor_inertia + m)
    freq = np.sqrt(tr.cable_stiffness / m_r) / (2 * np.pi)
    np.testing.assert_allclose(freq, 30.0, rtol=1e-12)


def test_gravity_acts_on_both_joints_of_2dof(arm2: Arm) -> None:
    g = arm2.gravity([0.0, 0.0])
    assert np.all(np.abs(g) > 0.1)
    # Horizontal arm: g = (m1 l1/2 + m2 (l1 + l2/2)) * 9.81 on the shoulder.
    assert g[0] == pytest.approx((0.5 * 0.15 + 0.3 * (0.3 + 0.125)) * 9.81, rel=1e-3)


@pytest.mark.parametrize("seed", range(5))
def test_crba_equals_rnea_columns(any_arm: Arm, seed: int) -> None:
    rng = np.random.default_rng(seed)
    q = random_q(any_arm, rng)
    n = any_arm.n_joints
    zero = np.zeros(n)
    g = any_arm.inverse_dynamics(q, zero, zero)
    M_cols = np.column_stack(
        [any_arm.inverse_dynamics(q, zero, np.eye(n)[i]) - g for i in range(n)]
    )
    M = any_arm.mass_matrix(q)
    np.testing.assert_allclose(M, M_cols, atol=1e-10 * max(1.0, np.abs(M).max()))
    np.testing.assert_allclose(M, M.T, atol=0)
    assert np.linalg.eigvalsh(M).min() > 0
    np.testing.assert_allclose(g, any_arm.gravity(q), atol=1e-10)


@pytest.mark.parametrize("seed", range(5))
def test_aba_inverts_rnea(any_arm: Arm, seed: int) -> None:
    rng = np.random.default_rng(100 + seed)
    q = random_q(any_arm, rng)
    dq = rng.normal(size=any_arm.n_joints)
    ddq = rng.normal(size=any_arm.n_joints)
    tau = any_arm.inverse_dynamics(q, dq, ddq)
    np.testing.assert_allclose(any_arm.forward_dynamics(q, dq, tau), ddq, atol=1e-8)


@pytest.mark.parametrize("seed", range(5))
def test_mdot_minus_2c_is_skew_and_nle(any_arm: Arm, seed: int) -> None:
    rng = np.random.default_rng(200 + seed)
    q = random_q(any_arm, rng)
    dq = rng.normal(size=any_arm.n_joints)
    h = 1e-6
    # Ṁ by central finite differences along q̇.
    Mdot = (any_arm.mass_matrix(q + h * dq) - any_arm.mass_matrix(q - h * dq)) / (2 * h)
    C = any_arm.coriolis_matrix(q, dq)
    N = Mdot - 2 * C
    scale = max(1.0, np.abs(Mdot).max())
    np.testing.assert_allclose(N, -N.T, atol=1e-6 * scale)
    # The skew form says nothing if C is wrong by a symmetric part; check Ṁ = C + Cᵀ too.
    np.testing.assert_allclose(Mdot, C + C.T, atol=1e-6 * scale)
    np.testing.assert_allclose(
        any_arm.nonlinear_effects(q, dq), C @ dq + any_arm.gravity(q), atol=1e-9 * scale
    )


@settings(max_examples=25, deadline=None, derandomize=True)
@given(st.lists(st.floats(-3.0, 3.0), min_size=7, max_size=7),
       st.lists(st.floats(-2.0, 2.0), min_size=7, max_size=7))
def test_property_dynamics_consistency(q_raw: list[float], dq_raw: list[float]) -> None:
    for arm in (_ARMS["arm2"], _ARMS["ur5"], _ARMS["panda"]):
        n = arm.n_joints
        q = np.clip(np.array(q_raw[:n]), arm.lower_limits, arm.upper_limits)
        dq = np.array(dq_raw[:n])
        M = arm.mass_matrix(q)
        assert np.linalg.eigvalsh(M).min() > 0
        ddq = arm.forward_dynamics(q, dq, np.zeros(n))
        # ABA with zero torque solves M q̈ = −(C q̇ + g).
        np.testing.assert_allclose(
            M @ ddq, -arm.nonlinear_effects(q, dq), atol=1e-8 * max(1.0, np.abs(M).max())
        )
        C = arm.coriolis_matrix(q, dq)
        np.testing.assert_allclose(C @ dq + arm.gravity(q), arm.nonlinear_effects(q, dq),
                                   atol=1e-8)


_ARMS = {"arm2": load_arm(ARM_2DOF), "ur5": load_quiet("ur5"), "panda": load_quiet("panda")}


def test_model_matches_independent_pinocchio_build(arm2: Arm) -> None:
    ref = pin.buildModelFromUrdf(str(ARM_2DOF))
    q = np.array([0.3, -0.7])
    np.testing.assert_allclose(arm2.mass_matrix(q), pin.crba(ref, ref.createData(), q), atol=1e-12)


def test_end_effector_of_2dof(arm2: Arm) -> None:
    np.testing.assert_allclose(arm2.end_effector_position([0.0, 0.0]), [0.55, 0.0, 0.5],
                               atol=1e-12)
    # Positive q lifts the arm (rotation about −y).
    assert arm2.end_effector_position([0.5, 0.0])[2] > 0.5
