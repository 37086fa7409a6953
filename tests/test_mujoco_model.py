"""The MuJoCo model of benchmarks/mujoco_model.py is the plant's ODE (issue 25): its
accelerations equal ``FlexiblePlant.derivative`` on random states, and MuJoCo's own RK4 follows
a tight ``FlexiblePlant.rollout``. MuJoCo is the optional extra 'bench': without it these skip;
the comparison script then says which extra to install and exits 0."""

from __future__ import annotations

import importlib.util
import sys

import numpy as np
import pytest

from cdm_arm import Arm, FlexiblePlant
from cdm_arm.plant.step_control import StepControl

from .conftest import ROOT


def _load(name: str):  # noqa: ANN202 - a module loaded from benchmarks/
    """A module of benchmarks/ (they are scripts, not a package)."""
    spec = importlib.util.spec_from_file_location(name, ROOT / "benchmarks" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


def test_accelerations_match_the_plant(any_arm: Arm) -> None:
    """q̈, θ̈ of mj_forward against FlexiblePlant.derivative, 30 random states and inputs
    (friction callback included on the paper arm): relative difference <= 1e-10."""
    pytest.importorskip("mujoco", reason="optional extra 'bench'")
    mm = _load("mujoco_model")
    assert mm.check_accelerations(any_arm, samples=30, seed=1) <= 1e-10


def test_mujoco_rk4_follows_a_tight_rollout(arm2: Arm) -> None:
    """The paper arm (stiff cable, tanh friction: the callback must run in every RK4 stage),
    50 ms of holding torque + a step, inputs held per 1 ms period: MuJoCo RK4 at 100 steps
    per period against RODAS4 at rtol = atol = 1e-12, within 1e-12 rad (without the friction
    callback 5e-5 rad)."""
    mujoco = pytest.importorskip("mujoco", reason="optional extra 'bench'")
    mm = _load("mujoco_model")
    plant = FlexiblePlant(arm2, "rodas4", substeps=None,
                          control=StepControl(rtol=1e-12, atol=1e-12))
    q0 = np.array([0.3, -0.2])
    s0 = plant.equilibrium_state(q0)
    taus = np.tile(plant.holding_torque(q0) + np.array([0.05, -0.02]), (50, 1))
    tds = np.tile(np.array([0.1, 0.05]), (50, 1))
    ref = plant.rollout(s0, taus, 1e-3, tds)
    mj = mm.load_mujoco(arm2, timestep=1e-5, integrator="RK4")
    try:
        assert mj.friction is not None
        mj.set_state(s0.x, taus[0], tds[0])
        for k in range(50):
            mj.set_state(mj.state(), taus[k], tds[k])
            mujoco.mj_step(mj.model, mj.data, nstep=100)
            assert np.abs(mj.state()[:2] - ref.x[k + 1, :2]).max() <= 1e-12
        assert np.abs(ref.x[-1, :2] - q0).max() > 1e-4  # it moved
    finally:
        mm.set_passive_callback(None)


def test_non_revolute_joints_are_refused(arm2: Arm) -> None:
    """Only revolute joints map to hinges: a joint type without one says so."""
    pytest.importorskip("mujoco", reason="optional extra 'bench'")
    mm = _load("mujoco_model")

    class Prismatic:
        def shortname(self) -> str:
            return "JointModelPX"

    with pytest.raises(ValueError, match="only revolute joints"):
        mm._axis(Prismatic())


def test_compare_without_mujoco_says_which_extra(monkeypatch: pytest.MonkeyPatch,
                                                 capsys: pytest.CaptureFixture[str]) -> None:
    """Without MuJoCo the comparison prints the extra to install and exits 0 (no traceback)."""
    monkeypatch.setitem(sys.modules, "mujoco", None)  # `import mujoco` raises ImportError
    compare = _load("mujoco_compare")
    assert compare.main([]) == 0
    out = capsys.readouterr().out
    assert "bench" in out and "pip install" in out


@pytest.mark.parametrize(("scenario", "k"), [("paper_2dof", 100), ("ur5_envelope", 4)])
def test_mujoco_closed_loop_follows_cdm_arm(scenario: str, k: int) -> None:
    """The comparison's compiled MuJoCo loop (the scenario controller's own law, its
    disturbance, inputs held per period) follows a tight cdm_arm run of the same closed loop:
    the first 0.1 s within 1e-9 rad."""
    pytest.importorskip("mujoco", reason="optional extra 'bench'")
    compare = _load("mujoco_compare")
    case = compare.Case(scenario, "astmftsm", duration=0.1)
    try:
        case.run_tight()
        _, q, _ = case.run_mujoco("RK4", k)
    finally:
        compare.mm.set_passive_callback(None)
    assert np.abs(q - case.tight).max() <= 1e-9
    assert np.abs(case.tight[-1] - case.tight[0]).max() > 1e-6  # it moved
