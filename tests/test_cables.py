"""Routed cable transmissions (issue 26): the routing file and its checks, the slack-capable
plant against a tight event-located reference and against today's plant, energy, the tension
distribution, and the closed loop through the routing."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp

from cdm_arm import Arm, FlexiblePlant, ModelError, load_arm
from cdm_arm.control import Tdc, TdcGains
from cdm_arm.control.distribution import TensionDistribution, cable_groups
from cdm_arm.errors import ScenarioError
from cdm_arm.experiment.scenario import load_scenario
from cdm_arm.model.routing import CableRouting, UncontrollableRouting
from cdm_arm.plant.cables import KINK_TOL, CablePlant, integrate_cables_reference
from cdm_arm.plant.step_control import StepControl
from cdm_arm.signals.trajectory import Quintic
from cdm_arm.simulation.cable_loop import simulate_cables
from cdm_arm.simulation.closed_loop import simulate

ROOT = Path(__file__).resolve().parent.parent
URDF = ROOT / "urdf"
DT = 1e-3


def routing(arm: Arm, name: str) -> CableRouting:
    return CableRouting.from_toml(URDF / f"cable_arm_2dof_{name}.cables.toml", arm.joint_names)


@pytest.fixture(scope="module")
def n1(arm2: Arm) -> CableRouting:
    return routing(arm2, "n1")


@pytest.fixture(scope="module")
def arm3() -> Arm:
    return load_arm(URDF / "cable_arm_3dof_n1.urdf")


def write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "r.toml"
    p.write_text(text)
    return p


ONE_JOINT = """
[motors.a]
inertia = 0.1
damping = 0.0
[motors.b]
inertia = 0.1
damping = 0.0
[cables.up]
motor = "a"
motor_radius = 0.05
routing = {{ shoulder = 0.05 }}
stiffness = 1e6
damping = 10.0
kind = "{kind}"
[cables.down]
motor = "b"
motor_radius = 0.05
routing = {{ shoulder = {down}, elbow = 0.05 }}
stiffness = 1e6
damping = 10.0
kind = "open"
"""


# ---------------------------------------------------------------------- the routing file
def test_routing_files_load_with_their_null_vectors(arm2: Arm, n1: CableRouting) -> None:
    r2n = routing(arm2, "2n")
    assert r2n.n_cables == 4 and r2n.open.all()
    assert np.allclose(r2n.routing.T @ r2n.null_vector, 0) and (r2n.null_vector > 0).all()
    assert np.allclose(n1.null_vector / n1.null_vector[0], [1, 1, 2])
    # the 2n arm, taut, is the paper's Table 1 in joint space (docs/cables.md)
    tr, paper = r2n.to_transmission(), arm2.transmission
    for f in ("motor_inertia", "motor_damping", "cable_stiffness", "cable_damping"):
        assert np.allclose(getattr(tr, f), getattr(paper, f), rtol=1e-12), f


def test_the_3dof_arm_loads_from_its_files_alone(arm3: Arm) -> None:
    r = arm3.routing
    assert r is not None and r.n_cables == 4 and r.n_joints == 3 and r.open.all()
    assert np.allclose(r.null_vector / r.null_vector[0], [1, 1, 2, 4])
    assert not r.is_identity_closed


@pytest.mark.parametrize("edit, field, words", [
    (("stiffness = 1e6", "stiffness = -1.0"), "cables.up.stiffness", "> 0"),
    (('kind = "{kind}"', 'kind = "slack"'), "cables.up.kind", "'open' or 'closed'"),
    (("routing = {{ shoulder = 0.05 }}", "routing = {{ shulder = 0.05 }}"),
     "cables.up.routing.shulder", "did you mean 'shoulder'"),
    (('motor = "a"', 'motor = "z"'), "cables.up.motor", "unknown motor"),
    (("inertia = 0.1", "inertia = 0.0"), "motors.a.inertia", "> 0"),
    (("damping = 10.0\nkind", "damping = 10.0\ntension_min = 5.0\ntension_max = 1.0\nkind"),
     "cables.up.tension_max", "tension_min"),
    (("stiffness = 1e6", "stifness = 1e6"), "cables.up.stifness", "unknown key"),
])
def test_bad_routing_files_name_the_field(arm2: Arm, tmp_path: Path,
                                          edit: tuple[str, str], field: str,
                                          words: str) -> None:
    text = ONE_JOINT.replace(edit[0], edit[1], 1).format(kind="open", down=-0.05)
    path = write(tmp_path, text)
    with pytest.raises(ModelError) as info:
        CableRouting.from_toml(path, arm2.joint_names)
    assert info.value.field == field
    assert str(path) in str(info.value) and words in str(info.value)


def test_an_uncontrollable_routing_is_refused_with_the_reason(arm2: Arm,
                                                              tmp_path: Path) -> None:
    # both cables pull the shoulder positive: no positive null vector (the shoulder cannot be
    # turned negative) -> refused; the elbow is reached by one open cable only
    path = write(tmp_path, ONE_JOINT.format(kind="open", down=0.05))
    with pytest.raises(UncontrollableRouting) as info:
        CableRouting.from_toml(path, arm2.joint_names)
    assert "open" in info.value.reason
    # 2 open cables for 2 joints: refused before the LP
    path = write(tmp_path, ONE_JOINT.format(kind="open", down=-0.05))
    with pytest.raises(UncontrollableRouting, match="n open cables cannot make both signs"):
        CableRouting.from_toml(path, arm2.joint_names)
    # a joint no cable crosses: rank deficiency, the joint named
    text = ONE_JOINT.format(kind="closed", down=-0.05).replace(
        "routing = { shoulder = -0.05, elbow = 0.05 }", "routing = { shoulder = -0.05 }")
    with pytest.raises(UncontrollableRouting, match=r"rank 1 < 2 .*'elbow'"):
        CableRouting.from_toml(write(tmp_path, text), arm2.joint_names)
    # a closed cable may push: closed up + open down on the shoulder, and the elbow? still one
    # open cable crossing it with a closed one: the cone spans R^2
    ok = CableRouting.from_toml(write(tmp_path, ONE_JOINT.format(kind="closed", down=-0.05)
                                      .replace('kind = "open"', 'kind = "closed"')),
                                arm2.joint_names)
    assert not ok.open.any()


# ---------------------------------------------------------------------- the plant
def test_identity_routing_is_todays_plant_to_round_off(arm2: Arm) -> None:
    r = CableRouting.from_transmission(arm2.transmission)
    assert r.is_identity_closed
    cp, fp = CablePlant(arm2, r), FlexiblePlant(arm2)
    rng = np.random.default_rng(3)
    for _ in range(5):
        x = rng.normal(size=8) * 0.2
        u, d = rng.normal(size=2), rng.normal(size=2) * 0.1
        assert np.allclose(cp.derivative(x, u, d), fp.derivative(x, u, d), rtol=1e-13,
                           atol=1e-9)
        assert np.allclose(cp.jacobian(x, u, d)[0], fp.jacobian(x, u, d)[0], rtol=1e-13,
                           atol=1e-7)
    # and a trajectory, both integrators tight: equal to 1e-9 rad
    q0 = np.array([0.2, -0.3])
    s_f = fp.equilibrium_state(q0)
    s_c = cp.equilibrium_state(q0, arm2.gravity(q0))
    assert np.allclose(s_c.x, s_f.x, rtol=0, atol=1e-15)
    tight = StepControl(rtol=1e-10, atol=1e-12)
    cp = CablePlant(arm2, r, control=tight)
    fp = FlexiblePlant(arm2, "rodas4", None, tight)
    for k in range(200):
        tau = arm2.gravity(q0) + np.array([1.0, 0.3]) * np.sin(0.02 * k)
        s_f, s_c = fp.step(s_f, tau, DT), cp.step(s_c, tau, DT)
    assert np.max(np.abs(s_c.x - s_f.x)[:4]) < 1e-9


def test_routed_identity_file_gives_bit_identical_runs(arm2: Arm, tmp_path: Path) -> None:
    """A routing file that is today's per-joint file (one closed cable per joint, R = B = I)
    runs today's plant: the same arrays, bit for bit."""
    lines = ["[motors.shoulder]", "inertia = 0.5", "damping = 0.1",
             "[motors.elbow]", "inertia = 0.2", "damping = 0.02"]
    for j, (k, d) in {"shoulder": (2.0e4, 50.0), "elbow": (1.0e4, 40.0)}.items():
        lines += [f"[joints.{j}]", "viscous_friction = 0.01", "coulomb_friction = 0.02",
                  "coulomb_velocity = 0.01", f"[cables.{j}]", f'motor = "{j}"',
                  "motor_radius = 1.0", f"routing = {{ {j} = 1.0 }}", f"stiffness = {k}",
                  f"damping = {d}", 'kind = "closed"']
    path = write(tmp_path, "\n".join(lines) + "\n")
    routed = load_arm(URDF / "cable_arm_2dof.urdf", transmission=path)
    assert routed.routing is not None and routed.routing.is_identity_closed
    ref = Quintic(np.zeros(2), np.full(2, 0.2), 0.0, 0.3)
    runs = [simulate(a, Tdc(2, DT, TdcGains()), ref, duration=0.3, progress=False)
            for a in (arm2, routed)]
    for name in ("q", "dq", "tau_m"):
        assert np.array_equal(getattr(runs[0], name), getattr(runs[1], name)), name


