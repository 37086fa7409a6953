"""One law in one place: the compiled-law interface, controllers loaded by path (the CLI and
scenario files), both engines on the same law code, the applied torque fed to the TDE, and the
averaged TDE form checked exactly on a rigid joint."""

from __future__ import annotations

import json
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

from cdm_arm.control import AstMftsm, Observation, TimeDelayEstimator, make_controller
from cdm_arm.control.tde import tde_state_size
from cdm_arm.engine import ReferenceEngineNotice, simulate_fast
from cdm_arm.errors import ScenarioError
from cdm_arm.experiment.scenario import load_scenario, run_scenario
from cdm_arm.simulation.closed_loop import simulate

from .test_control import _obs, rigid_1dof

ROOT = Path(__file__).resolve().parent.parent
EXAMPLE = ROOT / "examples" / "custom_controller.py"
PAPER = ROOT / "benchmarks" / "paper_2dof.toml"

# The example's law written again in plain NumPy (no compiled law): an independent check that
# the compiled example computes PD + TDE, and the path of a controller without a compiled law.
NUMPY_CONTROLLER = '''
import numpy as np
from cdm_arm.control import Controller, TimeDelayEstimator

class NumpyPdTde(Controller):
    name = "numpy_pd_tde"

    def __init__(self, n, dt):
        super().__init__(n, dt)
        self.M_bar, self.Kp, self.Kd = np.full(n, 0.12), np.full(n, 400.0), np.full(n, 40.0)
        self.tde = TimeDelayEstimator(self.M_bar, dt)

    def reset(self, q0, tau0):
        self.tde.reset(q0, tau0)

    def compute(self, obs):
        e, de = obs.q - obs.ref.q, obs.dq - obs.ref.dq
        f_hat = self.tde.estimate(obs.t, obs.q)
        tau = self.M_bar * (obs.ref.ddq - self.Kd * de - self.Kp * e) + f_hat
        self.tde.record(tau)
        return tau

    def applied(self, tau):
        self.tde.applied(tau)
'''


def cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "cdm_arm.cli", *args], capture_output=True,
                          text=True, cwd=ROOT, timeout=300)


def short(tmp_path: Path, controllers: str = "", duration: float = 2.0) -> Path:
    text = PAPER.read_text().replace("duration = 20.0", f"duration = {duration}")
    assert f"duration = {duration}" in text
    sc = tmp_path / "short.toml"
    sc.write_text(text.replace('arm = "../urdf/', f'arm = "{ROOT}/urdf/') + controllers)
    return sc


def test_custom_controller_from_the_cli_on_the_paper_case(tmp_path: Path) -> None:
    """The acceptance run: the example through the CLI, fused engine, envelope kept."""
    out = tmp_path / "run"
    proc = cli("run", str(PAPER), "--controller", f"{EXAMPLE}:PdTde", "--out", str(out),
               "--no-plots")
    assert proc.returncode == 0, proc.stderr
    assert "reference engine" not in proc.stderr
    m = json.loads((out / "metrics.json").read_text())
    assert m["controller"] == "pd_tde" and m["completed"] and m["reached_end"]
    assert m["samples"] == 20001 and max(m["rms_error"]) < 1e-4


def test_custom_controller_in_a_scenario_table_both_engines_agree(tmp_path: Path) -> None:
    sc = short(tmp_path, f'\n[controllers.mine]\ntype = "{EXAMPLE}:PdTde"\nKp = 300.0\n')
    scenario = load_scenario(sc)
    scenario.validate()
    fast = run_scenario(scenario, "mine", progress=False)
    ref = run_scenario(scenario, "mine", progress=False, engine="reference")
    assert fast.controller == ref.controller == "mine"
    assert fast.meta["gains"]["Kp"] == 300.0
    assert len(fast.t) == len(ref.t) == 2001
    assert np.abs(fast.q - ref.q).max() < 1e-9
    np.testing.assert_allclose(fast.tau_m, ref.tau_m, atol=1e-6)


