"""Batched runs (cdm_arm.runs.batch): each variation's numbers are those of running it alone."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
import tomllib
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from cdm_arm.atomic import dumps
from cdm_arm.cli import main as cli_main
from cdm_arm.engine import simulate_fast
from cdm_arm.errors import SimulationDiverged
from cdm_arm.experiment.scenario import load_scenario
from cdm_arm.runs.batch import simulate_batch
from cdm_arm.runs.sweep import load_sweep
from cdm_arm.runs.sweep_run import run_sweep
from cdm_arm.runs.variation import Variation, variation_inputs
from cdm_arm.simulation.closed_loop import simulate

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
    round-off to the reference simulate; summaries equal the metrics of the full results
    (0.5 s runs: the equalities do not depend on the horizon)."""
    short = replace(short, duration=0.5)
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
    assert dumps(here) == dumps(there)  # strict JSON: every float to its last bit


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
    assert dumps(here) == dumps(via_client) == dumps(via_executor)


def test_sweep_report(tmp_path):
    sweep = load_sweep(ROOT / "benchmarks" / "robustness_2dof.toml")
    assert sweep.runs >= 500 and set(sweep.controllers) >= {"astmftsm", "nftsm", "tdc"}
    small = replace(sweep, runs=3, scenario=replace(sweep.scenario, duration=0.5),
                    chunk_size=3)
    assert small.variations("tdc") == small.variations("tdc")
    summary = run_sweep(small, tmp_path, executor=None, progress=False)
    for ctrl in sweep.controllers:
        c = summary["controllers"][ctrl]
        assert c["runs"] == 3 and 0.0 <= c["envelope_kept_fraction"] <= 1.0
    # Each row carries its running squared error; every arm of these 0.5 s runs is kept by
    # every controller, so the same-window RMS is each run's own.
    rows = [json.loads(line) for line in (tmp_path / "runs.jsonl").read_text().splitlines()]
    assert all(r["error_profile"]["parts"] for r in rows)
    for c in summary["controllers"].values():
        assert c["envelope_kept_fraction"] == 1.0
        assert c["same_window_rms_error_max_joint"]["mean"] == pytest.approx(
            c["rms_error_max_joint"]["mean"], rel=1e-12)
    uniform = [k for k, spec in sweep.sample.items() if "uniform" in spec]  # 3 distinct draws
    for name in ("report.md", "summary.json", "runs.jsonl", "kept_by_dimension.png",
                 *(f"kept_vs_{k}.png" for k in uniform)):
        assert (tmp_path / name).is_file(), name


# ---------------------------------------------------------------------- the sweep front end
SWEEPS = ROOT / "tests" / "data" / "sweeps"
SWEEP_CASES = tomllib.loads((SWEEPS / "cases.toml").read_text())["case"]


@pytest.mark.parametrize("case", SWEEP_CASES,
                         ids=lambda c: c["file"] + "".join(c["args"]).replace("--", "-"))
def test_sweep_corpus_exits_2_one_line_nothing_written(case, tmp_path, capsys, no_simulation):
    """Every bad sweep file or argument: exit 2, one line naming the key, before any run
    starts, and no output folder."""
    out = tmp_path / "out"
    args = ["sweep", str(SWEEPS / case["file"]), "--out", str(out), "--workers", "1",
            *case["args"]]
    code = cli_main(args)
    err = capsys.readouterr().err
    assert no_simulation == []
    assert code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1, lines
    for word in case["words"]:
        assert word in lines[0], (word, lines[0])
    if case["names_file"]:
        assert case["file"] in lines[0]
    assert not out.exists()
    assert not (tmp_path / "x").exists()
    if not case["args"]:  # `cdm-arm check` says the same of the file
        assert cli_main(["check", str(SWEEPS / case["file"])]) == 2
        assert capsys.readouterr().err.strip().splitlines() == lines


def test_check_a_valid_sweep(capsys):
    assert cli_main(["check", str(SWEEPS / "sw_valid.toml")]) == 0
    assert "valid sweep 'sw_valid': 3 runs of tdc, astmftsm" in capsys.readouterr().out


def test_sweep_streams_rows_and_refuses_a_used_folder(tmp_path, capsys):
    out = tmp_path / "sweep"
    assert cli_main(["sweep", str(SWEEPS / "sw_valid.toml"), "--out", str(out),
                     "--workers", "1"]) == 0
    rows = [json.loads(line) for line in (out / "runs.jsonl").read_text().splitlines()]
    assert [(r["controller"], r["variation"]["tag"]) for r in rows] == [
        (c, i) for c in ("tdc", "astmftsm") for i in range(3)]
    summary = json.loads((out / "summary.json").read_text())
    assert "partial" not in summary and not (out / "partial.json").exists()
    capsys.readouterr()
    assert cli_main(["sweep", str(SWEEPS / "sw_valid.toml"), "--out", str(out)]) == 2
    assert "already holds results" in capsys.readouterr().err
    assert cli_main(["sweep", str(SWEEPS / "sw_valid.toml"), "--out", str(out), "--force",
                     "--workers", "1", "--runs", "1"]) == 0
    assert len((out / "runs.jsonl").read_text().splitlines()) == 2


def _session_processes(sid: int) -> list[int]:
    pids = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text()
        except OSError:
            continue
        fields_ = stat.rsplit(")", 1)[1].split()
        if int(fields_[3]) == sid and fields_[0] != "Z":  # session id, not a zombie
            pids.append(int(d.name))
    return pids


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_signal_stops_sweep_and_its_workers(tmp_path, sig):
    """SIGTERM to `cdm-arm sweep` (or Ctrl-C to its process group): the main process and its
    two workers are gone within 5 s, the rows finished so far are in runs.jsonl, the folder
    is marked partial and summary.json says partial."""
    out = tmp_path / "sweep"
    proc = subprocess.Popen(
        [sys.executable, "-m", "cdm_arm.cli", "sweep", str(SWEEPS / "sw_long.toml"), "--out",
         str(out), "--workers", "2"], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
        text=True, start_new_session=True)
    try:
        deadline = time.monotonic() + 120
        jsonl = out / "runs.jsonl"
        while not (jsonl.is_file() and jsonl.read_text().count("\n") >= 1):
            assert proc.poll() is None, proc.stderr.read()
            assert time.monotonic() < deadline, "no row streamed within 120 s"
            time.sleep(0.05)
        assert len(_session_processes(proc.pid)) >= 3  # the sweep and its 2 workers
        t0 = time.monotonic()
        if sig == signal.SIGINT:
            os.killpg(proc.pid, sig)  # what a terminal's Ctrl-C does
        else:
            proc.send_signal(sig)
        code = proc.wait(timeout=5)
        while _session_processes(proc.pid):
            assert time.monotonic() - t0 < 5.0, _session_processes(proc.pid)
            time.sleep(0.05)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    err = proc.stderr.read()
    assert code == 128 + sig, err
    assert "Traceback" not in err and "Exception ignored" not in err, err
    rows = [json.loads(line) for line in jsonl.read_text().splitlines()]
    assert rows and all(r["controller"] in ("tdc", "astmftsm") for r in rows)
    marker = json.loads((out / "partial.json").read_text())
    assert marker["partial"] and marker["runs_done"]["tdc"] >= 1
    summary = json.loads((out / "summary.json").read_text())
    assert summary["partial"] is True
