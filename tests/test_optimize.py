"""`cdm-arm optimize` (issue 20, item 2): the same budget, objective and search-space rule for
every controller (the study records them), the objective's order (a run that leaves the
envelope always scores worse), resume after a real SIGINT, the tuned scenario file reproducing
the tables, and bad inputs refused before any work.

Small on purpose: a 0.5 s paper case, training and test sets of 2 variations, 2-3 trials."""

from __future__ import annotations

import json
import math
import os
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from cdm_arm.cli import main as cli_main
from cdm_arm.control.tuning import TUNABLE
from cdm_arm.experiment.scenario import load_scenario, run_scenario
from cdm_arm.runs.batch import simulate_batch
from cdm_arm.runs.optimize import (
    LOG_CLIP,
    PENALTY,
    SPAN,
    TV_WEIGHT,
    objective,
    plan_optimization,
    run_cost,
    search_space,
)
from cdm_arm.runs.variation import Variation

from .conftest import ROOT

optuna = pytest.importorskip("optuna", reason="the 'optimize' extra (optuna) is not installed")

PAPER = ROOT / "benchmarks" / "paper_2dof.toml"
CONTROLLERS = ("astmftsm", "astmftsm_robust", "nftsm", "tdc")


def _scenario(folder: Path, duration: float = 0.5) -> Path:
    text = PAPER.read_text().replace('arm = "../urdf/', f'arm = "{ROOT}/urdf/')
    text = text.replace("duration = 20.0", f"duration = {duration}")
    path = folder / "short.toml"
    path.write_text(text)
    return path


def _train(folder: Path, runs: int = 2, seed: int = 3, extra: str = "") -> Path:
    path = folder / f"train_{seed}.toml"
    path.write_text(f'scenario = "short.toml"\nruns = {runs}\nseed = {seed}\n{extra}\n'
                    "[sample]\npayload = {uniform = [0.0, 0.3]}\n"
                    "disturbance_amplitude = {uniform = [0.0, 2.0]}\n"
                    "noise_std = {choice = [0.0, 1e-5]}\n")
    return path


def _counts(db: Path) -> dict[str, dict[str, int]]:
    """Trials per study and state, read with plain sqlite3 (read-only, no Optuna)."""
    con = sqlite3.connect(f"file:{db}?mode=ro", uri=True, timeout=30)
    try:
        rows = con.execute("SELECT s.study_name, t.state, count(*) FROM trials t JOIN studies s "
                           "ON s.study_id = t.study_id GROUP BY 1, 2").fetchall()
    except sqlite3.OperationalError:  # the tables are not created yet
        return {}
    finally:
        con.close()
    out: dict[str, dict[str, int]] = {}
    for name, state, n in rows:
        out.setdefault(name, {})[state] = n
    return out


def _complete(db: Path) -> dict[str, int]:
    return {k: v.get("COMPLETE", 0) for k, v in _counts(db).items()}


@pytest.fixture(scope="module")
def done(tmp_path_factory: pytest.TempPathFactory) -> dict:
    """One optimisation of the four controllers, 2 trials each, in this process."""
    folder = tmp_path_factory.mktemp("optimize")
    sc, train = _scenario(folder), _train(folder)
    out = folder / "out"
    code = cli_main(["optimize", str(sc), "--sweep", str(train), "--trials", "2", "--out",
                     str(out), "--workers", "1", "--quiet"])
    assert code == 0
    return {"folder": folder, "scenario": sc, "train": train, "out": out,
            "json": json.loads((out / "optimize.json").read_text())}


# ---------------------------------------------------------------------- search space
@pytest.mark.parametrize("controller", CONTROLLERS)
def test_search_space_is_one_rule_for_every_controller(controller: str) -> None:
    """The gains of tuning.TUNABLE; every factor over the same decade; M̄ per joint within
    the decade around the scenario's value and inside the tuner's stable window, containing
    the scenario's value; the centre maps back to the scenario's gains exactly."""
    sc = load_scenario(PAPER)
    space = search_space(sc, controller)
    tuning, _ = sc.check_gains(controller)
    assert {p.gain for p in space.params} == set(TUNABLE[controller])
    half = math.sqrt(SPAN)
    for p in space.params:
        if p.joint is None:
            assert (p.low, p.high, p.center) == pytest.approx((1 / half, half, 1.0), rel=1e-15)
            continue
        c = float(np.broadcast_to(tuning.gains["M_bar"], (2,))[p.joint])
        w = tuning.windows[p.joint].window
        assert p.window == pytest.approx(w)
        # The decade cut by the window, stretched to the scenario's value if it lies outside
        # (the printed M̄ of astmftsm_robust is above its window since issue 20's model).
        assert p.low == pytest.approx(min(max(c / half, w[0]), c))
        assert p.high == pytest.approx(max(min(c * half, w[1]), c))
        assert p.low <= p.center == c <= p.high
    assert space.gains(space.center_params()) == {g: tuning.gains[g] for g in TUNABLE[
        controller]}
    point = {p.name: p.low for p in space.params}
    g = space.gains(point)
    for p in space.params:
        value = g[p.gain][p.joint] if p.joint is not None else g[p.gain]
        want = p.low if p.joint is not None else p.low * float(np.ravel(
            space.center[p.gain])[0])
        assert value == pytest.approx(want, rel=5e-4)  # rounded to 4 significant digits
        assert value == float(f"{value:.4g}")


