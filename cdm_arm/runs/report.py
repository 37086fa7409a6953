"""report.md for runs, comparisons and sweeps: the metrics and fairness tables, the paper's
claims checked on a comparison (:func:`paper_claims`, :class:`Claim`), the gains and the
estimator of each controller, and :func:`write_report`, which writes them beside the figures
of :mod:`.figures`.
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..atomic import atomic_write
from ..names import md_escape
from ..simulation.result import POST_MOVE_MARGIN, SimulationResult
from .figures import compare_figure_names

__all__ = ["write_report", "paper_claims", "Claim", "metrics_table", "fairness_table",
           "joint_verdict"]


# ---------------------------------------------------------------------- tables and claims
def _fmt(x: object) -> str:
    if x is None:
        return "never"
    if isinstance(x, float):
        return f"{x:.3g}"
    return str(x)


def _secs(x: float | None) -> str:
    return "never" if x is None else f"{x:.3g} s"


def fairness_table(results: Mapping[str, SimulationResult], threshold: float) -> str:
    """A markdown table of the numbers that flatter no law: per controller and joint, the
    whole-run RMS error beside the post-move RMS and max (after the move plus
    :data:`~cdm_arm.simulate.POST_MOVE_MARGIN`), the convergence time at every threshold of
    ``convergence_thresholds`` and the torque variation."""
    first = next(iter(results.values())).metrics(threshold)
    levels = first["convergence_thresholds"]
    rows = ["| controller | joint | RMS e [rad] | post-move RMS e [rad] | post-move max abs e "
            "[rad] | " + " | ".join(f"t_conv (abs e < {x:g}) [s]" for x in levels)
            + " | τ variation [N·m/s] |",
            "|---|---|---|---|---|" + "---|" * len(levels) + "---|"]
    for ctrl, r in results.items():
        m = r.metrics(threshold)
        pr, pm = m["post_move_rms_error"], m["post_move_max_abs_error"]
        for j, joint in enumerate(r.joint_names):
            rows.append("| " + " | ".join([
                md_escape(ctrl), md_escape(joint), _fmt(m["rms_error"][j]),
                "–" if pr is None else _fmt(pr[j]),
                "–" if pm is None else _fmt(pm[j]),
                *(_fmt(times[j]) for times in m["convergence_times"]),
                _fmt(m["torque_variation"][j])]) + " |")
    frm = first["post_move_from"]
    note = (f"Post-move: the samples after t = {frm:g} s (the end of the move plus "
            f"{POST_MOVE_MARGIN:g} s)." if frm is not None else
            "Post-move: not known (the runs do not say when their reference settles).")
    return "\n".join(rows) + "\n\n" + note + " Convergence: the first time after which abs e " \
        "stays below the threshold to the end (never: it does not); the arm starts on the " \
        "reference, so one threshold alone compares the peak error of the move with it."


def metrics_table(results: Mapping[str, SimulationResult], threshold: float) -> str:
    """A markdown table: one row per controller and joint."""
    rows = ["| controller | joint | RMS e [rad] | max abs e [rad] | final abs e [rad] | "
            f"t_conv (abs e < {threshold:g}) [s] | RMS τ [N·m] | peak τ [N·m] | "
            "τ variation [N·m/s] | min margin [rad] | envelope kept |",
            "|---|---|---|---|---|---|---|---|---|---|---|"]
    for ctrl, r in results.items():
        m = r.metrics(threshold)
        for j, joint in enumerate(r.joint_names):
            rows.append("| " + " | ".join([
                md_escape(ctrl), md_escape(joint), _fmt(m["rms_error"][j]),
                _fmt(m["max_abs_error"][j]),
                _fmt(m["final_abs_error"][j]), _fmt(m["convergence_time"][j]),
                _fmt(m["rms_torque"][j]), _fmt(m["peak_torque"][j]),
                _fmt(m["torque_variation"][j]), _fmt(m["envelope_min_margin"][j]),
                joint_verdict(r, j),
            ]) + " |")
    return "\n".join(rows)


def tension_table(results: Mapping[str, SimulationResult]) -> list[str]:
    """The "Cable tensions" section (runs through a cable routing only; else no lines): one
    row per controller and cable, from the result's own tension metrics."""
    routed = {c: r for c, r in results.items() if r.cables is not None}
    if not routed:
        return []
    rows = ["## Cable tensions", "", "| controller | cable | min tension [N] | peak tension "
            "[N] | peak / bound | below bound [s] | slack [s] | run saturated [s] |",
            "|---|---|---|---|---|---|---|---|"]
    for ctrl, r in routed.items():
        m = r.metrics()["cables"]
        for i, cable in enumerate(m["cable_names"]):
            rows.append("| " + " | ".join([
                md_escape(ctrl), md_escape(cable), _fmt(m["min_tension_N"][i]),
                _fmt(m["peak_tension_N"][i]), _fmt(m["peak_over_max"][i]),
                _fmt(m["below_min_time_s"][i]), _fmt(m["slack_time_s"][i]),
                _fmt(m["saturated_time_s"])]) + " |")
    return [*rows, ""]


