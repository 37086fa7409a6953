"""Issue 26's acceptance on an arm the project had not seen: ``tests/data/own_n1/`` (a yaw
about z, two pitch joints about y, unequal links, a tool on a fixed joint; 4 open cables in an
n+1 routing with unequal pulleys, signs, stiffness, bounds, a tension offset), written from
docs/scenario.md and docs/cables.md alone. It loads from its files; `cdm-arm compare` runs
all four controllers in the compiled cable loop inside every tension bound at a feasible
disturbance and reports slack and saturation at an infeasible one; bad variants are refused
in one line naming the file, the key and the value; the scenario's [integrator] reaches the
cable plant; and a closed loop through slack and re-tension matches the event-located
reference (DOP853 at 1e-12 with solve_ivp events) to 1e-6 rad."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from cdm_arm import load_arm, run_scenario
from cdm_arm.cli import main
from cdm_arm.control.distribution import TensionDistribution
from cdm_arm.errors import ScenarioError
from cdm_arm.experiment.cables import run_cable_scenario
from cdm_arm.experiment.scenario import load_scenario
from cdm_arm.model.arm import Arm
from cdm_arm.plant.cables import CablePlant, integrate_cables_reference
from cdm_arm.signals.disturbance import CosineDisturbance

from .conftest import ROOT

DATA = ROOT / "tests" / "data" / "own_n1"
URDF, SIDECAR, SCENARIO = (DATA / "own_n1.urdf", DATA / "own_n1.transmission.toml",
                           DATA / "scenario.toml")
CONTROLLERS = ("astmftsm", "astmftsm_robust", "nftsm", "tdc")


@pytest.fixture(scope="module")
def arm() -> Arm:
    return load_arm(URDF)


def variant(tmp_path: Path, scenario_edits: tuple[tuple[str, str], ...] = (),
            sidecar_edits: tuple[tuple[str, str], ...] = (), extra: str = "") -> Path:
    """A copy of the arm's folder (URDF, sidecar, scenario) with text replaced."""
    for src, edits in ((URDF, ()), (SIDECAR, sidecar_edits), (SCENARIO, scenario_edits)):
        text = src.read_text()
        for old, new in edits:
            assert old in text, old
            text = text.replace(old, new, 1)
        (tmp_path / src.name).write_text(text + (extra if src is SCENARIO else ""))
    return tmp_path / SCENARIO.name


def test_it_loads_from_its_files_alone(arm: Arm) -> None:
    r = arm.routing
    assert r is not None and list(arm.joint_names) == ["j1", "j2", "j3"]
    assert list(r.cable_names) == ["c1", "c2", "c3", "c4"] and r.open.all()
    assert np.array_equal(r.routing, [[0.04, -0.05, 0.025], [-0.03, -0.04, 0.0],
                                      [0.0, 0.05, -0.03], [0.0, 0.035, 0.02]])
    assert np.array_equal(r.motor_map, np.diag([0.03, 0.035, 0.04, 0.025]))
    # the null vector by hand (file comment): h1 = 3, h2 = 4, h4 = 0.185 / 0.068333, h3 = ...
    h4 = 0.185 / (0.035 + 0.02 * 0.05 / 0.03)
    h = np.array([3.0, 4.0, 2.5 + 0.02 * h4 / 0.03, h4])
    assert np.allclose(r.null_vector / r.null_vector[0], h / 3.0, rtol=1e-12)
    assert np.array_equal(r.tension_offset, [0.0, 20.0, 0.0, 0.0])
    assert np.array_equal(r.tension_min, [5.0, 8.0, 5.0, 10.0])
    # j3 has no [joints] table: the documented defaults
    assert (r.viscous_friction[2], r.coulomb_friction[2], r.coulomb_velocity[2]) == (0, 0, 0.01)
    assert not r.is_identity_closed and arm.n_joints == 3  # the tool merged into link3


def test_compare_runs_all_four_inside_their_tension_bounds(tmp_path: Path, arm: Arm,
                                                           capsys: pytest.CaptureFixture) -> None:
    out = tmp_path / "out"
    assert main(["compare", str(SCENARIO), "--out", str(out), "--no-plots"]) == 0
    said = capsys.readouterr().out
    r = arm.routing
    for c in CONTROLLERS:
        m = json.loads((out / c / "metrics.json").read_text())
        cab = m["cables"]
        assert m["envelope_violation"] is None and m["reached_end"]
        assert m["meta"]["integrator"]["engine"] == "compiled"
        # measured (2 s): min tension 23.8-36.1 N on c4 (bound 10), peak / bound <= 0.248
        assert not cab["any_slack"] and cab["saturated_time_s"] == 0.0
        assert cab["below_min_time_s"] == [0.0] * 4
        assert (np.array(cab["min_tension_N"]) > r.tension_min).all()
        assert max(cab["peak_over_max"]) < 1.0
        assert f"{c}: envelope kept" in said
    assert said.count("cables: tensions within their bounds") == 4
    assert "## Cable tensions" in (out / "report.md").read_text()


