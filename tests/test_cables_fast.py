"""Routed cable arms on the compiled engine (issue 26): :func:`simulate_cables_fast` against
the Python loop :func:`simulate_cables` (the readable definition) on the shipped routed arms,
through slack and re-tension, the compiled tension distribution against the NumPy one, the
divergence and bad-input errors, and the scenario path's default engine."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cdm_arm import load_arm
from cdm_arm.control import Tdc, TdcGains
from cdm_arm.control.distribution import TensionDistribution, distribute
from cdm_arm.engine import ReferenceEngineNotice
from cdm_arm.engine.cables import simulate_cables_fast
from cdm_arm.errors import ScenarioError, SimulationDiverged, StepSizeTooSmall
from cdm_arm.experiment.cables import run_cable_scenario
from cdm_arm.experiment.scenario import load_scenario
from cdm_arm.plant.cables import CablePlant, integrate_cables_reference
from cdm_arm.signals.trajectory import Quintic
from cdm_arm.simulation.cable_loop import simulate_cables

ROOT = Path(__file__).resolve().parent.parent
URDF, BENCH = ROOT / "urdf", ROOT / "benchmarks"
DT = 1e-3
#: (label, scenario, routing file or None for the scenario's own, controller, duration [s])
ARMS = [
    ("2n", "paper_2dof", "cable_arm_2dof_2n.cables.toml", "astmftsm", 0.15),
    ("n+1", "paper_2dof", "cable_arm_2dof_n1.cables.toml", "tdc", 0.15),
    ("3-dof n+1", "cables_3dof_n1", None, "tdc", 0.1),
    ("ur5 differential", "ur5_differential", None, "tdc", 0.03),
]


def both(sc_name: str, routing: str | None, ctrl: str, duration: float, dist: object = None):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sc = load_scenario(BENCH / f"{sc_name}.toml")
        return [run_cable_scenario(sc, ctrl, None if routing is None else URDF / routing,
                                   duration, dist, engine=e) for e in ("fast", "reference")]


def assert_same(fast, ref, q_tol: float = 1e-11) -> None:
    """The compiled run is the Python loop's: q, q̇ to round-off, the same sub-steps and
    rejections, the same slack flags and saturation, tensions to the stiffness's round-off."""
    assert fast.meta["integrator"]["engine"] == "compiled"
    assert len(fast.t) == len(ref.t)
    assert np.max(np.abs(fast.q - ref.q)) < q_tol
    assert np.max(np.abs(fast.dq - ref.dq)) < 1e3 * q_tol
    scale = max(1.0, float(np.max(np.abs(ref.cables.tensions))))
    assert np.max(np.abs(fast.cables.tensions - ref.cables.tensions)) < 1e-6 * scale
    assert np.allclose(fast.tau_m, ref.tau_m, rtol=1e-8, atol=1e-8)
    assert np.array_equal(fast.cables.slack, ref.cables.slack)
    assert np.array_equal(fast.cables.saturated, ref.cables.saturated)
    assert np.array_equal(fast.tau_d, ref.tau_d) and np.array_equal(fast.q_ref, ref.q_ref)
    for key in ("substeps_total", "substeps_max_per_period", "rejected"):
        assert fast.meta["integrator"][key] == ref.meta["integrator"][key], key
    assert (fast.violation is None) == (ref.violation is None)


@pytest.mark.parametrize(("label", "sc_name", "routing", "ctrl", "duration"), ARMS,
                         ids=[a[0] for a in ARMS])
def test_compiled_loop_is_the_python_loop_on_the_shipped_routed_arms(
        label: str, sc_name: str, routing: str | None, ctrl: str, duration: float) -> None:
    fast, ref = both(sc_name, routing, ctrl, duration)
    assert_same(fast, ref)
    steps = int(round(duration / DT))
    assert fast.meta["integrator"]["substeps_total"] >= steps