def joint_verdict(r: SimulationResult, j: int) -> str:
    """The "envelope kept" cell of joint ``j``: from this joint's own samples, not the run's
    first violation repeated on every joint. "yes" when its margin stayed positive over the
    whole run; "yes until t = ... s" when the run stopped early (another joint left, or the
    run diverged); "no: t = ... s" with the first sample where this joint was outside."""
    outside = np.flatnonzero(~r.inside_envelope()[:, j])
    v = r.violation
    if v is not None and v.joint == r.joint_names[j]:  # recorded even between samples
        return f"no: t = {v.t:.3f} s"
    if outside.size:
        return f"no: t = {r.t[outside[0]]:.3f} s"
    if r.diverged is not None:
        return f"yes until t = {r.t[-1]:.3f} s (the run diverged)"
    if v is not None:  # another joint left: the run stopped (or the joint never left)
        if r.reached_end:
            return "yes"
        return f"yes until t = {r.t[-1]:.3f} s (stopped: {v.joint} left)"
    return "yes"


@dataclass(frozen=True)
class Claim:
    """One of the paper's claims (docs/paper.md section 7) and what our run says of it."""

    text: str
    holds: bool
    evidence: str


def _hold_phase(r: SimulationResult, t1: float) -> np.ndarray:
    return r.t > t1 + 1.0


def _stopped(r: SimulationResult) -> str:
    why = "diverged" if r.diverged is not None else "left its envelope"
    return f"{r.controller} {why} and stopped at t = {r.t[-1]:.3f} s of {r.duration:g} s"


