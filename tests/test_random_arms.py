"""Random serial arms (1 to 7 revolute joints) through the same load_arm path as real files:
dynamics consistency, energy of the passive plant, the proposed controller in a generous
envelope."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
from hypothesis import HealthCheck, given, settings

from cdm_arm import DefaultTransmissionWarning, FlexiblePlant, PlantState, load_arm
from cdm_arm.control import make_controller
from cdm_arm.signals.envelope import ConstantBound, Envelope
from cdm_arm.signals.trajectory import Quintic
from cdm_arm.simulation.closed_loop import simulate

from .strategies import serial_arm_urdf

SETTINGS = settings(max_examples=6, deadline=None, derandomize=True,
                    suppress_health_check=[HealthCheck.function_scoped_fixture])


def load_text(text: str, tmp_path: Path):
    path = tmp_path / "random_arm.urdf"
    path.write_text(text)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DefaultTransmissionWarning)
        return load_arm(path)


@SETTINGS
@given(serial_arm_urdf())
def test_random_arm_dynamics_consistency(tmp_path: Path, text: str) -> None:
    arm = load_text(text, tmp_path)
    n = arm.n_joints
    rng = np.random.default_rng(n)
    q, dq, ddq = rng.uniform(-2.5, 2.5, n), rng.normal(size=n), rng.normal(size=n)
    M = arm.mass_matrix(q)
    assert np.linalg.eigvalsh(M).min() > 0
    zero = np.zeros(n)
    g = arm.inverse_dynamics(q, zero, zero)
    cols = np.column_stack([arm.inverse_dynamics(q, zero, e) - g for e in np.eye(n)])
    np.testing.assert_allclose(M, cols, atol=1e-10)
    tau = arm.inverse_dynamics(q, dq, ddq)
    np.testing.assert_allclose(arm.forward_dynamics(q, dq, tau), ddq, atol=1e-6)
    h = 1e-6
    Mdot = (arm.mass_matrix(q + h * dq) - arm.mass_matrix(q - h * dq)) / (2 * h)
    N = Mdot - 2 * arm.coriolis_matrix(q, dq)
    np.testing.assert_allclose(N, -N.T, atol=1e-6 * max(1.0, np.abs(Mdot).max()))


@SETTINGS
@given(serial_arm_urdf(max_joints=5))
def test_random_arm_passive_energy(tmp_path: Path, text: str) -> None:
    arm = load_text(text, tmp_path)
    n = arm.n_joints
    z = np.zeros(n)
    arm = arm.with_transmission(arm.transmission.replace(
        motor_damping=z, cable_damping=z, viscous_friction=z, coulomb_friction=z))
    # The physics check: the order-4 method with the exact Jacobian (the default ROS34PW2, order
    # 3 and L-stable, damps the undamped plant's resolved modes by ~1e-4 of their energy over
    # 10 s: tests/test_plant.py measures it).
    plant = FlexiblePlant(arm, "rodas4")
    q0 = np.full(n, 0.4)
    s = PlantState.from_parts(0.0, q0, q0.copy(), z, z)
    e0 = plant.energy(s)
    swing = 0.0
    drift = 0.0
    for _ in range(1000):
        s = plant.step(s, z, 1e-3)
        drift = max(drift, abs(plant.energy(s) - e0))
        swing = max(swing, arm.kinetic_energy(s.q, s.dq))
    # Drift small against the kinetic energy the arm picks up while falling (measured up to
    # ~1e-5 of it over 1 s at dt = 1 ms with the default 30 Hz cable modes).
    assert drift <= 1e-4 * max(swing, 1e-3)


@SETTINGS
@given(serial_arm_urdf(max_joints=4))
def test_random_arm_proposed_controller_keeps_generous_envelope(tmp_path: Path,
                                                               text: str) -> None:
    arm = load_text(text, tmp_path)
    n = arm.n_joints
    # M_bar a tenth of each joint's rigid inertia (motor + link): with the default 30 Hz cable
    # modes a quarter already destabilises TDE on an upright 1-joint arm (measured).
    m_bar = 0.1 * (arm.transmission.motor_inertia + np.diag(arm.mass_matrix(np.zeros(n))))
    ctrl = make_controller("astmftsm", n, 1e-3, {"M_bar": m_bar.tolist(), "k1_init": 2.0,
                                                 "k3": 4.0})
    ref = Quintic(0.0, 0.2, 0.0, 1.5, n=n)
    env = Envelope(ConstantBound(0.2, n), ConstantBound(0.2, n))
    r = simulate(arm, ctrl, ref, env, duration=2.0, progress=False)
    assert r.completed, r.violation
    assert np.all(np.abs(r.e) < 0.2)


def test_three_joint_arm_with_transmission_file_default_gains(tmp_path: Path) -> None:
    """A 3-joint URDF (yaw, two pitches) with its own transmission file, through the CLI with
    the paper's default gains: every controller keeps a generous 0.3 rad envelope."""
    import json
    import subprocess
    import sys

    scenario = Path(__file__).resolve().parent / "data" / "arm3" / "scenario.toml"
    out = tmp_path / "cmp"
    proc = subprocess.run([sys.executable, "-m", "cdm_arm.cli", "compare", str(scenario),
                           "--out", str(out), "--quiet", "--no-plots"], capture_output=True,
                          text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    for ctrl in ("astmftsm", "nftsm", "tdc"):
        m = json.loads((out / ctrl / "metrics.json").read_text())
        assert m["joint_names"] == ["yaw", "pitch1", "pitch2"]
        assert m["envelope_violation"] is None and m["completed"]
        assert max(m["max_abs_error"]) < 0.01