def test_jacobian_matches_finite_differences_taut_and_slack(arm2: Arm,
                                                            n1: CableRouting) -> None:
    p = CablePlant(arm2, n1)
    rng = np.random.default_rng(0)
    u, d = np.ones(3), np.zeros(2)
    for scale in (1e-2, 1e-4):  # mixed modes, then nearly all taut or slack by sign
        x = rng.normal(size=10) * scale
        s = p.tension_argument(x)
        if np.any(np.abs(s) < 1e-3):
            continue
        jac = p.jacobian(x, u, d)[0]
        fd = np.empty_like(jac)
        for i in range(x.size):
            e = np.zeros_like(x)
            e[i] = 1e-7
            fd[:, i] = (p.derivative(x + e, u, d) - p.derivative(x - e, u, d)) / 2e-7
        assert np.max(np.abs(jac - fd)) < 1e-6 * np.max(np.abs(jac))


def slack_inputs(arm2: Arm, n1: CableRouting, K: int) -> tuple[CablePlant, object,
                                                               np.ndarray]:
    """The n+1 arm at rest at q0 and motor torques that let cable c3 (and c2) go slack and
    re-tension several times."""
    p = CablePlant(arm2, n1)
    q0 = np.array([0.2, 0.3])
    hold = TensionDistribution(n1)(arm2.gravity(q0))
    s = p.equilibrium_state(q0, hold.tensions)
    t = np.arange(K) * DT
    u = np.tile(hold.motor_torque, (K, 1))
    u[:, 2] -= 8.0 * (np.sin(2 * np.pi * 8 * t) > 0.3)
    u[:, 0] += 2.0 * np.sin(2 * np.pi * 3 * t)
    return p, s, u


