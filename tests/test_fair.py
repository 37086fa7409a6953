"""A fair comparison (issue 20): one estimator for every controller ([tde]), the
'unequal estimators' line, the robust law's k1 that rises and falls under a derived ceiling,
the tuner's model of the implicit step it runs, one tuning rule for every law, and the metrics
that flatter no law, against hand-computed values."""

from __future__ import annotations

import json
import math
import warnings
from pathlib import Path

import numpy as np
import pytest

from cdm_arm.cli import main
from cdm_arm.control import CONTROLLERS
from cdm_arm.control.astmftsm_robust import AstMftsmRobust, AstMftsmRobustGains, _implicit_step
from cdm_arm.control.tuning import (
    GAIN_MARGIN,
    GAIN_SCALES,
    K1_HEADROOM,
    K1_MARGIN,
    k1_ceiling,
    outer_loops,
)
from cdm_arm.control.tuning.tune import (
    _MFTSM_CANDIDATES,
    _NFTSM_CANDIDATES,
    _NFTSM_SURFACE,
    _TDC_CANDIDATES,
)
from cdm_arm.engine import simulate_fast
from cdm_arm.errors import ScenarioError
from cdm_arm.experiment.scenario import load_scenario, run_scenario, scenario_from_mapping
from cdm_arm.names import md_escape
from cdm_arm.runs.sweep_report import comparison_table, summarise
from cdm_arm.simulation.result import CONVERGENCE_LEVELS, POST_MOVE_MARGIN, SimulationResult

ROOT = Path(__file__).resolve().parent.parent
PAPER = ROOT / "benchmarks" / "paper_2dof.toml"


def _paper(**changes) -> dict:
    data = json.loads(json.dumps(load_scenario(PAPER).data))
    data["arm"] = load_scenario(PAPER).arm
    data.update(changes)
    return data


def _paper_file(tmp_path: Path, tail: str) -> Path:
    """benchmarks/paper_2dof.toml cut to 0.05 s, its last line (TDC's K_D) replaced by
    ``tail``."""
    text = PAPER.read_text(encoding="utf-8").replace('"../urdf/', f'"{ROOT}/urdf/').replace(
        "duration = 20.0", "duration = 0.05")
    assert text.rstrip().endswith("Kd = 20.0")
    path = tmp_path / "s.toml"
    path.write_text(text.rstrip()[: -len("Kd = 20.0")] + tail, encoding="utf-8")
    return path


# ---------------------------------------------------------------------- one estimator
def test_every_controller_gets_the_scenarios_estimator() -> None:
    sc = scenario_from_mapping(_paper(tde={"delay_steps": 2, "averaged": True,
                                           "filter_hz": 80.0, "startup": 0.01}))
    for name in CONTROLLERS:
        g = sc.build_controller(name, 2).gains
        assert (g.tde_delay_steps, g.tde_averaged, g.tde_filter_hz, g.tde_startup) == (
            2, True, 80.0, 0.01), name
    assert sc.tde_overrides() == {} and sc.unequal_estimators() is None


def test_without_a_tde_table_every_controller_has_the_papers_form() -> None:
    """The paper case: plain, L = 1 for all, astmftsm_robust included (its own default is
    no longer the averaged form)."""
    sc = load_scenario(PAPER)
    for name in CONTROLLERS:
        g = sc.build_controller(name, 2).gains
        assert (g.tde_delay_steps, g.tde_averaged) == (1, False), name
    assert sc.unequal_estimators() is None
    assert CONTROLLERS["astmftsm_robust"].gains_class().tde_averaged is False


def test_an_override_is_reported_in_one_line(tmp_path: Path, capsys) -> None:
    data = _paper(tde={"averaged": True}, duration=0.05)
    data["controllers"]["tdc"]["tde_averaged"] = False
    sc = scenario_from_mapping(data)
    assert sc.tde_overrides() == {"tdc": {"tde_averaged": False}}
    assert sc.build_controller("tdc", 2).gains.tde_averaged is False
    assert sc.build_controller("nftsm", 2).gains.tde_averaged is True
    line = sc.unequal_estimators()
    assert line == ("unequal estimators: astmftsm, astmftsm_robust, nftsm (averaged, L = 1); "
                    "tdc (plain, L = 1) (overrides of [tde]: [controllers.tdc] sets "
                    "tde_averaged = False)")
    # compare prints it and the report carries it
    path = _paper_file(tmp_path, "Kd = 20.0\ntde_averaged = false\n\n[tde]\naveraged = true\n")
    out = tmp_path / "out"
    assert main(["compare", str(path), "--out", str(out), "--no-plots", "--quiet"]) == 0
    printed = capsys.readouterr().out.splitlines()
    assert printed.count(line) == 1
    report = (out / "report.md").read_text(encoding="utf-8")
    # markdown-escaped as every text the report carries (cdm_arm.names.md_escape, i21)
    assert "**" + md_escape("unequal estimators: astmftsm, astmftsm_robust, nftsm (averaged, "
                            "L = 1); tdc (plain, L = 1)") + "**" in report