# ---------------------------------------------------------------------- the objective
def _row(rms: float, tv: float, violated: bool = False, diverged: bool = False) -> dict:
    return {"rms_error": [rms, 0.5 * rms], "torque_variation": [tv, tv],
            "envelope_violation": {"joint": "j", "t": 0.1, "error": 1.0, "bound": 0.5}
            if violated else None, "diverged": "boom" if diverged else None}


positive = (st.floats(min_value=0.0, max_value=1e300) | st.just(math.inf) | st.just(math.nan)
            | st.floats(min_value=1e-300, max_value=1e-3))
rows_ = st.builds(_row, positive, positive, st.booleans(), st.booleans())


@settings(max_examples=300, deadline=None)
@given(st.integers(min_value=1, max_value=8).flatmap(
    lambda n: st.tuples(st.lists(rows_, min_size=n, max_size=n),
                        st.lists(rows_, min_size=n, max_size=n))))
def test_fewer_runs_lost_always_scores_better(pair) -> None:
    """Two trials of the same runs count: the one with fewer runs that leave the envelope (or
    diverge) has the lower objective, whatever the errors and torque variations of either
    (0, 1e300, inf and NaN included)."""
    a, b = pair

    def lost(rows: list[dict]) -> int:
        return sum(r["envelope_violation"] is not None or r["diverged"] is not None
                   for r in rows)

    assume(lost(a) != lost(b))
    lo, hi = (a, b) if lost(a) < lost(b) else (b, a)
    assert objective(lo) < objective(hi)


def test_run_cost_is_the_stated_formula() -> None:
    """c = log10 E + TV_WEIGHT log10 V with the worst joint's E and V; J = PENALTY per run not
    kept + the mean cost of the kept runs."""
    r = _row(2e-4, 30.0)
    assert run_cost(r) == pytest.approx(math.log10(2e-4) + TV_WEIGHT * math.log10(30.0))
    bad = _row(1e-9, 1e-9, violated=True)
    assert objective([r, bad]) == pytest.approx(PENALTY + run_cost(r))
    assert objective([bad]) == pytest.approx(PENALTY + LOG_CLIP * (1 + TV_WEIGHT))
    assert run_cost(_row(math.nan, math.inf)) == pytest.approx(LOG_CLIP * (1 + TV_WEIGHT))


def test_a_real_run_that_leaves_the_envelope_scores_worse(tmp_path: Path) -> None:
    """Two real runs of the short paper case: the nominal one keeps the envelope; with a
    100 N·m disturbance TDC leaves it early (small error up to then), and scores worse."""
    sc = load_scenario(_scenario(tmp_path))
    good, bad = simulate_batch(sc, "tdc", [Variation(), Variation(disturbance_amplitude=100.0)],
                               progress=False)
    assert good["envelope_violation"] is None and bad["envelope_violation"] is not None
    assert objective([bad]) > objective([good]) + PENALTY / 2


# ---------------------------------------------------------------------- the study
def test_every_controller_gets_the_same_budget_objective_and_sampler(done: dict) -> None:
    """The study file records one settings block, identical for the four controllers (the
    scenario, the training set, the objective, the width, the sampler), the budget, and
    exactly that many completed trials each; the first trial of each is the scenario's own
    gains."""
    db = done["out"] / "study.db"
    storage = optuna.storages.RDBStorage(f"sqlite:///{db}")
    try:
        studies = {c: optuna.load_study(study_name=c, storage=storage) for c in CONTROLLERS}
        settings_ = [s.user_attrs["settings"] for s in studies.values()]
        assert all(s == settings_[0] for s in settings_)
        assert settings_[0]["objective"]["penalty"] == PENALTY
        assert settings_[0]["sampler"]["name"] == "TPESampler"
        assert settings_[0]["train"]["seed"] == 3 and settings_[0]["train"]["runs"] == 2
        sc = load_scenario(done["scenario"])
        for c, s in studies.items():
            assert s.user_attrs["trials"] == 2
            trials = [t for t in s.trials if t.state == optuna.trial.TrialState.COMPLETE]
            assert len(trials) == 2
            first = min(trials, key=lambda t: t.number)
            assert first.user_attrs["center"] is True
            ran_with = sc.check_gains(c)[0].gains  # the file's gains, automatic ones resolved
            assert all(first.user_attrs["gains"][g] == ran_with[g] for g in TUNABLE[c])
    finally:
        storage.engine.dispose()
    for r in done["json"]["controllers"].values():
        assert r["trials"] == 2 and r["train"]["tuned"]["objective"] <= r["train"]["printed"][
            "objective"]