def test_slack_and_retension_match_the_event_located_reference(arm2: Arm,
                                                               n1: CableRouting) -> None:
    """Open loop through 16 kinks: the default error control (rtol = atol = 1e-5) with kink
    location stays within 1e-6 rad of DOP853 restarted at every kink (rtol = atol = 1e-12);
    measured 1.8e-7 rad (8.8e-11 at rtol = 1e-8)."""
    K = 300
    p, s, u = slack_inputs(arm2, n1, K)
    ref, kinks = integrate_cables_reference(p, s.x, u, DT)
    slack = np.array([p.slack(x) for x in ref])
    assert kinks >= 10
    # every slack spell ends (re-tension): the flag goes both ways on cable c3
    assert np.any(np.diff(slack[:, 2].astype(int)) == 1)
    assert np.any(np.diff(slack[:, 2].astype(int)) == -1)
    xs, rejected = [s.x], 0
    for k in range(K):
        s, info = p.step_info(s, u[k], DT)
        xs.append(s.x)
        rejected += info.rejected
    err = np.max(np.abs(np.array(xs)[:, :2] - ref[:, :2]))
    assert err < 1e-6
    assert rejected > 0  # the kinks were located (trials shortened)


def test_kink_location_ends_sub_steps_on_the_kink(arm2: Arm, n1: CableRouting) -> None:
    """A sub-step that would cross a kink is shortened to it: from the sample before c3 goes
    slack, the located sub-step ends with |s| <= KINK_TOL on the first cable whose kink it
    meets, with no cable beyond its kink, in few trials."""
    K = 300
    p, s, u = slack_inputs(arm2, n1, K)
    for k in range(K):
        s_next = p.step(s, u[k], DT)
        if p.slack(s_next.x)[2] and not p.slack(s.x)[2]:
            break
        s = s_next
    else:
        pytest.fail("cable c3 never went slack")
    x, d = np.array(s.x), np.zeros(2)
    s0 = p.tension_argument(x)
    taut = p._mode(s0, p.derivative(x, u[k], d))
    jac, f0 = p.jacobian(x, u[k], d, taut)
    s1 = p.tension_argument(p._trial(x, jac, f0, u[k], d, DT)[0])
    assert s0[2] > 0 > s1[2]  # the period's one step would cross c3's kink
    x_new, h, tries = p._locate(x, jac, f0, u[k], d, DT, s0, s1, taut)
    # it ends on the first kink met (here c2's, crossed before c3's)
    assert 0 < h < DT and np.min(np.abs(p.tension_argument(x_new))) <= KINK_TOL
    assert not p._crossing(p.tension_argument(x_new), taut).any()
    assert tries < 20


