"""Dynamics consistency of the Pinocchio model on the 2-DOF arm, UR5 and Panda; loading any
example-robot-data arm (continuous joints, merged links, the lock rule, notices)."""

from __future__ import annotations

import warnings
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cdm_arm import Arm, DefaultTransmissionWarning, ModelError, load_arm
from cdm_arm.model.arm import ArmNotice, MissingMeshWarning
from cdm_arm.model.link_inertia import InertiaOptions
from cdm_arm.model.model_check import (
    INERTIA_REL_TOL,
    MASS_MATRIX_REL_TOL,
    check_mass_matrix,
    sample_poses,
)
from cdm_arm.model.urdf_check import check_urdf_text
from cdm_arm.model.urdf_model import end_effector_joints, name_words

from .conftest import ARM_2DOF, load_quiet


def random_q(arm: Arm, rng: np.random.Generator) -> np.ndarray:
    lo = np.maximum(arm.lower_limits, -np.pi)
    hi = np.minimum(arm.upper_limits, np.pi)
    return rng.uniform(lo, hi)


def test_joint_counts(arm2: Arm, ur5: Arm, panda: Arm) -> None:
    assert arm2.n_joints == 2 and arm2.joint_names == ("shoulder", "elbow")
    assert ur5.n_joints == 6
    assert panda.n_joints == 7
    assert all("finger" not in j for j in panda.joint_names)
    assert set(panda.locked_joints) == {"panda_finger_joint1", "panda_finger_joint2"}
    for arm in (arm2, ur5, panda):
        assert arm.lower_limits.shape == arm.upper_limits.shape == (arm.n_joints,)
        assert np.all(arm.lower_limits < arm.upper_limits)
        for field in ("motor_inertia", "cable_stiffness", "coulomb_velocity"):
            assert getattr(arm.transmission, field).shape == (arm.n_joints,)


def test_paper_transmission_loaded_from_sidecar(arm2: Arm) -> None:
    tr = arm2.transmission
    np.testing.assert_array_equal(tr.motor_inertia, [0.5, 0.2])
    np.testing.assert_array_equal(tr.motor_damping, [0.1, 0.02])
    np.testing.assert_array_equal(tr.cable_damping, [50.0, 40.0])
    np.testing.assert_array_equal(tr.cable_stiffness, [2e4, 1e4])


def test_default_transmission_warns_and_follows_rule() -> None:
    with pytest.warns(DefaultTransmissionWarning, match="default rule"):
        arm = load_arm("ur5")
    tr = arm.transmission
    m = np.maximum(np.diag(arm.mass_matrix(arm.neutral())), 1e-3)
    m_r = tr.motor_inertia * m / (tr.motor_inertia + m)
    freq = np.sqrt(tr.cable_stiffness / m_r) / (2 * np.pi)
    np.testing.assert_allclose(freq, 30.0, rtol=1e-12)


def test_gravity_acts_on_both_joints_of_2dof(arm2: Arm) -> None:
    g = arm2.gravity([0.0, 0.0])
    assert np.all(np.abs(g) > 0.1)
    # Horizontal arm: g = (m1 l1/2 + m2 (l1 + l2/2)) * 9.81 on the shoulder.
    assert g[0] == pytest.approx((0.5 * 0.15 + 0.3 * (0.3 + 0.125)) * 9.81, rel=1e-3)


@pytest.mark.parametrize("seed", range(5))
def test_crba_equals_rnea_columns(any_arm: Arm, seed: int) -> None:
    rng = np.random.default_rng(seed)
    q = random_q(any_arm, rng)
    n = any_arm.n_joints
    zero = np.zeros(n)
    g = any_arm.inverse_dynamics(q, zero, zero)
    M_cols = np.column_stack(
        [any_arm.inverse_dynamics(q, zero, np.eye(n)[i]) - g for i in range(n)]
    )
    M = any_arm.mass_matrix(q)
    np.testing.assert_allclose(M, M_cols, atol=1e-10 * max(1.0, np.abs(M).max()))
    np.testing.assert_allclose(M, M.T, atol=0)
    assert np.linalg.eigvalsh(M).min() > 0
    np.testing.assert_allclose(g, any_arm.gravity(q), atol=1e-10)