def test_equal_estimators_say_so_in_the_report(tmp_path: Path, capsys) -> None:
    path = _paper_file(tmp_path, "Kd = 20.0\n")
    out = tmp_path / "out"
    assert main(["compare", str(path), "--out", str(out), "--no-plots", "--quiet"]) == 0
    assert "unequal" not in capsys.readouterr().out
    report = (out / "report.md").read_text(encoding="utf-8")
    assert "Estimator: every TDE-based controller uses the same TDE (plain, L = 1)." in report


@pytest.mark.parametrize(("table", "key", "value"), [
    ({"delay_steps": 0}, "tde.delay_steps", "0"),
    ({"delay_steps": 1.5}, "tde.delay_steps", "1.5"),
    ({"delay_steps": True}, "tde.delay_steps", "True"),
    ({"averaged": 1}, "tde.averaged", "1"),
    ({"filter_hz": 600.0}, "tde.filter_hz", "600"),
    ({"filter_hz": -1.0}, "tde.filter_hz", "-1"),
    ({"startup": 0.001}, "tde.startup", "0.001"),
    ({"startup": 30.0}, "tde.startup", "30"),
    ({"delay": 2}, "tde.delay", "delay"),
])
def test_bad_tde_values_name_the_key_and_value(table, key, value) -> None:
    with pytest.raises(ScenarioError) as info:
        scenario_from_mapping(_paper(tde=table))
    assert info.value.key == key
    assert value in str(info.value)


def test_bad_tde_in_a_file_is_one_line_on_stderr(tmp_path: Path, capsys) -> None:
    text = PAPER.read_text(encoding="utf-8").replace(
        '[report]', '[tde]\ndelay_steps = -2\n\n[report]').replace(
        '"../urdf/', f'"{ROOT}/urdf/')
    path = tmp_path / "bad.toml"
    path.write_text(text, encoding="utf-8")
    assert main(["check", str(path)]) != 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "tde.delay_steps" in err[0] and "-2" in err[0]


def test_a_sweep_gives_every_controller_its_estimator(tmp_path: Path) -> None:
    from cdm_arm.runs.sweep import load_sweep
    from cdm_arm.runs.variation import variation_inputs

    sweep = load_sweep(ROOT / "benchmarks" / "robustness_2dof.toml")
    assert sweep.unequal_estimators() is None
    for c in sweep.controllers:
        v = sweep.variations(c)[0]
        g = variation_inputs(sweep.scenario, c, v)["controller"].gains
        assert g.tde_averaged is True and g.tde_delay_steps == v.tde_delay_steps, c
    bad = tmp_path / "bad.toml"
    bad.write_text((ROOT / "benchmarks" / "robustness_2dof.toml").read_text(
        encoding="utf-8").replace("averaged = true", "averaged = \"yes\"").replace(
        '"paper_2dof.toml"', f'"{PAPER}"'), encoding="utf-8")
    with pytest.raises(ScenarioError, match="tde.averaged"):
        load_sweep(bad)


# ---------------------------------------------------------------------- the robust law
@pytest.fixture(scope="module")
def paper_run_model():
    from cdm_arm.control.tuning import RunModel

    inp = load_scenario(PAPER).simulation_inputs("astmftsm")
    return RunModel.of(inp["arm"], inp["reference"], inp["envelope"], inp["duration"],
                       inp["dt"], poses=3)


def test_k1_max_is_the_critical_k1_over_the_margin_and_k1_0_is_below() -> None:
    """With the averaged estimator (k1_crit 66 on the paper's arm) the ceiling is above k1(0);
    with the paper's plain one (37 / K1_MARGIN = 9.3 < 10) it is held at k1(0)."""
    plain = load_scenario(PAPER).tuning("astmftsm_robust")
    assert plain.gains["k1_max"] == 10.0 == plain.gains["k1_init"]
    sc = scenario_from_mapping(_paper(tde={"averaged": True}))
    t = sc.tuning("astmftsm_robust")
    assert t is not None and t.auto == ("k1_max",)
    crit = k1_ceiling(sc.run_model(), t.gains, rtol=0.02)
    assert t.gains["k1_max"] == pytest.approx(crit / K1_MARGIN)
    assert t.gains["k1_init"] == 10.0 < t.gains["k1_max"]
    assert sc.build_controller("astmftsm_robust", 2).gains.k1_max == t.gains["k1_max"]