def paper_claims(results: Mapping[str, SimulationResult], threshold: float, t1: float,
                 proposed: str = "astmftsm", baseline: str = "nftsm") -> list[Claim]:
    """Check the paper's claims on a compare's results (requires both controllers). A
    comparison of errors, convergence or torque needs both runs to reach their end: a run that
    stopped early fails those claims (its few samples prove nothing)."""
    p, b = results[proposed], results[baseline]
    mp, mb = p.metrics(threshold), b.metrics(threshold)
    both_full = p.reached_end and b.reached_end
    short = "; ".join(_stopped(r) for r in (p, b) if not r.reached_end)
    claims = []
    track = {c: max(r.metrics(threshold)["rms_error"]) for c, r in results.items()}
    claims.append(Claim(
        "Both controllers track the reference (RMS error under 1e-2 rad on every joint).",
        all(v < 1e-2 for v in track.values()) and both_full,
        ", ".join(f"{c}: worst-joint RMS {v:.3g} rad" for c, v in track.items())
        + (f"; {short}" if short else ""),
    ))
    inside = bool(p.completed and p.inside_envelope().all())
    claims.append(Claim(
        "The proposed controller keeps −Ω_L < e < Ω_H at every sample.", inside,
        f"{len(p.t)} samples, min margin {min(mp['envelope_min_margin']):.3g} rad"
        + ("" if p.violation is None else f"; violation {p.violation}")
        + ("" if p.diverged is None else f"; {_stopped(p)}"),
    ))
    smaller = both_full and all(
        a < c for a, c in zip(mp["rms_error"], mb["rms_error"], strict=True)) and all(
        a < c for a, c in zip(mp["max_abs_error"], mb["max_abs_error"], strict=True))
    claims.append(Claim(
        f"{proposed} has the smaller error than {baseline} (RMS and max, every joint).", smaller,
        short or "RMS " + ", ".join(f"{j}: {a:.3g} vs {c:.3g}" for j, a, c in zip(
            p.joint_names, mp["rms_error"], mb["rms_error"], strict=True))
        + "; max " + ", ".join(f"{a:.3g} vs {c:.3g}" for a, c in zip(
            mp["max_abs_error"], mb["max_abs_error"], strict=True)),
    ))

    def conv(x: float | None) -> float:
        return np.inf if x is None else x

    pairs = [(conv(a), conv(c)) for a, c in zip(mp["convergence_time"],
                                                 mb["convergence_time"], strict=True)]
    shorter = both_full and all(a <= c for a, c in pairs) and any(a < c for a, c in pairs)
    claims.append(Claim(
        f"{proposed} converges sooner than {baseline} (abs e stays below {threshold:g} rad; "
        "no later on any joint, sooner on at least one).",
        shorter,
        short or ", ".join(f"{j}: {_secs(a)} vs {_secs(c)}" for j, a, c in zip(
            p.joint_names, mp["convergence_time"], mb["convergence_time"], strict=True)),
    ))
    hold = _hold_phase(p, t1)
    corr = []
    for j in range(len(p.joint_names)) if hold.sum() > 1 else []:
        tau = p.tau_m[hold, j] - p.tau_m[hold, j].mean()
        d = p.tau_d[hold, j] - p.tau_d[hold, j].mean()
        denom = np.linalg.norm(tau) * np.linalg.norm(d)
        corr.append(float(tau @ d / denom) if denom > 0 else 0.0)
    claims.append(Claim(
        "The proposed controller's torque varies with the disturbance (correlation of τ_m and "
        "τ_d after t1 + 1 s above 0.9 on every joint).",
        bool(corr) and all(c > 0.9 for c in corr),
        ", ".join(f"{j}: {c:.3f}" for j, c in zip(p.joint_names, corr, strict=True))
        if corr else f"the run stopped at t = {p.t[-1]:.3f} s, before t1 + 1 s",
    ))
    tv_p, tv_b = mp["torque_variation"], mb["torque_variation"]
    claims.append(Claim(
        f"(Not claimed by the paper, measured for honesty) {proposed}'s torque is no more "
        f"chattering than {baseline}'s (total variation per second, every joint).",
        both_full and all(a <= c for a, c in zip(tv_p, tv_b, strict=True)),
        short or ", ".join(f"{j}: {a:.3g} vs {c:.3g} N·m/s" for j, a, c in zip(
            p.joint_names, tv_p, tv_b, strict=True)),
    ))
    return claims


def gains_section(results: Mapping[str, SimulationResult]) -> list[str]:
    """report.md's gains: every controller's gains as run, the automatic ones
    (cdm_arm.control.tuning) marked, so that a reader sees what was chosen and can pin it."""
    lines = ["## Gains", "", "Automatic gains (chosen from the arm by `cdm_arm.control.tuning`; "
             "pin them in the scenario's `[controllers.<name>]` to keep them) are marked "
             "*auto*.", "",
             "| controller | gains |", "|---|---|"]
    for name, r in results.items():
        gains = r.meta.get("gains") or {}
        auto = set((r.meta.get("gains_auto") or {}).get("auto", []))

        def fmt(v: object) -> str:
            if isinstance(v, list):
                return "[" + ", ".join(f"{x:.3g}" for x in v) + "]"
            return f"{v:.3g}" if isinstance(v, float) else str(v)

        cells = [f"{k} = {fmt(v)}" + (" *auto*" if k in auto else "")
                 for k, v in gains.items() if v is not None]
        lines.append(f"| {md_escape(name)} | {', '.join(cells)} |")
    return [*lines, ""]