@pytest.mark.parametrize("seed", range(5))
def test_aba_inverts_rnea(any_arm: Arm, seed: int) -> None:
    rng = np.random.default_rng(100 + seed)
    q = random_q(any_arm, rng)
    dq = rng.normal(size=any_arm.n_joints)
    ddq = rng.normal(size=any_arm.n_joints)
    tau = any_arm.inverse_dynamics(q, dq, ddq)
    np.testing.assert_allclose(any_arm.forward_dynamics(q, dq, tau), ddq, atol=1e-8)


@pytest.mark.parametrize("seed", range(5))
def test_mdot_minus_2c_is_skew_and_nle(any_arm: Arm, seed: int) -> None:
    rng = np.random.default_rng(200 + seed)
    q = random_q(any_arm, rng)
    dq = rng.normal(size=any_arm.n_joints)
    h = 1e-6
    # Ṁ by central finite differences along q̇.
    Mdot = (any_arm.mass_matrix(q + h * dq) - any_arm.mass_matrix(q - h * dq)) / (2 * h)
    C = any_arm.coriolis_matrix(q, dq)
    N = Mdot - 2 * C
    scale = max(1.0, np.abs(Mdot).max())
    np.testing.assert_allclose(N, -N.T, atol=1e-6 * scale)
    # The skew form says nothing if C is wrong by a symmetric part; check Ṁ = C + Cᵀ too.
    np.testing.assert_allclose(Mdot, C + C.T, atol=1e-6 * scale)
    np.testing.assert_allclose(
        any_arm.nonlinear_effects(q, dq), C @ dq + any_arm.gravity(q), atol=1e-9 * scale
    )


@settings(max_examples=25, deadline=None, derandomize=True)
@given(st.lists(st.floats(-3.0, 3.0), min_size=7, max_size=7),
       st.lists(st.floats(-2.0, 2.0), min_size=7, max_size=7))
def test_property_dynamics_consistency(q_raw: list[float], dq_raw: list[float]) -> None:
    for arm in (_ARMS["arm2"], _ARMS["ur5"], _ARMS["panda"]):
        n = arm.n_joints
        q = np.clip(np.array(q_raw[:n]), arm.lower_limits, arm.upper_limits)
        dq = np.array(dq_raw[:n])
        M = arm.mass_matrix(q)
        assert np.linalg.eigvalsh(M).min() > 0
        ddq = arm.forward_dynamics(q, dq, np.zeros(n))
        # ABA with zero torque solves M q̈ = −(C q̇ + g).
        np.testing.assert_allclose(
            M @ ddq, -arm.nonlinear_effects(q, dq), atol=1e-8 * max(1.0, np.abs(M).max())
        )
        C = arm.coriolis_matrix(q, dq)
        np.testing.assert_allclose(C @ dq + arm.gravity(q), arm.nonlinear_effects(q, dq),
                                   atol=1e-8)


_ARMS = {"arm2": load_arm(ARM_2DOF), "ur5": load_quiet("ur5"), "panda": load_quiet("panda")}


def test_model_matches_independent_pinocchio_build(arm2: Arm) -> None:
    ref = pin.buildModelFromUrdf(str(ARM_2DOF))
    q = np.array([0.3, -0.7])
    np.testing.assert_allclose(arm2.mass_matrix(q), pin.crba(ref, ref.createData(), q), atol=1e-12)


def test_end_effector_of_2dof(arm2: Arm) -> None:
    np.testing.assert_allclose(arm2.end_effector_position([0.0, 0.0]), [0.55, 0.0, 0.5],
                               atol=1e-12)
    # Positive q lifts the arm (rotation about −y).
    assert arm2.end_effector_position([0.5, 0.0])[2] > 0.5


# ---------------------------------------------------------------------- any arm (issue 10)
ERD_ARMS = {  # name: (joints, what it exercises)
    "ur10": (6, "zero-inertia ee_link/tool0 frames merged into wrist_3"),
    "xarm7": (7, "7 joints"),
    "z1": (6, "gripper joint locked by the end-effector rule"),
    "kinova": (6, "three continuous joints"),
    "bravo7_gripper": (6, "continuous joints, zero-inertia F/T sensor and zero-mass fingers"),
    "double_pendulum": (2, "limits [0, 0] taken as no limits"),
    "finger_edu": (3, "a thin rod (one principal moment 0); all-finger robot keeps its joints"),
    "talos_arm": (6, "gripper locked"),
    "baxter": (15, "mimic finger joints locked with their leader"),
}