def test_an_infeasible_disturbance_reports_slack_and_saturation(
        tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    # 40 N·m on j3, beyond what tensions within the bounds make (about -13 .. +18 N·m there)
    sc = variant(tmp_path, (("amplitude = [1.0, 0.5, 0.3]", "amplitude = [0.0, 0.0, 40.0]"),
                            ("duration = 2.0", "duration = 0.2")))
    out = tmp_path / "out"
    assert main(["compare", str(sc), "--out", str(out), "--no-plots"]) == 3
    said = capsys.readouterr()
    for c in CONTROLLERS:
        cab = json.loads((out / c / "metrics.json").read_text())["cables"]
        assert cab["any_slack"] and cab["saturated_time_s"] > 0.0
        assert max(cab["peak_over_max"]) > 1.0
        assert f"{c}: ENVELOPE VIOLATED" in said.out
    assert said.out.count("cables: slack ") == 4
    # the early failure is put on the cables, not on the (automatic) gains
    assert said.err.count("the cables could not make the commanded joint torque") == 4
    assert "gains are the likely cause" not in said.err
    report = (out / "report.md").read_text()
    assert "| tdc | c4 | 0 |" in report  # slack: zero tension in the table


@pytest.mark.parametrize("edit, field, words", [
    # c4 pulling j2 negative as c1, c2 do: no positive null vector of Rᵀ
    (("routing = { j2 = 0.035, j3 = 0.02 }", "routing = { j2 = -0.035, j3 = 0.02 }"),
     "field 'cables'", "no set of positive tensions"),
    (("routing = { j2 = 0.035, j3 = 0.02 }", "routing = { j2 = 0.035, j4 = 0.02 }"),
     "field 'cables.c4.routing.j4'", "unknown joint 'j4'"),
    (("stiffness = 6.0e5", "stiffness = nan"), "field 'cables.c4.stiffness'", "value nan"),
    (("[joints.j2]", "[joints.j7]"), "field 'joints.j7'", "unknown joint"),
    # no cable crosses j1: rank 2 < 3, the joint named
    (("routing = { j1 = 0.04, j2 = -0.05, j3 = 0.025 }", "routing = { j2 = -0.05, j3 = 0.025 }"),
     "field 'cables'", "'j1'"),
])
def test_bad_variants_are_refused_in_one_line(tmp_path: Path, capsys: pytest.CaptureFixture,
                                              edit: tuple[str, str], field: str,
                                              words: str) -> None:
    if "j1 = 0.04" in edit[0]:
        edit2 = ("routing = { j1 = -0.03, j2 = -0.04 }", "routing = { j2 = -0.04 }")
        sc = variant(tmp_path, sidecar_edits=(edit, edit2))
    else:
        sc = variant(tmp_path, sidecar_edits=(edit,))
    assert main(["check", str(sc)]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and err.startswith("cdm-arm: error: ")
    assert str(tmp_path / SIDECAR.name) in err and field in err and words in err, err


def test_the_scenario_integrator_reaches_the_cable_plant(tmp_path: Path) -> None:
    """Regression: a routed scenario's [integrator] was dropped (the cable plant ran at its
    defaults, rtol = atol = 1e-5, whatever the file said)."""
    only_tdc = (("[controllers.astmftsm]\n[controllers.astmftsm_robust]\n[controllers.nftsm]\n",
                 ""),)  # tune one controller, not four
    sc = load_scenario(variant(
        tmp_path, (*only_tdc, ("duration = 2.0", "duration = 0.02")),
        extra='\n[integrator]\nmethod = "ros34pw2"\nrtol = 1e-7\natol = 1e-8\n'))
    sc.validate()
    fast = run_scenario(sc, "tdc", progress=False)
    slow = run_scenario(sc, "tdc", progress=False, engine="reference")
    for r in (fast, slow, run_cable_scenario(sc, "tdc")):
        i = r.meta["integrator"]
        assert (i["method"], i["rtol"], i["atol"]) == ("ros34pw2", 1e-7, 1e-8)
    assert np.abs(fast.q - slow.q).max() < 1e-12
    # fixed steps do not apply to the kink-locating plant: refused, not ignored
    sc = load_scenario(variant(tmp_path, only_tdc, extra="\n[integrator]\nsubsteps = 4\n"))
    with pytest.raises(ScenarioError, match=r"does not apply") as info:
        sc.validate()
    assert info.value.key == "integrator.substeps"


def test_slack_and_retension_match_the_event_located_reference(arm: Arm) -> None:
    """tdc under 10 N·m cos 5t on j3: c1, c2, c3 go slack and re-tension (measured 120 slack
    samples, 15 episodes, 30 kinks in the reference over 0.3 s) and the envelope is kept; the
    run's motor torques replayed on the event-located reference: max |q − q_ref| 7.3e-8 rad
    (bound 1e-6) at the default tolerances."""
    sc = load_scenario(SCENARIO)
    dist = CosineDisturbance(np.array([0.0, 0.0, 10.0]), 5.0, 3)
    run = run_cable_scenario(sc, "tdc", None, 0.3, dist)
    assert run.violation is None and run.meta["integrator"]["engine"] == "compiled"
    slack = run.cables.slack
    ends = np.diff(slack.astype(int), axis=0) == -1  # a slack cable pulling again
    assert slack.sum() > 50 and ends.sum() >= 5
    plant = CablePlant(arm, arm.routing)
    hold = TensionDistribution(arm.routing)(arm.gravity(run.q[0]))
    x0 = plant.equilibrium_state(run.q[0], hold.tensions).x
    xs, kinks = integrate_cables_reference(plant, x0, run.cables.motor_torque[:-1], run.dt,
                                           np.array([dist(t) for t in run.t[:-1]]))
    assert kinks >= 10
    assert np.max(np.abs(xs[:, :3] - run.q)) < 1e-6
