"""The multistep method abm6 (cdm_arm.plant.multistep, kernels/adams.py): its weights, its
accuracy against a tight RODAS4 run (open loop through Coulomb reversals and disturbance
steps, closed loop on UR5 and Panda), its selection (a stiff arm runs the fallback alone) and
the compiled plant's step loop equal to its rollout."""

from __future__ import annotations

import warnings
from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest

from cdm_arm import Arm, FlexiblePlant, ModelError
from cdm_arm.engine import simulate_fast
from cdm_arm.experiment.scenario import load_scenario
from cdm_arm.plant.multistep import MULTISTEP, adams_weights
from cdm_arm.plant.step_control import StepControl

ROOT = Path(__file__).resolve().parent.parent
DT = 1e-3
TIGHT = StepControl(rtol=1e-12, atol=1e-12)


def tight(arm: Arm) -> FlexiblePlant:
    return FlexiblePlant(arm, "rodas4", substeps=None, control=TIGHT)


@pytest.mark.parametrize("order", [2, 4, 6])
def test_weights_integrate_polynomials_exactly(order: int) -> None:
    ab, am, milne = adams_weights(order)
    for k in range(order):  # ∫_0^1 s^k ds on the nodes 0, −1, … and 1, 0, −1, …
        assert np.dot(ab, [(-j) ** k for j in range(order)]) == pytest.approx(1 / (k + 1))
        nodes = [1] + [-j for j in range(order - 1)]
        assert np.dot(am, [x**k for x in nodes]) == pytest.approx(1 / (k + 1))
    if order == 6:  # Milne's factor from the classical constants 19087/60480, −863/60480
        assert milne == pytest.approx(float(Fraction(-863, 19087 + 863)), rel=1e-12)


def test_open_loop_through_reversals_and_disturbance_steps(ur5: Arm) -> None:
    """UR5 with Coulomb friction (velocity reversals every ~0.3 s) and two steps of τ_d: the
    error estimate sends the steps it cannot take to the fallback; the result stays within
    2e-9 rad of RODAS4 at 1e-12 (2.7e-10 measured)."""
    n = ur5.n_joints
    arm = ur5.with_transmission(ur5.transmission.replace(
        coulomb_friction=np.full(n, 0.01), viscous_friction=np.full(n, 0.01)))
    q0 = np.array([0.0, -1.2, 1.0, -1.0, 0.5, 0.3])
    t = np.arange(2000) * DT
    taus = arm.gravity(q0) + 0.3 * np.diag(arm.mass_matrix(q0)) * np.sin(3 * np.pi * t)[:, None]
    tds = np.zeros_like(taus)
    tds[700:, 1], tds[1300:, 2] = 3.0, -2.0
    plant = FlexiblePlant(arm, "abm6")
    s0 = plant.equilibrium_state(q0)
    assert MULTISTEP["abm6"].selects(plant, s0.x, DT)
    ref = tight(arm).rollout(s0, taus, DT, tds)
    out = plant.rollout(s0, taus, DT, tds)
    assert np.count_nonzero(np.diff(np.sign(ref.dq), axis=0)) > 20  # reversals happened
    assert np.abs(out.x[:, : 2 * n] - ref.x[:, : 2 * n]).max() <= 2e-9
    # The same periods one FlexiblePlant.step at a time: the same kernels, the same numbers.
    s = s0
    for k in range(300):
        s = plant.step(s, taus[k], DT, tds[k])
    assert np.array_equal(s.x, out.x[300])


@pytest.mark.parametrize("name", ["ur5_envelope", "panda_envelope"])
def test_closed_loop_matches_tight_run(name: str) -> None:
    """The scenario's closed loop for 1 s (the start, where the disturbance switches on and
    the law's transient is strongest): within 2e-9 rad of the tight run (2e-10 measured; the
    default ROS34PW2 is 1e-7 off, MuJoCo RK4 at 1 ms 1e-8 over the whole move)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sc = load_scenario(ROOT / "benchmarks" / f"{name}.toml")
        inp = {**sc.simulation_inputs("astmftsm"), "progress": False, "duration": 1.0}
    arm = inp["arm"]
    ref = simulate_fast(**{**inp, "plant": tight(arm)})
    res = simulate_fast(**{**inp, "plant": FlexiblePlant(arm, "abm6")})
    meta = res.meta["integrator"]
    assert meta["method"] == "abm6" and meta["multistep_selected"]
    assert meta["multistep_steps"] >= 980  # one step a period after the first five, most
    assert np.abs(res.q - ref.q).max() <= 2e-9


def test_stiff_arm_runs_the_fallback_alone(arm2: Arm) -> None:
    """The paper's 2-DOF arm (h |λ|max = 23 at 1 ms) is not selected: its results are the
    fallback's (RODAS4), bit for bit."""
    q0 = np.array([-np.pi / 2, 0.0])
    plant = FlexiblePlant(arm2, "abm6")
    s0 = plant.equilibrium_state(q0)
    assert MULTISTEP["abm6"].stiffness(plant, s0.x, DT) > 10.0
    assert not MULTISTEP["abm6"].selects(plant, s0.x, DT)
    taus = arm2.gravity(q0) + np.array([1.0, 0.3]) * np.sin(np.arange(300) * DT * 8.0)[:, None]
    out = plant.rollout(s0, taus, DT)
    fallback = FlexiblePlant(arm2, "rodas4").rollout(s0, taus, DT)
    assert np.array_equal(out.x, fallback.x)
    assert plant.describe()["fallback"] == "rodas4"


def test_bad_inputs(arm2: Arm) -> None:
    plant = FlexiblePlant(arm2, "abm6")
    with pytest.raises(ModelError, match="dt must be"):
        MULTISTEP["abm6"].selects(plant, plant.equilibrium_state([0.0, 0.0]).x, 0.0)
    with pytest.raises(ModelError, match="abm6"):
        FlexiblePlant(arm2, "abm7")
