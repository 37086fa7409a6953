"""Batched runs (cdm_arm.batch): each variation's numbers are those of running it alone."""

from __future__ import annotations

from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from cdm_arm.batch import Variation, load_sweep, run_sweep, simulate_batch, variation_inputs
from cdm_arm.errors import SimulationDiverged
from cdm_arm.fast import simulate_fast
from cdm_arm.scenario import load_scenario
from cdm_arm.simulate import simulate

ROOT = Path(__file__).resolve().parent.parent
PAPER = ROOT / "benchmarks" / "paper_2dof.toml"

VARIATIONS = [
    Variation(),
    Variation(payload=0.1, mass_scale=1.1),
    Variation(stiffness_scale=0.7, damping_scale=1.3),
    Variation(disturbance_amplitude=1.0, disturbance_omega=8.0),
    Variation(noise_std=1e-5, seed=3),
    Variation(tde_delay_steps=2, stiffness_scale=1.2),
    Variation(stiffness_scale=0.7),
    Variation(noise_std=1e-4, seed=4, disturbance_amplitude=2.0),
]
KEYS = ("rms_error", "max_abs_error", "final_abs_error", "rms_torque", "peak_torque",
        "torque_variation", "envelope_min_margin", "convergence_time")


@pytest.fixture(scope="module")
def short():
    return replace(load_scenario(PAPER), duration=1.5)


def _alone(fn, inputs):
    try:
        return fn(progress=False, **inputs)
    except SimulationDiverged as exc:
        return exc.partial_result


def _check_summary(summary, result, threshold, rtol):
    m = result.metrics(threshold)
    for k in ("completed", "reached_end", "samples", "diverged"):
        assert summary[k] == m[k], k
    assert (summary["envelope_violation"] is None) == (m["envelope_violation"] is None)
    for k in KEYS:
        np.testing.assert_allclose(np.array(summary[k], dtype=float),
                                   np.array(m[k], dtype=float), rtol=rtol, atol=1e-12,
                                   err_msg=k)


@pytest.mark.parametrize("controller", ["astmftsm", "nftsm", "tdc"])
def test_batch_equals_runs_alone(short, controller):
    """parallel=False: bit-identical to simulate_fast of each variation alone, and equal to
    round-off to the reference simulate; summaries equal the metrics of the full results."""
    full = simulate_batch(short, controller, VARIATIONS, record=True, parallel=False,
                          progress=False)
    summaries = simulate_batch(short, controller, VARIATIONS, parallel=False, progress=False)
    for v, r, s in zip(VARIATIONS, full, summaries, strict=True):
        inputs = variation_inputs(short, controller, v)
        alone = _alone(simulate_fast, inputs)
        assert len(r.t) == len(alone.t)
        assert np.array_equal(r.q, alone.q) and np.array_equal(r.tau_m, alone.tau_m)
        _check_summary(s, alone, short.convergence_threshold, rtol=1e-9)
    # Against the reference loop, two variations (it is slow).
    for i in (1, 4):
        inputs = variation_inputs(short, controller, VARIATIONS[i])
        ref = _alone(simulate, inputs)
        assert np.abs(full[i].q - ref.q).max() < 1e-9


def test_parallel_aba_groups_agree(short):
    """Variations sharing a link model go through abaInParallel: equal to round-off."""
    vs = [Variation(stiffness_scale=s) for s in (0.8, 0.9, 1.0, 1.1)] + [Variation(payload=0.2)]
    par = simulate_batch(short, "astmftsm", vs, record=True, parallel=True, progress=False)
    seq = simulate_batch(short, "astmftsm", vs, record=True, parallel=False, progress=False)
    for a, b in zip(par, seq, strict=True):
        assert np.abs(a.q - b.q).max() < 1e-9


def test_process_pool_same_numbers(short):
    vs = VARIATIONS[:6]
    here = simulate_batch(short, "astmftsm", vs, progress=False)
    with ProcessPoolExecutor(max_workers=2) as pool:
        there = simulate_batch(short, "astmftsm", vs, executor=pool, chunk_size=2,
                               progress=False)
    assert here == there


def test_dask_local_cluster_same_numbers(short):
    distributed = pytest.importorskip("distributed")
    vs = VARIATIONS[:4]
    here = simulate_batch(short, "tdc", vs, progress=False)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster, \
            distributed.Client(cluster) as client:
        via_client = simulate_batch(short, "tdc", vs, executor=client, chunk_size=2,
                                    progress=False)
        via_executor = simulate_batch(short, "tdc", vs, executor=client.get_executor(),
                                      chunk_size=2, progress=False)
    assert here == via_client == via_executor


def test_sweep_report(tmp_path):
    sweep = load_sweep(ROOT / "benchmarks" / "robustness_2dof.toml")
    assert sweep.runs >= 500 and set(sweep.controllers) == {"astmftsm", "nftsm", "tdc"}
    small = replace(sweep, runs=3, scenario=replace(sweep.scenario, duration=0.5),
                    chunk_size=3)
    assert small.variations("tdc") == small.variations("tdc")
    summary = run_sweep(small, tmp_path, executor=None, progress=False)
    for ctrl in sweep.controllers:
        c = summary["controllers"][ctrl]
        assert c["runs"] == 3 and 0.0 <= c["envelope_kept_fraction"] <= 1.0
    for name in ("report.md", "summary.json", "runs.jsonl", "kept_vs_disturbance.png",
                 "kept_vs_noise.png"):
        assert (tmp_path / name).is_file()