def test_compiled_loop_through_slack_and_retension() -> None:
    """The n+1 arm's elbow pushed at 40 N·m, 10 Hz: cables go slack and re-tension; the
    compiled loop takes the Python loop's sub-steps (kink-locating tries counted as
    rejections) and its states replayed on the event-located reference stay within 1e-7 rad
    (measured 2.1e-8 at the default tolerances over 0.08 s, 10 kinks)."""
    dist = lambda t: np.array([0.0, 40.0 * np.sin(2 * np.pi * 10 * t)])  # noqa: E731
    fast, ref = both("paper_2dof", "cable_arm_2dof_n1.cables.toml", "tdc", 0.08, dist)
    assert_same(fast, ref)
    slack = fast.cables.slack
    retensioned = (slack[:-1] & ~slack[1:]).any(axis=0)
    assert slack.any() and retensioned.any()
    info = fast.meta["integrator"]
    assert 0 < info["rejected"] < info["substeps_total"]
    arm = load_arm(URDF / "cable_arm_2dof.urdf",
                   transmission=URDF / "cable_arm_2dof_n1.cables.toml")
    p = CablePlant(arm, arm.routing)
    x0 = p.equilibrium_state(fast.q[0], TensionDistribution(arm.routing)(
        arm.gravity(fast.q[0])).tensions).x
    xs, kinks = integrate_cables_reference(p, x0, fast.cables.motor_torque[:-1], DT,
                                           fast.tau_d[:-1])
    assert kinks > 0 and np.max(np.abs(xs[:, :2] - fast.q)) < 1e-7


def test_compiled_loop_at_tight_tolerances_and_with_decimation() -> None:
    from cdm_arm.plant.step_control import StepControl

    arm = load_arm(URDF / "cable_arm_2dof.urdf",
                   transmission=URDF / "cable_arm_2dof_2n.cables.toml")
    ref = Quintic(np.zeros(2), np.array([0.3, -0.2]), 0.0, 0.05)
    dist = lambda t: np.array([25.0 * np.cos(30 * t), -20.0])  # noqa: E731
    tight = StepControl(rtol=1e-9, atol=1e-9)
    runs = [f(arm, Tdc(2, DT, TdcGains()), ref, None, 0.05, DT, dist,
              plant=CablePlant(arm, arm.routing, control=tight))
            for f in (simulate_cables_fast, simulate_cables)]
    assert_same(*runs, q_tol=1e-12)
    assert runs[0].cables.slack.any()
    every = simulate_cables_fast(arm, Tdc(2, DT, TdcGains()), ref, None, 0.05, DT, dist,
                                 plant=CablePlant(arm, arm.routing, control=tight),
                                 record_every=3)
    assert np.array_equal(every.q, runs[0].q[::3])
    assert np.array_equal(every.cables.tensions, runs[0].cables.tensions[::3])


def test_a_diverging_routed_run_says_when_and_where() -> None:
    arm = load_arm(URDF / "cable_arm_2dof.urdf",
                   transmission=URDF / "cable_arm_2dof_n1.cables.toml")
    ref = Quintic(np.zeros(2), np.zeros(2), 0.0, 0.1)
    blow = lambda t: np.array([0.0, 1e9 * (t > 0.02)])  # noqa: E731
    errors = []
    for f in (simulate_cables_fast, simulate_cables):
        with pytest.raises(SimulationDiverged) as info:
            f(arm, Tdc(2, DT, TdcGains()), ref, None, 0.1, DT, blow)
        errors.append(info.value)
    fast, slow = errors
    assert type(fast) is type(slow) is StepSizeTooSmall  # measured: the floor at t = 0.021 s
    assert (fast.variable, fast.joint, fast.step) == (slow.variable, slow.joint, slow.step)
    assert fast.step is not None and 20 <= fast.step <= 100 and fast.t == pytest.approx(slow.t)
    assert f"step {fast.step}" in str(fast) and fast.joint in str(fast)
    part = fast.partial_result
    assert part is not None and len(part.t) == fast.step and part.diverged == str(fast)


def test_bad_disturbance_and_plain_controller() -> None:
    arm = load_arm(URDF / "cable_arm_2dof.urdf",
                   transmission=URDF / "cable_arm_2dof_n1.cables.toml")
    ref = Quintic(np.zeros(2), np.zeros(2), 0.0, 0.1)
    nan = lambda t: np.array([0.0, np.nan if t > 0.005 else 0.0])  # noqa: E731
    with pytest.raises(ScenarioError, match=r"disturbance at t = 0.006 s should be 2 finite"):
        simulate_cables_fast(arm, Tdc(2, DT, TdcGains()), ref, None, 0.01, DT, nan)

    class Plain(Tdc.__mro__[-3]):  # the Controller interface, no compiled law
        name, uses_envelope = "plain", False

        def __init__(self) -> None:
            self.n, self.dt, self.label = 2, DT, "plain"

        def reset(self, q0: np.ndarray, tau0: np.ndarray) -> None:
            self.tau0 = np.asarray(tau0, float)

        def compute(self, obs: object) -> np.ndarray:
            return self.tau0.copy()

    with pytest.warns(ReferenceEngineNotice, match="no compiled law"):
        r = simulate_cables_fast(arm, Plain(), ref, None, 0.01, DT)
    assert "engine" not in r.meta["integrator"] and r.cables is not None


