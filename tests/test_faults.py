"""Noise and faults in the loop: encoder noise (seeded) and the TDE filter, saturation,
payload change, stiffness drop, dropped and delayed samples, divergence, determinism."""

from __future__ import annotations

import copy
import dataclasses
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from cdm_arm import SimulationDiverged, load_arm
from cdm_arm.control import make_controller
from cdm_arm.experiment.scenario import Scenario, load_scenario, run_scenario
from cdm_arm.signals.trajectory import Quintic
from cdm_arm.simulation.closed_loop import Faults, simulate
from cdm_arm.simulation.result import SimulationResult

from .conftest import ARM_2DOF, ROOT

PAPER = ROOT / "benchmarks" / "paper_2dof.toml"


@pytest.fixture(scope="module")
def paper() -> Scenario:
    return load_scenario(PAPER)


def run(sc: Scenario, ctrl: str, faults: dict, duration: float = 3.0,
        gains: dict | None = None) -> SimulationResult:
    data = copy.deepcopy(sc.data)
    data["faults"] = faults
    if gains:
        data["controllers"][ctrl].update(gains)
    s2 = dataclasses.replace(sc, data=data, duration=duration, _arm_cache=sc._arm_cache)
    return run_scenario(s2, ctrl, progress=False)


def assert_finite(r: SimulationResult) -> None:
    for name, arr in r.arrays().items():
        assert np.all(np.isfinite(arr)) or name in ("env_low", "env_high"), name


def test_noise_is_seeded_and_bit_identical(paper: Scenario) -> None:
    a = run(paper, "astmftsm", {"noise_std": 1e-5, "seed": 3})
    b = run(paper, "astmftsm", {"noise_std": 1e-5, "seed": 3})
    c = run(paper, "astmftsm", {"noise_std": 1e-5, "seed": 4})
    for name in a.arrays():
        np.testing.assert_array_equal(a.arrays()[name], b.arrays()[name])
    assert not np.array_equal(a.tau_m, c.tau_m)
    clean = run(paper, "astmftsm", {})
    assert not np.array_equal(a.tau_m, clean.tau_m)
    assert a.meta["faults"]["noise_std"] == 1e-5


@pytest.mark.parametrize("ctrl", ["astmftsm", "nftsm", "tdc"])
def test_tde_filter_reduces_chattering_under_noise(paper: Scenario, ctrl: str) -> None:
    noisy = run(paper, ctrl, {"noise_std": 1e-5, "seed": 1})
    filtered = run(paper, ctrl, {"noise_std": 1e-5, "seed": 1}, gains={"tde_filter_hz": 30.0})
    assert noisy.completed and filtered.completed
    tv_noisy = np.array(noisy.metrics()["torque_variation"])
    tv_filtered = np.array(filtered.metrics()["torque_variation"])
    assert np.all(tv_filtered < 0.3 * tv_noisy)  # measured: about 0.1
    assert np.all(np.sqrt(np.mean(filtered.e**2, axis=0)) < 1e-3)


def test_torque_saturation(paper: Scenario) -> None:
    limit = np.array([2.0, 0.8])
    for ctrl in ("astmftsm", "nftsm"):
        r = run(paper, ctrl, {"torque_limit": limit.tolist()})
        assert np.all(np.abs(r.tau_m) <= limit + 1e-12)
        assert_finite(r)
        # 2 N·m cannot hold the arm up (gravity needs ~2.8): the run says where it failed.
        assert r.violation is not None and r.violation.joint == "shoulder"


def test_payload_change_and_stiffness_drop(paper: Scenario) -> None:
    r = run(paper, "astmftsm", {"payload_change": [1.0, 0.5], "stiffness_drop": [2.0, 0.1]})
    assert r.completed
    assert_finite(r)
    before, after = r.tau_m[(r.t > 0.5) & (r.t < 0.99), 0], r.tau_m[r.t > 1.5, 0]
    # 0.5 kg at 0.55 m adds ~2 N·m of gravity torque on the shoulder.
    assert after.mean() - before.mean() > 1.5


def test_dropped_and_delayed_samples(paper: Scenario) -> None:
    dropped = list(range(1000, 1020))
    r = run(paper, "astmftsm", {"dropped_samples": dropped,
                                "delayed_samples": list(range(1500, 1530, 3))})
    assert r.completed
    held = r.tau_m[999 : 1020]
    np.testing.assert_array_equal(held, np.repeat(held[:1], len(held), axis=0))
    assert not np.array_equal(r.tau_m[1020], r.tau_m[1019])


def test_bad_faults_are_input_errors() -> None:
    from cdm_arm.errors import ScenarioError

    with pytest.raises(ScenarioError, match="faults.noise_std"):
        Faults(noise_std=-1.0)
    with pytest.raises(ScenarioError, match="faults.torque_limit"):
        Faults(torque_limit=[0.0, 1.0])
    with pytest.raises(ScenarioError, match="faults.stiffness_drop"):
        Faults(stiffness_drop=(1.0, 0.0))


def test_divergence_stops_with_partial_result() -> None:
    arm = load_arm(ARM_2DOF)
    ctrl = make_controller("tdc", 2, 1e-3, {"M_bar": 5.0})  # TDE unstable: M_bar >> 2 (J + M)
    with pytest.raises(SimulationDiverged) as info:
        simulate(arm, ctrl, Quintic(0.0, 0.5, 0.0, 1.0, n=2), duration=1.0, progress=False)
    err = info.value
    assert err.variable in ("tau_m", "q", "dq", "theta", "dtheta")
    assert err.joint in arm.joint_names and err.step is not None and err.t > 0
    partial = err.partial_result
    assert isinstance(partial, SimulationResult) and 0 < len(partial.t) <= err.step
    assert_finite(partial)


def test_divergence_through_cli_saves_partial(tmp_path: Path) -> None:
    text = PAPER.read_text().replace('arm = "../urdf/', f'arm = "{ROOT}/urdf/')
    text = text.replace("duration = 20.0", "duration = 1.0").replace(
        "[controllers.tdc]\nM_bar = 0.12", "[controllers.tdc]\nM_bar = 5.0")
    sc = tmp_path / "diverge.toml"
    sc.write_text(text)
    out = tmp_path / "out"
    proc = subprocess.run([sys.executable, "-m", "cdm_arm.cli", "run", str(sc), "--controller",
                           "tdc", "--out", str(out), "--quiet"], capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 4, proc.stderr
    assert "diverged" in proc.stderr and "Traceback" not in proc.stderr
    assert (out / "metrics.json").is_file() and (out / "trajectory.npz").is_file()
    partial = SimulationResult.load(out)
    assert partial.diverged and np.all(np.isfinite(partial.q))


def test_cli_runs_are_bit_identical(tmp_path: Path) -> None:
    text = (ROOT / "benchmarks" / "paper_2dof_noise.toml").read_text().replace(
        'arm = "../urdf/', f'arm = "{ROOT}/urdf/').replace("duration = 20.0", "duration = 1.0")
    sc = tmp_path / "noise.toml"
    sc.write_text(text)
    outs = []
    for i in range(2):
        out = tmp_path / f"run{i}"
        proc = subprocess.run([sys.executable, "-m", "cdm_arm.cli", "run", str(sc),
                               "--controller", "astmftsm_lpf", "--out", str(out), "--quiet",
                               "--no-plots"], capture_output=True, text=True, timeout=300)
        assert proc.returncode == 0, proc.stderr
        outs.append(np.load(out / "trajectory.npz"))
    for name in outs[0].files:
        np.testing.assert_array_equal(outs[0][name], outs[1][name])
