"""The closed loop on the paper's case and beyond: envelope kept at every sample, baselines
track, metrics agree with the arrays, determinism, violation handling, input errors."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from cdm_arm import ScenarioError, load_arm
from cdm_arm.control import make_controller
from cdm_arm.experiment.scenario import Scenario, load_scenario, run_scenario
from cdm_arm.signals.envelope import ConstantBound, Envelope
from cdm_arm.signals.trajectory import Quintic
from cdm_arm.simulation.closed_loop import simulate
from cdm_arm.simulation.result import SimulationResult

from .conftest import ARM_2DOF, ROOT

PAPER = ROOT / "benchmarks" / "paper_2dof.toml"
UR5 = ROOT / "benchmarks" / "ur5_envelope.toml"


@pytest.fixture(scope="module")
def paper() -> Scenario:
    return load_scenario(PAPER)


@pytest.fixture(scope="module")
def paper_runs(paper: Scenario) -> dict[str, SimulationResult]:
    return {name: run_scenario(paper, name, progress=False) for name in ("astmftsm", "nftsm",
                                                                          "tdc")}


def test_proposed_keeps_envelope_at_every_sample(paper_runs: dict[str, SimulationResult]) -> None:
    r = paper_runs["astmftsm"]
    assert r.completed and r.violation is None
    assert len(r.t) == 20001 and r.t[-1] == pytest.approx(20.0)
    assert np.all(-r.env_low < r.e) and np.all(r.e < r.env_high)
    for name in ("q", "dq", "e", "tau_m", "S", "k1"):
        assert np.all(np.isfinite(getattr(r, name)))


@pytest.mark.parametrize("name", ["nftsm", "tdc"])
def test_baselines_track(paper_runs: dict[str, SimulationResult], name: str) -> None:
    r = paper_runs[name]
    assert r.reached_end
    rms = np.sqrt(np.mean(r.e**2, axis=0))
    assert np.all(rms < 1e-2)


def test_paper_claims_smaller_error(paper_runs: dict[str, SimulationResult]) -> None:
    p, b = paper_runs["astmftsm"].metrics(), paper_runs["nftsm"].metrics()
    assert all(a < c for a, c in zip(p["rms_error"], b["rms_error"], strict=True))


def test_metrics_agree_with_saved_arrays(paper_runs: dict[str, SimulationResult],
                                         tmp_path: Path) -> None:
    r = paper_runs["astmftsm"]
    r.save(tmp_path)
    m = json.loads((tmp_path / "metrics.json").read_text())
    with np.load(tmp_path / "trajectory.npz") as z:
        e, tau, t = z["e"], z["tau_m"], z["t"]
        lo, hi = z["env_low"], z["env_high"]
        np.testing.assert_array_equal(z["e"], z["q"] - z["q_ref"])
        assert [str(s) for s in z["joint_names"]] == ["shoulder", "elbow"]
    np.testing.assert_allclose(m["rms_error"], np.sqrt((e**2).mean(axis=0)), rtol=1e-12)
    np.testing.assert_allclose(m["max_abs_error"], np.abs(e).max(axis=0), rtol=1e-12)
    np.testing.assert_allclose(m["final_abs_error"], np.abs(e[-1]), rtol=1e-12)
    np.testing.assert_allclose(m["peak_torque"], np.abs(tau).max(axis=0), rtol=1e-12)
    np.testing.assert_allclose(m["rms_torque"], np.sqrt((tau**2).mean(axis=0)), rtol=1e-12)
    np.testing.assert_allclose(m["torque_variation"],
                               np.abs(np.diff(tau, axis=0)).sum(axis=0) / (t[-1] - t[0]))
    np.testing.assert_allclose(m["envelope_min_margin"],
                               np.minimum(hi - e, e + lo).min(axis=0), rtol=1e-12)
    assert m["envelope_violation"] is None
    thr = m["convergence_threshold"]
    for j, tc in enumerate(m["convergence_time"]):
        after = t >= tc
        assert np.all(np.abs(e[after, j]) < thr)
    loaded = SimulationResult.load(tmp_path)
    np.testing.assert_array_equal(loaded.q, r.q)


def test_same_scenario_twice_gives_identical_arrays(paper: Scenario) -> None:
    short = dataclasses.replace(paper, duration=1.5, _arm_cache=[])
    a = run_scenario(short, "astmftsm", progress=False).arrays()
    b = run_scenario(short, "astmftsm", progress=False).arrays()
    for name in a:
        np.testing.assert_array_equal(a[name], b[name])


def test_decoupled_variant_runs_clean(paper: Scenario) -> None:
    data = json.loads(json.dumps(paper.data))
    data["controllers"]["astmftsm"]["decoupled"] = True
    sc = dataclasses.replace(paper, data=data, duration=6.0, _arm_cache=[])
    r = run_scenario(sc, "astmftsm", progress=False)
    assert r.completed
    assert r.k1.shape == (6001, 2) and not np.array_equal(r.k1[:, 0], r.k1[:, 1])


def test_ur5_scenario_runs_clean() -> None:
    sc = load_scenario(UR5)
    r = run_scenario(sc, "astmftsm", progress=False)
    assert r.completed and r.e.shape[1] == 6
    assert np.all(-r.env_low < r.e) and np.all(r.e < r.env_high)


# ---------------------------------------------------------------------- violation, inputs
def _tight(arm, width: float) -> Envelope:
    n = arm.n_joints
    return Envelope(ConstantBound(width, n), ConstantBound(width, n))


def test_violation_stops_the_run_at_that_sample() -> None:
    arm = load_arm(ARM_2DOF)
    ref = Quintic(0.0, 0.7, 0.0, 1.0, n=2)
    c = make_controller("astmftsm", 2, 1e-3, {"k1_init": 0.3, "k3": 0.5})
    r = simulate(arm, c, ref, _tight(arm, 2e-6), duration=2.0, progress=False,
                 disturbance=lambda t: np.array([2.0, 2.0]))
    assert r.violation is not None and not r.completed
    v = r.violation
    k = len(r.t) - 1
    assert r.t[k] == pytest.approx(v.t)
    j = r.joint_names.index(v.joint)
    assert r.e[k, j] == v.error and not (-r.env_low[k, j] < v.error < r.env_high[k, j])
    assert np.all(r.inside_envelope()[:-1])  # every earlier sample was inside
    for name in ("q", "e", "tau_m", "S"):
        assert np.all(np.isfinite(getattr(r, name)))
    m = r.metrics()
    assert m["envelope_violation"]["joint"] == v.joint
    assert min(m["envelope_min_margin"]) < 0


def test_baseline_only_measures_the_envelope() -> None:
    arm = load_arm(ARM_2DOF)
    ref = Quintic(0.0, 0.7, 0.0, 1.0, n=2)
    r = simulate(arm, make_controller("tdc", 2, 1e-3), ref, _tight(arm, 1e-6), duration=1.0,
                 progress=False)
    assert r.violation is not None and r.reached_end and not r.completed


def test_initial_error_outside_envelope_is_an_input_error() -> None:
    arm = load_arm(ARM_2DOF)
    ref = Quintic(0.0, 0.7, 0.0, 1.0, n=2)
    with pytest.raises(ScenarioError, match="initial error of joint 'shoulder'.*outside"):
        simulate(arm, make_controller("astmftsm", 2, 1e-3), ref, _tight(arm, 0.01),
                 duration=1.0, q0=np.array([0.05, 0.0]), progress=False)


def test_envelope_infeasible_for_joint_limits() -> None:
    arm = load_arm(ARM_2DOF)
    ref = Quintic(0.0, 3.1, 0.0, 1.0, n=2)
    with pytest.raises(ScenarioError, match="infeasible for the joint limits of 'shoulder'"):
        simulate(arm, make_controller("astmftsm", 2, 1e-3), ref, _tight(arm, 0.1),
                 duration=2.0, progress=False)


@pytest.mark.parametrize(("duration", "dt", "match"), [
    (0.0, 1e-3, "duration"), (1.0, 0.0, "control period"), (1.0, 2.0, "control period"),
])
def test_bad_timing(duration: float, dt: float, match: str) -> None:
    arm = load_arm(ARM_2DOF)
    with pytest.raises(ScenarioError, match=match):
        simulate(arm, make_controller("tdc", 2, 1e-3), Quintic(0, 1, 0, 1, n=2),
                 duration=duration, dt=dt, progress=False)


def test_panda_scenario_runs_clean() -> None:
    """Seven joints (Panda, fingers locked) with per-joint envelopes, on the fast engine."""
    sc = load_scenario(ROOT / "benchmarks" / "panda_envelope.toml")
    for ctrl in ("astmftsm", "nftsm", "tdc"):
        r = run_scenario(sc, ctrl, progress=False, engine="fast")
        assert r.completed and r.e.shape == (8001, 7), (ctrl, r.violation)
