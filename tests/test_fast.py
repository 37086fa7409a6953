"""The fused engine (cdm_arm.engine) against the reference loop (cdm_arm.simulate)."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from cdm_arm.engine import sample_envelope, sample_reference, simulate_fast
from cdm_arm.errors import SimulationDiverged, StepSizeTooSmall
from cdm_arm.experiment.scenario import load_scenario
from cdm_arm.simulation.closed_loop import Faults, simulate

ROOT = Path(__file__).resolve().parent.parent
PAPER = ROOT / "benchmarks" / "paper_2dof.toml"

EXACT = ("controller", "joint_names", "completed", "reached_end", "simulated_time_s",
         "samples", "convergence_threshold", "envelope_violation", "diverged")
CLOSE = ("rms_error", "max_abs_error", "final_abs_error", "rms_torque", "peak_torque",
         "torque_variation", "envelope_min_margin", "convergence_time")


def _inputs(scenario, name):
    return {**scenario.simulation_inputs(name), "progress": False}


def _same_metrics(a, b, threshold, rtol=1e-6):
    ma, mb = a.metrics(threshold), b.metrics(threshold)
    for k in EXACT:
        assert ma[k] == mb[k], k
    for k in CLOSE:
        x = np.array(ma[k], dtype=float)
        y = np.array(mb[k], dtype=float)
        # atol 1e-9: the trajectories' own bound (max |Δq| < 1e-9); NFTSM amplifies round-off
        # to ~5e-11 rad by t = 3 s, and final_abs_error is a 4e-7 rad quantity.
        np.testing.assert_allclose(x, y, rtol=rtol, atol=1e-9, err_msg=k)


def test_sampled_reference_and_envelope_match_calls():
    sc = load_scenario(PAPER)
    n = 2
    ref, env = sc.build_reference(n), sc.build_envelope(n)
    t = np.arange(0, 20001, 37) * 1e-3
    R, E = sample_reference(ref, t), sample_envelope(env, t)
    for i, ti in enumerate(t):
        r, e = ref(float(ti)), env(float(ti))
        assert np.array_equal(R[i], np.stack([r.q, r.dq, r.ddq]))
        assert np.array_equal(E[i], np.stack([e.low, e.high, e.dlow, e.dhigh]))


def test_paper_case_astmftsm_matches_simulate():
    """The acceptance case: the paper's 20 s run, max |Δq| < 1e-9 and the same metrics."""
    sc = load_scenario(PAPER)
    fast = simulate_fast(**_inputs(sc, "astmftsm"))
    ref = simulate(**_inputs(sc, "astmftsm"))
    assert len(fast.t) == len(ref.t) == 20001
    assert np.abs(fast.q - ref.q).max() < 1e-9
    assert np.abs(fast.dq - ref.dq).max() < 1e-7
    np.testing.assert_allclose(fast.tau_m, ref.tau_m, atol=1e-6)
    np.testing.assert_allclose(fast.k1, ref.k1, atol=1e-8)
    assert np.array_equal(fast.tau_d, ref.tau_d)
    assert np.array_equal(fast.env_low, ref.env_low) and np.array_equal(fast.q_ref, ref.q_ref)
    _same_metrics(fast, ref, sc.convergence_threshold)


@pytest.mark.parametrize("name", ["nftsm", "tdc"])
def test_baselines_match_simulate(name):
    sc = replace(load_scenario(PAPER), duration=3.0)
    fast = simulate_fast(**_inputs(sc, name))
    ref = simulate(**_inputs(sc, name))
    assert np.abs(fast.q - ref.q).max() < 1e-9
    _same_metrics(fast, ref, sc.convergence_threshold)