class _Steps:
    """τ_d: 0, then ``high`` N·m on every joint from ``t_up`` to ``t_down`` [s], then 0."""

    def __init__(self, n: int, high: float, t_up: float, t_down: float) -> None:
        self.n, self.high, self.t_up, self.t_down = n, high, t_up, t_down

    def __call__(self, t: float) -> np.ndarray:
        return np.full(self.n, self.high if self.t_up <= t < self.t_down else 0.0)


def test_k1_rises_when_the_disturbance_steps_up_and_falls_after() -> None:
    """A 20 N·m step on both joints at 1 s, off at 2 s: each step pushes ‖S‖ above ε for a
    few samples (the TDE sees it one period late), so k1 rises above k1(0); once ‖S‖ is back
    under ε it falls (k̇1 = −k̄1 ‖S‖), and it never passes its derived ceiling (the averaged
    estimator: with the plain one the ceiling is k1(0))."""
    sc = scenario_from_mapping(_paper(duration=3.0, tde={"averaged": True}))
    inp = sc.simulation_inputs("astmftsm_robust")
    k1_max = inp["controller"].gains.k1_max
    r = simulate_fast(**{**inp, "disturbance": _Steps(2, 20.0, 1.0, 2.0)}, progress=False)
    assert r.completed
    k1 = r.k1[:, 0]
    t = r.t
    k1_0 = 10.0
    before = k1[(t > 0.5) & (t < 1.0)]
    assert np.all(np.diff(before) <= 0) and before[-1] < k1_0  # falls while ‖S‖ < ε
    during = k1[(t >= 1.0) & (t < 1.1)]
    assert during.max() > k1_0 + 1e-3  # rose above k1(0) at the step up
    after = k1[t > 2.2]
    assert np.all(np.diff(after) <= 0) and after[-1] < k1.max()  # and falls again
    assert k1.max() <= k1_max


def test_k1_rises_to_its_ceiling_when_the_disturbance_keeps_growing() -> None:
    """Encoder noise keeps ‖S‖ above ε: k1 rises from k1(0) (fast: k̄1 = 200) and stops at
    the ceiling."""
    from cdm_arm.simulation.closed_loop import Faults

    data = _paper(duration=2.0, tde={"averaged": True})
    data["controllers"]["astmftsm_robust"]["k1_rate"] = 200.0
    sc = scenario_from_mapping(data)
    inp = sc.simulation_inputs("astmftsm_robust")
    k1_max = inp["controller"].gains.k1_max
    r = simulate_fast(**{**inp, "faults": Faults(noise_std=1e-4, seed=1)}, progress=False)
    assert r.k1[:, 0].max() == pytest.approx(k1_max) and r.k1[0, 0] == 10.0


def test_the_implicit_step_is_a_one_step_deadbeat_near_zero() -> None:
    """The small-signal law the tuner models: with ‖S + h z‖ <= ½ h² k2, S⁺ = 0 and
    z⁺ = z − h k2 ξ2 = −S/h (so v = −S/h, whatever k1)."""
    h, k1, k2, k3 = 1e-3, np.array([10.0, 10.0]), np.array([10.0, 10.0]), np.array([8.0, 8.0])
    S = np.array([1e-6, -2e-6])
    z = np.array([1e-4, 5e-4])
    w = S + h * z
    assert np.linalg.norm(w) <= 0.5 * h * h * k2[0]
    S_plus, xi2 = np.empty(2), np.empty(2)
    _implicit_step(w, k1, k2, k3, h, 1.0, False, S_plus, xi2)
    np.testing.assert_array_equal(S_plus, 0.0)
    np.testing.assert_allclose(z - h * k2 * xi2, -S / h, rtol=1e-12)


def test_the_tuner_models_the_implicit_step_that_runs(paper_run_model) -> None:
    """The fully implicit form's window is the explicit law's cut by the deadbeat loop: a far
    lower upper edge. That form run at M̄ twice that edge chatters (torque variation several
    times that at the M̄ the tuner picks), inside it it does not."""
    run = paper_run_model
    sc = load_scenario(PAPER)
    gains = {**sc.tuning("astmftsm_robust").gains, "implicit_integral": True}
    explicit = run.windows("astmftsm_robust", {**gains, "implicit": False})
    implicit = run.windows("astmftsm_robust", gains)
    assert implicit[0].window[1] < 0.5 * explicit[0].window[1]
    assert "implicit, S+ = 0" in next(iter(implicit[0].cases))
    loops = outer_loops("astmftsm_robust", gains, 2, run.amplitude, run.dt)
    assert loops[0].kp == pytest.approx(1.0 / (2.0 * run.dt))
    assert loops[0].kd == pytest.approx(0.5 + 1.0 / run.dt)
    top = implicit[0].window[1]

    def variation(m: float) -> float:
        data = _paper(duration=8.0)
        data["controllers"]["astmftsm_robust"]["M_bar"] = [m, 0.06]
        data["controllers"]["astmftsm_robust"]["implicit_integral"] = True
        s = scenario_from_mapping(data)
        r = simulate_fast(**s.simulation_inputs("astmftsm_robust"), progress=False)
        assert r.completed
        return r.metrics()["torque_variation"][0]

    assert variation(2.0 * top) > 2.0 * variation(0.5 * top)


