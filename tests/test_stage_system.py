"""The stage systems solved with the motor rows eliminated (cdm_arm.plant.stage_system, the engine's
cdm_arm.plant.kernels.schur) against the dense 4n × 4n solve: on random arms, transmissions, states,
step sizes and right-hand sides to round-off; and whole error-controlled rollouts on the
shipped arms take the same sub-steps, accepted and rejected, with either solve."""

from __future__ import annotations

import warnings
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.linalg import lu_factor, lu_solve

from cdm_arm import Arm, DefaultTransmissionWarning, FlexiblePlant, PlantState, load_arm
from cdm_arm.plant.flexible import StepControl
from cdm_arm.plant.kernels.schur import _schur_factor, _schur_solve
from cdm_arm.plant.stage_system import StageSystem, dense_jacobian

from .strategies import serial_arm_urdf

SETTINGS = settings(max_examples=25, deadline=None, derandomize=True,
                    suppress_health_check=[HealthCheck.function_scoped_fixture])
EPS = np.finfo(float).eps


def random_arm(text: str, tmp_path: Path, rng: np.random.Generator) -> Arm:
    """A random URDF with a random transmission (each constant scaled by 10^U(-1.5, 1.5))."""
    path = tmp_path / "random_arm.urdf"
    path.write_text(text)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DefaultTransmissionWarning)
        arm = load_arm(path)
    tr = arm.transmission
    n = arm.n_joints
    scale = {name: np.asarray(getattr(tr, name)) * 10.0 ** rng.uniform(-1.5, 1.5, n)
             for name in ("motor_inertia", "motor_damping", "cable_damping", "cable_stiffness",
                          "viscous_friction", "coulomb_friction")}
    return arm.with_transmission(tr.replace(**scale))


def random_point(plant: FlexiblePlant, rng: np.random.Generator, age: bool):
    """The link blocks at a random state (the link derivatives of another state when ``age``,
    as a reused Jacobian), and random torques."""
    n = plant.n
    x = np.concatenate([rng.uniform(-2.5, 2.5, 2 * n), rng.normal(0, 3, 2 * n)])
    tau_m, tau_d = rng.normal(0, 5, n), rng.normal(0, 1, n)
    links = None
    if age:
        y = np.concatenate([rng.uniform(-2.5, 2.5, 2 * n), rng.normal(0, 3, 2 * n)])
        links = plant._linearise(y, tau_m, tau_d, None)[2]
    return plant._linearise(x, tau_m, tau_d, links)[0]


@SETTINGS
@given(serial_arm_urdf(max_joints=8), st.integers(0, 2**32 - 1), st.floats(-6.0, -1.5),
       st.booleans())
def test_structured_solve_equals_the_dense_one(tmp_path: Path, text: str, seed: int,
                                               log_hg: float, age: bool) -> None:
    """k from (S1)-(S3) equals the dense solve of (I/(hγ) − ∂f/∂x) k = r to the precision
    the system's condition allows, and its residual is round-off; the engine's kernels give
    the NumPy numbers to round-off (same formulas, other summation order)."""
    rng = np.random.default_rng(seed)
    arm = random_arm(text, tmp_path, rng)
    plant = FlexiblePlant(arm, backend="numpy")
    n, hg = plant.n, 10.0**log_hg
    lin = random_point(plant, rng, age)
    a = np.eye(4 * n) / hg - dense_jacobian(lin, plant._drive)
    r = rng.normal(size=4 * n) * 10.0 ** rng.uniform(-3, 3, 4 * n)
    k_dense = np.linalg.solve(a, r)
    k = StageSystem(lin, plant._drive, hg).solve(r)
    cond = np.linalg.cond(a)
    scale = np.abs(a) @ np.abs(k) + np.abs(r)
    assert np.max(np.abs(a @ k - r) / scale) < 1e3 * EPS
    assert np.linalg.norm(k - k_dense) <= 1e2 * EPS * cond * np.linalg.norm(k_dense)

    pp = np.stack([plant._J, plant._dm, plant._ds, plant._ks, plant._Fv, plant._Fc,
                   plant._vs])
    w, piv = np.empty((3 * n + 4, n)), np.empty(n, dtype=np.int64)
    _schur_factor(pp, np.ravel(lin.ddq_dq), np.ravel(lin.ddq_dv), np.ravel(lin.minv), n, 1,
                  lin.slope_v, hg, w, piv, n)
    k_engine = r.copy()
    _schur_solve(w, piv, pp, k_engine, n)
    assert np.linalg.norm(k_engine - k) <= 1e2 * EPS * cond * np.linalg.norm(k)


class DenseStages(FlexiblePlant):
    """The NumPy plant solving its stages with the dense 4n × 4n LU (the solve before the
    structured one)."""

    def _stage_system(self, lin, hg):  # type: ignore[no-untyped-def]
        lu = lu_factor(np.eye(4 * self.n) / hg - dense_jacobian(lin, self._drive))
        return SimpleNamespace(solve=lambda r: lu_solve(lu, r))


def excited_inputs(arm: Arm, periods: int) -> tuple[PlantState, np.ndarray, np.ndarray]:
    """From rest at a bent pose: gravity holding plus steps and a chirp in every joint, and
    the paper's disturbance 0.5 cos(5 t), over ``periods`` 1 ms periods."""
    plant = FlexiblePlant(arm, backend="numpy")
    q0 = 0.3 * np.cos(np.arange(arm.n_joints))
    start = plant.equilibrium_state(q0)
    t = np.arange(periods)[:, None] * 1e-3
    hold = plant.holding_torque(q0)
    effort = np.maximum(np.abs(hold), 1.0)
    taus = hold + effort * (0.3 * np.sign(np.sin(7.0 * t + np.arange(arm.n_joints)))
                            + 0.2 * np.sin(40.0 * t * t))
    return start, taus, 0.5 * np.cos(5.0 * t) * np.ones(arm.n_joints)


@pytest.mark.parametrize("method", ["ros34pw2", "rodas4"])
def test_rollouts_take_the_same_substeps_as_with_the_dense_solve(any_arm: Arm,
                                                                  method: str) -> None:
    """Error-controlled rollouts (tolerances 1e-8, so that every arm sub-steps and rejects)
    on the shipped arms: the same accepted,
    most-per-period and rejected sub-step counts with the structured and the dense solve, in
    the NumPy plant and the compiled one, and the same states to round-off."""
    start, taus, tds = excited_inputs(any_arm, 150)
    tight = StepControl(rtol=1e-8, atol=1e-8)
    runs = [cls(any_arm, method, substeps=None, control=tight, backend=backend).rollout(
        start, taus, 1e-3, tds)
            for cls, backend in ((DenseStages, "numpy"), (FlexiblePlant, "numpy"),
                                 (FlexiblePlant, "compiled"))]
    dense = runs[0]
    assert dense.rejected > 0 and dense.substeps > len(taus)  # the error control had work
    for run in runs[1:]:
        assert (run.substeps, run.substeps_max, run.rejected) == (
            dense.substeps, dense.substeps_max, dense.rejected)
        np.testing.assert_allclose(run.x, dense.x, rtol=1e-9, atol=1e-11)

