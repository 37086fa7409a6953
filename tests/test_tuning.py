"""cdm_arm.control.tuning: the sampled two-mass + TDE loop against the controllers' own code, the
stable window of M̄ against brute-force runs, and auto gains on arms."""

from __future__ import annotations

import importlib.util
import math
import re
import warnings
from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from cdm_arm.control import make_controller
from cdm_arm.control.base import Observation
from cdm_arm.control.tuning import (
    JointModel,
    OuterLoop,
    closed_loop_matrix,
    discretise,
    pick_in_window,
    spectral_radius,
    stable_window,
)
from cdm_arm.errors import ScenarioError
from cdm_arm.experiment.scenario import load_scenario, run_scenario, scenario_from_mapping
from cdm_arm.model.arm import ArmNotice, DefaultTransmissionWarning
from cdm_arm.signals.envelope import EnvelopeSample
from cdm_arm.signals.trajectory import ReferenceSample

ROOT = Path(__file__).resolve().parent.parent
DT = 1e-3
#: A joint like arm3's pitch1 (tests/data/arm3), light link on a soft-ish cable.
JOINT = JointModel.single(J=0.3, m=0.05, k_s=15000.0, d_s=40.0, d_m=0.05, f_v=0.01)
TDC = {"Kp": 100.0, "Kd": 20.0}


def _run_controller(model: JointModel, gains: dict, steps: int, x0: np.ndarray):
    """The real TDC object (cdm_arm.control) on the exactly sampled linear joint: |q_k|, and
    the controller (to read its TDE memory)."""
    Ad, Bd, _ = discretise(model, DT)
    ctrl = make_controller("tdc", 1, DT, gains)
    ctrl.reset(np.zeros(1), np.zeros(1))
    zero, wide = np.zeros(1), np.full(1, 1e9)
    ref, env = ReferenceSample(zero, zero, zero), EnvelopeSample(wide, wide, zero, zero)
    x, qs, states = x0.copy(), [], []
    for k in range(steps):
        states.append(x.copy())
        tau = ctrl.compute(Observation(k * DT, x[2:3].copy(), x[3:4].copy(), ref, env))
        x = Ad @ x + Bd[:, 0] * tau[0]
        qs.append(x[2])
    return np.array(qs), np.array(states), ctrl