def test_faults_and_delay_match_simulate(arm2):
    """Noise (seeded), delayed and dropped samples, torque limit, TDE delay 2, and a payload
    switch: the fused loop follows simulate's order of events."""
    from cdm_arm.control import make_controller

    sc = replace(load_scenario(PAPER), duration=1.5)
    inp = _inputs(sc, "astmftsm")
    faults = Faults(noise_std=1e-5, seed=7, torque_limit=[3.0, 1.0], payload_change=(0.7, 0.1),
                    dropped_samples=(10, 11, 500), delayed_samples=(20, 300, 301))
    for name in ("astmftsm", "nftsm", "tdc"):
        gains = dict(sc.data["controllers"][name], tde_delay_steps=2)
        inp["controller"] = make_controller(name, 2, sc.control_period, gains)
        fast = simulate_fast(**{**inp, "faults": faults})
        inp["controller"] = make_controller(name, 2, sc.control_period, gains)
        ref = simulate(**{**inp, "faults": faults})
        assert len(fast.t) == len(ref.t)
        assert np.abs(fast.q - ref.q).max() < 1e-9, name
        assert fast.meta == ref.meta


def test_violation_and_divergence_like_simulate(arm2):
    """A too-narrow envelope stops AST-MFTSM at the same sample; a diverging run raises
    SimulationDiverged with the same partial result."""
    from cdm_arm.control import make_controller
    from cdm_arm.signals.envelope import ConstantBound, Envelope

    sc = load_scenario(PAPER)
    inp = _inputs(sc, "astmftsm")
    from cdm_arm.signals.disturbance import CosineDisturbance

    inp.update(duration=1.0, envelope=Envelope(ConstantBound(2e-4, 2), ConstantBound(2e-4, 2)),
               disturbance=CosineDisturbance(30.0, 5.0, 2))
    fast, ref = simulate_fast(**inp), simulate(**inp)
    assert ref.violation is not None
    vf, vr = fast.violation.as_dict(), ref.violation.as_dict()
    assert (vf["joint"], vf["t"], vf["bound"]) == (vr["joint"], vr["t"], vr["bound"])
    assert vf["error"] == pytest.approx(vr["error"], rel=1e-9)
    assert len(fast.t) == len(ref.t)
    np.testing.assert_array_equal(fast.tau_m[-1], ref.tau_m[-1])

    inp = _inputs(sc, "nftsm")
    inp.update(duration=1.0)
    for fn in (simulate_fast, simulate):
        inp["controller"] = make_controller("nftsm", 2, sc.control_period,
                                            dict(M_bar=3.0))  # TDE unstable: M̄ too large
        with pytest.raises(SimulationDiverged) as exc:
            fn(**inp)
        if fn is simulate_fast:
            fast_exc = exc.value
        else:
            ref_exc = exc.value
    # Same variable, joint and control step; the time inside that period (an error-control
    # sub-step of a blow-up, whose sizes amplify the engines' round-off differences) within
    # the period.
    assert (fast_exc.variable, fast_exc.joint, fast_exc.step) == (
        ref_exc.variable, ref_exc.joint, ref_exc.step)
    assert fast_exc.t == pytest.approx(ref_exc.t, abs=sc.control_period)
    if isinstance(fast_exc, StepSizeTooSmall):  # the value: the sub-step that hit the floor
        assert fast_exc.value < 1e-8 and ref_exc.value < 1e-8
    else:
        assert fast_exc.value == pytest.approx(ref_exc.value, rel=1e-6)
    assert len(fast_exc.partial_result.t) == len(ref_exc.partial_result.t)


def test_ur5_matches_simulate():
    sc = replace(load_scenario(ROOT / "benchmarks" / "ur5_envelope.toml"), duration=0.5)
    import warnings

    from cdm_arm import DefaultTransmissionWarning

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DefaultTransmissionWarning)
        fast = simulate_fast(**_inputs(sc, "astmftsm"))
        ref = simulate(**_inputs(sc, "astmftsm"))
    assert np.abs(fast.q - ref.q).max() < 1e-9
    _same_metrics(fast, ref, sc.convergence_threshold)
