"""`cdm-arm run` / `compare` and the scenario schema: exit codes, files, one-line errors."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from cdm_arm.cli import main
from cdm_arm.errors import ScenarioError
from cdm_arm.scenario import load_scenario

from .conftest import ROOT

PAPER = ROOT / "benchmarks" / "paper_2dof.toml"


def short_scenario(tmp_path: Path, replace: dict[str, str] | None = None,
                   duration: float = 1.0) -> Path:
    text = PAPER.read_text().replace('arm = "../urdf/', f'arm = "{ROOT}/urdf/')
    text = text.replace("duration = 20.0", f"duration = {duration}")
    for old, new in (replace or {}).items():
        assert old in text, old
        text = text.replace(old, new)
    path = tmp_path / "scenario.toml"
    path.write_text(text)
    return path


def run_cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "cdm_arm.cli", *args], capture_output=True,
                          text=True, timeout=600)


def test_run_writes_files_and_exits_0(tmp_path: Path) -> None:
    sc = short_scenario(tmp_path)
    out = tmp_path / "run"
    assert main(["run", str(sc), "--controller", "astmftsm", "--out", str(out), "--quiet"]) == 0
    m = json.loads((out / "metrics.json").read_text())
    for key in ("rms_error", "max_abs_error", "final_abs_error", "convergence_time",
                "rms_torque", "peak_torque", "torque_variation", "envelope_min_margin",
                "envelope_violation", "wall_time_s", "real_time_factor"):
        assert key in m
    assert m["envelope_violation"] is None and len(m["rms_error"]) == 2
    with np.load(out / "trajectory.npz") as z:
        for name in ("t", "q", "dq", "q_ref", "dq_ref", "e", "tau_m", "env_low", "env_high"):
            assert z[name].shape[0] == 1001
        np.testing.assert_allclose(m["rms_error"], np.sqrt((z["e"] ** 2).mean(axis=0)))
    for png in ("tracking.png", "error.png", "torque.png"):
        assert (out / png).stat().st_size > 1000


def test_run_exits_3_on_violation_and_still_writes(tmp_path: Path) -> None:
    sc = short_scenario(tmp_path, {"a = 0.1\nb = 0.04\nc = 0.0001": "a = 0.0\nb = 0.0\nc = 1e-7",
                                   "amplitude = 0.5": "amplitude = 3.0"})
    out = tmp_path / "run"
    assert main(["run", str(sc), "--controller", "astmftsm", "--out", str(out), "--quiet"]) == 3
    m = json.loads((out / "metrics.json").read_text())
    assert set(m["envelope_violation"]) == {"joint", "t", "error", "bound"}
    with np.load(out / "trajectory.npz") as z:
        assert z["t"][-1] == pytest.approx(m["envelope_violation"]["t"])


def test_compare_writes_report_and_figures(tmp_path: Path) -> None:
    sc = short_scenario(tmp_path, duration=6.0)
    out = tmp_path / "cmp"
    assert main(["compare", str(sc), "--out", str(out), "--quiet", "--no-plots"]) == 0
    report = (out / "report.md").read_text()
    assert "| astmftsm | shoulder |" in report and "The paper's claims" in report
    for name in ("astmftsm", "nftsm", "tdc"):
        assert (out / name / "metrics.json").is_file()
    figs = sorted(p.name for p in out.glob("fig*.png"))
    assert len(figs) == 6 and "fig2_error_shoulder.png" in figs
    assert (out / "error_envelope.png").is_file()


@pytest.mark.parametrize(("replace", "words"), [
    ({'name = "paper_2dof"': 'name = "paper_2dof"\ncolour = "red"'}, ["colour", "unknown key"]),
    ({"t1 = 5.0": 't1 = "five"'}, ["trajectory.t1", "expected a number"]),
    ({"q1 = [40.0, 40.0]\n": ""}, ["trajectory.q1", "missing"]),
    ({"kind = \"exponential\"\na = 0.3": "kind = \"exponential\"\na = -0.3"},
     ["envelope.high.a", ">= 0"]),
    ({"c = 0.0001\n\n[disturbance]": "c = 0.0\n\n[disturbance]"}, ["envelope.high.c", "> 0"]),
    ({"k3 = 8.0": "k3 = nan"}, ["controllers.astmftsm.k3"]),
    ({"k3 = 8.0": "kq3 = 8.0"}, ["controllers.astmftsm.kq3", "unknown gain"]),
    ({"[controllers.tdc]": "[controllers.pid]"}, ["controllers.pid", "unknown controller"]),
    ({"control_period = 0.001": "control_period = 0.0"}, ["control_period"]),
    ({"control_period = 0.001": "control_period = 5.0"}, ["control_period", "duration"]),
    ({"q1 = [40.0, 40.0]": "q1 = [40.0, 40.0, 40.0]"}, ["trajectory.q1", "3 values"]),
    ({"q1 = [40.0, 40.0]": "q1 = [40.0, 40.0]\n[oops"}, ["malformed TOML"]),
])
def test_bad_scenarios_exit_2_with_one_line(tmp_path: Path, replace: dict, words: list[str]
                                           ) -> None:
    sc = short_scenario(tmp_path, replace)
    proc = run_cli("run", str(sc), "--controller", "astmftsm", "--out", str(tmp_path / "o"))
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in proc.stderr
    for w in words:
        assert w in lines[0]
    assert "scenario.toml" in lines[0]
    assert not (tmp_path / "o").exists()  # nothing written before the input was checked


def test_initial_error_outside_envelope_exits_2(tmp_path: Path) -> None:
    sc = short_scenario(tmp_path, {"control_period = 0.001":
                                   "control_period = 0.001\nq0 = [-10.0, 0.0]"})
    proc = run_cli("run", str(sc), "--controller", "astmftsm", "--out", str(tmp_path / "o"))
    assert proc.returncode == 2
    assert len(proc.stderr.strip().splitlines()) == 1
    assert "initial error of joint 'shoulder'" in proc.stderr


def test_unknown_controller_exits_2(tmp_path: Path) -> None:
    proc = run_cli("run", str(short_scenario(tmp_path)), "--controller", "pid", "--out",
                   str(tmp_path / "o"))
    assert proc.returncode == 2 and "unknown controller 'pid'" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1


def test_missing_scenario_and_bad_arm(tmp_path: Path) -> None:
    proc = run_cli("run", str(tmp_path / "nope.toml"), "--controller", "tdc", "--out", "o")
    assert proc.returncode == 2 and "nope.toml" in proc.stderr
    sc = short_scenario(tmp_path, {f'arm = "{ROOT}/urdf/cable_arm_2dof.urdf"':
                                   'arm = "no_such_robot"'})
    proc = run_cli("run", str(sc), "--controller", "tdc", "--out", str(tmp_path / "o"))
    assert proc.returncode == 2 and "no_such_robot" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1


def test_schema_error_object_names_key(tmp_path: Path) -> None:
    sc = short_scenario(tmp_path, {"omega = 5.0": "omega = [5.0, true]"})
    with pytest.raises(ScenarioError) as info:
        load_scenario(sc)
    assert info.value.key == "disturbance.omega"