def test_energy_balance_of_the_coupled_taut_plant(arm2: Arm, n1: CableRouting) -> None:
    """The n+1 arm, taut, with torques, damping and friction: dE/dt = power in − dissipation,
    the identity of the model's coupling (Rᵀ t on the links, Bᵀ t on the motors), checked by
    integrating E's budget with the state: |E(T) − E(0) − W(T)| < 1e-7 of the energy turned
    over."""
    p = CablePlant(arm2, n1)
    q0 = np.array([0.2, 0.3])
    hold = TensionDistribution(n1)(arm2.gravity(q0))
    s = p.equilibrium_state(q0, hold.tensions)

    def rhs(t: float, y: np.ndarray) -> np.ndarray:
        x = y[:-1]
        u = hold.motor_torque + np.array([1.0, -1.0, 0.5]) * np.sin(7 * t)
        d = np.array([0.1, -0.05]) * np.cos(3 * t)
        return np.concatenate([p.derivative(x, u, d),
                               [p.power_in(x, u, d) - p.dissipation(x)]])

    sol = solve_ivp(rhs, (0, 0.5), np.concatenate([s.x, [0.0]]), method="DOP853",
                    rtol=1e-12, atol=1e-12, dense_output=True)
    ys = sol.sol(np.linspace(0, 0.5, 200)).T
    assert not any(p.slack(y[:-1]).any() for y in ys)  # taut throughout
    turned = np.max(np.abs(ys[:, -1]))
    assert turned > 1e-3
    e0, e1 = p.energy(s.x), p.energy(sol.y[:-1, -1])
    assert abs(e1 - e0 - sol.y[-1, -1]) < 1e-7 * max(turned, 1.0)


def test_energy_is_kept_by_the_integrator_without_damping(arm2: Arm) -> None:
    """The 2n arm without damping and friction, taut (pretension), released from a
    deflection: the kink-locating integrator keeps the total energy to 1e-4 J over 1 s."""
    r = routing(arm2, "2n")
    z = np.zeros(4)
    from dataclasses import fields
    kw = {f.name: getattr(r, f.name) for f in fields(r) if f.name != "_null"}
    kw.update(damping=z, motor_damping=z, viscous_friction=np.zeros(2),
              coulomb_friction=np.zeros(2))
    r = CableRouting(**kw)
    p = CablePlant(arm2, r, control=StepControl(rtol=1e-7, atol=1e-9))
    q0 = np.array([0.1, -0.2])
    hold = TensionDistribution(r)(arm2.gravity(q0))
    s = p.equilibrium_state(q0, hold.tensions)
    x = np.array(s.x)
    x[2] += 1e-5  # a shoulder motor pulled back a little: the arm swings
    s = p.state(0.0, x)
    e0, drift = p.energy(s.x), 0.0
    for _ in range(1000):
        s = p.step(s, hold.motor_torque, DT)
        assert not p.slack(s.x).any()
        drift = max(drift, abs(p.energy(s.x) - e0))
    assert drift < 1e-4