def quiet_load(source: object, **kwargs: object) -> Arm:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DefaultTransmissionWarning)
        warnings.simplefilter("ignore", ArmNotice)
        return load_arm(source, **kwargs)  # type: ignore[arg-type]


def urdf_masses(path: Path) -> float:
    root = ET.parse(path).getroot()
    return sum(float(m.get("value")) for m in root.iter("mass"))


@pytest.mark.parametrize("name", sorted(ERD_ARMS))
def test_example_robot_data_arm_loads_soundly(name: str) -> None:
    arm = quiet_load(name)
    assert arm.n_joints == ERD_ARMS[name][0]
    assert arm.model.nq == arm.model.nv == arm.n_joints  # one angle per joint
    # Locking and merging move mass between bodies, they neither create nor lose it.
    assert sum(i.mass for i in arm.model.inertias) == pytest.approx(urdf_masses(arm.urdf_path),
                                                                   rel=1e-12)
    rng = np.random.default_rng(7)
    for _ in range(5):
        q = random_q(arm, rng)
        M = arm.mass_matrix(q)
        eig = np.linalg.eigvalsh(M)
        assert eig[0] > MASS_MATRIX_REL_TOL * eig[-1]
        zero = np.zeros(arm.n_joints)
        g = arm.inverse_dynamics(q, zero, zero)
        cols = np.column_stack([arm.inverse_dynamics(q, zero, e) - g for e in np.eye(arm.n_joints)])
        np.testing.assert_allclose(M, cols, atol=1e-10 * np.abs(M).max())


def test_continuous_joints_are_one_unbounded_angle_with_pinocchios_dynamics() -> None:
    arm = quiet_load("kinova")
    cont = ("j2s6s200_joint_1", "j2s6s200_joint_4", "j2s6s200_joint_6")
    assert arm.unbounded_joints == cont
    idx = [arm.joint_names.index(j) for j in cont]
    assert np.all(np.isinf(arm.lower_limits[idx])) and np.all(np.isinf(arm.upper_limits[idx]))
    assert any("continuous" in n and "j2s6s200_joint_4" in n for n in arm.notices)
    # Pinocchio's own continuous joints: q = (cos, sin) per joint, nq = 9, nv = 6.
    ref = pin.buildModelFromUrdf(str(arm.urdf_path))
    assert (ref.nq, ref.nv) == (9, 6)
    data = ref.createData()
    rng = np.random.default_rng(3)
    for _ in range(3):
        q = rng.uniform(-3.0, 3.0, 6)  # beyond +-pi on the continuous joints too
        q[[1, 2, 4]] = np.clip(q[[1, 2, 4]], arm.lower_limits[[1, 2, 4]] + 0.01,
                               arm.upper_limits[[1, 2, 4]] - 0.01)
        q_ref = []
        for jid in range(1, ref.njoints):
            x = q[jid - 1]
            q_ref += [np.cos(x), np.sin(x)] if ref.joints[jid].nq == 2 else [x]
        q_ref = np.array(q_ref)
        M_ref = pin.crba(ref, data, q_ref)
        M_ref = np.triu(M_ref) + np.triu(M_ref, 1).T
        np.testing.assert_allclose(arm.mass_matrix(q), M_ref, atol=1e-12)
        np.testing.assert_allclose(arm.gravity(q), pin.computeGeneralizedGravity(ref, data, q_ref),
                                   atol=1e-12)


def test_zero_limits_mean_no_limits_with_a_notice() -> None:
    with pytest.warns(ArmNotice, match=r"joint1, joint2 have limits \[0, 0\] .*no limits"):
        arm = quiet_load_transmission_only("double_pendulum")
    assert np.all(np.isinf(arm.lower_limits)) and np.all(np.isinf(arm.upper_limits))


def quiet_load_transmission_only(source: str, **kwargs: object) -> Arm:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DefaultTransmissionWarning)
        warnings.simplefilter("always", ArmNotice)
        return load_arm(source, **kwargs)  # type: ignore[arg-type]