def test_the_semi_implicit_step_keeps_the_paper_laws_accuracy() -> None:
    """The default discretisation (implicit proportional term, explicit integral) keeps the
    integral action the fully implicit form loses (its deadbeat resets z): on the paper case at
    the printed gains its post-move RMS error is within 1.2x of the paper law's on each joint
    (measured 9.12e-7 / 2.33e-6 against 1.36e-6 / 2.21e-6 rad), under half the fully implicit
    form's (2.95e-6 / 5.11e-6), with less torque variation than the paper law's."""
    def post_move(name: str, **gains: object) -> tuple[np.ndarray, np.ndarray]:
        data = _paper()
        data["controllers"][name].update(gains)
        m = run_scenario(scenario_from_mapping(data), name, progress=False).metrics()
        return np.asarray(m["post_move_rms_error"]), np.asarray(m["torque_variation"])

    paper, paper_tv = post_move("astmftsm")
    semi, semi_tv = post_move("astmftsm_robust")
    whole, _ = post_move("astmftsm_robust", implicit_integral=True)
    assert np.all(semi <= 1.2 * paper), (semi, paper)
    assert np.all(semi < 0.5 * whole), (semi, whole)
    assert np.all(semi_tv < paper_tv), (semi_tv, paper_tv)


def test_the_robust_law_at_automatic_gains_does_not_chatter() -> None:
    """Issue 20's acceptance on the paper case at every law's automatic gains
    (benchmarks/paper_2dof_auto.toml): the ladder's k1(0) = 20 is within 6 dB of the critical
    k1 (19.2), so k1(0) starts K1_HEADROOM under the ceiling k1_crit / K1_MARGIN (k1 can
    rise); the shoulder's torque variation is then within 1.2x NFTSM's (measured 1.70 against
    1.65 N·m/s) and the post-move RMS error within 1.2x the paper law's (8.1e-7 / 2.1e-6
    against 2.1e-6 / 2.2e-6 rad)."""
    sc = load_scenario(ROOT / "benchmarks" / "paper_2dof_auto.toml")
    t = sc.tuning("astmftsm_robust")
    crit = k1_ceiling(sc.run_model(), t.gains, rtol=0.02)
    assert t.gains["k1_max"] == pytest.approx(crit / K1_MARGIN)
    assert t.gains["k1_init"] == pytest.approx(t.gains["k1_max"] / K1_HEADROOM)
    assert crit < GAIN_MARGIN * 20.0  # the ladder's k1(0) = 20 is within 6 dB of it
    m = {name: run_scenario(sc, name, progress=False).metrics()
         for name in ("astmftsm", "astmftsm_robust", "nftsm")}
    tv = {name: np.asarray(v["torque_variation"]) for name, v in m.items()}
    post = {name: np.asarray(v["post_move_rms_error"]) for name, v in m.items()}
    assert tv["astmftsm_robust"][0] <= 1.2 * tv["nftsm"][0], tv
    assert np.all(post["astmftsm_robust"] <= 1.2 * post["astmftsm"]), post
    assert m["astmftsm_robust"]["envelope_violation"] is None


def test_semi_implicit_gain_is_the_describing_function_of_the_step() -> None:
    """The tuner's gain N of the semi-implicit proportional map is its describing function:
    the first Fourier coefficient of the map (the compiled step's own solve) over a sine of
    amplitude A, computed here by brute force; below 1/h, the deadbeat 1/h at small A and
    the explicit law's DF gain at large A."""
    from cdm_arm.control.astmftsm_robust import st_solve
    from cdm_arm.control.tuning.loop_model import DF_SQRT, semi_implicit_gain

    h, k1, k3 = 1e-3, 10.0, 8.0

    def v_p(w: float) -> float:  # k1 ξ1(S⁺) with S⁺ + h k1 ξ1(S⁺) = w
        r, _ = st_solve(abs(w), 1.0 + h * k1 * k3, h * k1, 0.0)
        return math.copysign((abs(w) - r * r) / h, w)

    th = np.linspace(0.0, 2 * math.pi, 20001)[:-1]
    for A in (1e-8, 1e-6, 5e-5, 1e-3, 0.0225, 1.0):
        brute = np.mean([v_p(A * math.sin(t)) * math.sin(t) for t in th]) * 2.0 / A
        N = float(semi_implicit_gain(k1, k3, h, A))
        assert N == pytest.approx(brute, rel=1e-6)
        assert 0.0 < N < 1.0 / h
    assert float(semi_implicit_gain(k1, k3, h, 1e-10)) == pytest.approx(1.0 / h, rel=1e-3)
    big = 1e4
    assert float(semi_implicit_gain(k1, k3, h, big)) == pytest.approx(
        k1 * (k3 + DF_SQRT / math.sqrt(big)) / (1.0 + h * k1 * k3), rel=0.05)


