"""The outputs of ``cdm-arm optimize``, and the command itself (:func:`optimize_command`).

In the output folder:

* ``tuned.toml``: the scenario with every controller's tuned gains, a scenario file that
  ``cdm-arm run`` / ``compare`` accept (everything else as in the scenario; its paths made
  relative to the folder).
* ``optimize.md``: per controller, the scenario's gains (printed or automatic) against the
  tuned ones on the training set, the held-out test set and the scenario itself: runs kept,
  mean worst-joint RMS error, mean worst-joint torque variation, objective; and the gains.
* ``optimize.json`` (everything, with the settings the studies recorded), ``optimize.csv``
  (the table, one row per controller, gains and set).
* ``study.db`` (unless ``--study`` puts it elsewhere): the Optuna studies, one per controller.
"""

from __future__ import annotations

import csv
import io
import os
import re
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

from ...errors import CdmArmError, OutputError, ScenarioError
from ...outdir import LOCK_NAME, MANIFEST_NAME, PARTIAL_NAME, OutDir, check_out_arg
from .evaluate import evaluate_plan
from .objective import LOG_CLIP, PENALTY, TV_WEIGHT
from .plan import N_STARTUP_TRIALS, Plan, plan_optimization
from .space import SPAN
from .study import Studies, run_trials, study_trials

__all__ = ["OUTPUT_FILES", "tuned_scenario_toml", "optimize_table", "write_outputs",
           "optimize_command"]

#: The files an optimize writes in its folder (a folder holding anything else is refused).
OUTPUT_FILES = ("tuned.toml", "optimize.md", "optimize.json", "optimize.csv")
_STUDY_NAME = "study.db"
_SETS = (("train", "training set"), ("test", "test set"), ("nominal", "the scenario itself"))


def tuned_scenario_toml(plan: Plan, results: Mapping[str, Any], path: Path,
                        command: str = "") -> str:
    """The scenario file with the tuned gains of every controller of ``results`` (written at
    ``path``: its arm and transmission paths made relative to that folder)."""
    import copy

    import tomli_w

    sc = plan.scenario
    data = copy.deepcopy(sc.data)
    where = path.resolve().parent
    if sc.arm.endswith((".urdf", ".xml")) or os.path.isabs(sc.arm):
        data["arm"] = os.path.relpath(sc.arm, where)
    if sc.transmission is not None:
        data["transmission"] = os.path.relpath(sc.transmission, where)
    tables = data.setdefault("controllers", {})
    for c, r in results.items():
        tables[c] = {**tables.get(c, {}), **r["gains"]["tuned"]}
    data["name"] = f"{sc.name}_tuned"
    data["description"] = (f"{sc.description} (gains of {', '.join(results)} tuned by "
                           f"cdm-arm optimize)").strip()
    stamp = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    head = [f"# Written by `{command or 'cdm-arm optimize'}` ({stamp}) from",
            f"# {sc.source or 'a scenario'} with the tuned gains of " + ", ".join(
                f"{c} (trial {r['best_trial']} of {r['trials']})" for c, r in results.items())
            + ";",
            "# everything else as in that file. Tables: optimize.md."]
    return "\n".join(_comment(line) for line in head) + "\n\n" + tomli_w.dumps(data)


def _comment(line: str) -> str:
    """A TOML comment line: control characters (a newline in a path or an argument) would end
    it, so they become spaces."""
    return "".join(" " if ord(ch) < 32 or ord(ch) == 127 else ch for ch in line)


def _f(x: Any, digits: int = 3) -> str:
    return "–" if x is None else f"{x:.{digits}g}"


def _gain(v: Any) -> str:
    if isinstance(v, list):
        return "[" + ", ".join(f"{x:.4g}" for x in v) + "]"
    return f"{v:.4g}"


