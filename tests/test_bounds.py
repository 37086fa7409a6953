"""Issue 21, items 4 and 5: every run can be stopped and is bounded; every documented input
works and every documented bound is enforced before any work.

- per-joint gains: both engines agree, and a per-joint value means the same on its joint as
  that value given to every joint (the laws' joints are independent where the law is);
- signals: the compiled loop stops between two Rosenbrock attempts and, when the handler does
  not raise, resumes the period exactly (the same trajectory bit for bit); `cdm-arm run`
  stops on SIGINT / SIGTERM with a partial result;
- sweeps: chunks are streamed (a bounded number in flight), a chunk's memory is estimated
  from the engine's own layout (checked against the workspace it allocates) and bounded;
- the Python API's arguments are checked with our errors naming them; units apply to
  revolute joints only; a payload on a joint axis says so; the reference is checked at the
  quintic's extrema.
"""

from __future__ import annotations

import dataclasses
import os
import signal
import subprocess
import sys
import warnings
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest

import cdm_arm
from cdm_arm import ArmNotice, load_arm
from cdm_arm.control import make_controller
from cdm_arm.control.base import Observation
from cdm_arm.engine import simulate_fast
from cdm_arm.experiment.scenario import load_scenario, run_scenario
from cdm_arm.plant.kernels.layout import _H_RESUME
from cdm_arm.runs.batch import chunk_bytes, chunk_plan, simulate_batch
from cdm_arm.runs.variation import Variation
from cdm_arm.signals.disturbance import CosineDisturbance
from cdm_arm.signals.envelope import Envelope, EnvelopeSample
from cdm_arm.signals.trajectory import Quintic, ReferenceSample
from cdm_arm.simulation.closed_loop import Faults, simulate

from .conftest import ARM_2DOF

DATA = Path(__file__).resolve().parent / "data"
VALID = DATA / "valid"
TINY = DATA / "sweeps" / "tiny.toml"
PER_JOINT = [("astmftsm", "per_joint_astmftsm.toml"), ("astmftsm_robust", "per_joint_robust.toml"),
             ("nftsm", "per_joint_nftsm.toml"), ("tdc", "per_joint_tdc.toml")]


# ---------------------------------------------------------------------- per-joint gains
@pytest.mark.parametrize(("name", "file"), PER_JOINT, ids=[p[0] for p in PER_JOINT])
def test_per_joint_gains_agree_in_both_engines(name: str, file: str) -> None:
    """The valid corpus' per-joint scenarios: the fused engine and the reference loop give
    the same run (max |Δq| < 1e-9 rad, the bound of tests/test_fast.py)."""
    sc = load_scenario(VALID / file)
    sc.validate()
    fast = simulate_fast(**sc.simulation_inputs(name), progress=False)
    ref = simulate(**sc.simulation_inputs(name), progress=False)
    assert len(fast.t) == len(ref.t) == sc.steps() + 1
    assert np.abs(fast.q - ref.q).max() < 1e-9
    np.testing.assert_allclose(fast.k1, ref.k1, atol=1e-8)
    assert np.all(np.isfinite(fast.tau_m))


def _obs(rng: np.random.Generator, k: int, n: int) -> Observation:
    """A made-up measurement sequence (smooth enough for TDE), inside a wide envelope."""
    t = k * 1e-3
    q = 0.01 * np.sin(3.0 * t + np.arange(n)) + 1e-4 * rng.standard_normal(n)
    dq = 0.03 * np.cos(3.0 * t + np.arange(n))
    ref = ReferenceSample(np.zeros(n), np.zeros(n), np.zeros(n))
    env = EnvelopeSample(np.full(n, 0.5), np.full(n, 0.5), np.full(n, -0.01), np.full(n, -0.02))
    return Observation(t, q, dq, ref, env)