# ---------------------------------------------------------------------- distribution
def test_distribution_n_plus_1_keeps_bounds_or_says_so(n1: CableRouting) -> None:
    dist = TensionDistribution(n1)
    rng = np.random.default_rng(1)
    feasible = saturated = 0
    for _ in range(400):
        tau = rng.normal(size=2) * 15.0
        out = dist(tau)
        if out.saturated:
            saturated += 1
            assert np.all(out.tensions >= n1.tension_min - 1e-9)
            assert np.all(out.tensions <= n1.tension_max + 1e-9)
        else:
            feasible += 1
            assert np.allclose(n1.routing.T @ out.tensions, tau, atol=1e-9)
            assert np.all(out.tensions >= n1.tension_min - 1e-9)
            assert np.all(out.tensions <= n1.tension_max + 1e-9)
            assert np.allclose(out.motor_torque, n1.motor_map.T @ out.tensions)
    assert feasible > 50 and saturated > 50
    # a torque beyond the bounds (c3 alone cannot exceed 800 N · 0.03 m on the elbow)
    assert dist(np.array([0.0, -30.0])).saturated
    # no torque: the pretension itself (it lies on the null-space line here)
    assert np.allclose(dist(np.zeros(2)).tensions, n1.pretension)


def test_distribution_2n_is_per_joint_and_closed_is_the_inverse(arm2: Arm) -> None:
    r2n = routing(arm2, "2n")
    assert [list(c) for c, _j in cable_groups(r2n.routing)] == [[0, 1], [2, 3]]
    out = TensionDistribution(r2n)(np.array([3.0, -2.0]))
    assert not out.saturated and np.allclose(out.joint_torque, [3.0, -2.0])
    assert np.allclose(out.tensions[0] - out.tensions[1], 3.0 / 0.05)
    ident = CableRouting.from_transmission(arm2.transmission)
    tau = np.array([1.2345678901, -9.87654321])
    out = TensionDistribution(ident)(tau)
    assert np.array_equal(out.tensions, tau) and np.array_equal(out.motor_torque, tau)


def test_distribution_refuses_a_group_of_n_plus_2(arm2: Arm, tmp_path: Path) -> None:
    text = ONE_JOINT.format(kind="open", down=-0.05) + """
[cables.third]
motor = "b"
motor_radius = 0.05
routing = { shoulder = -0.02, elbow = -0.05 }
stiffness = 1e6
damping = 10.0
kind = "open"
[cables.fourth]
motor = "a"
motor_radius = 0.05
routing = { shoulder = 0.02, elbow = -0.01 }
stiffness = 1e6
damping = 10.0
kind = "open"
"""
    r = CableRouting.from_toml(write(tmp_path, text), arm2.joint_names)
    with pytest.raises(ModelError, match="group of 4 cables on 2 joints"):
        TensionDistribution(r)


# ---------------------------------------------------------------------- closed loop
def test_per_joint_loops_refuse_a_routed_arm(arm3: Arm) -> None:
    ref = Quintic(np.zeros(3), np.full(3, 0.1), 0.0, 1.0)
    with pytest.raises(ScenarioError, match="simulate_cables"):
        simulate(arm3, Tdc(3, DT, TdcGains()), ref, duration=0.01, progress=False)


