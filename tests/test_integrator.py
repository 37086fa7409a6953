"""The plant's integrator across engines (issue 12) and the compiled plant (issue 13, item 5):
error-controlled sub-steps equal in the NumPy plant, the fused engine (native and Python-call
paths) and the compiled FlexiblePlant.step / rollout; sub-step counts recorded; the
[integrator] scenario table."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from cdm_arm import FlexiblePlant, PlantState, ScenarioError, SimulationDiverged, load_scenario
from cdm_arm.engine import Element, Engine, simulate_fast
from cdm_arm.errors import StepSizeTooSmall
from cdm_arm.experiment.scenario import run_scenario, scenario_from_mapping
from cdm_arm.plant.step_control import StepControl
from cdm_arm.simulation.closed_loop import simulate

ROOT = Path(__file__).resolve().parent.parent
PAPER = ROOT / "benchmarks" / "paper_2dof.toml"
DT = 1e-3


def short_paper(duration: float = 0.6):
    return replace(load_scenario(PAPER), duration=duration)


def disturbed(arm, duration: float):
    """From rest hanging down, sinusoidal torques and the paper's disturbance (issue 12)."""
    q0 = np.array([-np.pi / 2, 0.0])
    t = np.arange(round(duration / DT)) * DT
    taus = arm.gravity(q0) + np.array([1.0, 0.2]) * np.sin(2 * np.pi * 0.4 * t)[:, None]
    return q0, taus, 0.5 * np.cos(5.0 * t)[:, None] * np.ones(2)


@pytest.mark.parametrize(("method", "substeps"), [("ros34pw2", None), ("rodas4", None),
                                                  ("rodas3", None), ("ros34pw2", 2)])
def test_fused_engine_equals_reference_engine(method: str, substeps: int | None) -> None:
    """Same trajectory to round-off and the same sub-step counts in meta.integrator."""
    inp = {**short_paper().simulation_inputs("astmftsm"), "progress": False}
    inp["plant"] = FlexiblePlant(inp["arm"], method, substeps)
    ref = simulate(**inp)
    fast = simulate_fast(**inp)
    assert np.abs(fast.q - ref.q).max() < 1e-12
    np.testing.assert_allclose(fast.tau_m, ref.tau_m, rtol=0, atol=1e-9)
    assert fast.meta["integrator"] == ref.meta["integrator"]
    info = ref.meta["integrator"]
    assert info["method"] == method and info["substeps_total"] >= len(ref.t) - 1
    if substeps is None:  # the disturbance switched on at t = 0: sub-steps in period 0
        assert info["substeps_max_per_period"] > 2 and info["mode"] == "error-controlled"


def test_python_call_path_equals_native_path() -> None:
    """The engine without the native shim (Pinocchio from Python) takes the same sub-steps."""
    sc = short_paper(0.3)
    inp = sc.simulation_inputs("tdc")
    runs = []
    for native in (True, False):
        el = Element(inp["arm"], inp["controller"], inp["disturbance"])
        eng = Engine([el], inp["reference"], inp["envelope"], inp["duration"], inp["dt"],
                     inp["reference"](0.0).q.copy(), record=True, parallel=False,
                     native=native, substeps=None)
        eng.run()
        runs.append((eng.REC[0].copy(), eng.integrator(0)))
    assert np.abs(runs[0][0] - runs[1][0]).max() < 1e-12
    assert runs[0][1] == runs[1][1] and runs[0][1]["substeps_max_per_period"] > 2


@pytest.mark.parametrize(("substeps", "reuse"), [(None, None), (1, None), (None, 0), (1, 3)])
def test_compiled_plant_equals_numpy_plant(arm2, substeps: int | None,
                                           reuse: int | None) -> None:
    """FlexiblePlant.step / rollout on the engine's kernels: the NumPy step's numbers to
    round-off, the same sub-steps (with the link derivatives reused or not)."""
    q0, taus, tds = disturbed(arm2, 0.3)
    compiled = FlexiblePlant(arm2, substeps=substeps, jacobian_reuse=reuse)
    numpy = FlexiblePlant(arm2, substeps=substeps, backend="numpy", jacobian_reuse=reuse)
    s0 = compiled.equilibrium_state(q0)
    a, b = compiled.rollout(s0, taus, DT, tds), numpy.rollout(s0, taus, DT, tds)
    assert np.abs(a.x - b.x).max() < 1e-11
    assert (a.substeps, a.substeps_max, a.rejected) == (b.substeps, b.substeps_max, b.rejected)
    np.testing.assert_allclose(a.t, s0.t + np.arange(len(taus) + 1) * DT)
    s = s0
    for k in range(20):
        s = compiled.step(s, taus[k], DT, tds[k])
    np.testing.assert_array_equal(s.x, a.x[20])
    assert s.t == pytest.approx(20 * DT)