def test_discretise_is_the_zero_order_hold_of_the_ode() -> None:
    A, B, E = JOINT.continuous()
    Ad, Bd, Ed = discretise(JOINT, DT)
    x0 = np.array([1e-3, 0.2, -2e-3, 0.1])
    tau, tau_d = 0.7, -0.3
    sol = solve_ivp(lambda t, x: A @ x + B[:, 0] * tau + E[:, 0] * tau_d, (0, DT), x0,
                    method="DOP853", rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(Ad @ x0 + Bd[:, 0] * tau + Ed[:, 0] * tau_d, sol.y[:, -1],
                               rtol=1e-9, atol=1e-13)


@pytest.mark.parametrize("delay, filter_hz, averaged", [
    (1, None, False), (2, None, False), (1, 40.0, False), (3, 25.0, False), (2, None, True),
    (1, 30.0, True)])
def test_closed_loop_matrix_is_what_the_controller_computes(delay: int, filter_hz,
                                                            averaged: bool) -> None:
    """From the same state after the TDE start-up, A_cl^k z reproduces the q of the real
    controller (the compiled TDE + TDC law) to round-off: the model is the code."""
    gains = {**TDC, "M_bar": 0.01, "tde_delay_steps": delay, "tde_filter_hz": filter_hz,
             "tde_averaged": averaged}
    k0, steps, L = delay + 3, 200, delay
    _, states, ctrl = _run_controller(JOINT, gains, k0, np.array([1e-3, 0, 1e-3, 0]))
    A, _, C = closed_loop_matrix(JOINT, 0.01, OuterLoop(100.0, 20.0), DT, delay, filter_hz,
                                 averaged=averaged)
    Ad, Bd, _ = discretise(JOINT, DT)
    # The controller's state block (one joint): [q̈ estimate, f̂, q(t − Δt) … q(t − (L+1)Δt),
    # τ(t − Δt) … τ(t − (L+1)Δt)] (cdm_arm.control.tde).
    X = ctrl.X
    q_hist, tau_hist = X[2:2 + L + 1], X[2 + L + 1:2 + 2 * (L + 1)]
    x = Ad @ states[-1] + Bd[:, 0] * tau_hist[0]  # plant state at k0
    z = np.concatenate([x, q_hist, tau_hist[:L + 1 if averaged else L], X[:1]])
    assert z.size == A.shape[0]
    model_q = []
    for _ in range(steps):
        model_q.append((C @ z)[0])
        z = A @ z
    zero, wide = np.zeros(1), np.full(1, 1e9)
    ref, env = ReferenceSample(zero, zero, zero), EnvelopeSample(wide, wide, zero, zero)
    code_q = []
    for k in range(k0, k0 + steps):
        code_q.append(x[2])
        tau = ctrl.compute(Observation(k * DT, x[2:3].copy(), x[3:4].copy(), ref, env))
        x = Ad @ x + Bd[:, 0] * tau[0]
    np.testing.assert_allclose(model_q, code_q, rtol=1e-8, atol=1e-15)


@pytest.mark.parametrize("edge", ["lo", "hi"])
def test_window_edges_against_brute_force(edge: str) -> None:
    """20 % inside each end of the window the real controller settles, 20 % outside it
    grows (10 s of sampled closed loop from a 1 mrad offset)."""
    lo, hi = stable_window(JOINT, OuterLoop(100.0, 20.0), DT)
    end = lo if edge == "lo" else hi
    inside, outside = (end * 1.2, end / 1.2) if edge == "lo" else (end / 1.2, end * 1.2)
    x0 = np.array([1e-3, 0, 1e-3, 0])
    with np.errstate(all="ignore"):
        q_in, _, _ = _run_controller(JOINT, {**TDC, "M_bar": inside}, 10000, x0)
        q_out, _, _ = _run_controller(JOINT, {**TDC, "M_bar": outside}, 10000, x0)
    assert np.abs(q_in[-1000:]).max() < 0.2e-3
    assert not np.abs(q_out[-1000:]).max() < 5e-3  # grown (or non-finite)


def test_lower_edge_is_the_rigid_limit_on_a_stiff_cable() -> None:
    """Rigid joint: τ = f̂ + M̄ u is a PID of gains M̄/Δt (1, K_D, K_P) on the inertia I = J + m;
    Routh on I Δt/M̄ s³ + s² + K_D s + K_P gives M̄ > I Δt K_P / K_D."""
    stiff = JointModel.single(J=0.3, m=0.05, k_s=3e7, d_s=3000.0)
    lo, _ = stable_window(stiff, OuterLoop(100.0, 20.0), DT)
    assert lo == pytest.approx(0.35 * DT * 100.0 / 20.0, rel=0.1)


def test_a_longer_delay_needs_the_averaged_torque() -> None:
    """SPEC section 4: with L > 1 the plain pairing has no window on this flexible joint (L = 2:
    a pole at z = -1 for every M̄; L = 3: unstable for another reason); averaging the torque
    over the second difference's two periods gives one back."""
    for L in (2, 3):
        assert stable_window(JOINT, OuterLoop(100.0, 20.0), DT, L) is None
        lo, hi = stable_window(JOINT, OuterLoop(100.0, 20.0), DT, L, averaged=True)
        assert hi / lo > 50


def test_the_plain_pairing_fails_for_every_m_bar_only_at_even_delays() -> None:
    """SPEC section 4 on a rigid joint (a stiff cable): z^(L+1) − (1 − r/2) z + r/2 has a root
    at z = −1 for every r when L is even, so no M̄ is stable at L = 2 or 4; at odd L = 3, 5 a
    window remains."""
    stiff = JointModel.single(J=0.3, m=0.05, k_s=3e7, d_s=3000.0)
    for L in (2, 4):
        assert stable_window(stiff, OuterLoop(100.0, 20.0), DT, L) is None
        for r in (0.1, 0.7, 1.5):
            assert min(abs(np.roots([1.0, *[0.0] * (L - 1), -(1 - r / 2), r / 2]) + 1)) \
                < 1e-6
    for L in (3, 5):
        assert stable_window(stiff, OuterLoop(100.0, 20.0), DT, L) is not None


def test_pick_in_window_keeps_the_margin() -> None:
    assert pick_in_window(1e-3, 1.0) == pytest.approx(0.5)  # wide: half the top
    assert pick_in_window(0.1, 0.3) == pytest.approx(math.sqrt(0.03))  # narrow: geometric mean
    m = pick_in_window(0.1, 0.9, margin=4.0)
    assert min(m / 0.1, 0.9 / m) == pytest.approx(3.0)
    with pytest.raises(ValueError):
        pick_in_window(0.5, 0.1)


def test_spectral_radius_grows_through_the_upper_edge() -> None:
    lo, hi = stable_window(JOINT, OuterLoop(100.0, 20.0), DT)
    radii = [spectral_radius(closed_loop_matrix(JOINT, m, OuterLoop(100.0, 20.0), DT)[0])
             for m in (math.sqrt(lo * hi), hi * 0.999, hi * 1.001)]
    assert radii[0] < 1 and radii[1] < 1 < radii[2]


# ---------------------------------------------------------------------- arms, no gains
def _any_arm():
    """benchmarks/any_arm.py's scenario builder (the issue's acceptance form)."""
    spec = importlib.util.spec_from_file_location("any_arm", ROOT / "benchmarks" / "any_arm.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


#: example-robot-data arms (ur10 with massless frame links on fixed joints: base, tool0;
#: kinova and bravo7_no_ee with continuous joints, bravo7's F/T-sensor link on a fixed joint;
#: double_pendulum with [0, 0] limits), our paper arm and the 3-joint test arm with its own
#: transmission file.
NO_GAIN_ARMS = ["ur10", "z1", "asr_twodof", "kinova", "bravo7_no_ee", "double_pendulum",
                str(ROOT / "urdf" / "cable_arm_2dof.urdf"),
                str(ROOT / "tests" / "data" / "arm3" / "arm3.urdf")]


@pytest.mark.parametrize("arm", NO_GAIN_ARMS, ids=lambda a: Path(a).stem)
def test_every_controller_keeps_the_envelope_with_no_gains(arm: str) -> None:
    """The issue's acceptance move (0.3 rad quintic per joint from mid-range over 3 s) run
    for its first 1.5 s (the fastest part) under an envelope 0.055-0.08 rad shrinking faster
    than the acceptance's (e^(-3t): 5.6 mrad at 1.5 s), disturbance 0.3 (J + M_ii) cos(5t)
    N·m, no [controllers] table: all three controllers keep the envelope."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DefaultTransmissionWarning)
        warnings.simplefilter("ignore", ArmNotice)
        data = _any_arm().any_arm_scenario(arm, duration=1.5, t1=3.0, decay=3.0)
        sc = scenario_from_mapping(data)
        for name in ("astmftsm", "nftsm", "tdc"):
            tuning = sc.tuning(name)
            assert tuning is not None and "M_bar" in tuning.auto
            assert tuning.problems(sc.control_period) == [], name
            r = run_scenario(sc, name, progress=False, engine="fast")
            assert r.completed, (name, r.violation)
            assert r.meta["gains_auto"]["auto"] == list(tuning.auto)
            assert r.meta["gains"]["M_bar"] == pytest.approx(tuning.gains["M_bar"])


def test_pinned_gains_are_not_tuned_and_auto_is_a_word() -> None:
    paper = load_scenario(ROOT / "benchmarks" / "paper_2dof.toml")
    assert all(paper.tuning(c) is None for c in ("astmftsm", "nftsm", "tdc"))
    assert paper.build_controller("astmftsm", 2).gains.k1_init == 10.0
    data = {**paper.data, "arm": paper.arm, "controllers": {
        "tdc": {"M_bar": "auto", "Kp": 100.0, "Kd": 20.0}, "nftsm": {"M_bar": "automatic"}}}
    sc = scenario_from_mapping(data)
    t = sc.tuning("tdc")
    assert t.auto == ("M_bar",) and t.gains["Kp"] == 100.0
    assert all(w.contains(m) for w, m in zip(t.windows, t.gains["M_bar"], strict=True))
    with pytest.raises(ScenarioError, match="controllers.nftsm.M_bar"):
        sc.tuning("nftsm")


def test_check_warns_per_joint_with_numbers(tmp_path: Path, capsys) -> None:
    """The issue's case: UR10 with the paper's M_bar = 0.12 on every joint."""
    from cdm_arm.cli import main

    text = (ROOT / "benchmarks" / "ur5_envelope.toml").read_text().replace(
        'arm = "ur5"', 'arm = "ur10"').replace("[controllers.tdc]",
                                               "[controllers.tdc]\nM_bar = 0.12")
    path = tmp_path / "ur10.toml"
    path.write_text(text)
    assert main(["check", str(path)]) == 0
    err = capsys.readouterr().err
    assert re.search(r"tdc: joint wrist_3_joint: M_bar 0.12 is outside the stable window "
                     r"\[[0-9.e-]+, [0-9.e-]+\] for J \+ M_ii = 0.00153 at dt = 0.001 s", err), err
    assert not re.search("astmftsm: joint .*: M_bar", err)  # auto: inside their windows
    # UR5's wrist disturbance (0.1 N·m) is too much for UR10's lighter wrists (measured: AST-NFTSM
    # leaves the envelope at 0.18 s, TDC at 6.7 s); the check says so.
    assert re.search(r"nftsm: joint wrist_2_joint: disturbance amplitude 0.1 N·m at 5 rad/s "
                     r"exceeds what it can take", err), err


def test_disturbance_larger_than_the_joint_can_take_is_warned() -> None:
    data = _any_arm().any_arm_scenario(str(ROOT / "tests" / "data" / "arm3" / "arm3.urdf"),
                                       duration=1.5, t1=3.0, decay=3.0)
    sc = scenario_from_mapping(data)
    assert sc.check_gains("tdc")[1] == []
    data["disturbance"] = {"kind": "cosine", "amplitude": 300.0, "omega": 5.0}
    _, problems = scenario_from_mapping(data).check_gains("tdc")
    assert problems and all("disturbance amplitude 300 N·m at 5 rad/s exceeds" in p
                            for p in problems)