def test_3dof_arm_runs_inside_its_bounds_and_reports_infeasible_torque(arm3: Arm) -> None:
    sc = load_scenario(ROOT / "benchmarks" / "cables_3dof_n1.toml")
    inputs = sc.simulation_inputs("tdc")
    run = simulate_cables(arm3, inputs["controller"], inputs["reference"], inputs["envelope"],
                          0.5, DT, inputs["disturbance"])
    m = run.metrics()["cables"]
    assert run.violation is None and not m["any_slack"]
    assert m["saturated_time_s"] == 0.0
    assert min(m["min_tension_N"]) > 10.0 and max(m["peak_over_max"]) < 1.0
    # a disturbance no tension within the bounds can hold (j3 needs c (t1 + t2 + t3 − t4) =
    # 80 N·m, while j1 and j2 hold t1 ≈ t2, t3 ≈ 2 t1 <= 1500 N: at most 60 N·m):
    # saturation reported, and the cable c4 the controller lets go of goes slack
    heavy = lambda t: np.array([0.0, 0.0, 80.0]) * (t > 0.05)  # noqa: E731
    run = simulate_cables(arm3, sc.build_controller("tdc", 3), inputs["reference"], None,
                          0.3, DT, heavy)
    m = run.metrics()["cables"]
    assert m["saturated_time_s"] > 0.1  # measured 0.247 s
    assert m["any_slack"] and m["slack_time_s"][3] > 0.1  # measured 0.249 s of 0.3 s


def test_closed_loop_matches_the_reference_through_slack(arm2: Arm, n1: CableRouting) -> None:
    """The closed loop's torques replayed open loop on the event-located reference: the
    states the loop recorded are within 1e-6 rad of it, through slack events."""
    ref = Quintic(np.zeros(2), np.zeros(2), 0.0, 0.2)
    arm = load_arm(URDF / "cable_arm_2dof.urdf", transmission=n1)
    # the elbow pushed hard enough that a cable slackens and re-tensions
    dist = lambda t: np.array([0.0, 40.0 * np.sin(2 * np.pi * 10 * t)])  # noqa: E731
    run = simulate_cables(arm, Tdc(2, DT, TdcGains()), ref, None, 0.2, DT, dist)
    assert run.cables.slack.any() and not run.cables.slack[-1].all()
    p = CablePlant(arm, n1)
    hold = TensionDistribution(n1)(arm.gravity(np.zeros(2)))
    x0 = p.equilibrium_state(np.zeros(2), hold.tensions).x
    taus_d = np.array([dist(t) for t in run.t[:-1]])
    xs, kinks = integrate_cables_reference(p, x0, run.cables.motor_torque[:-1], DT, taus_d)
    assert kinks > 0
    assert np.max(np.abs(xs[:, :2] - run.q)) < 1e-6


# ---------------------------------------------------------------------- scenario, files, CLI
def short_scenario(tmp_path: Path, extra: str = "") -> Path:
    text = (ROOT / "benchmarks" / "cables_3dof_n1.toml").read_text()
    text = text.replace("duration = 20.0", "duration = 0.2").replace(
        '"../urdf/cable_arm_3dof_n1.urdf"', f'"{URDF / "cable_arm_3dof_n1.urdf"}"')
    path = tmp_path / "c3.toml"
    path.write_text(text + extra)
    return path


def test_run_scenario_runs_a_routed_arm_and_its_files_keep_the_cables(tmp_path: Path) -> None:
    import warnings

    from cdm_arm import run_scenario
    from cdm_arm.engine import ReferenceEngineNotice
    from cdm_arm.simulation.result import SimulationResult

    with warnings.catch_warnings():  # the compiled engine runs it: no notice
        warnings.simplefilter("error", ReferenceEngineNotice)
        r = run_scenario(short_scenario(tmp_path), "tdc", progress=False)
    assert r.meta["integrator"]["engine"] == "compiled"
    slow = run_scenario(short_scenario(tmp_path), "tdc", progress=False, engine="reference")
    assert "engine" not in slow.meta["integrator"] and np.abs(slow.q - r.q).max() < 1e-11
    assert r.cables is not None and r.cables.tensions.shape == (201, 4)
    m = r.metrics()
    assert m["cables"]["cable_names"] == ["c1", "c2", "c3", "c4"] and not m["cables"]["any_slack"]
    r.save(tmp_path / "run")
    back = SimulationResult.load(tmp_path / "run")
    assert back.metrics()["cables"] == m["cables"]
    assert np.array_equal(back.cables.slack, r.cables.slack)
    # a per-joint run has no cable record: its metrics and files are today's
    sc = load_scenario(ROOT / "benchmarks" / "paper_2dof.toml")
    plain = simulate(**{**sc.simulation_inputs("tdc"), "duration": 0.01}, progress=False)
    assert plain.cables is None and "cables" not in plain.metrics()
    plain.save(tmp_path / "plain")
    with np.load(tmp_path / "plain" / "trajectory.npz") as z:
        assert not any(k.startswith("cable_") for k in z.files)