def test_tuned_scenario_reproduces_the_tables(done: dict) -> None:
    """tuned.toml loads; `run_scenario` on it gives the 'nominal, tuned' numbers of
    optimize.json, and the batch of the test set on it (no gain override: the gains come from
    the file) gives the 'test, tuned' numbers exactly."""
    tuned = load_scenario(done["out"] / "tuned.toml")
    tuned.validate()
    plan = plan_optimization(done["scenario"], done["train"], 2, out=done["out"])
    for c, r in done["json"]["controllers"].items():
        assert {g: tuned.data["controllers"][c][g] for g in TUNABLE[c]} == r["gains"]["tuned"]
        m = run_scenario(tuned, c).metrics()
        want = r["nominal"]["tuned"]["run"]
        for key in ("rms_error", "torque_variation", "max_abs_error"):
            np.testing.assert_allclose(m[key], want[key], rtol=1e-9, err_msg=f"{c} {key}")
        rows = simulate_batch(tuned, c, plan.test.variations(c), progress=False)
        from cdm_arm.runs.optimize import trial_metrics

        assert trial_metrics(rows) == r["test"]["tuned"]
    csv_lines = (done["out"] / "optimize.csv").read_text().splitlines()
    assert len(csv_lines) == 1 + 4 * 3 * 2  # header + controller x set x gains
    assert "| tdc | tuned | test |" in (done["out"] / "optimize.md").read_text()


def test_rerun_on_a_finished_study_runs_nothing_and_rewrites(done: dict) -> None:
    """The same command on a finished folder resumes it: no trial is run again (the study's
    trials stay as they were) and the outputs are the same numbers."""
    db = done["out"] / "study.db"
    before = _counts(db)
    code = cli_main(["optimize", str(done["scenario"]), "--sweep", str(done["train"]),
                     "--trials", "2", "--out", str(done["out"]), "--workers", "1", "--quiet"])
    assert code == 0
    assert _counts(db) == before
    again = json.loads((done["out"] / "optimize.json").read_text())
    assert again["ran"] == 0 and again["table"] == done["json"]["table"]