#: Per controller: per-joint gains (two joints) of a law whose joints are independent.
INDEPENDENT = {
    "astmftsm": {"decoupled": True, "k1_rate": [10.0, 3.0], "epsilon": [0.01, 0.002],
                 "eta_q": [1.0, 0.5], "mu": [0.2, 0.5], "k1_init": [10.0, 4.0],
                 "tde_startup": [0.002, 0.007], "tde_filter_hz": [300.0, 40.0]},
    "astmftsm_robust": {"decoupled": True, "k1_rate": [10.0, 3.0], "epsilon": [0.01, 0.002],
                        "eta_q": [1.0, 0.5], "mu": [0.2, 0.5], "k1_init": [10.0, 4.0],
                        "k1_max": [10.0, 6.0], "tde_startup": [0.002, 0.007],
                        "tde_filter_hz": [300.0, 40.0]},
    "nftsm": {"theta": [0.04, 0.1], "omega": [20.0, 5.0], "mu": [0.003, 0.01],
              "eta": [0.2, 0.6], "rho1_min": [2.0, 1.0], "rho1_max": [30.0, 8.0],
              "rho1_init": [2.0, 5.0], "tde_startup": [0.002, 0.007],
              "tde_filter_hz": [300.0, 40.0]},
    "tdc": {"tde_startup": [0.002, 0.007], "tde_filter_hz": [300.0, 40.0]},
}


@pytest.mark.parametrize("name", sorted(INDEPENDENT))
def test_a_per_joint_value_acts_on_its_joint(name: str) -> None:
    """Fed the same measurements, joint j of the law with per-joint gains gives the torque and
    adaptive gain of the law with gain[j] on every joint (these laws' joints are independent:
    decoupled norms, per-joint TDE); the two joints' values differ, so both are used."""
    gains = INDEPENDENT[name]
    ctrl = make_controller(name, 2, 1e-3, gains)
    singles = [make_controller(name, 2, 1e-3, {k: (v[j] if isinstance(v, list) else v)
                                                for k, v in gains.items()}) for j in (0, 1)]
    rng = np.random.default_rng(3)
    traces = []
    for k in range(400):
        obs = _obs(rng, k, 2)
        tau = ctrl.compute(obs)
        ctrl.applied(tau)
        row = [tau, ctrl.diagnostics()["k1"]]
        for j, c in enumerate(singles):
            t_j = c.compute(obs)
            c.applied(t_j)
            assert tau[j] == pytest.approx(t_j[j], rel=1e-12, abs=1e-12), (k, j)
            assert row[1][j] == pytest.approx(c.diagnostics()["k1"][j], rel=1e-12), (k, j)
        traces.append(np.concatenate(row))
    traces = np.array(traces)
    # The per-joint values differ, and so do the two scalar runs on one joint.
    other = make_controller(name, 2, 1e-3, {k: (v[1] if isinstance(v, list) else v)
                                             for k, v in gains.items()})
    rng = np.random.default_rng(3)
    diff = 0.0
    for k in range(400):
        obs = _obs(rng, k, 2)
        t_o = other.compute(obs)
        other.applied(t_o)
        diff = max(diff, abs(t_o[0] - traces[k, 0]))
    assert diff > 1e-9


def test_equal_lists_are_the_scalar() -> None:
    """A list of one value per joint is the scalar, bit for bit (the parameter vector)."""
    for name, gains in INDEPENDENT.items():
        lists = {k: v for k, v in gains.items() if isinstance(v, list)}
        same = {k: [v[0], v[0]] for k, v in lists.items()}
        scalar = {k: v[0] for k, v in lists.items()}
        flags = {k: v for k, v in gains.items() if not isinstance(v, list)}
        a = make_controller(name, 2, 1e-3, {**flags, **same})
        b = make_controller(name, 2, 1e-3, {**flags, **scalar})
        assert np.array_equal(a.P, b.P) and np.array_equal(a.X, b.X), name


# ---------------------------------------------------------------------- signals
def _resume_points(monkeypatch: pytest.MonkeyPatch) -> list[int]:
    """Record, after each call of the compiled loop, where a signal left the period."""
    from cdm_arm.engine import core
    from cdm_arm.plant.kernels.layout import _IHDR

    seen: list[int] = []
    original = core._k_run

    def k_run(wf, wi, off, *args):  # type: ignore[no-untyped-def]
        done = original(wf, wi, off, *args)
        seen.append(int(wi[off[_IHDR] + _H_RESUME]))
        return done

    monkeypatch.setattr(core, "_k_run", k_run)
    return seen