def test_numpy_controller_runs_in_the_reference_engine_and_equals_the_compiled_one(
        tmp_path: Path) -> None:
    path = tmp_path / "numpy_ctrl.py"
    path.write_text(NUMPY_CONTROLLER)
    inputs = load_scenario(short(tmp_path)).simulation_inputs("tdc")
    n, dt = inputs["arm"].n_joints, inputs["dt"]
    plain = make_controller(f"{path}:NumpyPdTde", n, dt)
    compiled = make_controller(f"{EXAMPLE}:PdTde", n, dt)
    with pytest.warns(ReferenceEngineNotice, match="no compiled law"):
        r_plain = simulate_fast(**{**inputs, "controller": plain}, progress=False)
    r_comp = simulate(**{**inputs, "controller": compiled}, progress=False)
    # Same PD + TDE written twice, independently: equal to round-off on the same plant.
    assert np.abs(r_plain.q - r_comp.q).max() < 1e-12
    np.testing.assert_allclose(r_plain.tau_m, r_comp.tau_m, rtol=0, atol=1e-9)


@pytest.mark.parametrize(("spec", "words"), [
    ("nowhere/ctrl.py:X", ["controller file not found", "nowhere/ctrl.py"]),
    ("{example}:Missing", ["has no class 'Missing'"]),
    ("{example}:PdTdeGains", ["is not a subclass of cdm_arm.control.Controller"]),
    ("{bad}:Broken", ["cannot load controller file", "ZeroDivisionError"]),
    ("{abstract}:Half", ["does not implement", "compute"]),
])
def test_bad_controller_specs_are_one_line_errors(tmp_path: Path, spec: str,
                                                   words: list[str]) -> None:
    (tmp_path / "bad.py").write_text("x = 1 / 0\n")
    (tmp_path / "abstract.py").write_text(
        "from cdm_arm.control import Controller\n"
        "class Half(Controller):\n    name = 'half'\n    def reset(self, q0, tau0): pass\n")
    spec = spec.format(example=EXAMPLE, bad=tmp_path / "bad.py",
                       abstract=tmp_path / "abstract.py")
    with pytest.raises(ScenarioError) as info:
        make_controller(spec, 2, 1e-3)
    for w in words:
        assert w in str(info.value)
    proc = cli("run", str(PAPER), "--controller", spec, "--out", str(tmp_path / "o"))
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("cdm-arm: error:"), proc.stderr
    assert not (tmp_path / "o").exists()


def test_tde_records_the_applied_torque_not_the_command() -> None:
    """SPEC section 4 [fix]: after saturation the TDE remembers what the plant received."""
    n = 2
    c = AstMftsm(n, 1e-3)
    c.reset(np.zeros(n), np.zeros(n))
    tau = c.compute(_obs(n, 0.1))
    clipped = np.clip(tau, -1e-3, 1e-3)
    assert not np.allclose(tau, clipped)
    c.applied(clipped)
    th = 2 * n + 2 * n  # start of the τ history in the TDE state block (L = 1)
    np.testing.assert_array_equal(c.X[th:th + n], clipped)


def test_averaged_tde_is_exact_on_a_rigid_joint_with_held_inputs() -> None:
    """With τ and d held over each period, q_{m+1} − 2 q_m + q_{m−1} = Δt² (a_{m−1} + a_m)/2
    exactly; so with M̃ = I the averaged form returns ½ (d_{k−L} + d_{k−L−1}) for any L."""
    inertia, dt, steps = 0.3, 1e-3, 400
    tau = lambda t: 0.3 + 0.4 * np.sin(40.0 * t)  # noqa: E731 - fast, so the forms differ
    dist = lambda t: 0.7 * np.cos(25.0 * t)  # noqa: E731
    qs, ds = rigid_1dof(inertia, dt, tau, dist, steps)
    for L in (1, 2, 3):
        tde = TimeDelayEstimator(np.array([inertia]), dt, delay_steps=L, averaged=True)
        tde.reset(np.zeros(1), np.array([tau(0.0)]))
        errs = []
        for k in range(1, steps):
            f_hat = tde.estimate(k * dt, qs[k:k + 1])
            tde.record(np.array([tau(k * dt)]))
            if k > L + 2:
                errs.append(abs(f_hat[0] - 0.5 * (ds[k - L] + ds[k - L - 1])))
        assert max(errs) < 1e-8, L
        assert tde.X.size == tde_state_size(1, L)


def test_law_diagnostics_and_state_exposed() -> None:
    c = make_controller("astmftsm", 3, 1e-3)
    c.reset(np.zeros(3), np.ones(3))
    c.compute(_obs(3, 0.1))
    d = c.diagnostics()
    assert set(d) == {"S", "k1"} and d["S"].shape == (3,)
    np.testing.assert_array_equal(d["k1"], np.full(3, 10.0))  # k1(0), the value used
    assert np.all(c.k1 != 10.0) and c.z.shape == (3,)