def test_sigint_keeps_the_study_and_a_rerun_resumes_it(tmp_path: Path) -> None:
    """A real SIGINT to `cdm-arm optimize` (the process group, as a terminal's Ctrl-C) once
    trials are in the study: exit 130, one line on stderr, the folder marked partial, the
    finished trials kept; the same command with a budget just above them runs only the
    missing trials (the kept ones unchanged) and finishes."""
    sc, train = _scenario(tmp_path), _train(tmp_path)
    out = tmp_path / "out"
    db = out / "study.db"
    args = ["optimize", str(sc), "--sweep", str(train), "--out", str(out), "--workers", "2"]
    proc = subprocess.Popen([sys.executable, "-m", "cdm_arm.cli", *args, "--trials", "200"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    try:
        deadline = time.monotonic() + 300
        while not (db.is_file() and sum(_complete(db).values()) >= 3):  # readiness
            assert proc.poll() is None, proc.stderr.read()
            assert time.monotonic() < deadline, "no trial finished within 300 s"
            time.sleep(0.05)
        os.killpg(proc.pid, signal.SIGINT)
        code = proc.wait(timeout=120)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    err = proc.stderr.read()
    assert code == 130, err
    lines = [ln for ln in err.splitlines() if ln.startswith("cdm-arm:")]
    assert len(lines) == 1 and "study keeps the finished trials" in lines[0], err
    assert "Traceback" not in err, err
    marker = json.loads((out / "partial.json").read_text())
    assert marker["partial"] and "interrupted" in marker["reason"]
    kept = _complete(db)
    assert sum(kept.values()) >= 3 and max(kept.values()) - min(kept.values()) <= 1
    assert all(s.get("RUNNING", 0) == 0 for s in _counts(db).values())

    def trials_of(name: str) -> list[tuple]:
        con = sqlite3.connect(f"file:{db}?mode=ro", uri=True)
        try:
            return con.execute(
                "SELECT t.number, t.datetime_start, v.value FROM trials t JOIN studies s ON "
                "s.study_id = t.study_id JOIN trial_values v ON v.trial_id = t.trial_id WHERE "
                "s.study_name = ? AND t.state = 'COMPLETE' ORDER BY t.number",
                (name,)).fetchall()
        finally:
            con.close()

    old = {c: trials_of(c) for c in kept}
    budget = max(kept.values()) + 1
    assert cli_main([*args, "--trials", str(budget), "--quiet"]) == 0
    assert _complete(db) == {c: budget for c in CONTROLLERS}
    for c in kept:
        assert trials_of(c)[:len(old[c])] == old[c]
    result = json.loads((out / "optimize.json").read_text())
    assert result["ran"] == budget * len(CONTROLLERS) - sum(kept.values())
    assert result["kept_from_before"] == kept
    assert not (out / "partial.json").exists()


# ---------------------------------------------------------------------- bad input
def _bad_cases(tmp: Path) -> list[tuple[str, list[str], str]]:
    sc, train = _scenario(tmp), _train(tmp)
    malformed = tmp / "malformed.toml"
    malformed.write_text("runs = [1,\n")
    with_gains = _train(tmp, seed=9, extra='controllers = ["tdc"]\n[gains.tdc]\nKp = 50.0\n')
    used = tmp / "used"
    used.mkdir()
    (used / "report.md").write_text("a compare's report\n")
    garbage = tmp / "garbage.db"
    garbage.write_bytes(b"not an sqlite file at all" * 100)
    base = ["optimize", str(sc), "--sweep", str(train), "--out", str(tmp / "o")]
    return [
        ("unknown controller", [*base, "--controllers", "tdc,pid"], "unknown controller 'pid'"),
        ("trials 0", [*base, "--trials", "0"], "--trials: expected an integer >= 1, got 0"),
        ("trials negative", [*base, "--trials", "-3"], "expected an integer >= 1"),
        ("sweep does not parse", ["optimize", str(sc), "--sweep", str(malformed), "--out",
                                  str(tmp / "o")], "malformed TOML"),
        ("sweep samples gains", ["optimize", str(sc), "--sweep", str(with_gains), "--out",
                                 str(tmp / "o")], "samples gains"),
        ("test set is the training set", [*base, "--test-seed", "3"], "hold it out"),
        ("test file and seed", [*base, "--test", str(train), "--test-seed", "5"],
         "not allowed with argument"),
        ("folder with other results", ["optimize", str(sc), "--sweep", str(train), "--out",
                                       str(used)], "holds other results"),
        ("study not an sqlite file", [*base, "--study", str(garbage)],
         "not an Optuna study file"),
    ]


@pytest.mark.parametrize("case", range(9))
def test_bad_input_one_line_exit_2_before_any_work(tmp_path: Path, case: int, capsys,
                                                    no_simulation: list[str]) -> None:
    name, argv, message = _bad_cases(tmp_path)[case]
    assert cli_main(argv) == 2, name
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0], (name, err)
    assert no_simulation == []
    assert not (tmp_path / "o" / "study.db").exists()


def test_a_folder_in_use_and_a_study_of_other_settings_are_refused(
        done: dict, tmp_path: Path, capsys, no_simulation: list[str]) -> None:
    """A folder another cdm-arm holds (its lock), and a study file made with another training
    set, are refused with one line naming them, before any run."""
    from cdm_arm.outdir import OutDir

    other = _train(done["folder"], seed=11)
    args = ["optimize", str(done["scenario"]), "--sweep", str(other), "--trials", "2",
            "--study", str(done["out"] / "study.db"), "--out", str(tmp_path / "o2")]
    assert cli_main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "made with other settings (settings: " in err[0] and "train" in err[0]
    with OutDir(tmp_path / "held"):
        assert cli_main(["optimize", str(done["scenario"]), "--sweep", str(done["train"]),
                         "--out", str(tmp_path / "held")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "another cdm-arm is writing to this folder" in err[0]
    assert no_simulation == []


@pytest.mark.parametrize("trials", [0, -1, 2.5, True])
def test_the_library_refuses_a_budget_below_one_trial(tmp_path: Path, trials) -> None:
    from cdm_arm.errors import ScenarioError

    with pytest.raises(ScenarioError, match="trials.*expected an integer >= 1"):
        plan_optimization(_scenario(tmp_path), _train(tmp_path), trials, out=tmp_path / "o")