def test_zero_inertia_fixed_links_are_merged_into_the_moving_parent() -> None:
    arm = quiet_load("bravo7_gripper")
    for link in ("force_torque_sensor", "bravo_finger_jaws_base_link", "grasping_poing"):
        assert arm.merged_links[link] == "joint6"
    assert set(arm.locked_joints) == {"bravo_finger1_joint", "bravo_finger2_joint"}
    # Kept, the zero-mass finger makes M(q) singular: refused, naming the joint and its body.
    with pytest.raises(ModelError, match="M.q. is not positive definite") as info:
        quiet_load("bravo7_gripper", keep=["bravo_finger1_joint"])
    assert "bravo_finger1_joint" in str(info.value) and "mass 0.0" in str(info.value)


@pytest.mark.parametrize(("name", "words"), [
    ("panda_finger_joint1", ["panda", "finger", "joint", "1"]),
    ("LeftGripperYaw", ["left", "gripper", "yaw"]),
    ("jointGripper", ["joint", "gripper"]),
    ("Left_GRIPPER_X1", ["left", "gripper", "x", "1"]),
    ("LFinger12", ["l", "finger", "12"]),
    ("wrist_3_joint", ["wrist", "3", "joint"]),
    ("fingerprint_scanner", ["fingerprint", "scanner"]),
])
def test_joint_name_words(name: str, words: list[str]) -> None:
    assert name_words(name) == words


def serial_urdf(names: list[str]) -> str:
    """A serial chain of revolute joints with the given names (box-like links)."""
    parts = ['<robot name="chain">', '<link name="l0"/>']
    for i, name in enumerate(names, 1):
        parts += [f'<joint name="{name}" type="revolute"><parent link="l{i - 1}"/>'
                  f'<child link="l{i}"/><origin xyz="0 0 0.1"/><axis xyz="0 1 0"/>'
                  '<limit lower="-2" upper="2" effort="1" velocity="1"/></joint>',
                  f'<link name="l{i}"><inertial><origin xyz="0.05 0 0"/><mass value="0.5"/>'
                  '<inertia ixx="1e-3" ixy="0" ixz="0" iyy="1e-3" iyz="0" izz="1e-3"/>'
                  '</inertial></link>']
    return "\n".join([*parts, "</robot>"])


@pytest.mark.parametrize(("names", "locked"), [
    (["shoulder", "elbow", "finger_joint"], ["finger_joint"]),
    (["shoulder", "hand_yaw", "thumb_1", "thumb_2"], ["hand_yaw", "thumb_1", "thumb_2"]),
    # A gripper word inside the arm (a joint below is not an end-effector joint): kept.
    (["shoulder", "gripper_mount", "wrist"], []),
    # A substring is not a word: kept.
    (["shoulder", "fingerprint_axis"], []),
    # A robot that is only a finger keeps its joints.
    (["finger_base", "finger_mid", "finger_tip"], []),
])
def test_end_effector_rule(names: list[str], locked: list[str]) -> None:
    text = serial_urdf(names)
    assert end_effector_joints(check_urdf_text(text, "chain.urdf")) == locked


def test_lock_and_keep_by_name() -> None:
    arm = quiet_load("panda", lock=["panda_joint7"])
    assert arm.n_joints == 6 and "panda_joint7" in arm.locked_joints
    assert any("panda_joint7 (asked for" in n for n in arm.notices)
    arm = quiet_load("panda", keep=["panda_finger_joint1"])  # its mimic follower stays locked
    assert arm.joint_names[-1] == "panda_finger_joint1" and arm.n_joints == 8
    with pytest.raises(ModelError, match="mimic.*panda_finger_joint1") as info:
        quiet_load("panda", keep=["panda_finger_joint1", "panda_finger_joint2"])
    assert "panda_finger_joint2" in str(info.value)
    for kwargs, words in (({"lock": ["no_such_joint"]}, "cannot lock 'no_such_joint'"),
                          ({"keep": ["panda_hand_joint"]}, "cannot keep 'panda_hand_joint'"),
                          ({"lock": ["panda_joint1"], "keep": ["panda_joint1"]},
                           "both locked and kept")):
        with pytest.raises(ModelError, match=words):
            quiet_load("panda", **kwargs)