def estimator_line(results: Mapping[str, SimulationResult]) -> str:
    """One line: the TDE every controller used (``plain, L = 1``), or ``unequal estimators:
    ...`` when they did not share one (from each run's ``meta["gains"]``)."""
    from ..control.tde import describe_estimator, estimator, unequal_estimators

    gains = {c: r.meta.get("gains") or {} for c, r in results.items()}
    unequal = unequal_estimators(gains)
    if unequal is not None:
        return f"**{md_escape(unequal)}**"
    ests = [e for e in (estimator(g) for g in gains.values()) if e is not None]
    if not ests:
        return "No controller uses a time-delay estimator."
    return ("Estimator: every TDE-based controller uses the same TDE "
            f"({md_escape(describe_estimator(ests[0]))}).")


def write_report(results: Mapping[str, SimulationResult], out_dir: Any, title: str,
                 threshold: float, t1: float | None = None, command: str | None = None,
                 claims: bool = False, figures: Sequence[str] | None = None) -> Path:
    """report.md: the metrics table, the figures and, when ``claims`` (the scenario's
    ``[report] paper_claims = true``: the paper's case), the check of the paper's claims
    (which needs the proposed controller, the NFTSM baseline and ``t1``).

    Every name from the input (the title, controller labels, joint names) is escaped
    (:func:`cdm_arm.names.md_escape`): no markup of a file reaches the report. ``figures``:
    the per-joint figures to link (default: those :func:`compare_figure_names` names that
    exist in ``out_dir``). ``out_dir``: a folder, or a held :class:`cdm_arm.outdir.OutDir`
    (the report is listed in its manifest)."""
    out = _folder(out_dir)
    lines = [f"# {md_escape(title)}", ""]
    if command:
        lines += ["Made by:", "", _fence(command), ""]
    lines += ["## Metrics", "", estimator_line(results), "", metrics_table(results, threshold),
              "", "## After the move, and convergence at several thresholds", "",
              fairness_table(results, threshold), ""]
    wall = ", ".join(f"{md_escape(c)}: {r.wall_time_s:.2f} s wall ({r.t[-1] / r.wall_time_s:.2f}x "
                     "real time)" for c, r in results.items() if r.wall_time_s > 0)
    if wall:
        lines += [f"Wall time: {wall}.", ""]
    lines += tension_table(results)
    lines += gains_section(results)
    if claims:
        lines += ["## The paper's claims", ""]
        if t1 is not None and {"astmftsm", "nftsm"} <= set(results):
            lines += ["| claim | holds | evidence |", "|---|---|---|"]
            for c in paper_claims(results, threshold, t1):
                lines.append(f"| {md_escape(c.text)} | {'yes' if c.holds else '**no**'} | "
                             f"{md_escape(c.evidence)} |")
        else:
            lines.append("Not checked: the claims compare `astmftsm` with `nftsm`, and this "
                         f"comparison has {md_escape(sorted(results))}.")
        lines.append("")
    if (out / "error_envelope.png").is_file():  # not with --no-plots
        lines += ["## Figures", "", "Each error against its own bound: left, e / bound (the "
                  "envelope at ±1); right, e in its band; symlog axes.", "",
                  "![error and envelope](error_envelope.png)", ""]
        if figures is None:
            first = next(iter(results.values()))
            figures = [f for f in compare_figure_names(first.joint_names)[:-1]
                       if (out / f).is_file()]
        for name in figures:
            lines.append(f"- [{md_escape(name)}]({name})")
    return _write_text(out_dir, "report.md", "\n".join(lines) + "\n")

def _fence(text: str) -> str:
    """``text`` in a fenced code block whose fence is longer than any backtick run in it
    (a command line quoting a hostile file name cannot close the block)."""
    longest = max((len(m) for m in re.findall("`+", text)), default=0)
    fence = "`" * max(3, longest + 1)
    return f"{fence}\n{' '.join(text.splitlines())}\n{fence}"


def _folder(out_dir: Any) -> Path:
    return Path(out_dir.path if hasattr(out_dir, "claim") else out_dir)


def _write_text(out_dir: Any, name: str, text: str) -> Path:
    """Write ``name`` in ``out_dir`` (a folder, or an OutDir that lists it in its manifest)."""
    if hasattr(out_dir, "claim"):
        return out_dir.write(name, text)
    return atomic_write(Path(out_dir) / name, text)