def test_the_robust_law_gets_stable_automatic_gains_on_ur5() -> None:
    """Regression (fbf2682): UR5's elbow's deadbeat window lies below the explicit law's
    (0.0008 .. 0.011 against 0.017 .. 0.14 at k1(0) = 5, k3 = 4) and does not move with the
    gains, so required on every joint it failed every candidate (gains at the ladder's bottom,
    "no M_bar is stable" on four joints). There the deadbeat case gives way to the explicit
    ones (:meth:`RunModel.loops`): no problems, a stable coupled loop (the ceiling is held at
    k1(0): k1_crit / K1_MARGIN is below it)."""
    with warnings.catch_warnings():  # UR5 has no transmission sidecar: the default rule
        warnings.simplefilter("ignore")
        sc = load_scenario(ROOT / "benchmarks" / "ur5_envelope.toml")
        robust = sc.tuning("astmftsm_robust")
    run = sc.run_model()
    assert robust.problems(run.dt) == []
    assert robust.coupled_radius < 1.0
    # k1_crit 12.1 / K1_MARGIN (4) is below k1(0) = 5, which is more than 6 dB under k1_crit:
    # k1(0) is kept and the ceiling held at it
    assert robust.gains["k1_init"] == 5.0 == robust.gains["k1_max"]
    raw = outer_loops("astmftsm_robust", robust.gains, run.n, run.amplitude, run.dt)
    used = run.loops("astmftsm_robust", robust.gains)
    assert raw[0].label == used[0].label == "implicit, S+ = 0"
    elbow = run.joint_names.index("elbow_joint")
    assert np.asarray(raw[0].kd)[elbow] == pytest.approx(
        1.0 / np.asarray(robust.gains["varpi"], dtype=float).reshape(-1)[0] + 1.0 / run.dt)
    assert np.asarray(used[0].kd)[elbow] == pytest.approx(np.asarray(raw[-1].kd)[elbow])


def test_one_tuning_rule_for_every_law() -> None:
    """The candidates of every law are its own printed / default gains times the same
    ladder: none is capped at its default while another rises above it."""
    from cdm_arm.control import AstMftsmGains, NftsmGains, TdcGains

    a, n, t = AstMftsmGains(), NftsmGains(), TdcGains()
    ladders = {
        "astmftsm k1(0)": [c[0] / a.k1_init for c in _MFTSM_CANDIDATES],
        "astmftsm k3": [c[1] / a.k3 for c in _MFTSM_CANDIDATES],
        "nftsm rho1_max": [c / n.rho1_max for c in _NFTSM_CANDIDATES],
        "nftsm surface": [c / n.k1 for c in _NFTSM_SURFACE],
        "tdc omega": [c / math.sqrt(t.Kp) for c in _TDC_CANDIDATES],
    }
    for name, ladder in ladders.items():
        np.testing.assert_allclose(ladder, GAIN_SCALES, err_msg=name)
    assert max(GAIN_SCALES) > 1.0  # every law may rise, not only one


# ---------------------------------------------------------------------- metrics
def _tiny() -> SimulationResult:
    t = np.array([0.0, 1.0, 2.0, 3.0, 4.0])
    e = np.array([[0.0, 3e-4], [2e-3, -1.5e-3], [5e-4, 3e-5], [-2.5e-5, 1.2e-5],
                  [1.5e-5, -5e-6]])
    tau = np.array([[0.0, 1.0], [1.0, 1.0], [-1.0, 2.0], [0.0, 2.0], [0.0, 0.0]])
    z = np.zeros_like(e)
    return SimulationResult(t=t, q=e, dq=z, q_ref=z, dq_ref=z, e=e, tau_m=tau, tau_d=z,
                            env_low=np.ones_like(e), env_high=np.ones_like(e), S=z, k1=z,
                            joint_names=("a", "b"), controller="x", duration=4.0, dt=1.0,
                            meta={"reference_settles_at": 1.0,
                                  "convergence_threshold": 1e-4})