def optimize_table(plan: Plan, results: Mapping[str, Any]) -> list[dict[str, Any]]:
    """The rows of the train/test table: per controller, gains (the scenario's, tuned) and
    set (train, test, nominal)."""
    rows = []
    for c, r in results.items():
        for key, _ in _SETS:
            for label in ("printed", "tuned"):
                m = r[key][label]
                rows.append({
                    "controller": c, "gains": label if label == "tuned" else r["gains_source"],
                    "set": key, "runs": m["runs"], "kept": m["kept"],
                    "kept_fraction": m["kept_fraction"],
                    "rms_error_worst_joint_mean": m["rms_error_worst_joint_mean"],
                    "torque_variation_worst_joint_mean":
                        m["torque_variation_worst_joint_mean"],
                    "objective": m["objective"], "trials": r["trials"],
                    "best_trial": r["best_trial"]})
    return rows


def _markdown(plan: Plan, results: Mapping[str, Any], info: Mapping[str, Any]) -> str:
    sc, tr, te = plan.scenario, plan.train, plan.test
    lines = [
        f"# Equal-effort tuning: {sc.name}", "",
        f"Command: `{info['command']}`", "",
        f"Every controller tuned with the same optimiser (Optuna TPE, multivariate, seed "
        f"{tr.seed}, the first {N_STARTUP_TRIALS} trials random after the scenario's own "
        f"gains), the same budget ({plan.trials} trials each) and the same objective, on "
        f"{tr.runs} training variations (seed {tr.seed}) of the full {sc.duration:g} s run "
        f"(nothing shortened); scored on {te.runs} test variations drawn from "
        + (f"the same ranges with seed {te.seed}" if te.sample == tr.sample else
           f"`{te.source}` (seed {te.seed})")
        + ". Sampled: " + (", ".join(f"`{k}` = {v}" for k, v in tr.sample.items()) or "nothing")
        + ".", "",
        f"Objective (lower is better): J = {PENALTY:g} × (runs that leave the envelope or "
        f"diverge) + mean over the kept runs of [log10 E + {TV_WEIGHT:g} log10 V], E the "
        "worst joint's RMS error [rad], V its torque variation Σ|Δτ| / T [N·m/s] (each log "
        f"clipped to ±{LOG_CLIP:g}): runs kept first, then error, chattering at half weight. "
        f"Search space: the gains of `cdm_arm.tuning.TUNABLE`, each over one decade (×/÷ "
        f"{SPAN ** 0.5:.3g}) around the scenario's value, M̄ per joint clipped to its stable "
        "window (docs/optimize.md).", "",
        "## Test set (held out)", "",
        *_headline(results), "",
        "## Train, test and the scenario itself", "",
        "| controller | gains | set | runs | kept | mean worst-joint RMS [rad] | mean "
        "worst-joint torque variation [N·m/s] | objective |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for row in optimize_table(plan, results):
        lines.append(
            f"| {row['controller']} | {row['gains']} | {row['set']} | {row['runs']} | "
            f"{row['kept']} ({100 * row['kept_fraction']:.0f} %) | "
            f"{_f(row['rms_error_worst_joint_mean'])} | "
            f"{_f(row['torque_variation_worst_joint_mean'])} | {row['objective']:.4g} |")
    lines += ["", "Means over the kept runs. 'nominal': the scenario itself, unvaried (what "
              "`cdm-arm run tuned.toml` gives).", "", "## Gains", "",
              "| controller | gain | scenario's | tuned | searched over |", "|---|---|---|---|---|"]
    for c, r in results.items():
        params = r["space"]["params"]
        for gain in r["gains"]["tuned"]:
            ps = [p for p in params if p["gain"] == gain]
            if ps[0]["joint"] is not None:
                half = SPAN ** 0.5
                rng = "; ".join(f"[{p['low']:.3g}, {p['high']:.3g}]" + (
                    " (window)" if (p["low"] > p["center"] / half * (1 + 1e-9)
                                    or p["high"] < p["center"] * half * (1 - 1e-9)) else "")
                    for p in ps)
            else:
                c0 = r["gains"]["printed"][gain]
                rng = "; ".join(f"[{float(v) * ps[0]['low']:.3g}, {float(v) * ps[0]['high']:.3g}]"
                                for v in (c0 if isinstance(c0, list) else [c0]))
            lines.append(f"| {c} | {gain} | {_gain(r['gains']['printed'][gain])} | "
                         f"{_gain(r['gains']['tuned'][gain])} | {rng} |")
    lines += ["", "Best trial per controller: " + ", ".join(
        f"{c} #{r['best_trial']}" for c, r in results.items())
        + f". Trials run by this command: {info['ran']} (completed before: "
        + ", ".join(f"{c} {n}" for c, n in info["kept_from_before"].items())
        + f"); study: `{info['study']}`. Tuned scenario: `tuned.toml`; all numbers: "
        "`optimize.json`, `optimize.csv`."]
    return "\n".join(lines) + "\n"


def _headline(results: Mapping[str, Any]) -> list[str]:
    """The test-set table: per controller, the scenario's gains -> the tuned ones."""
    lines = ["| controller | runs kept | mean worst-joint RMS [rad] | mean worst-joint torque "
             "variation [N·m/s] | objective | gains |", "|---|---|---|---|---|---|"]
    for c, r in results.items():
        a, b = r["test"]["printed"], r["test"]["tuned"]
        lines.append(
            f"| {c} | {a['kept']} -> {b['kept']} of {b['runs']} | "
            f"{_f(a['rms_error_worst_joint_mean'])} -> {_f(b['rms_error_worst_joint_mean'])} | "
            f"{_f(a['torque_variation_worst_joint_mean'])} -> "
            f"{_f(b['torque_variation_worst_joint_mean'])} | {a['objective']:.4g} -> "
            f"{b['objective']:.4g} | {r['gains_source']} -> tuned (trial {r['best_trial']} of "
            f"{r['trials']}) |")
    return lines


def _csv(rows: Sequence[Mapping[str, Any]]) -> str:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(rows[0]), lineterminator="\n")
    w.writeheader()
    w.writerows(rows)
    return buf.getvalue()