def test_faults_on_a_routed_arm_run_in_both_engines(tmp_path: Path) -> None:
    from cdm_arm import run_scenario

    faults = ("\n[faults]\nnoise_std = 1e-4\nseed = 1\ntorque_limit = 30.0\n"
              "dropped_samples = [50, 51, 52]\ndelayed_samples = [80, 90]\n"
              "payload_change = [0.1, 2.0]\nstiffness_drop = [0.15, 0.5]\n")
    runs = [run_scenario(short_scenario(tmp_path, faults), "tdc", progress=False, engine=e)
            for e in ("fast", "reference")]
    assert runs[0].meta["faults"]["dropped_samples"] == [50, 51, 52]
    assert list(runs[0].meta["faults"]["payload_change"]) == [0.1, 2.0]
    assert np.abs(runs[0].q - runs[1].q).max() < 1e-11


# ---------------------------------------------------------------------- property: distribution
def random_n_plus_1(n: int, seed: int) -> CableRouting:
    """A random n+1 routing of open cables: a random R projected so that Rᵀ h = 0 for a
    random h > 0, random bounds and pretensions."""
    rng = np.random.default_rng(seed)
    c = n + 1
    h = rng.uniform(0.3, 1.0, c)
    R = rng.normal(size=(c, n)) * 0.05
    R -= np.outer(h, h @ R) / (h @ h)
    lo = rng.uniform(0.0, 20.0, c)
    hi = lo + rng.uniform(50.0, 1000.0, c)
    names = tuple(f"j{i}" for i in range(n))
    cables = tuple(f"c{i}" for i in range(c))
    return CableRouting(joint_names=names, motor_names=cables, cable_names=cables, routing=R,
                        motor_map=np.eye(c) * 0.05, stiffness=np.full(c, 1e6),
                        damping=np.full(c, 1e3), open=np.ones(c, bool),
                        pretension=lo + rng.uniform(0, 1, c) * (hi - lo), tension_min=lo,
                        tension_max=hi, motor_inertia=np.full(c, 0.1),
                        motor_damping=np.zeros(c), viscous_friction=np.zeros(n),
                        coulomb_friction=np.zeros(n), coulomb_velocity=np.full(n, 0.01))


def feasible_by_lp(r: CableRouting, tau: np.ndarray) -> bool:
    """The independent answer: is there t within the bounds with Rᵀ t = τ (an LP)?"""
    from scipy.optimize import linprog

    res = linprog(np.zeros(r.n_cables), A_eq=r.routing.T, b_eq=tau,
                  bounds=list(zip(r.tension_min, r.tension_max, strict=True)), method="highs")
    return res.status == 0


@given(n=st.integers(1, 4), seed=st.integers(0, 2**31), scale=st.floats(0.1, 20.0))
@settings(max_examples=60, deadline=None)
def test_n_plus_1_distribution_agrees_with_an_lp(n: int, seed: int, scale: float) -> None:
    """On random n+1 routings and torques: the closed-form interval says "saturated" exactly
    when an LP finds no tensions within the bounds (up to a 1e-6 margin), and otherwise
    returns tensions within the bounds that make τ."""
    r = random_n_plus_1(n, seed)
    tau = np.random.default_rng(seed + 1).normal(size=n) * scale
    out = TensionDistribution(r)(tau)
    assert np.all(out.tensions >= r.tension_min - 1e-9)
    assert np.all(out.tensions <= r.tension_max + 1e-9)
    if not out.saturated:
        assert np.allclose(r.routing.T @ out.tensions, tau, atol=1e-8 * max(1.0, scale))
        assert feasible_by_lp(r, tau)
    else:
        # not feasible, unless only by a hair (the LP's own tolerance)
        assert not feasible_by_lp(r, tau) or not feasible_by_lp(r, tau * (1 + 1e-6))