def test_engine_names_no_controller() -> None:
    """The fused engine's files carry no controller name (the laws live in control/)."""
    names = ("astmftsm", "nftsm", "tdc", "AstMftsm", "Nftsm", "Tdc", "CONTROLLER_CODES")
    for f in (ROOT / "cdm_arm" / "engine").glob("*.py"):
        text = f.read_text()
        if f.name == "run.py":  # warmup() compiles every registered law, by the registry
            text = text.replace("CONTROLLERS", "")
        for name in names:
            assert name not in text, (f.name, name)
        assert len(text.splitlines()) <= 420, f.name


def test_observation_still_a_plain_value() -> None:
    o = _obs(2)
    assert isinstance(o, Observation)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        make_controller("tdc", 2, 1e-3).compute(o)


def test_compiled_barrier_equals_the_reference_barrier() -> None:
    """The laws' scalar barrier_terms is envelope.barrier_partials (FD-checked elsewhere)."""
    from cdm_arm.signals.envelope import barrier_partials, barrier_terms

    rng = np.random.default_rng(3)
    hi, lo = rng.uniform(0.01, 0.5, 50), rng.uniform(0.01, 0.5, 50)
    e = rng.uniform(-0.99, 0.99, 50) * np.where(rng.random(50) < 0.5, lo, hi)
    ref = np.array(barrier_partials(e, hi, lo))
    got = np.array([barrier_terms(ei, h, l_) for ei, h, l_ in zip(e, hi, lo, strict=True)]).T
    np.testing.assert_allclose(got, ref, rtol=1e-13, atol=0)
    assert barrier_terms(0.2, np.inf, np.inf) == (0.2, 0.0, 0.0, 1.0)


@pytest.mark.parametrize("every", [1, 7, 50])
def test_record_every_keeps_every_nth_sample_in_both_engines(tmp_path: Path,
                                                             every: int) -> None:
    """Decimated recording: the same samples as the full run's rows 0, N, 2N, ..."""
    inputs = load_scenario(short(tmp_path, duration=1.0)).simulation_inputs("astmftsm")
    full = simulate_fast(**inputs, progress=False)
    fast = simulate_fast(**inputs, progress=False, record_every=every)
    ref = simulate(**inputs, progress=False, record_every=every)
    for r in (fast, ref):
        assert r.record_every == every and r.reached_end and r.completed
        np.testing.assert_array_equal(r.t, full.t[::every])
        assert np.abs(r.q - full.q[::every]).max() < 1e-9
        np.testing.assert_allclose(r.k1, full.k1[::every], atol=1e-8)
    out = fast.save(tmp_path / f"run{every}")
    back = type(fast).load(out)
    assert back.record_every == every and back.reached_end
    with pytest.raises(ScenarioError, match="record_every"):
        simulate_fast(**inputs, progress=False, record_every=0)


@pytest.mark.parametrize("engine", ["fast", "reference"])
def test_an_interrupted_run_hands_back_what_finished(tmp_path: Path, engine: str) -> None:
    """Ctrl-C (KeyboardInterrupt, as the CLI's SIGTERM handler raises) during a run: the
    samples finished so far ride on the exception, complete and consistent."""
    # 4 s: the compiled loop reports progress every 1000 steps, interrupted at the second.
    inputs = load_scenario(short(tmp_path, duration=4.0)).simulation_inputs("tdc")
    calls = {"n": 0}

    def progress(_steps: int) -> None:  # the engines report progress from the loop
        calls["n"] += 1
        if calls["n"] == 2:
            raise KeyboardInterrupt

    class Bar:
        def __init__(self, *a, **k) -> None:
            self.n = 0

        def update(self, steps: int) -> None:
            self.n += steps
            progress(steps)

        def close(self) -> None:
            pass

    import tqdm

    real = tqdm.tqdm
    tqdm.tqdm = Bar  # the progress bar is where an interruption can land in both loops
    try:
        with pytest.raises(KeyboardInterrupt) as info:
            (simulate_fast if engine == "fast" else simulate)(**inputs, progress=True)
    finally:
        tqdm.tqdm = real
    part = info.value.partial_result  # type: ignore[attr-defined]
    full = simulate_fast(**inputs, progress=False)
    assert 1 < len(part.t) < len(full.t) and part.meta["interrupted"]
    assert not part.reached_end
    assert np.abs(part.q - full.q[:len(part.t)]).max() < 1e-9
