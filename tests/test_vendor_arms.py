"""Vendor files as they are (issue 23): XML read as urdfdom reads it, inertias repaired or
computed on request and said, gripper drives locked with their fingers, and automatic gains
that are stable on an arm that folds during its move, or say so before the run.

The files in ``tests/data/vendor/`` are of our own making, each reproducing one case met in
a vendor's file (their header comments say which).
"""

from __future__ import annotations

import json
import shutil
import tomllib
import warnings
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cdm_arm.cli import main
from cdm_arm.errors import ModelError, ScenarioError
from cdm_arm.experiment.scenario import (
    UnstableGainsWarning,
    load_scenario,
    run_scenario,
    scenario_from_mapping,
)
from cdm_arm.model.arm import ArmNotice, DefaultTransmissionWarning, load_arm
from cdm_arm.model.link_inertia import InertiaOptions, nearest_physical, triangle_deficit
from cdm_arm.model.transmission import Transmission
from cdm_arm.signals.run_poses import envelope_horizon, move_poses

VENDOR = Path(__file__).resolve().parent / "data" / "vendor"


def notices_of(path: Path, **kwargs: object) -> tuple[object, list[str]]:
    """The arm and its ArmNotice lines."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        arm = load_arm(path, **kwargs)  # type: ignore[arg-type]
    return arm, [str(w.message) for w in caught if issubclass(w.category, ArmNotice)]


# ---------------------------------------------------------------------- XML as urdfdom reads it
def test_undeclared_namespace_prefix_loads_with_one_notice() -> None:
    arm, notices = notices_of(VENDOR / "ur5e_drake.urdf")
    assert arm.n_joints == 6
    said = [n for n in notices if "namespace prefix" in n]
    assert len(said) == 1 and "'drake:'" in said[0] and "line 14" in said[0]
    # Pinocchio builds the same model from the file as it is (urdfdom needs no declaration)
    ref = pin.buildModelFromUrdf(str(VENDOR / "ur5e_drake.urdf"))
    q = np.linspace(-0.5, 0.5, 6)
    M = pin.crba(ref, ref.createData(), q)
    np.testing.assert_allclose(arm.mass_matrix(q), np.triu(M) + np.triu(M, 1).T, atol=1e-12)


def test_declared_prefix_needs_no_notice(tmp_path: Path) -> None:
    text = (VENDOR / "ur5e_drake.urdf").read_text().replace(
        '<robot name="ur5e">', '<robot name="ur5e" xmlns:drake="http://drake.mit.edu">')
    path = tmp_path / "ur5e.urdf"
    path.write_text(text)
    _, notices = notices_of(path)
    assert not [n for n in notices if "namespace" in n]


@pytest.mark.parametrize(("edit", "reason", "line"), [
    (("<drake:acceleration value=\"5.0\"/>", "<drake:acceleration value=\"5.0\">"),
     "mismatched tag", None),
    (('<robot name="ur5e">', '<robot name="ur5e" name="again">'), "duplicate attribute", 5),
    (("</robot>", ""), "no element found", None),
])
def test_truly_malformed_xml_is_still_refused_with_its_position(
        tmp_path: Path, edit: tuple[str, str], reason: str, line: int | None) -> None:
    path = tmp_path / "bad.urdf"
    path.write_text((VENDOR / "ur5e_drake.urdf").read_text().replace(*edit, 1))
    with pytest.raises(ModelError, match=f"malformed XML at line {line or ''}.*{reason}"):
        load_arm(path)


@pytest.mark.parametrize(("edit", "said"), [
    (("</robot>", "</robot>\n<robot name=\"second\"/>"), "ignored what follows the root element"),
    (('<robot name="ur5e">', '<robot name="ur5e &nbsp;R&D">'), "read '&' that starts no XML"),
])
def test_what_urdfdom_reads_loads_as_it_reads_it(tmp_path: Path, edit: tuple[str, str],
                                                 said: str) -> None:
    path = tmp_path / "odd.urdf"
    text = (VENDOR / "ur5e_drake.urdf").read_text().replace(*edit, 1)
    path.write_text(text)
    arm, notices = notices_of(path)
    assert any(said in n for n in notices)
    ref = pin.buildModelFromXML(text)  # the same robot as Pinocchio's
    assert arm.name == ref.name and arm.n_joints == ref.nq


def test_whitespace_before_the_declaration_is_skipped_with_a_notice(tmp_path: Path) -> None:
    path = tmp_path / "lead.urdf"
    path.write_text("\n\n  " + (VENDOR / "ur5e_drake.urdf").read_text())
    _, notices = notices_of(path)
    assert any("whitespace before the XML declaration" in n for n in notices)


# ---------------------------------------------------------------------- inertia repair
def _link3(arm_notices: list[str]) -> str:
    return next(n for n in arm_notices if "link 'link3'" in n)


def test_triangle_violation_of_0p7_percent_is_repaired_by_default_and_said() -> None:
    arm, notices = notices_of(VENDOR / "xarm6_triangle.urdf")
    line = _link3(notices)
    assert "0.701 %" in line and "[0.002979, 0.004955, 0.00799]" in line
    # nearest physical: the deficit d = c - a - b is shared by the two smaller moments
    d = 0.00799 - 0.002979 - 0.004955
    assert f"[{0.002979 + d / 2:.4g}" in line and f"{0.004955 + d / 2:.4g}, 0.00799]" in line
    body = arm.model.inertias[arm.model.getJointId("joint3")]
    eig = np.linalg.eigvalsh(body.inertia)
    assert eig[0] + eig[1] >= eig[2] * (1 - 1e-12)
    np.testing.assert_allclose(eig, [0.002979 + d / 2, 0.004955 + d / 2, 0.00799], rtol=1e-9)
    assert body.mass == pytest.approx(1.875)


@pytest.mark.parametrize("bound", [0.0, 0.005])
def test_beyond_the_repair_bound_is_refused_with_the_numbers(bound: float) -> None:
    with pytest.raises(ModelError, match=r"link3.*triangle inequality.*0\.701 % of its largest "
                       rf"moment, beyond the repair bound of {100 * bound:g} %.*repair_inertia"
                       r" = 0\.008"):
        load_arm(VENDOR / "xarm6_triangle.urdf", inertia=InertiaOptions(repair=bound))


@pytest.mark.parametrize(("field", "value"), [("repair", -0.1), ("repair", 0.5),
                                              ("density", 0.0), ("density", float("inf"))])
def test_inertia_options_are_validated(field: str, value: float) -> None:
    with pytest.raises(ModelError, match="must be"):
        InertiaOptions(**{field: value})


def _random_inertia(draw_values: list[float]) -> np.ndarray:
    a = np.array(draw_values[:9]).reshape(3, 3)
    return a @ a.T + np.diag(draw_values[9:12])  # symmetric, perhaps not physical


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(-1.0, 1.0), min_size=12, max_size=12),
       st.lists(st.floats(-1.0, 1.0), min_size=9, max_size=9))
def test_nearest_physical_is_physical_idempotent_and_nearest(values: list[float],
                                                               other: list[float]) -> None:
    inertia = _random_inertia(values)
    fixed = nearest_physical(inertia)
    assert triangle_deficit(fixed) <= 1e-12 * max(1.0, float(np.abs(fixed).max()))
    np.testing.assert_allclose(nearest_physical(fixed), fixed, atol=1e-12)

    def sigma(i: np.ndarray) -> np.ndarray:
        return 0.5 * np.trace(i) * np.eye(3) - i

    # no physical inertia (Σ = B Bᵀ, PSD) is nearer in the Frobenius norm of Σ
    b = np.array(other).reshape(3, 3)
    candidate = np.trace(b @ b.T) * np.eye(3) - b @ b.T
    assert (np.linalg.norm(sigma(fixed) - sigma(inertia))
            <= np.linalg.norm(sigma(candidate) - sigma(inertia)) + 1e-12)


# ---------------------------------------------------------------------- inertia from geometry
def test_zero_moments_refused_by_default_saying_what_is_wrong() -> None:
    with pytest.raises(ModelError) as info:
        load_arm(VENDOR / "al5d_kinematic.urdf")
    msg = str(info.value)
    assert "has an <inertial> of mass 0.1 kg whose moments are all 0" in msg
    assert "give it an <inertial>" not in msg and "inertia_from_geometry" in msg


def test_inertia_from_geometry_matches_the_shapes_formulas() -> None:
    arm, notices = notices_of(VENDOR / "al5d_kinematic.urdf",
                              inertia=InertiaOptions(from_geometry=True))
    computed = [n for n in notices if n.startswith(f"{VENDOR / 'al5d_kinematic.urdf'}: "
                                                   "INERTIA COMPUTED FROM GEOMETRY")]
    assert len(computed) == 6
    m = 0.1  # the file's mass is kept; the geometry distributes it
    cases = {  # body -> (expected rotational inertia about its centre of mass, centre)
        "Elbow": (m / 12 * np.diag([0.02**2 + 0.187**2, 0.03**2 + 0.187**2, 0.03**2 + 0.02**2]),
                  [0, 0, 0.0935]),
        "Base_Rotate": (np.diag([m / 12 * (3 * 0.04**2 + 0.03**2)] * 2 + [m * 0.04**2 / 2]),
                        [0, 0, 0.015]),
        # the wrist's closed STL box (trimesh): 0.04 x 0.03 x 0.04 m
        "Wrist": (m / 12 * np.diag([0.03**2 + 0.04**2, 0.04**2 + 0.04**2, 0.04**2 + 0.03**2]),
                  [0, 0, 0.02]),
        "Wrist_Rotate": (np.eye(3) * 2 / 5 * m * 0.02**2, [0, 0, 0.02]),
    }
    for joint, (inertia, com) in cases.items():
        body = arm.model.inertias[arm.model.getJointId(joint)]
        assert body.mass == pytest.approx(m)
        np.testing.assert_allclose(body.inertia, inertia, rtol=1e-9, atol=1e-15)
        np.testing.assert_allclose(body.lever, com, atol=1e-12)


def test_density_sets_the_mass_of_a_link_without_one(tmp_path: Path) -> None:
    text = (VENDOR / "al5d_kinematic.urdf").read_text()
    text = text.replace('<mass value="0.1"/>', '<mass value="0"/>')
    path = tmp_path / "al5d.urdf"
    path.write_text(text)
    (tmp_path / "meshes").mkdir()
    shutil.copy(VENDOR / "meshes" / "wrist_block.stl", tmp_path / "meshes")
    arm, notices = notices_of(path, inertia=InertiaOptions(from_geometry=True, density=2700.0))
    body = arm.model.inertias[arm.model.getJointId("Elbow")]
    assert body.mass == pytest.approx(2700.0 * 0.03 * 0.02 * 0.187)
    assert any("link 'forearm' (it had mass 0)" in n and "density 2700 kg/m³" in n
               for n in notices)


def test_inertia_from_geometry_needs_the_mesh_it_names(tmp_path: Path) -> None:
    path = tmp_path / "al5d.urdf"
    path.write_text((VENDOR / "al5d_kinematic.urdf").read_text())
    with pytest.raises(ModelError, match="link 'wrist'.*mesh.*not found: meshes/wrist_block"):
        load_arm(path, inertia=InertiaOptions(from_geometry=True))


def test_cli_check_computes_and_says(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["check", str(VENDOR / "al5d_kinematic.urdf")]) == 2
    assert "whose moments are all 0" in capsys.readouterr().err
    assert main(["check", str(VENDOR / "al5d_kinematic.urdf"), "--inertia-from-geometry",
                 "--density", "1200"]) == 0
    assert capsys.readouterr().out.count("INERTIA COMPUTED FROM GEOMETRY") == 6


# ---------------------------------------------------------------------- grippers
def test_gripper_drive_joint_is_locked_with_its_mimic_fingers() -> None:
    arm, notices = notices_of(VENDOR / "xarm6_with_gripper.urdf")
    assert arm.joint_names == tuple(f"joint{i}" for i in range(1, 7))
    assert "drive_joint" in arm.locked_joints
    assert any("drive_joint (leader of locked <mimic> joints" in n for n in notices)


def test_a_kept_drive_joint_with_locked_followers_is_kept() -> None:
    arm, _ = notices_of(VENDOR / "xarm6_with_gripper.urdf", keep=["drive_joint"])
    assert "drive_joint" in arm.joint_names and arm.n_joints == 7


def test_notices_name_only_joints_that_stay_in_the_model() -> None:
    arm, notices = notices_of(VENDOR / "gen3_robotiq.urdf")
    assert arm.n_joints == 7
    assert set(arm.merged_links.values()) <= {"world", *arm.joint_names}
    assert arm.merged_links["left_inner_finger"] == "joint_7"
    continuous = next(n for n in notices if "continuous" in n)
    assert "finger" not in continuous and "knuckle" not in continuous


def test_five_joint_arm_with_prismatic_continuous_skewed_and_sensor_link() -> None:
    arm, notices = notices_of(VENDOR / "five_joint_mixed.urdf")
    assert arm.joint_names == ("base_yaw", "lift", "shoulder", "elbow_skewed", "wrist_roll")
    assert arm.merged_links["force_sensor"] == "wrist_roll"
    assert arm.unbounded_joints == ("base_yaw",)


# ---------------------------------------------------------------------- poses and gains
def fold(duration: float = 5.0, **changes: object) -> dict:
    """The folding Gen3 scenario as a mapping (paths absolute), with ``changes``."""
    data = tomllib.loads((VENDOR / "gen3_fold.toml").read_text())
    data["arm"] = str(VENDOR / data["arm"])
    data["duration"] = duration
    data.update(changes)
    return data


def quiet_scenario(data: dict):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ArmNotice)
        warnings.simplefilter("ignore", DefaultTransmissionWarning)
        sc = scenario_from_mapping(data)
        sc.build_arm()
    return sc


def test_default_transmission_uses_the_largest_inertia_over_the_poses() -> None:
    sc = quiet_scenario(fold())
    arm = sc.build_arm()
    poses = move_poses(sc.build_reference(7))
    diag = np.array([np.diag(arm.mass_matrix(q)) for q in poses])
    np.testing.assert_allclose(arm.transmission.motor_inertia, np.maximum(diag.max(axis=0),
                                                                           1e-3))
    # joint_1 of the upright arm: the link inertia it sees grows more than 30x over the move
    assert diag[-1, 0] > 30 * diag[0, 0]
    expected = Transmission.default_for(arm.joint_names, diag.max(axis=0))
    np.testing.assert_allclose(arm.transmission.cable_stiffness, expected.cable_stiffness)


def test_move_poses_do_not_depend_on_the_hold() -> None:
    a, b = quiet_scenario(fold(5.0)), quiet_scenario(fold(20.0))
    np.testing.assert_array_equal(a.run_model().poses, b.run_model().poses)
    np.testing.assert_array_equal(a.run_model().width, b.run_model().width)
    # the envelope settles (within 1 % of its floor) at ln(0.075 / 5e-5) / 1.5 = 4.88 s
    assert envelope_horizon(a.build_envelope(7), 20.0) == pytest.approx(
        np.log(0.075 / (0.01 * 0.005)) / 1.5)


@pytest.mark.parametrize("controller", ["astmftsm", "nftsm"])
def test_same_poses_same_gains_whatever_the_duration(controller: str) -> None:
    a = quiet_scenario(fold(5.0)).tuning(controller)
    b = quiet_scenario(fold(20.0)).tuning(controller)
    assert a.gains == b.gains


@pytest.mark.parametrize("controller", ["astmftsm", "astmftsm_robust", "nftsm", "tdc"])
def test_folding_arm_gets_stable_automatic_gains(controller: str) -> None:
    sc = quiet_scenario(fold())
    report = sc.gain_report(controller)
    assert report.stable and report.tuning.coupled_radius < 1.0


def neutral_scenario(tmp_path: Path, duration: float) -> Path:
    """The folding scenario on the transmission of the neutral (upright) pose, lasting
    ``duration`` (the envelope settles at 4.9 s: from there on the gains are the same)."""
    for name in ("gen3_robotiq.urdf", "gen3_neutral.transmission.toml"):
        shutil.copy(VENDOR / name, tmp_path / name)
    text = (VENDOR / "gen3_fold_neutral.toml").read_text().replace(
        "duration = 5.0", f"duration = {duration}")
    path = tmp_path / "gen3_fold_neutral.toml"
    path.write_text(text)
    return path


def test_no_stable_gains_is_said_before_the_run_and_recorded(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    sc_path = neutral_scenario(tmp_path, 5.0)
    out = tmp_path / "run"
    code = main(["run", str(sc_path), "--controller", "nftsm", "--out", str(out),
                 "--no-plots"])
    assert code in (0, 3)
    captured = capsys.readouterr()
    said = [line for line in captured.err.splitlines() if "gen3_fold_neutral.toml: nftsm:" in line]
    assert any("joint joint_1: no M_bar is stable for nftsm" in line for line in said)
    assert any("spectral radius 1.000" in line for line in said)
    fix = next(line for line in said if "no stable automatic gains" in line)
    assert "J = 0.00944 kg·m²" in fix and "M_ii = 0.339" in fix
    assert "rho1_min = rho1_init = 1" in fix  # the remedies tried are said
    # said before the run: the run's summary comes after, on stdout
    assert "nftsm:" in captured.out
    meta = json.loads((out / "metrics.json").read_text())["meta"]
    assert meta["gains_stability"]["stable"] is False
    assert "joint joint_1" in meta["gains_stability"]["problems"][0]


def test_library_run_warns_too_and_check_hint_fits_auto_m_bar(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    sc_path = neutral_scenario(tmp_path, 6.0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ArmNotice)
        sc = load_scenario(sc_path)
        with pytest.warns(UnstableGainsWarning, match="joint joint_1"):
            run_scenario(sc, "astmftsm", progress=False)
    _, problems = sc.check_gains("astmftsm")
    assert problems and not any('use M_bar = "auto"' in p for p in problems)
    assert any("a transmission whose motor inertia J is nearer the link inertia" in p
               for p in problems)


def test_inertia_table_of_a_scenario(tmp_path: Path) -> None:
    data = fold(arm=str(VENDOR / "xarm6_triangle.urdf"), trajectory={
        "t0": 0.0, "t1": 1.0, "q0": 0.0, "q1": 0.1}, inertia={"repair": 0.0})
    data.pop("disturbance")
    sc = scenario_from_mapping(data)
    with pytest.raises(ScenarioError, match="key 'arm'.*beyond the repair bound of 0 %"):
        sc.build_arm()
    data["inertia"] = {"repair": 1.5}
    with pytest.raises(ScenarioError, match=r"key 'inertia.repair'.*must be a number in"):
        scenario_from_mapping(data).build_arm()
    data["inertia"] = {"repare": 0.01}
    with pytest.raises(ScenarioError, match="key 'inertia.repare'.*unknown key"):
        scenario_from_mapping(data)


class _Ready(Exception):
    """Raised by the sweep's ``ready`` callback: the sweep is checked, no run has started."""


def test_sweep_warns_before_any_run(tmp_path: Path) -> None:
    neutral_scenario(tmp_path, 5.0)
    sweep = tmp_path / "sweep.toml"
    sweep.write_text('name = "fold_sweep"\nscenario = "gen3_fold_neutral.toml"\n'
                     'controllers = ["nftsm"]\nruns = 2\nseed = 1\n'
                     '[sample]\npayload = {uniform = [0.0, 0.1]}\n')
    from cdm_arm.runs.sweep_run import sweep_command

    def ready() -> None:
        raise _Ready

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        with pytest.raises(_Ready):
            sweep_command(str(sweep), out=str(tmp_path / "out"), ready=ready)
    said = [str(w.message) for w in caught if issubclass(w.category, UnstableGainsWarning)]
    assert any("nftsm: joint joint_1: no M_bar is stable" in line for line in said)
    assert sum("no stable automatic gains" in line for line in said) == 1
    assert not (tmp_path / "out").exists()  # nothing ran