def test_new_metrics_against_hand_computed_values() -> None:
    m = _tiny().metrics()
    assert POST_MOVE_MARGIN == 1.0 and m["post_move_from"] == 2.0
    # after t = 2 s: samples at 3 and 4 s
    assert m["post_move_rms_error"] == pytest.approx(
        [math.sqrt((2.5e-5**2 + 1.5e-5**2) / 2), math.sqrt((1.2e-5**2 + 5e-6**2) / 2)])
    assert m["post_move_max_abs_error"] == pytest.approx([2.5e-5, 1.2e-5])
    assert m["convergence_thresholds"] == pytest.approx([1e-4 * f for f in CONVERGENCE_LEVELS])
    assert list(CONVERGENCE_LEVELS) == [10.0, 1.0, 0.2, 0.1]
    # |e| stays below 1e-3 from t = 2 (a and b); below 1e-4 from 3 (a), 2 (b); below 2e-5
    # from 4 (a), 3 (b); below 1e-5 never (a: 1.5e-5 at the end), from 4 (b)
    assert m["convergence_times"] == [[2.0, 2.0], [3.0, 2.0], [4.0, 3.0], [None, 4.0]]
    assert m["convergence_time"] == m["convergence_times"][1]
    # total variation per second: a: 1 + 2 + 1 + 0 = 4 over 4 s; b: 0 + 1 + 0 + 2 = 3
    assert m["torque_variation"] == pytest.approx([1.0, 0.75])


def test_post_move_is_none_when_the_run_does_not_say() -> None:
    r = _tiny()
    r.meta.pop("reference_settles_at")
    m = r.metrics()
    assert m["post_move_from"] is None and m["post_move_rms_error"] is None


def test_the_sweep_table_prints_kept_rms_and_torque_variation() -> None:
    from types import SimpleNamespace

    def row(rms, tv, post, kept=True):
        return {"rms_error": rms, "torque_variation": tv, "post_move_rms_error": post,
                "max_abs_error": rms, "rms_torque": [1.0, 1.0], "peak_torque": [1.0, 1.0],
                "simulated_time_s": 1.0, "diverged": None,
                "envelope_violation": None if kept else {"t": 0.5}}

    rows = {"a": [row([1e-4, 3e-4], [2.0, 1.0], [1e-5, 2e-5]),
                  row([2e-4, 1e-4], [1.0, 5.0], [3e-5, 1e-5], kept=False)]}
    sweep = SimpleNamespace(name="s", runs=2, scenario=SimpleNamespace(name="p", duration=1.0))
    summary = summarise(sweep, rows, {})
    table = comparison_table(summary)
    assert table[2] == "| a | 50.0 % | 0.00025 | 2.5e-05 | 3.5 |"
    assert summary["controllers"]["a"]["torque_variation_max_joint"]["mean"] == 3.5
    # A second controller that keeps run 1 and loses run 0: no run is kept by both.
    rows["b"] = [row([1e-3, 1e-3], [1.0, 1.0], [1e-5, 1e-5], kept=False),
                 row([5e-5, 1e-5], [1.0, 1.0], [1e-5, 1e-5])]
    assert summarise(sweep, rows, {})["kept_by_all_runs"] == 0
    # With a third run both keep: the paired column is the mean over that run alone.
    rows["a"].append(row([4e-4, 1e-4], [1.0, 1.0], [1e-5, 1e-5]))
    rows["b"].append(row([1e-4, 2e-4], [1.0, 1.0], [1e-5, 1e-5]))
    summary = summarise(sweep, rows, {})
    assert summary["kept_by_all_runs"] == 1
    table = comparison_table(summary)
    assert "over the 1 runs every controller kept" in table[0]
    assert table[2].startswith("| a | 66.7 % | 0.0003 | 0.0004 |")
    assert table[3].startswith("| b | 66.7 % | 0.000417 | 0.0002 |")


def test_no_stable_k1_holds_the_ceiling_at_k1_0() -> None:
    """An envelope far tighter than the law can hold: the linearised loop is unstable for every
    k1 (k1_ceiling = 0), no ceiling can be derived, k1_max = k1(0) (k1 only adapts down)."""
    data = _paper(duration=1.0)
    data["envelope"]["low"] = {"kind": "exponential", "a": 0.0, "b": 0.0, "c": 1e-7}
    sc = scenario_from_mapping(data)
    t = sc.tuning("astmftsm_robust")
    assert k1_ceiling(sc.run_model(), t.gains, rtol=0.02) == 0.0
    assert t.gains["k1_max"] == 10.0 == t.gains["k1_init"]


def _wide_seed_11(tmp_path: Path) -> Path:
    """benchmarks/robustness_2dof_wide.toml with seed 11 (the sweep on which the robust law
    once lost three arms), its scenario path absolute."""
    text = (ROOT / "benchmarks" / "robustness_2dof_wide.toml").read_text(encoding="utf-8")
    assert "seed = 7\n" in text and 'scenario = "paper_2dof.toml"' in text
    text = text.replace("seed = 7\n", "seed = 11\n").replace(
        'scenario = "paper_2dof.toml"', f'scenario = "{PAPER}"')
    path = tmp_path / "wide11.toml"
    path.write_text(text, encoding="utf-8")
    return path