def test_faults_on_the_identity_routing_are_the_per_joint_loops() -> None:
    """Noise, a torque limit, dropped and delayed samples, a payload change and a stiffness
    drop on today's transmission written as a routing (one closed cable per joint): both
    cable loops give what the per-joint loop gives with the same faults (RODAS4
    error-controlled there too), to round-off, so the faults mean on a routed arm what they
    mean per joint."""
    from cdm_arm import FlexiblePlant
    from cdm_arm.model.routing import CableRouting
    from cdm_arm.simulation.closed_loop import Faults, simulate

    sc = load_scenario(BENCH / "paper_2dof.toml")
    faults = Faults(noise_std=2e-4, seed=3, torque_limit=[4.0, 1.5],
                    dropped_samples=tuple(range(100, 110)), delayed_samples=(150, 151, 200),
                    payload_change=(0.2, 1.0), stiffness_drop=(0.12, 0.5))
    i = sc.simulation_inputs("astmftsm")
    plant = FlexiblePlant(i["arm"], "rodas4", None, jacobian_reuse=1)
    per_joint = simulate(**{**i, "duration": 0.3, "plant": plant, "faults": faults},
                         progress=False)
    assert np.abs(per_joint.tau_m).max(axis=0) == pytest.approx([4.0, 1.5])  # binding
    identity = CableRouting.from_transmission(i["arm"].transmission)
    for f in (simulate_cables_fast, simulate_cables):
        i = sc.simulation_inputs("astmftsm")
        r = f(i["arm"], i["controller"], i["reference"], i["envelope"], 0.3, DT,
              i["disturbance"], i["q0"], routing=identity, faults=faults)
        assert np.max(np.abs(r.q - per_joint.q)) < 1e-12
        assert np.allclose(r.tau_m, per_joint.tau_m, rtol=0, atol=1e-9)
        assert r.meta["faults"] == per_joint.meta["faults"]


def test_faults_on_a_routed_arm_compiled_is_python() -> None:
    """Every fault on the n+1 arm through slack (a stiffness drop at 0.05 s, a payload at a
    time between two samples): the compiled loop is the Python loop; a dropped sample holds
    the last tensions, the limit bounds the joint torque."""
    from cdm_arm.simulation.closed_loop import Faults

    arm = load_arm(URDF / "cable_arm_2dof.urdf",
                   transmission=URDF / "cable_arm_2dof_n1.cables.toml")
    ref = Quintic(np.zeros(2), np.zeros(2), 0.0, 0.1)
    dist = lambda t: np.array([0.0, 40.0 * np.sin(2 * np.pi * 10 * t)])  # noqa: E731
    faults = Faults(noise_std=1e-4, seed=7, torque_limit=25.0,
                    dropped_samples=(30, 31, 32, 60), delayed_samples=(40, 41, 70),
                    stiffness_drop=(0.05, 0.3), payload_change=(0.0701, 0.5))
    runs = [f(arm, Tdc(2, DT, TdcGains()), ref, None, 0.1, DT, dist, faults=faults)
            for f in (simulate_cables_fast, simulate_cables)]
    assert_same(*runs)
    r = runs[0]
    assert r.cables.slack.any() and np.abs(r.tau_m).max() <= 25.0 + 1e-9
    for k in (30, 31, 32, 60):
        assert np.array_equal(r.cables.commanded[k], r.cables.commanded[k - 1])
    assert not np.array_equal(r.cables.commanded[33], r.cables.commanded[32])


ROUTINGS = [("2n", URDF / "cable_arm_2dof_2n.cables.toml"),
            ("n1", URDF / "cable_arm_2dof_n1.cables.toml")]


@settings(max_examples=60, deadline=None)
@given(tau=st.lists(st.floats(-60.0, 60.0), min_size=2, max_size=2),
       which=st.sampled_from([0, 1]))
def test_compiled_distribution_is_the_numpy_one(tau: list[float], which: int) -> None:
    """Feasible and infeasible torques alike (the bounds cap 30-40 N·m): the same tensions
    to round-off and the same saturation flag."""
    arm = load_arm(URDF / "cable_arm_2dof.urdf", transmission=ROUTINGS[which][1])
    dist = TensionDistribution(arm.routing)
    want = dist(np.array(tau))
    D = dist.packed()
    got = np.zeros(arm.routing.n_cables)
    sat = distribute(np.array(tau), D, got, np.zeros(D[1].shape[1]))
    assert sat == want.saturated
    assert np.allclose(got, want.tensions, rtol=1e-12, atol=1e-9)