def test_cable_plant_refuses_bad_inputs(arm2: Arm, n1: CableRouting) -> None:
    p = CablePlant(arm2, n1)
    s = p.equilibrium_state(np.zeros(2), TensionDistribution(n1)(arm2.gravity(np.zeros(2)))
                            .tensions)
    with pytest.raises(ModelError, match="u should be 3 finite numbers") as info:
        p.step(s, np.zeros(2), DT)
    assert info.value.field == "u"
    with pytest.raises(ModelError, match="tau_d should be 2 finite"):
        p.step(s, np.zeros(3), DT, np.array([np.nan, 0.0]))
    with pytest.raises(ModelError, match="dt must be"):
        p.step(s, np.zeros(3), 0.0)
    with pytest.raises(ModelError, match="CableState of 2 joints and 3 motors"):
        p.step(CablePlant(arm2, routing(arm2, "2n")).state(0.0, np.zeros(12)), np.zeros(3), DT)
    with pytest.raises(ModelError, match="routing joints"):
        CablePlant(load_arm(URDF / "cable_arm_3dof_n1.urdf"), n1)


def test_ur5_wrist_differential_is_coupled_and_runs() -> None:
    """The UR5's wrist differential: two closed cables over both wrist joints with unequal
    stiffness, so Rᵀ K R has the off-diagonal r² (k_a − k_b) = 1200 N·m/rad; the
    distribution is the routing's inverse; a short run keeps the envelope."""
    import warnings

    from cdm_arm.experiment.cables import run_cable_scenario

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sc = load_scenario(ROOT / "benchmarks" / "ur5_differential.toml")
        arm = sc.build_arm()
    r = arm.routing
    assert r is not None and not r.open.any() and not r.is_identity_closed
    K = (r.routing.T * r.stiffness) @ r.routing
    w1, w2 = arm.joint_names.index("wrist_1_joint"), arm.joint_names.index("wrist_2_joint")
    assert K[w1, w2] == pytest.approx(1200.0) and K[w1, w1] == pytest.approx(4400.0)
    tau = np.linspace(-3.0, 3.0, 6)
    out = TensionDistribution(r)(tau)
    assert not out.saturated and np.allclose(out.joint_torque, tau, rtol=1e-12, atol=1e-12)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        run = run_cable_scenario(sc, "tdc", duration=0.05)
    assert run.violation is None and run.cables is not None


def test_a_step_depends_only_on_its_inputs(arm2: Arm, n1: CableRouting) -> None:
    """The carried first sub-step serves only a step that continues the last one: a step
    from a state where the last did not end gives what a fresh plant gives, bit for bit."""
    p, s, u = slack_inputs(arm2, n1, 40)
    for k in range(30):
        s = p.step(s, u[k], DT)
    p.step(s, u[30], DT)
    p.step(p.state(0.0, np.array(s.x) * 1.001), u[0], DT)  # an unrelated step
    assert np.array_equal(p.step(s, u[30], DT).x, CablePlant(arm2, n1).step(s, u[30], DT).x)


def test_general_path_on_the_identity_routing_is_todays_loop_to_round_off(arm2: Arm) -> None:
    """simulate_cables on today's transmission as a routing (one closed cable per joint)
    against simulate on FlexiblePlant with the same method (RODAS4, error-controlled, the
    Jacobian every step): the same sub-steps and rejections, q equal to round-off (measured
    5.6e-16 rad over 2 s with tdc, 4.7e-15 with astmftsm)."""
    sc = load_scenario(ROOT / "benchmarks" / "paper_2dof.toml")
    runs = []
    for routed in (False, True):
        i = sc.simulation_inputs("astmftsm")
        if routed:
            runs.append(simulate_cables(
                i["arm"], i["controller"], i["reference"], i["envelope"], 0.5, DT,
                i["disturbance"], i["q0"],
                routing=CableRouting.from_transmission(i["arm"].transmission)))
        else:
            plant = FlexiblePlant(i["arm"], "rodas4", None, jacobian_reuse=1)
            runs.append(simulate(**{**i, "duration": 0.5, "plant": plant}, progress=False))
    a, b = runs
    assert np.max(np.abs(a.q - b.q)) < 1e-13
    assert np.allclose(a.tau_m, b.tau_m, rtol=0, atol=1e-9)
    for key in ("substeps_total", "rejected"):
        assert a.meta["integrator"][key] == b.meta["integrator"][key]