def test_the_guard_keeps_an_arm_whose_critical_k1_is_under_k1_init(tmp_path: Path) -> None:
    """Run 16 of the wide sweep with seed 11 (cable stiffness x 0.44, damping x 0.37, 0.26 kg
    of payload): the tuner's own model puts its critical k1 under Table 2's k1(0) = 10, and
    without the guard the robust law loses the envelope within a second (a 39 Hz torque
    oscillation growing by about 1.6x per 0.1 s); with it (the default) the ceiling falls
    under k1_crit and the run keeps the envelope with errors of about a milliradian."""
    from dataclasses import replace

    from cdm_arm.runs.sweep import load_sweep
    from cdm_arm.runs.variation import _variant_arm, variation_inputs

    sweep = load_sweep(_wide_seed_11(tmp_path))
    sc = sweep.scenario
    v = sweep.variations("astmftsm_robust")[16]
    assert v.damping_scale < 0.4 and v.payload > 0.25
    run = sc.run_model(_variant_arm(sc, v))
    gains = dict(sc.tuning("astmftsm_robust").gains)
    assert k1_ceiling(run, gains, rtol=0.02) < 10.0

    def run_with(**gains: object) -> SimulationResult:
        inp = variation_inputs(sc, "astmftsm_robust", replace(v, gains={**v.gains, **gains}))
        assert inp["controller"].gains.k1_init == 10.0
        return simulate_fast(**inp, progress=False)

    guarded, unguarded = run_with(), run_with(guard=False)
    assert unguarded.violation is not None and unguarded.violation.t < 1.5
    assert guarded.violation is None and guarded.completed
    assert np.abs(guarded.e).max() < 5e-3
    assert guarded.k1[-1, 0] <= 0.5 * 10.0 * (1 + 1e-12)  # the ceiling fell at least once


def test_the_guard_cuts_deeper_when_the_growth_is_faster() -> None:
    """Run 87 of the shipped wider sweep (cable stiffness x 0.34, damping x 0.36, 0.45 kg,
    critical k1 2.64 against k1(0) = 10): its oscillation doubles about every 50 ms. Without
    the guard it leaves the envelope within half a second; halving k1 twice came too late (lost
    at 0.456 s); the guard's first cut, sized by how far the growth is above its threshold,
    takes k1 well under half, and the run keeps the envelope."""
    from dataclasses import replace

    from cdm_arm.runs.sweep import load_sweep
    from cdm_arm.runs.variation import variation_inputs

    sweep = load_sweep(ROOT / "benchmarks" / "robustness_2dof_wider.toml")
    assert sweep.seed == 23
    v = sweep.variations("astmftsm_robust")[87]
    assert v.stiffness_scale < 0.35 and v.damping_scale < 0.37 and v.payload > 0.44

    def run_with(**gains: object) -> SimulationResult:
        inp = variation_inputs(sweep.scenario, "astmftsm_robust",
                               replace(v, gains={**v.gains, **gains}))
        return simulate_fast(**inp, progress=False)

    guarded, unguarded = run_with(), run_with(guard=False)
    assert unguarded.violation is not None and unguarded.violation.t < 0.6
    assert guarded.violation is None and guarded.completed
    k1 = guarded.k1[:, 0]
    first = int(np.flatnonzero(k1[1:] < 0.9 * k1[:-1])[0])  # the guard's first cut
    assert k1[first + 1] < 0.4 * k1[first], (k1[first], k1[first + 1])


def test_the_guard_is_not_fooled_by_the_start_up_under_encoder_noise() -> None:
    """Run 15 of the shipped wide sweep (seed 7; encoder noise 1e-5 rad, cable damping x 1.43,
    an arm that keeps the envelope without the guard): the command's band-passed energy rises
    over the first 0.15 s as the noise reaches it. Averages started from the first sample
    once lagged that rise and halved k1 at 0.2 s; started as plain means they do not act,
    and the first 2 s are the same bit for bit with and without the guard."""
    from dataclasses import replace

    from cdm_arm.runs.sweep import load_sweep
    from cdm_arm.runs.variation import variation_inputs

    sweep = load_sweep(ROOT / "benchmarks" / "robustness_2dof_wide.toml")
    v = sweep.variations("astmftsm_robust")[15]
    assert v.noise_std == 1e-5 and v.damping_scale > 1.4
    results = []
    for guard in (True, False):
        inp = variation_inputs(sweep.scenario, "astmftsm_robust",
                               replace(v, gains={**v.gains, "guard": guard}))
        inp["duration"] = 2.0
        results.append(simulate_fast(**inp, progress=False))
    on, off = results
    assert on.completed and off.completed
    assert np.array_equal(on.k1, off.k1) and np.array_equal(on.e, off.e)