@pytest.mark.parametrize("integrator", [{"substeps": 200}, {"rtol": 1e-9, "atol": 1e-9}],
                         ids=["fixed", "error-control"])
def test_signals_stop_the_compiled_loop_and_resume_exactly(
        integrator: dict, monkeypatch: pytest.MonkeyPatch) -> None:
    """Signals whose handler does not raise (SIGUSR1, counted), sent every 2 ms by another
    process: the compiled loop returns mid-period (``_H_RESUME`` set after a chunk) and the
    run resumes where it stopped: the trajectory is the same as without signals, bit for
    bit."""
    from cdm_arm.plant import native

    if native.load() is None:
        pytest.skip("the native Pinocchio shim (a C++ compiler) is needed for the compiled loop")
    sc = load_scenario(TINY)
    sc = dataclasses.replace(sc, duration=1.0, data={**sc.data, "integrator": integrator})
    quiet = run_scenario(sc, "tdc", progress=False)
    seen = _resume_points(monkeypatch)
    count = [0]
    previous = signal.signal(signal.SIGUSR1, lambda *_: count.__setitem__(0, count[0] + 1))
    # Another process sends the signals: a thread of this one would wait for the GIL, which
    # the compiled loop holds.
    pester = subprocess.Popen([sys.executable, "-c", PESTER, str(os.getpid())])
    try:
        noisy = run_scenario(sc, "tdc", progress=False)
    finally:
        pester.kill()
        pester.wait()
        signal.signal(signal.SIGUSR1, previous)
    assert count[0] > 0
    assert any(r > 0 for r in seen), seen  # stopped inside a period at least once
    assert np.array_equal(noisy.q, quiet.q)
    assert np.array_equal(noisy.tau_m, quiet.tau_m)
    assert noisy.meta["integrator"] == quiet.meta["integrator"]


PESTER = """import os, signal, sys, time
pid = int(sys.argv[1])
while True:
    os.kill(pid, signal.SIGUSR1)
    time.sleep(0.002)
"""

LONG_RUN = """name = "long_run"
arm = "{arm}"
duration = 200.0
control_period = 0.001
[trajectory]
units = "deg"
t1 = 0.5
q0 = [0.0, 0.0]
q1 = [5.0, 5.0]
[controllers.tdc]
M_bar = 0.12
Kp = 100.0
Kd = 20.0
[integrator]
substeps = 1000
"""


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_cli_run_stops_on_a_signal_with_a_partial_result(sig: int, tmp_path: Path) -> None:
    """`cdm-arm run` of 200 s at the largest sub-step count (2e8 Rosenbrock steps): once the
    progress bar shows the loop running (readiness: its text on stderr), a signal ends it with
    exit 128 + signal, the samples so far saved and the folder marked partial. The timeouts
    only guard against a hang."""
    scenario = tmp_path / "long.toml"
    scenario.write_text(LONG_RUN.format(arm=ARM_2DOF.as_posix()))
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-m", "cdm_arm.cli", "run", str(scenario),
                             "--controller", "tdc", "--out", str(out), "--no-plots"],
                            stderr=subprocess.PIPE)
    seen = b""
    try:
        assert proc.stderr is not None
        while b"step/s" not in seen:  # tqdm's rate: the compiled loop has run a chunk
            c = proc.stderr.read(1)
            assert c, seen.decode(errors="replace")
            seen += c
        proc.send_signal(sig)
        rest = proc.stderr.read()
        code = proc.wait(timeout=300)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    err = (seen + rest).decode(errors="replace")
    assert code == 128 + sig, err
    assert "Traceback" not in err and "interrupted" in err and "marked partial" in err
    assert (out / "partial.json").is_file()
    result = cdm_arm.SimulationResult.load(out)
    assert 1 < len(result.t) < 200_001
    assert result.meta.get("interrupted") is True


# ---------------------------------------------------------------------- sweeps: bounded work
class CountingExecutor:
    """A one-thread executor that counts the chunks submitted and not yet taken back."""

    _max_workers = 1

    def __init__(self) -> None:
        self.pool = ThreadPoolExecutor(1)
        self.submitted = 0
        self.taken = 0
        self.peak = 0

    def submit(self, fn, *args):  # type: ignore[no-untyped-def]
        self.submitted += 1
        self.peak = max(self.peak, self.submitted - self.taken)
        return self.pool.submit(fn, *args)