class CountingLinks(FlexiblePlant):
    """The NumPy plant counting its computeABADerivatives calls (fresh link derivatives)."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, backend="numpy", **kwargs)
        self.fresh = 0

    def _linearise(self, x, tau_m, tau_d, links):  # type: ignore[no-untyped-def]
        self.fresh += links is None
        return super()._linearise(x, tau_m, tau_d, links)


def test_memory_serves_only_a_continuing_step(arm2) -> None:
    """The integrator's memory (link derivatives, the carried first sub-step) serves the next
    step only when it starts where the last one ended: stepping again from an earlier state
    gives the same numbers as a plant that never stepped, in both backends; a continuing
    loop evaluates the link derivatives once per DEFAULT_JACOBIAN_REUSE steps."""
    from cdm_arm.plant.flexible import DEFAULT_JACOBIAN_REUSE

    q0, taus, tds = disturbed(arm2, 0.3)
    for backend in ("compiled", "numpy"):
        plant = FlexiblePlant(arm2, backend=backend)
        s0 = plant.equilibrium_state(q0)
        s = s0
        for k in range(120):
            s = plant.step(s, taus[k], DT, tds[k])
        again = plant.step(s0, taus[0], DT, tds[0])  # not a continuation: memory forgotten
        fresh = FlexiblePlant(arm2, backend=backend).step(s0, taus[0], DT, tds[0])
        np.testing.assert_array_equal(again.x, fresh.x)
        later = PlantState(1.0, s.x)  # the same state at another time: not a continuation
        np.testing.assert_array_equal(plant.step(later, taus[5], DT, tds[5]).x,
                                      FlexiblePlant(arm2, backend=backend).step(
                                          later, taus[5], DT, tds[5]).x)
        # Another state at the time the last step ended: not a continuation either.
        s = plant.step(s, taus[6], DT, tds[6])
        moved = PlantState(s.t, s.x + np.r_[1e-9, np.zeros(s.x.size - 1)])
        np.testing.assert_array_equal(plant.step(moved, taus[7], DT, tds[7]).x,
                                      FlexiblePlant(arm2, backend=backend).step(
                                          moved, taus[7], DT, tds[7]).x)
    counting = CountingLinks(arm2)
    s = counting.equilibrium_state(q0)
    for k in range(250):
        s = counting.step(s, taus[k], DT, tds[k])
    assert counting.jacobian_reuse == DEFAULT_JACOBIAN_REUSE
    # Every DEFAULT_JACOBIAN_REUSE accepted sub-steps, plus one after each rejected sub-step
    # that started from older derivatives.
    assert 250 // DEFAULT_JACOBIAN_REUSE <= counting.fresh <= 250 // DEFAULT_JACOBIAN_REUSE + 8


@pytest.mark.parametrize(("value", "match"), [(-1, "integer >= 0"), (2.5, "integer >= 0"),
                                              (True, "integer >= 0")])
def test_bad_jacobian_reuse(arm2, value, match) -> None:
    from cdm_arm.errors import ModelError

    with pytest.raises(ModelError, match=match) as info:
        FlexiblePlant(arm2, jacobian_reuse=value)
    assert info.value.field == "jacobian_reuse"
    with pytest.raises(ModelError, match="W-method"):
        FlexiblePlant(arm2, "rodas4", jacobian_reuse=10)


def test_compiled_plant_errors(arm2) -> None:
    plant = FlexiblePlant(arm2)
    s = plant.equilibrium_state([0.0, 0.0])
    with pytest.raises(SimulationDiverged) as info:
        plant.rollout(s, np.tile([0.0, 1e12], (100, 1)), DT)
    assert info.value.joint in arm2.joint_names and info.value.t > 0
    tight = FlexiblePlant(arm2, control=StepControl(rtol=1e-12, atol=1e-12, min_step=2e-4))
    q0, taus, tds = disturbed(arm2, 0.01)
    with pytest.raises(StepSizeTooSmall, match="min_step"):
        tight.step(tight.equilibrium_state(q0), taus[0], DT, tds[0])
    with pytest.raises(Exception, match="tau_m"):
        plant.rollout(s, np.zeros((5, 3)), DT)
    with pytest.raises(Exception, match="backend"):
        FlexiblePlant(arm2, backend="gpu")


def test_integrator_table_of_a_scenario(tmp_path: Path) -> None:
    """[integrator] reaches both engines; metrics.json records the sub-steps taken."""
    base = short_paper(0.3)
    sc = replace(base, data={**base.data, "integrator": {"method": "rodas3", "rtol": 1e-6,
                                                           "atol": 1e-6}})
    plant = sc.build_plant(sc.build_arm())
    assert plant.tableau.name == "rodas3" and plant.control.rtol == 1e-6
    res = run_scenario(sc, "tdc", engine="fast", progress=False)
    res.save(tmp_path / "run")
    meta = json.loads((tmp_path / "run" / "metrics.json").read_text())["meta"]
    assert meta["integrator"]["method"] == "rodas3"
    assert meta["integrator"]["substeps_total"] >= 300
    fixed = replace(base, data={**base.data, "integrator": {"substeps": 2}})
    assert run_scenario(fixed, "tdc", engine="fast", progress=False).meta["integrator"][
        "substeps_total"] == 600


@pytest.mark.parametrize(("table", "key"), [
    ({"method": "euler"}, "integrator.method"), ({"rtol": -1.0}, "integrator.rtol"),
    ({"substeps": 0}, "integrator.substeps"), ({"substeps": 2, "atol": 1e-6},
                                               "integrator.substeps"),
    ({"jacobian_reuse": -3}, "integrator.jacobian_reuse"),
    ({"method": "rodas4", "jacobian_reuse": 20}, "integrator.jacobian_reuse"),
])
def test_bad_integrator_table(table: dict, key: str) -> None:
    sc = load_scenario(PAPER)
    with pytest.raises(ScenarioError) as info:
        replace(sc, data={**sc.data, "integrator": table}).validate()
    assert info.value.key == key and info.value.source == sc.source


def test_unknown_integrator_key() -> None:
    data = {**load_scenario(PAPER).data, "integrator": {"tolerance": 1e-6}}
    with pytest.raises(ScenarioError) as info:
        scenario_from_mapping(data)
    assert info.value.key == "integrator.tolerance"