def test_mimic_joint_left_in_the_model_is_refused(tmp_path: Path) -> None:
    text = serial_urdf(["shoulder", "elbow", "wrist"]).replace(
        '<joint name="wrist" type="revolute">',
        '<joint name="wrist" type="revolute"><mimic joint="elbow" multiplier="1"/>')
    path = tmp_path / "mimic.urdf"
    path.write_text(text)
    with pytest.raises(ModelError) as info:
        quiet_load(path)
    msg = str(info.value)
    assert "mimic.urdf" in msg and "joint 'wrist'" in msg and "<mimic> joint of 'elbow'" in msg
    assert quiet_load(path, lock=["elbow"]).joint_names == ("shoulder",)  # follower locked too


def test_ur3_name_says_it_loads_a_ur5() -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DefaultTransmissionWarning)
        with pytest.warns(ArmNotice, match="'ur3' to UR5Loader.*loads ur5_robot.urdf"):
            arm = load_arm("ur3")
    assert arm.urdf_path.name == "ur5_robot.urdf"
    assert any("ur3_limited" in n for n in arm.notices)
    assert not quiet_load("ur3_limited").notices


def edit_2dof(tmp_path: Path, old: str, new: str, name: str = "arm.urdf") -> Path:
    text = ARM_2DOF.read_text()
    assert text.count(old) >= 1
    path = tmp_path / name
    path.write_text(text.replace(old, new, 1))
    return path


FORE_INERTIA = 'ixx="1.5e-5" ixy="0" ixz="0" iyy="1.57e-3" iyz="0" izz="1.57e-3"'


def test_thin_rod_is_physical(tmp_path: Path) -> None:
    arm = quiet_load(edit_2dof(tmp_path, FORE_INERTIA, FORE_INERTIA.replace("1.5e-5", "0")))
    assert arm.n_joints == 2


@pytest.mark.parametrize(("ixx", "ok"), [("-1e-12", True), ("-1e-8", False)])
def test_inertia_rounding_tolerance_is_relative_to_the_largest_moment(
        tmp_path: Path, ixx: str, ok: bool) -> None:
    # The arm's largest moment is the upper link's 3.7625e-3 kg·m²: 1e-12 / 3.76e-3 = 3e-10 is
    # rounding; 1e-8 / 3.76e-3 = 2.7e-6 exceeds INERTIA_REL_TOL.
    path = edit_2dof(tmp_path, FORE_INERTIA, FORE_INERTIA.replace("1.5e-5", ixx))
    assert 1e-12 / 3.7625e-3 < INERTIA_REL_TOL < 1e-8 / 3.7625e-3
    if ok:
        quiet_load(path)
    else:  # refused when repairs are off; repaired (with a notice) by default
        with pytest.raises(ModelError, match="fore_link.*not positive definite"):
            quiet_load(path, inertia=InertiaOptions(repair=0.0))
        with pytest.warns(ArmNotice, match="link 'fore_link': inertia repaired"):
            load_arm(path, transmission=None)


def test_mass_matrix_check_agrees_with_numpy(arm2: Arm) -> None:
    poses = sample_poses(arm2.model)
    expected = min(np.linalg.eigvalsh(arm2.mass_matrix(q))[0]
                   / np.linalg.eigvalsh(arm2.mass_matrix(q))[-1] for q in poses)
    assert check_mass_matrix(arm2.model, "arm2") == pytest.approx(expected, rel=1e-9)
    assert np.all(poses >= arm2.lower_limits) and np.all(poses <= arm2.upper_limits)


def test_nearly_massless_tip_is_refused(tmp_path: Path) -> None:
    # Mass 1e-12 kg, no rotational inertia, on the elbow axis: M's ratio ~1e-13 < 1e-9.
    text = ARM_2DOF.read_text()
    start = text.index("<inertial>", text.index('<link name="fore_link">'))
    end = text.index("</inertial>", start)
    path = tmp_path / "light.urdf"
    path.write_text(text[:start] + '<inertial><mass value="1e-12"/><inertia ixx="0" ixy="0" '
                    'ixz="0" iyy="0" iyz="0" izz="0"/>' + text[end:])
    with pytest.raises(ModelError, match="light.urdf.*M.q. is not positive definite.*elbow"):
        quiet_load(path)


