"""The summary of a sweep: per controller the statistics of each metric over its runs
(:func:`summarise`), the comparison table, breakdowns by a varied field, and the report
written beside the runs (:func:`write_sweep_report`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..atomic import atomic_write
from ..control.tde import describe_estimator, estimator
from ..names import md_escape
from ..outdir import OutDir

if TYPE_CHECKING:
    from .sweep import Sweep

__all__ = ["summarise", "comparison_table", "breakdown", "breakdown_table", "write_sweep_report",
           "error_profile", "rms_until"]

#: Spacing [s] of a sweep row's ``error_profile`` (the running squared error that the
#: same-window comparison reads between its points), and of its finer parts over the first
#: PROFILE_FINE_S of every run (a short window, where an interval weighs most) and over the
#: last PROFILE_FINE_S of a lost run (where the error grows fastest) [choices: about 9 kB per
#: 20 s row; on the coarse points alone, a run that lost 0.1 s after the cut was read 50 %
#: high; with the fine parts, 0-2.5 % on seed 23's lost arms, docs/fair_comparison.md].
PROFILE_STEP = 0.1
PROFILE_FINE_STEP = 0.01
PROFILE_FINE_S = 1.0


# ---------------------------------------------------------------------- robustness report
def _kept(r: dict[str, Any]) -> bool:
    return r["envelope_violation"] is None and r["diverged"] is None


def _stats(values: list[float]) -> dict[str, float | None]:
    a = np.asarray([v for v in values if v is not None and math.isfinite(v)], dtype=float)
    if a.size == 0:
        return {"mean": None, "median": None, "p95": None, "max": None}
    return {"mean": float(a.mean()), "median": float(np.median(a)),
            "p95": float(np.percentile(a, 95)), "max": float(a.max())}


def _digits4(a: np.ndarray) -> np.ndarray:
    """``a`` to 4 significant digits (an array in memory, a short list in runs.jsonl)."""
    return np.array([float(f"{x:.4g}") for x in a.ravel()]).reshape(a.shape)


def _running(t: np.ndarray, cum: np.ndarray, start: float, stop: float, step: float
             ) -> dict[str, Any]:
    """One part of a profile: the running sums ``cum`` (over the samples ``t`` up to each
    time) at ``start`` and every ``step`` after it up to ``stop``."""
    grid = start + step * np.arange(1, int(math.floor((stop - start) / step + 1e-9)) + 1)
    count = np.searchsorted(t, grid + 1e-9 * step, side="right")
    first = cum[np.searchsorted(t, start + 1e-9 * step, side="right") - 1]
    return {"from": start, "step": step, "at_from": _digits4(first),
            "sum_sq": _digits4(cum[count - 1])}


def error_profile(t: np.ndarray, e: np.ndarray, lost: bool) -> dict[str, Any]:
    """The running sum of squared error of one run per joint (its recorded samples ``t`` at
    the uniform period h, ``e`` of shape (T, n)), read by :func:`rms_until`: at every
    PROFILE_STEP from the start, at every PROFILE_FINE_STEP over the first PROFILE_FINE_S
    and, if the run was ``lost``, over its last PROFILE_FINE_S. ``{"h", "t0", "parts":
    [{"from", "step", "at_from", "sum_sq": [[per joint] at each point after "from"]}]}``,
    4 significant digits."""
    t = np.asarray(t, dtype=float)
    h = float(t[1] - t[0]) if t.size > 1 else 0.0
    cum = np.vstack([np.zeros((1, e.shape[1])), np.cumsum(np.asarray(e, float) ** 2, axis=0)])
    tt = np.concatenate([[t[0] - 1.0], t])  # cum[k]: the sum over the k samples tt <= time
    t0, end = float(t[0]), float(t[-1])
    spans = [(t0 - h, end, PROFILE_STEP), (t0 - h, min(end, t0 + PROFILE_FINE_S),
                                           PROFILE_FINE_STEP)]
    if lost:
        spans.append((max(t0 - h, end - PROFILE_FINE_S), end, PROFILE_FINE_STEP))
    return {"h": h, "t0": t0, "parts": [_running(tt, cum, a, b, s) for a, b, s in spans]}


def _read(part: Mapping[str, Any], T: float) -> np.ndarray | None:
    """The running sum at T from one profile part (between its points, below), or None if
    T is outside it."""
    x = (T - part["from"]) / part["step"]
    if x < 0 or x > len(part["sum_sq"]) + 1e-9 or not len(part["sum_sq"]):
        return None
    pts = np.vstack([np.asarray(part["at_from"])[None, :], np.asarray(part["sum_sq"])])
    i = min(int(math.floor(x)), pts.shape[0] - 2)
    rise, f = pts[i + 1] - pts[i], x - i
    # Coarse points (and the first interval): linear. Fine points: the share of the
    # interval's increment by its fraction f as if the squared error grew geometrically at
    # the ratio r of this interval's increment to the one before (linear for r = 1): exact
    # for an exponential growth, as near a loss, and within the interval whatever r is.
    if i == 0 or part["step"] > PROFILE_FINE_STEP:
        return pts[i] + f * rise
    before = pts[i] - pts[i - 1]
    r = np.clip(np.divide(rise, before, out=np.ones_like(rise), where=before > 0), 1e-3, 1e3)
    near = np.abs(r - 1.0) < 1e-6
    share = np.where(near, f, (r ** f - 1.0) / np.where(near, 1.0, r - 1.0))
    return pts[i] + share * rise


def rms_until(row: Mapping[str, Any], T: float) -> float:
    """The worst joint's RMS error of a sweep row over its samples up to time T: its own
    ``rms_error`` if the run ended by then, else from its ``error_profile``, read between the
    points of its finest part that covers T (:func:`_read`: off by at most that interval's
    increment); samples counted at the period h."""
    if T >= row["simulated_time_s"] - 1e-9:
        return max(row["rms_error"])
    prof = row["error_profile"]
    for part in sorted(prof["parts"], key=lambda p: p["step"]):
        total = _read(part, T)
        if total is not None:
            count = math.floor((T - prof["t0"]) / prof["h"] + 1e-9) + 1 if prof["h"] else 1
            return math.sqrt(float(np.max(total)) / count)
    return math.nan


def _end(r: Mapping[str, Any]) -> float | None:
    """When a run stopped keeping the envelope (its violation, or the end of a diverged
    run), else None."""
    v = r.get("envelope_violation")
    if v is not None:
        return float(v["t"])
    if r.get("diverged") is not None:
        return float(r["simulated_time_s"])
    return None


def _same_window(rows: Mapping[str, list[dict[str, Any]]]) -> dict[str, list[float]] | None:
    """Per controller, per arm, the worst joint's RMS error over the same time for every
    controller: the whole run where all kept that arm, else up to the first loss
    (:func:`_end`) of any of them (:func:`rms_until`). None unless :func:`_paired` and every
    row has its ``error_profile``."""
    if not _paired(rows) or any("error_profile" not in r for rs in rows.values() for r in rs):
        return None
    out: dict[str, list[float]] = {c: [] for c in rows}
    for arm in zip(*rows.values(), strict=True):
        ends = [x for x in (_end(r) for r in arm) if x is not None]
        for ctrl, r in zip(rows, arm, strict=True):
            out[ctrl].append(rms_until(r, min(ends)) if ends else max(r["rms_error"]))
    return out


def summarise(sweep: Sweep, rows: Mapping[str, list[dict[str, Any]]],
              timing: Mapping[str, float]) -> dict[str, Any]:
    """Per controller: envelope-kept fraction, divergences, error and torque statistics
    (over joints: the worst joint of each run), wall time and aggregate real-time factor."""
    out: dict[str, Any] = {"name": sweep.name, "runs_per_controller": sweep.runs,
                           "scenario": sweep.scenario.name, "duration": sweep.scenario.duration,
                           "controllers": {}}
    common = _kept_by_all(rows)
    if common is not None:
        out["kept_by_all_runs"] = int(sum(common))
    window = _same_window(rows)
    for ctrl, rs in rows.items():
        kept = [_kept(r) for r in rs]
        paired = [r for r, c in zip(rs, common, strict=True) if c] if common is not None else []
        wall = timing.get(ctrl, float("nan"))
        sim = sum(r["simulated_time_s"] for r in rs)
        rs = [r for r in rs if r["diverged"] is None]  # error / torque statistics
        out["controllers"][ctrl] = {
            "runs": len(kept),
            "envelope_kept_fraction": float(np.mean(kept)) if kept else None,
            "diverged": len(kept) - len(rs),
            "rms_error_max_joint": _stats([max(r["rms_error"]) for r in rs]),
            "post_move_rms_error_max_joint": _stats([
                max(r["post_move_rms_error"]) for r in rs
                if r.get("post_move_rms_error") is not None]),
            "torque_variation_max_joint": _stats([max(r["torque_variation"]) for r in rs]),
            # The same arms for every controller: the runs that all of them kept.
            "kept_by_all_rms_error_max_joint": _stats([max(r["rms_error"]) for r in paired]),
            # Every run, every controller over the same time on each arm (_same_window).
            "same_window_rms_error_max_joint": _stats(window[ctrl] if window else []),
            "max_abs_error_max_joint": _stats([max(r["max_abs_error"]) for r in rs]),
            "rms_torque_max_joint": _stats([max(r["rms_torque"]) for r in rs]),
            "peak_torque_max_joint": _stats([max(r["peak_torque"]) for r in rs]),
            "wall_time_s": wall,
            "aggregate_real_time_factor": sim / wall if wall > 0 else None,
        }
    return out


def _paired(rows: Mapping[str, list[dict[str, Any]]]) -> bool:
    """Whether the rows compare arm by arm: two controllers or more, with the same count of
    runs (not a partial sweep), in variation order."""
    return len(rows) >= 2 and len({len(rs) for rs in rows.values()}) == 1


def _kept_by_all(rows: Mapping[str, list[dict[str, Any]]]) -> list[bool] | None:
    """Per variation, whether every controller kept it (rows in variation order); None
    unless :func:`_paired`."""
    if not _paired(rows):
        return None
    return [all(group) for group in zip(*([_kept(r) for r in rs] for rs in rows.values()),
                                        strict=True)]


def comparison_table(summary: Mapping[str, Any]) -> list[str]:
    """Markdown rows: per controller, envelope kept, mean worst-joint RMS error (with several
    controllers: over every run, each arm over the same time for all, and over the runs every
    controller kept; alone: over its runs), post-move, and mean worst-joint torque
    variation."""
    def f(x: Any) -> str:
        return "–" if x is None else f"{x:.3g}"

    common = summary.get("kept_by_all_runs")
    ctrls = summary["controllers"].values()
    window = any(c.get("same_window_rms_error_max_joint", {}).get("mean") is not None
                 for c in ctrls)
    first = ("mean worst-joint RMS e over all runs, the same time on each arm [rad]" if window
             else "mean worst-joint RMS e [rad]")
    head = "" if common is None else (f" mean worst-joint RMS e over the {common} runs every "
                                      "controller kept [rad] |")
    out = [f"| controller | envelope kept | {first} |" + head
           + " mean worst-joint post-move RMS e [rad] | mean worst-joint τ variation [N·m/s] |",
           "|---|---|---|" + ("" if common is None else "---|") + "---|---|"]
    for ctrl, c in summary["controllers"].items():
        kept = c["envelope_kept_fraction"]
        paired = "" if common is None else (
            f" {f(c['kept_by_all_rms_error_max_joint']['mean'])} |")
        rms = c["same_window_rms_error_max_joint" if window else "rms_error_max_joint"]
        out.append(f"| {md_escape(ctrl)} | {'–' if kept is None else f'{100 * kept:.1f} %'} | "
                   f"{f(rms['mean'])} |{paired} "
                   f"{f(c['post_move_rms_error_max_joint']['mean'])} | "
                   f"{f(c['torque_variation_max_joint']['mean'])} |")
    return out


def breakdown(rows: Mapping[str, list[dict[str, Any]]], key: str, bins: int = 3
              ) -> dict[str, list[tuple[str, int, float, float | None]]]:
    """Per controller, per group of the variation field ``key`` (each value of a discrete
    field, else ``bins`` equal-count bins): (group, runs, kept fraction, mean worst-joint
    RMS error of the runs that did not diverge)."""
    out: dict[str, list[tuple[str, int, float, float | None]]] = {}
    for ctrl, rs in rows.items():
        x = np.array([float(r["variation"][key]) for r in rs])
        values = np.unique(x)
        if values.size <= 6:
            groups = [(f"{v:g}", x == v) for v in values]
        else:
            edges = np.quantile(x, np.linspace(0, 1, bins + 1))
            which = np.clip(np.searchsorted(edges, x, side="right") - 1, 0, bins - 1)
            groups = [(f"[{edges[i]:.3g}, {edges[i + 1]:.3g}]", which == i) for i in range(bins)]
        lines = []
        for label, mask in groups:
            sel = [r for r, m in zip(rs, mask, strict=True) if m]
            rms = [max(r["rms_error"]) for r in sel if r["diverged"] is None]
            lines.append((label, len(sel), float(np.mean([_kept(r) for r in sel])),
                          float(np.mean(rms)) if rms else None))
        out[ctrl] = lines
    return out


def breakdown_table(rows: Mapping[str, list[dict[str, Any]]], key: str, label: str
                    ) -> list[str]:
    """Markdown rows of :func:`breakdown`: kept % and mean worst-joint RMS per group."""
    table = breakdown(rows, key)
    if not table:
        return []
    groups = [g for g, *_ in next(iter(table.values()))]
    out = ["| controller | " + " | ".join(f"{label} {g}" for g in groups) + " |",
           "|---|" + "---|" * len(groups)]
    for ctrl, cells in table.items():
        out.append(f"| {md_escape(ctrl)} | " + " | ".join(
            f"{100 * k:.0f} % kept, RMS {'–' if m is None else f'{m:.3g}'} (n = {n})"
            for _, n, k, m in cells) + " |")
    return out


def write_sweep_report(sweep: Sweep, rows: Mapping[str, list[dict[str, Any]]],
                       summary: Mapping[str, Any], out_dir: str | Path | OutDir) -> Path:
    """``report.md`` plus the plots of :func:`cdm_arm.runs.figures.plot_sweep` (envelope kept
    against each dimension the sweep varied); names from the input escaped
    (:func:`cdm_arm.names.md_escape`). ``out_dir``: a folder or a held :class:`OutDir`
    (each file listed in its manifest)."""
    from .figures import plot_sweep

    out = out_dir if isinstance(out_dir, OutDir) else Path(out_dir)
    dist = sweep.scenario.data.get("disturbance", {})
    base = {k: float(np.max(dist.get(f, 0.0))) for k, f in (
        ("disturbance_amplitude", "amplitude"), ("disturbance_omega", "omega"))}
    plots = [p.name for p in plot_sweep(rows, out, sweep.name, base)]

    def f(x: Any) -> str:
        return "–" if x is None else f"{x:.3g}"

    lines = [f"# Robustness sweep: {md_escape(sweep.name)}", "",
             f"Scenario *{md_escape(sweep.scenario.name)}* ({sweep.scenario.duration:g} s at "
             f"{1 / sweep.scenario.control_period:g} Hz), {sweep.runs} runs per controller, "
             f"seed {sweep.seed}. The same variations (common random numbers) for every "
             "controller; sampled: " + ", ".join(f"`{k}` = {v}" for k, v in sweep.sample.items())
             + ".", "",
             "| controller | runs | envelope kept | diverged | RMS error (worst joint) mean / "
             "p95 [rad] | max abs error p95 [rad] | RMS torque mean [N·m] | peak torque p95 "
             "[N·m] | wall [s] | aggregate RTF |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for ctrl, c in summary["controllers"].items():
        lines.append(
            f"| {md_escape(ctrl)} | {c['runs']} | {100 * c['envelope_kept_fraction']:.1f} % | "
            f"{c['diverged']} | {f(c['rms_error_max_joint']['mean'])} / "
            f"{f(c['rms_error_max_joint']['p95'])} | {f(c['max_abs_error_max_joint']['p95'])} | "
            f"{f(c['rms_torque_max_joint']['mean'])} | {f(c['peak_torque_max_joint']['p95'])} | "
            f"{c['wall_time_s']:.1f} | {f(c['aggregate_real_time_factor'])}x |")
    unequal = sweep.unequal_estimators()
    if unequal:
        lines += ["", f"**{unequal}**"]
    else:
        est = describe_estimator(estimator(sweep.scenario.tde_gains()))
        delay = " (the sampled `tde_delay_steps` for every controller alike)" if (
            "tde_delay_steps" in sweep.sample) else ""
        lines += ["", f"Estimator: every controller uses the same TDE ({est}){delay}."]
    lines += ["", "The comparison (mean over the runs of the worst joint's value; over all "
              "runs, every controller is scored over the same time on each arm: the whole run "
              "where all kept it, else up to the first loss by any of them, so that losing "
              "an arm sooner scores no better; over the runs every controller kept: the same "
              "arms for all; post-move: after the move ends plus 1 s; torque variation: total "
              "variation of τ_m per second):",
              "", *comparison_table(summary), ""]
    for key, label in (("tde_delay_steps", "TDE delay L"),
                       ("damping_scale", "cable damping scale")):
        if key in sweep.sample:
            lines += [f"By {label}:", "", *breakdown_table(rows, key, label), ""]
    lines += ["", "Error and torque statistics over the runs that did not diverge (a violating "
              "AST-MFTSM run stops at its violation, so they cover the samples up to it); "
              "'envelope kept' counts a diverged run as not kept.", ""]
    overview = [p for p in plots if p == "kept_by_dimension.png"]
    lines += [f"![{p}]({p})" for p in overview]
    lines += ["", "Per dimension: " + ", ".join(f"[{p}]({p})" for p in plots
                                                if p not in overview) + "." if plots else
              "No dimension was varied."]
    lines += ["", "Per-run metrics: `runs.jsonl`; this summary: `summary.json`."]
    text = "\n".join(lines) + "\n"
    if isinstance(out, OutDir):
        return out.write("report.md", text)
    return atomic_write(out / "report.md", text)