def write_outputs(plan: Plan, results: Mapping[str, Any], out: OutDir,
                  info: Mapping[str, Any]) -> None:
    """Write ``tuned.toml``, ``optimize.md``, ``optimize.json`` and ``optimize.csv``."""
    out.write("tuned.toml", tuned_scenario_toml(plan, results, out.file("tuned.toml"),
                                                info.get("command", "")))
    out.write("optimize.md", _markdown(plan, results, info))
    rows = optimize_table(plan, results)
    out.write("optimize.csv", _csv(rows))
    out.write_json("optimize.json", {
        "scenario": plan.scenario.name, "scenario_file": str(plan.scenario.source),
        "train": {"source": str(plan.train.source), "runs": plan.train.runs,
                  "seed": plan.train.seed, "sample": plan.train.sample},
        "test": {"source": str(plan.test.source), "runs": plan.test.runs,
                 "seed": plan.test.seed, "sample": plan.test.sample},
        "trials": plan.trials, "settings": plan.settings(), **info,
        "controllers": results, "table": rows})


def _slug(name: str) -> str:
    """A plain folder name from a scenario's name (data: no '/', no leading dot)."""
    return re.sub(r"[^A-Za-z0-9._+-]", "_", name).lstrip("._")[:100] or "optimize"


def _done(plan: Plan, studies: Studies) -> dict[str, int]:
    """Completed trials per controller (for partial.json; nothing if the file fails)."""
    try:
        return {c: len(study_trials(studies.study(c), 10**9)) for c in plan.controllers}
    except Exception:  # pragma: no cover - the storage itself failed
        return {}


def _check_folder(path: Path, study: Path) -> None:
    """An optimize folder holds only an optimize's files (then it is resumed or rewritten);
    anything else (another command's results, someone's files) is refused."""
    if not path.is_dir():
        return
    study_here = study.resolve().parent == path.resolve()
    allowed = {*OUTPUT_FILES, PARTIAL_NAME, LOCK_NAME, MANIFEST_NAME}
    if study_here:
        allowed |= {study.name, f"{study.name}-journal", f"{study.name}-wal",
                    f"{study.name}-shm"}
    extra = sorted(n for n in os.listdir(path) if n not in allowed
                   and not (n.startswith(".") and n.endswith(".tmp")))
    if extra:
        shown = ", ".join(extra[:4]) + (", ..." if len(extra) > 4 else "")
        raise OutputError(f"{path}: output folder holds other results or files ({shown}); "
                          "an optimize folder holds one optimisation (rerun on it to resume): "
                          "choose another --out")