def test_missing_mesh_warned_once_and_package_dirs(tmp_path: Path) -> None:
    visual = ('<visual><geometry><mesh filename="package://mypkg/meshes/fore.stl"/></geometry>'
              '</visual>')
    text = ARM_2DOF.read_text().replace("<link name=\"fore_link\">",
                                        f"<link name=\"fore_link\">{visual}{visual}", 1)
    path = tmp_path / "meshy.urdf"
    path.write_text(text)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        quiet_load_transmission_only(path)
    missing = [w for w in caught if issubclass(w.category, MissingMeshWarning)]
    assert len(missing) == 1 and "package://mypkg/meshes/fore.stl" in str(missing[0].message)
    pkg = tmp_path / "share"
    (pkg / "mypkg" / "meshes").mkdir(parents=True)
    (pkg / "mypkg" / "meshes" / "fore.stl").write_text("solid x\nendsolid x\n")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        arm = quiet_load_transmission_only(path, package_dirs=[pkg])
    assert not [w for w in caught if issubclass(w.category, MissingMeshWarning)]
    assert arm.package_dirs[0] == str(pkg.resolve())
    with pytest.raises(ModelError, match="package folder not found"):
        quiet_load(path, package_dirs=[tmp_path / "nowhere"])


def test_cli_check_says_what_it_changed(capsys: pytest.CaptureFixture[str]) -> None:
    from cdm_arm.cli import main

    assert main(["check", "bravo7_gripper"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0].startswith("bravo7_gripper: valid arm")
    assert any(ln.startswith("  changed: locked at 0: bravo_finger1_joint") for ln in out)
    assert any("continuous joint(s) joint1, joint4, joint6" in ln for ln in out)
    assert any(ln.startswith("  merged") and "joint6: force_torque_sensor" in ln for ln in out)
    assert main(["check", "panda", "--keep", "panda_finger_joint1", "--lock", "panda_joint7"]) == 0
    out = capsys.readouterr().out
    assert "n_joints=7" in out and "panda_joint7 (asked for" in out
    assert main(["check", "ur5"]) == 0
    assert "changed: nothing" in capsys.readouterr().out


def test_every_fixed_base_robot_of_example_robot_data_loads() -> None:
    from example_robot_data.robots_loader import ROBOTS

    fixed = sorted(name for name, cls in ROBOTS.items() if not cls.free_flyer)
    assert len(fixed) >= 25
    for name in [*fixed, "so100", "so101"]:
        arm = quiet_load(name)
        assert arm.model.nq == arm.model.nv == arm.n_joints > 0, name
    assert any("desk arm" in n for n in quiet_load("so100").notices)
    for name in ("talos", "anymal", "bluevolta_bravo7_gripper"):
        with pytest.raises(ModelError, match="floating base"):
            quiet_load(name)


def test_frames_sharing_a_name_still_lock() -> None:
    # so100's URDF has a link and a joint both named 'gripper': Pinocchio cannot reduce that
    # model, the loader builds the locked joint as a fixed one instead (same dynamics).
    from example_robot_data.robots_loader import ROBOTS
    from example_robot_data.utils import getModelPath

    cls = ROBOTS["so100"]
    sub = Path(cls.path, cls.urdf_subpath, cls.urdf_filename)
    arm = quiet_load(Path(getModelPath(str(sub))) / sub)
    assert arm.locked_joints == ("gripper",) and arm.n_joints == 5
    ref = quiet_load(Path(getModelPath(str(sub))) / sub, keep=["gripper"])
    assert ref.n_joints == 6 and ref.joint_names[-1] == "gripper"
    q6 = np.array([0.3, -0.4, 0.5, 0.2, -0.1, 0.0])  # the kept gripper at 0 = locked
    M6 = ref.mass_matrix(q6)
    np.testing.assert_allclose(arm.mass_matrix(q6[:5]), M6[:5, :5], atol=1e-12)
    np.testing.assert_allclose(arm.gravity(q6[:5]), ref.gravity(q6)[:5], atol=1e-12)


def test_limit_without_bounds_is_no_limits(tmp_path: Path) -> None:
    path = edit_2dof(tmp_path, '<limit lower="-3.14159" upper="3.14159" effort="50" '
                     'velocity="10"/>', '<limit effort="50" velocity="10"/>')
    arm = quiet_load(path)
    assert arm.unbounded_joints == ("shoulder",) and np.isinf(arm.upper_limits[0])