def test_chunks_are_streamed_with_a_bounded_number_in_flight() -> None:
    """Ten chunks of one run: never more than IN_FLIGHT_PER_WORKER (2) queued at a time, every
    run done, in order, each the run simulate_fast gives alone."""
    from cdm_arm.runs.batch import IN_FLIGHT_PER_WORKER

    sc = load_scenario(TINY)
    variations = [Variation(payload=0.01 * i) for i in range(10)]
    ex = CountingExecutor()

    def took(rows: list) -> None:
        ex.taken += 1

    try:
        rows = simulate_batch(sc, "tdc", variations, executor=ex, chunk_size=1,
                              progress=False, on_chunk=took)
    finally:
        ex.pool.shutdown()
    assert ex.submitted == 10 and ex.taken == 10
    assert ex.peak <= IN_FLIGHT_PER_WORKER
    assert [r["variation"]["payload"] for r in rows] == [v.payload for v in variations]
    assert all(r["reached_end"] for r in rows)


@pytest.mark.parametrize("record", [False, True])
def test_chunk_memory_estimate_is_the_engine_workspace(record: bool) -> None:
    """chunk_bytes is the size of the two workspaces the engine allocates for that chunk
    (plus the results' copy of a recording), for noisy and clean runs."""
    from cdm_arm.engine import core
    from cdm_arm.runs.batch import _run_chunk

    sc = load_scenario(TINY)
    sizes: list[int] = []
    original = core.Engine.run

    def run(self, *a, **k):  # type: ignore[no-untyped-def]
        sizes.append(self.wf.nbytes + self.wi.nbytes)
        return original(self, *a, **k)

    for noisy in (False, True):
        vs = [Variation(noise_std=1e-6 if noisy else 0.0, seed=1) for _ in range(3)]
        core.Engine.run = run
        try:
            _run_chunk(sc, "tdc", vs, record, 1)
        finally:
            core.Engine.run = original
        expect = chunk_bytes(sc, "tdc", 3, record, noisy)
        # The results' copies of the recording (7 channels of (samples, n) floats): all three
        # kept with record, else one alive at a time (the engine records every sample either
        # way: the summaries are the metrics of full results).
        copy = (3 if record else 1) * 7 * (sc.steps() + 1) * 2 * 8
        assert sizes[-1] + copy == expect, (noisy, sizes[-1], expect)