def optimize_command(scenario: str, sweep: str, trials: int, controllers: str | None = None,
                     test: str | None = None, test_seed: int | None = None,
                     out: str | None = None, workers: int | None = None,
                     study: str | None = None, command: str = "",
                     say: Callable[[str], None] = print,
                     ready: Callable[[], None] | None = None, progress: bool = True) -> int:
    """What ``cdm-arm optimize`` runs: check everything (inputs, folder, study file) before
    any work, run the studies on a process pool, evaluate, write. Interrupted, the study keeps
    the finished trials and the folder is marked partial; the KeyboardInterrupt is
    re-raised."""
    from ..batch import stop_pool, worker_pool

    try:
        import optuna  # noqa: F401
        import tomli_w  # noqa: F401
    except ImportError as exc:
        raise CdmArmError(f"optimize needs the 'optimize' extra (pip install "
                          f"'cdm_arm[optimize]'): {exc}") from None

    names = ([n.strip() for n in controllers.split(",") if n.strip()]
             if controllers is not None else None)
    if controllers is not None and not names:
        raise ScenarioError("--controllers is empty", key="controllers", value=controllers)
    from ...experiment.scenario import load_scenario

    sc = load_scenario(scenario)
    sc.validate()
    out_path = check_out_arg(out) if out is not None else Path("out") / _slug(
        f"optimize_{sc.name}")
    plan = plan_optimization(sc, sweep, trials, names, test, test_seed, study, out_path)
    _check_folder(out_path, plan.study_path)
    t0 = time.perf_counter()
    with OutDir(out_path, kind="optimize", names=(*OUTPUT_FILES, _STUDY_NAME)) as folder:
        _check_folder(folder.path, plan.study_path)  # again, under the lock
        if plan.study_path.resolve().parent == folder.path.resolve():
            folder.claim(plan.study_path.name)  # in the manifest before Optuna creates it
        with Studies(plan) as studies:  # the study file checked before any work
            if ready is not None:
                ready()
            pool = None
            try:
                folder.mark_partial("running (or killed); the study keeps the finished "
                                    "trials: rerun the same command to resume",
                                    command=command, study=str(plan.study_path))
                pool = None if workers == 1 else worker_pool(workers)
                state = run_trials(plan, studies, executor=pool, progress=progress)
                results = evaluate_plan(plan, studies, executor=pool)
            except BaseException as exc:
                if pool is not None:
                    stop_pool(pool)
                    pool = None
                if isinstance(exc, KeyboardInterrupt):
                    folder.mark_partial(
                        f"interrupted ({str(exc) or 'SIGINT'}); the study keeps the finished "
                        "trials: rerun the same command to resume", command=command,
                        study=str(plan.study_path), trials_done=_done(plan, studies))
                raise
            finally:
                if pool is not None:
                    pool.shutdown()
        info = {"command": command or "cdm-arm optimize", "ran": state["ran"],
                "kept_from_before": state["kept_from_before"],
                "study": str(plan.study_path), "trials_wall_time_s": state["wall_time_s"],
                "wall_time_s": time.perf_counter() - t0}
        write_outputs(plan, results, folder, info)
        folder.mark_complete()
    for c, r in results.items():
        te = r["test"]
        say(f"{c}: best of {r['trials']} trials #{r['best_trial']}; test set kept "
            f"{te['printed']['kept']} -> {te['tuned']['kept']} of {te['tuned']['runs']}, mean "
            f"worst-joint RMS {_f(te['printed']['rms_error_worst_joint_mean'])} -> "
            f"{_f(te['tuned']['rms_error_worst_joint_mean'])} rad")
    say(f"wrote {out_path / 'optimize.md'}, {out_path / 'tuned.toml'} "
        f"({time.perf_counter() - t0:.0f} s; {state['ran']} trials run, study "
        f"{plan.study_path})")
    return 0
