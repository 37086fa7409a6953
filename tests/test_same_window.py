"""The sweep comparison's same-window RMS error (issue 20, metrics that flatter no law):
every controller is scored over the same time on each arm, so that losing an arm sooner
scores no better. Checked against RMS errors computed directly from the samples."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from cdm_arm.runs.sweep_report import comparison_table, error_profile, rms_until, summarise

H = 1e-3


def _run(seed: int, growth: float, end: float | None, duration: float = 3.0,
         noisy: bool = True):
    """Samples t, e (2 joints) of a made-up run, stopped at ``end`` (lost there) or at
    ``duration`` (kept): a growing envelope times white noise (``noisy``) or times a 7 Hz
    oscillation (the kind of error a sweep's runs have)."""
    rng = np.random.default_rng(seed)
    stop = duration if end is None else end
    t = np.arange(0.0, stop + 0.5 * H, H)
    shape = (1.0 + rng.standard_normal((t.size, 2)) if noisy else
             1.0 + 0.5 * np.sin(2 * np.pi * 7.0 * t[:, None] + np.array([0.0, 1.0])))
    return t, 1e-4 * np.exp(growth * t)[:, None] * shape


def _row(t: np.ndarray, e: np.ndarray, end: float | None) -> dict:
    rms = np.sqrt((e ** 2).mean(0))
    return {"rms_error": rms.tolist(), "max_abs_error": np.abs(e).max(0).tolist(),
            "torque_variation": [1.0, 1.0], "post_move_rms_error": None,
            "rms_torque": [1.0, 1.0], "peak_torque": [1.0, 1.0],
            "simulated_time_s": float(t[-1]), "diverged": None,
            "envelope_violation": None if end is None else {"t": float(t[-1])},
            "error_profile": error_profile(t, e, lost=end is not None)}


def _exact(t: np.ndarray, e: np.ndarray, T: float) -> float:
    m = t <= T + 1e-12
    return float(np.sqrt((e[m] ** 2).mean(0)).max())


def _sum(t: np.ndarray, e: np.ndarray, T: float) -> float:
    return float(((e[t <= T + 1e-12]) ** 2).sum(0).max())


@pytest.mark.parametrize("noisy", [True, False])
@pytest.mark.parametrize(("growth", "end"), [(0.0, None), (1.0, None), (8.0, 1.3), (20.0, 0.45)])
def test_rms_until_matches_the_samples(growth: float, end: float | None, noisy: bool) -> None:
    """Up to any time T the running sum read from the profile is off from the samples' by at
    most one interval's increment (10 ms intervals in the first second and the last second
    of a lost run, else 0.1 s), and for a smooth error (an oscillation, growing up to 20 /s)
    the RMS error is within 3 % of the samples'; at or after the run's end it is the run's
    own RMS error, exactly."""
    t, e = _run(1, growth, end, noisy=noisy)
    row = _row(t, e, end)
    for T in np.linspace(0.02, t[-1] - 1e-3, 37):
        fine = T <= 1.0 or (end is not None and T >= t[-1] - 1.0)
        step = 0.01 if fine else 0.1
        read = rms_until(row, T) ** 2 * np.count_nonzero(t <= T + 1e-12)
        slack = _sum(t, e, T + step) - _sum(t, e, T - step) + 1e-3 * _sum(t, e, T)
        assert abs(read - _sum(t, e, T)) <= slack, T
        if not noisy:
            assert rms_until(row, T) == pytest.approx(_exact(t, e, T), rel=0.03), T
    assert rms_until(row, t[-1]) == max(row["rms_error"])
    assert rms_until(row, t[-1] + 5.0) == max(row["rms_error"])


def test_a_law_that_loses_an_arm_sooner_scores_no_better() -> None:
    """Two laws with the same error up to 0.4 s on arm 0; law a loses it there, law b goes on
    growing and loses it at 1.5 s. Each law's own RMS (to its end) favours a; over the same
    window (to a's loss) they score the same. Arm 1, kept by both, is scored over the whole
    run; the table's first RMS column says so and is the same-window mean."""
    t_b, e_b = _run(2, 4.0, 1.5)
    cut = t_b <= 0.4 + 1e-12
    t_a, e_a = t_b[cut], e_b[cut]
    t_k, e_k = _run(3, 0.0, None)
    t_k2, e_k2 = _run(4, 0.0, None)
    rows = {"a": [_row(t_a, e_a, 0.4), _row(t_k, e_k, None)],
            "b": [_row(t_b, e_b, 1.5), _row(t_k2, 2.0 * e_k2, None)]}
    own_a, own_b = max(rows["a"][0]["rms_error"]), max(rows["b"][0]["rms_error"])
    assert own_a < 0.5 * own_b  # the bias the same window removes
    sweep = SimpleNamespace(name="s", runs=2, scenario=SimpleNamespace(name="p", duration=3.0))
    summary = summarise(sweep, rows, {})
    want_a = np.mean([_exact(t_a, e_a, 0.4), _exact(t_k, e_k, 3.0)])
    want_b = np.mean([_exact(t_b, e_b, 0.4), _exact(t_k2, 2.0 * e_k2, 3.0)])
    got = {c: summary["controllers"][c]["same_window_rms_error_max_joint"]["mean"] for c in rows}
    assert got["a"] == pytest.approx(want_a, rel=0.01)
    assert got["b"] == pytest.approx(want_b, rel=0.01)
    # arm 0 scores the same for both over the same window (the same samples up to 0.4 s)
    assert rms_until(rows["b"][0], 0.4) == pytest.approx(own_a, rel=0.01)
    table = comparison_table(summary)
    assert "the same time on each arm" in table[0]
    assert table[2].startswith(f"| a | 50.0 % | {got['a']:.3g} |")
    assert table[3].startswith(f"| b | 50.0 % | {got['b']:.3g} |")


def test_rows_without_a_profile_fall_back_to_each_runs_own_rms() -> None:
    """A sweep written before the profile existed (or one controller alone): the table's
    first RMS column is each run's own RMS error, and says so."""
    t, e = _run(5, 0.0, None)
    row = _row(t, e, None)
    del row["error_profile"]
    sweep = SimpleNamespace(name="s", runs=1, scenario=SimpleNamespace(name="p", duration=3.0))
    summary = summarise(sweep, {"a": [row], "b": [dict(row)]}, {})
    assert summary["controllers"]["a"]["same_window_rms_error_max_joint"]["mean"] is None
    table = comparison_table(summary)
    assert "mean worst-joint RMS e [rad]" in table[0]
    assert table[2].startswith(f"| a | 100.0 % | {max(row['rms_error']):.3g} |")
    assert math.isfinite(summary["controllers"]["a"]["rms_error_max_joint"]["mean"])


def test_controller_names_from_a_file_are_escaped_in_the_comparison() -> None:
    """A controller named in a sweep file (a user's `file.py:Class`) is text in the table:
    markup and the cell separator escaped, as in the report's first table."""
    t, e = _run(6, 0.0, None)
    hostile = "<img src=x onerror=alert(1)>|x"
    sweep = SimpleNamespace(name="s", runs=1, scenario=SimpleNamespace(name="p", duration=3.0))
    summary = summarise(sweep, {hostile: [_row(t, e, None)], "b": [_row(t, e, None)]}, {})
    row = comparison_table(summary)[2]
    assert "<img" not in row and "&lt;img" in row and "\\|x" in row, row