def test_chunk_plan_splits_an_automatic_size_and_refuses_a_given_one(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """With the bound at 40 runs' worth: automatic chunks of at most 40; a given chunk of 100
    refused before any run, naming the estimate and the largest size that fits."""
    import cdm_arm.runs.batch as batch

    sc = load_scenario(TINY)
    one = chunk_bytes(sc, "tdc", 1, False, False)
    per = chunk_bytes(sc, "tdc", 2, False, False) - one
    monkeypatch.setattr(batch, "CHUNK_MEMORY_LIMIT", one + 39 * per)
    assert chunk_plan(sc, "tdc", 10_000, None, 1, False, False) == 40
    assert chunk_plan(sc, "tdc", 10_000, 40, 1, False, False) == 40
    with pytest.raises(cdm_arm.ScenarioError) as info:
        chunk_plan(sc, "tdc", 10_000, 100, 1, False, False)
    assert info.value.key == "chunk_size" and "chunk_size <= 40" in str(info.value)
    monkeypatch.setattr(batch, "CHUNK_MEMORY_LIMIT", one // 2)
    with pytest.raises(cdm_arm.ScenarioError, match="one run needs about"):
        chunk_plan(sc, "tdc", 10, None, 1, False, False)


# ---------------------------------------------------------------------- the Python API
def _tiny():  # type: ignore[no-untyped-def]
    return load_scenario(TINY)


API_CASES = [
    ("run_scenario-int", lambda: run_scenario(42, "tdc"), "scenario"),
    ("run_scenario-controller-int", lambda: run_scenario(_tiny(), 3), "controller"),
    ("run_scenario-progress", lambda: run_scenario(_tiny(), "tdc", progress="yes"), "progress"),
    ("simulate_batch-ints", lambda: simulate_batch(1, 2, 3), "scenario"),
    ("simulate_batch-controller", lambda: simulate_batch(_tiny(), 2, []), "controller"),
    ("simulate_batch-variations-ints", lambda: simulate_batch(_tiny(), "tdc", [1, 2]),
     "variations[0]"),
    ("simulate_batch-variations-int", lambda: simulate_batch(_tiny(), "tdc", 5), "variations"),
    ("chunk_size-0", lambda: simulate_batch(_tiny(), "tdc", [Variation()], chunk_size=0),
     "chunk_size"),
    ("chunk_size-1.5", lambda: simulate_batch(_tiny(), "tdc", [Variation()], chunk_size=1.5),
     "chunk_size"),
    ("chunk_size--1", lambda: simulate_batch(_tiny(), "tdc", [Variation()], chunk_size=-1),
     "chunk_size"),
    ("threads-0", lambda: simulate_batch(_tiny(), "tdc", [Variation()], threads=0), "threads"),
    ("record-str", lambda: simulate_batch(_tiny(), "tdc", [Variation()], record="no"), "record"),
    ("noise_std-length", lambda: simulate_batch(_tiny(), "tdc", [Variation(noise_std=[1e-5] * 3)]),
     "variations[0].noise_std"),
    ("Variation-delay-1.7", lambda: Variation(tde_delay_steps=1.7), "tde_delay_steps"),
    ("Variation-seed--1", lambda: Variation(seed=-1), "seed"),
    ("Variation-amplitude-str", lambda: Variation(disturbance_amplitude="big"),
     "disturbance_amplitude"),
    ("Variation-payload-nan", lambda: Variation(payload=float("nan")), "payload"),
    ("Variation-gains-list", lambda: Variation(gains=[1, 2]), "gains"),
    ("Faults-seed--1", lambda: Faults(seed=-1), "faults.seed"),
    ("Faults-seed-1.5", lambda: Faults(seed=1.5), "faults.seed"),
    ("Faults-noise-str", lambda: Faults(noise_std="big"), "faults.noise_std"),
    ("Faults-dropped-int", lambda: Faults(dropped_samples=5), "faults.dropped_samples"),
    ("simulate-noise-length", lambda: simulate_fast(
        **{**_tiny().simulation_inputs("tdc"), "faults": Faults(noise_std=[1e-5] * 3)},
        progress=False), "faults.noise_std"),
    ("Cosine-amplitude-str", lambda: CosineDisturbance("a", 1.0, 2), "disturbance.amplitude"),
    ("load_arm-package_dirs-123", lambda: load_arm(ARM_2DOF, package_dirs=123), "package_dirs"),
    ("load_arm-transmission-42", lambda: load_arm(ARM_2DOF, transmission=42), "transmission"),
    ("load_arm-source-int", lambda: load_arm(5), "source"),
    ("load_arm-lock-int", lambda: load_arm(ARM_2DOF, lock=7), "lock"),
    ("with_payload-str", lambda: load_arm(ARM_2DOF).with_payload("2"), "payload"),
]


@pytest.mark.parametrize(("call", "argument"), [(c[1], c[2]) for c in API_CASES],
                         ids=[c[0] for c in API_CASES])
def test_api_arguments_are_checked_by_name(call, argument: str,  # type: ignore[no-untyped-def]
                                           no_simulation: list) -> None:
    """A wrong argument: our error (a CdmArmError) naming the argument, before any run."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        with pytest.raises(cdm_arm.CdmArmError) as info:
            call()
    assert argument in str(info.value), str(info.value)
    assert no_simulation == []


def test_run_scenario_takes_a_path() -> None:
    result = run_scenario(TINY, "tdc", progress=False)
    assert result.metrics()["reached_end"]


def test_load_arm_transmission_given_is_used_not_warned() -> None:
    """A mapping transmission is used (no default-rule warning)."""
    sidecar = cdm_arm.Transmission.from_toml(ARM_2DOF.with_name("cable_arm_2dof.transmission.toml"),
                                             ("shoulder", "elbow"))
    stiff = sidecar.replace(cable_stiffness=sidecar.cable_stiffness * 2)
    with warnings.catch_warnings():
        warnings.simplefilter("error", cdm_arm.DefaultTransmissionWarning)
        arm = load_arm(ARM_2DOF, transmission=stiff)
    assert np.array_equal(arm.transmission.cable_stiffness, stiff.cable_stiffness)


# ---------------------------------------------------------------------- units, payload, limits
def test_degrees_apply_to_revolute_joints_only() -> None:
    """A revolute shoulder and a prismatic slide with units = "deg": 10 deg becomes radians,
    0.1 m and the slide's envelope stay metres; the run completes."""
    sc = load_scenario(DATA / "slider" / "scenario.toml")
    sc.validate()
    assert sc.build_arm().revolute.tolist() == [True, False]
    ref = sc.build_reference(2)
    np.testing.assert_allclose(ref.q1, [np.radians(10.0), 0.1], rtol=1e-15)
    env = sc.build_envelope(2)(0.0)
    np.testing.assert_allclose(env.low, [np.radians(5.0), 0.02], rtol=1e-15)
    result = run_scenario(sc, "tdc", progress=False)
    assert result.metrics()["reached_end"] and np.all(np.isfinite(result.q))


def test_a_payload_on_a_joint_axis_says_where_it_was_put() -> None:
    """arm3 ends on its last joint's axis: a payload there warns, naming the frame and the
    joint; the 2-DOF arm has a tool frame 0.25 m out: no notice."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        arm3 = load_arm(DATA / "arm3" / "arm3.urdf")
        arm2 = load_arm(ARM_2DOF)
    with pytest.warns(ArmNotice, match="on the axis of joint 'pitch2'"):
        arm3.with_payload(2.0)
    with warnings.catch_warnings():
        warnings.simplefilter("error", ArmNotice)
        heavy = arm2.with_payload(2.0)
    q = np.array([0.3, 0.2])
    assert np.all(np.abs(heavy.gravity(q) - arm2.gravity(q)) > 0.1)


def test_quintic_extrema_are_its_largest_values() -> None:
    """The sampled extremum times hold the largest and smallest q_d of a dense sampling
    (1e6 points), for moves with start velocity and acceleration."""
    rng = np.random.default_rng(0)
    for _ in range(6):
        q0, q1 = rng.uniform(-1, 1, 3), rng.uniform(-1, 1, 3)
        ref = Quintic(q0, q1, 0.1, 0.1 + rng.uniform(0.01, 2.0), v0=rng.uniform(-20, 20, 3),
                      a0=rng.uniform(-100, 100, 3))
        dense = ref.sample(np.linspace(ref.t0, ref.t1, 1_000_001))[:, 0]
        at = ref.sample(ref.extremum_times())[:, 0]
        np.testing.assert_allclose(at.max(axis=0), dense.max(axis=0), rtol=0, atol=1e-9)
        np.testing.assert_allclose(at.min(axis=0), dense.min(axis=0), rtol=0, atol=1e-9)


def test_envelope_bounds() -> None:
    """Envelope a, b finite, c within [MIN_BOUND, MAX_BOUND] or inf (unconstrained)."""
    from cdm_arm.signals.envelope import MAX_BOUND, MIN_BOUND, ConstantBound, ExponentialBound

    ExponentialBound(0.1, 0.0, MIN_BOUND, 2)
    ExponentialBound(0.0, 0.0, np.inf, 2)
    ConstantBound(MAX_BOUND, 2)
    for a, b, c, key in ((0.1, 0.0, MIN_BOUND / 2, "c"), (np.inf, 0.1, 0.1, "a"),
                         (0.1, np.inf, 0.1, "b"), (0.1, 0.1, 2 * MAX_BOUND, "c")):
        with pytest.raises(cdm_arm.ScenarioError) as info:
            ExponentialBound(a, b, c, 2, key="envelope.low")
        assert info.value.key == f"envelope.low.{key}"
    with pytest.raises(cdm_arm.ScenarioError) as info:
        ConstantBound(1e-300, 2, key="envelope.high")
    assert info.value.key == "envelope.high.value"
    assert Envelope(ConstantBound(MIN_BOUND, 1), ConstantBound(MIN_BOUND, 1)).constrained[0]