def test_the_guard_does_not_act_on_the_paper_case() -> None:
    """On the paper case, at the printed gains and with a 20 N·m step of the disturbance, the
    guard never lowers the ceiling: the runs with and without it are the same bit for bit."""
    for changes, disturbance in (({}, None), ({"duration": 3.0, "tde": {"averaged": True}},
                                             _Steps(2, 20.0, 1.0, 2.0))):
        results = []
        for guard in (True, False):
            data = _paper(**changes)
            data["controllers"]["astmftsm_robust"]["guard"] = guard
            inp = scenario_from_mapping(data).simulation_inputs("astmftsm_robust")
            if disturbance is not None:
                inp["disturbance"] = disturbance
            results.append(simulate_fast(**inp, progress=False))
        on, off = results
        assert on.completed and off.completed
        assert np.array_equal(on.e, off.e) and np.array_equal(on.k1, off.k1)


def _guard_run(signal: np.ndarray, dt: float = 1e-3, k1: float = 10.0,
               cap: float = 20.0, k1_max: float = 20.0) -> float:
    """The guard alone (astmftsm_robust._guard) fed ``signal`` as the command α τ of one
    joint, sample by sample, with ``k1_max`` and the ceiling ``cap`` (under its start: the
    guard has acted before); the ceiling it leaves."""
    from cdm_arm.control.astmftsm_robust import STATE, _guard

    X = STATE.pack(1, z=0.0, k1=k1, z_k=0.0, beta1=0.0, k1_used=k1, h=dt, g1=0.0, g2=0.0,
                   lp1=0.0, lp2=0.0, cap=cap, gfast=0.0, gslow=0.0, ghold=0.0, gcount=0.0)
    one, mu, used = np.ones(1), np.full(1, 0.2), np.full(1, k1)
    k1_max = np.full(1, k1_max)
    tau = np.zeros(1)
    for x in signal:
        tau[0] = x
        _guard(dt, tau, one, mu, used, k1_max, False, X, 0)
    return float(X[STATE.offset("cap", 1)])


def test_the_guard_acts_on_growth_at_the_cable_mode_only() -> None:
    """A 35 Hz oscillation growing at 3 /s lowers the ceiling to under half the k1 in use,
    one growing at 6 /s lower still (a faster growth cuts deeper); the same oscillation at a
    constant amplitude, white noise, a step, and a 4 Hz oscillation whose amplitude varies
    slowly leave it."""
    t = np.arange(0.0, 4.0, 1e-3)
    rng = np.random.default_rng(3)
    cable = np.sin(2 * np.pi * 35.0 * t)
    cut3 = _guard_run(1e-3 * np.exp(3.0 * t) * cable)
    cut6 = _guard_run(1e-6 * np.exp(6.0 * t) * cable)
    assert 2.5 < cut6 < cut3 < 5.0, (cut3, cut6)
    assert _guard_run(cable) == 20.0
    assert _guard_run(cable + rng.normal(0.0, 1.0, t.size)) == 20.0
    assert _guard_run(np.where(t > 1.0, 50.0, 0.0)) == 20.0
    assert _guard_run((1.0 + 0.5 * np.sin(2 * np.pi * 0.5 * t)) * np.sin(2 * np.pi * 4 * t)) \
        == 20.0


def test_the_guard_once_it_has_acted_catches_slower_growth() -> None:
    """Growth at 1 /s is under the rate the guard acts on at first (about 2 /s), and over the
    one it acts on once it has acted on that joint (about 0.7 /s): halving k1 can land just
    under the arm's critical k1, where the cable mode still grows slowly (run 43 of the
    wider sweep, seed 41). Stationary oscillation and noise still leave the ceiling."""
    t = np.arange(0.0, 4.0, 1e-3)
    rng = np.random.default_rng(5)
    cable = np.sin(2 * np.pi * 35.0 * t)
    slow_growth = 1e-3 * np.exp(1.0 * t) * cable
    assert _guard_run(slow_growth) == 20.0
    assert _guard_run(slow_growth, cap=12.0) == pytest.approx(5.0)
    # With no ceiling (k1_max = None: inf, the state's ceiling the largest float) the guard
    # has not acted yet either.
    no_cap = AstMftsmRobust(2, 1e-3, AstMftsmRobustGains(M_bar=0.12, k1_max=None)
                            ).law_state(np.zeros(2), np.zeros(2))["cap"]
    assert np.all(no_cap == np.finfo(float).max)
    assert _guard_run(slow_growth, cap=float(no_cap[0]), k1_max=math.inf) == no_cap[0]
    assert _guard_run(cable, cap=12.0) == 12.0
    assert _guard_run(cable + rng.normal(0.0, 1.0, t.size), cap=12.0) == 12.0
