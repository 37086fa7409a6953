"""Equal tuning effort (issue 20, item 2): every controller's gains tuned with the same
optimiser, the same trial budget and the same objective on a training set of variations, then
evaluated on a held-out test set drawn with another seed. What ``cdm-arm optimize`` runs.

This is how a careful benchmark compares controllers (safe-control-gym gives every controller
the same hyperparameter-optimisation budget before comparing): a law is not judged at gains
that happen to suit it. The pieces, each built by one function and inspectable alone:

* :func:`search_space`: which gains and their ranges, the same rule for every controller
  (:class:`SearchSpace`): the gains :data:`cdm_arm.tuning.TUNABLE` names, each over one
  decade (:data:`SPAN`) centred in log on the scenario's value (printed or automatic); M̄ per
  joint, clipped to the joint's stable window from :mod:`cdm_arm.tuning`.
* :func:`run_cost`, :func:`objective`: the score of a trial's runs, envelope kept first
  (:data:`PENALTY` per run that leaves it), then RMS error with a torque-variation penalty.
* :func:`plan_optimization` checks every input before any work (:class:`Plan`);
  :func:`run_trials` runs the Optuna studies (one per controller, one SQLite file, TPE
  seeded), resumable after an interruption; :func:`evaluate_plan` scores the printed and the
  tuned gains on the training set, the test set and the scenario itself.
* :mod:`cdm_arm.optimize_report` writes the tuned scenario file and the tables.
"""

from __future__ import annotations

import dataclasses
import fcntl
import functools
import hashlib
import json
import math
import os
import time
import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .errors import OutputError, ScenarioError
from .scenario import Scenario, load_scenario
from .tuning import TUNABLE

if TYPE_CHECKING:  # the batch engine (numba) is imported when a study runs, not by the CLI
    from .batch import Sweep, Variation

__all__ = ["SPAN", "DIGITS", "PENALTY", "TV_WEIGHT", "LOG_CLIP", "DEFAULT_TRIALS",
           "N_STARTUP_TRIALS", "GainParameter", "SearchSpace", "search_space", "kept",
           "run_cost", "objective", "trial_metrics", "Plan", "plan_optimization",
           "run_trials", "run_batches", "evaluate_plan", "StudyError", "study_trials", "Studies",
           "check_study"]

# ---------------------------------------------------------------------- the search space
#: Every gain's range spans this ratio high / low (one decade), centred in log on the
#: scenario's value c: [c / √SPAN, c · √SPAN], log-uniform (the gains span decades between
#: arms and laws, and a relative change is what matters). The same for every controller.
SPAN = 10.0
#: Significant digits of a tuned gain: what is simulated is exactly what the scenario file
#: gets (the scenario's own gains, at the centre, are kept as they are).
DIGITS = 4


@dataclass(frozen=True)
class GainParameter:
    """One dimension of a search space: an Optuna parameter, log-uniform on [low, high].

    Attributes:
        name: The parameter's name in the study: ``"M_bar[j]"`` for M̄ of joint j, else the
            gain's name (then the parameter is a factor on the gain).
        gain: The gain it sets.
        joint: Joint index of a per-joint value (M̄); ``None``: a factor applied to the gain's
            value at every joint (the scenario's per-joint shape is kept).
        low, high: Bounds: of M̄ itself [kg·m²], or of the factor [1].
        center: The scenario's value (M̄ [kg·m²]) or 1 (a factor): the first trial.
        window: The stable window (M̄_lo, M̄_hi) [kg·m²] of :mod:`cdm_arm.tuning` the bounds
            were clipped to, or ``None`` (not M̄, no window, or no overlap with the decade).
    """

    name: str
    gain: str
    joint: int | None
    low: float
    high: float
    center: float
    window: tuple[float, float] | None = None

    def __post_init__(self) -> None:
        if not (0.0 < self.low <= self.center <= self.high and math.isfinite(self.high)):
            raise ScenarioError(f"search range of {self.name} must satisfy 0 < low <= centre "
                                f"<= high, got [{self.low:g}, {self.high:g}] around "
                                f"{self.center:g}", key=self.gain, value=self.center)

    def as_dict(self) -> dict[str, Any]:
        return {"name": self.name, "gain": self.gain, "joint": self.joint, "low": self.low,
                "high": self.high, "center": self.center,
                "window": None if self.window is None else list(self.window)}


def _sig(x: float) -> float:
    """``x`` rounded to :data:`DIGITS` significant digits."""
    return float(f"{x:.{DIGITS}g}")


@dataclass(frozen=True)
class SearchSpace:
    """The gains of one controller that a study searches, and how a point maps to gains.

    Attributes:
        controller: Controller name (a key of :data:`cdm_arm.tuning.TUNABLE`).
        center: The scenario's value of every searched gain (what ``cdm-arm run`` uses:
            the file's numbers, or the automatic gains of :mod:`cdm_arm.tuning`).
        source: ``"printed"`` when the file gives every searched gain, else ``"automatic"``.
        params: The dimensions, M̄ per joint first.
    """

    controller: str
    center: dict[str, Any]
    source: str
    params: tuple[GainParameter, ...]

    def distributions(self) -> dict[str, Any]:
        """The Optuna distributions (log-uniform floats), by parameter name."""
        from optuna.distributions import FloatDistribution

        return {p.name: FloatDistribution(p.low, p.high, log=True) for p in self.params}

    def center_params(self) -> dict[str, float]:
        """The point of the scenario's own gains (the first trial of every study)."""
        return {p.name: p.center for p in self.params}

    def gains(self, params: Mapping[str, float]) -> dict[str, Any]:
        """The searched gains at point ``params`` (a value equal to the centre keeps the
        scenario's gain exactly; any other is rounded to :data:`DIGITS` digits)."""
        out: dict[str, Any] = {}
        by_gain: dict[str, list[GainParameter]] = {}
        for p in self.params:
            by_gain.setdefault(p.gain, []).append(p)
        for gain, ps in by_gain.items():
            c = self.center[gain]
            if ps[0].joint is not None:  # one value per joint
                cj = np.broadcast_to(np.asarray(c, dtype=float), (len(ps),))
                vals = [float(cj[p.joint]) if params[p.name] == p.center
                        else _sig(float(params[p.name])) for p in ps]
                out[gain] = c if all(params[p.name] == p.center for p in ps) else vals
            else:
                f = float(params[ps[0].name])
                if f == 1.0:
                    out[gain] = c
                elif np.ndim(c):
                    out[gain] = [_sig(float(v) * f) for v in np.ravel(c)]
                else:
                    out[gain] = _sig(float(c) * f)
        return out

    def describe(self) -> dict[str, Any]:
        """The space as JSON (what each study records and a resume must match)."""
        return {"controller": self.controller, "span": SPAN, "digits": DIGITS,
                "source": self.source, "center": _plain(self.center),
                "params": [p.as_dict() for p in self.params]}


def _plain(x: Any) -> Any:
    """JSON-ready copy (numpy arrays and scalars as lists and floats)."""
    if isinstance(x, dict):
        return {k: _plain(v) for k, v in x.items()}
    if isinstance(x, list | tuple | np.ndarray):
        return [_plain(v) for v in x]
    if isinstance(x, np.generic):
        return x.item()
    return x


def search_space(scenario: Scenario, controller: str) -> SearchSpace:
    """The search space of ``controller`` on ``scenario``: the gains of
    :data:`~cdm_arm.tuning.TUNABLE` (the same ones the automatic tuner chooses), around the
    gains the scenario runs with.

    * M̄, one parameter per joint j, log-uniform on [c_j / √SPAN, c_j · √SPAN] ∩ the joint's
      stable window at the scenario's other gains (:meth:`Scenario.check_gains`, the window
      of :func:`cdm_arm.tuning.stable_window`); the decade alone where there is no window
      or it misses the decade; always containing c_j.
    * Every other searched gain, one factor on all joints, log-uniform on
      [1 / √SPAN, √SPAN] (the multivariable laws use one k1, k3 for all joints).
    """
    if controller not in TUNABLE:
        raise ScenarioError(f"no search space for controller {controller!r}; choose from "
                            f"{sorted(TUNABLE)}", key="controllers", value=controller)
    tuning, _ = scenario.check_gains(controller)
    names = TUNABLE[controller]
    center = {g: _plain(tuning.gains[g]) for g in names}
    source = "printed" if scenario.tuning(controller) is None else "automatic"
    n = scenario.build_arm().n_joints
    half = math.sqrt(SPAN)
    params: list[GainParameter] = []
    for gain in names:
        if gain != "M_bar":
            params.append(GainParameter(gain, gain, None, 1.0 / half, half, 1.0))
            continue
        cj = np.broadcast_to(np.asarray(center[gain], dtype=float), (n,))
        for j in range(n):
            c = float(cj[j])
            lo, hi, used = c / half, c * half, None
            w = tuning.windows[j].window if j < len(tuning.windows) else None
            if w is not None and max(lo, w[0]) < min(hi, w[1]):
                lo, hi, used = max(lo, w[0]), min(hi, w[1]), (float(w[0]), float(w[1]))
            params.append(GainParameter(f"M_bar[{j}]", gain, j, min(lo, c), max(hi, c), c,
                                        used))
    return SearchSpace(controller, center, source, tuple(params))


# ---------------------------------------------------------------------- the objective
#: Penalty of one run that leaves its envelope or diverges. The mean cost of the kept runs
#: lies within ±LOG_CLIP (1 + TV_WEIGHT) = ±45, a range narrower than one penalty: so one more
#: run kept always wins, whatever the errors (a lexicographic order: kept runs, then cost).
PENALTY = 1000.0
#: Weight of log10(torque variation) against log10(RMS error) in the run cost. The error is
#: the primary measure (the paper's); chattering is penalised at half its weight: a tenfold
#: rise in torque variation must buy at least a √10 ≈ 3.2-fold drop in RMS error.
TV_WEIGHT = 0.5
#: Each log10 term of the run cost is clipped to ±LOG_CLIP (a zero, non-finite or absurd
#: value goes to an end; no physical run is near it).
LOG_CLIP = 30.0


def kept(row: Mapping[str, Any]) -> bool:
    """The run kept its envelope to the end and did not diverge."""
    return row["envelope_violation"] is None and row["diverged"] is None


def _worst(row: Mapping[str, Any], key: str) -> float:
    """Largest over joints of per-joint metric ``key`` (``inf`` if one is missing)."""
    vals = [math.inf if v is None else float(v) for v in row[key]]
    return max(vals) if vals else math.inf


def _log10(x: float) -> float:
    if not x > 0.0:  # zero or NaN
        return -LOG_CLIP if x == 0.0 else LOG_CLIP
    return min(LOG_CLIP, max(-LOG_CLIP, math.log10(x))) if math.isfinite(x) else LOG_CLIP


def run_cost(row: Mapping[str, Any]) -> float:
    """Cost of one run (a summary of :func:`~cdm_arm.batch.simulate_batch`)::

        c = log10(E / 1 rad) + TV_WEIGHT · log10(V / 1 N·m/s)

    E: the worst joint's RMS tracking error over the run [rad] (``rms_error``); V: the worst
    joint's torque variation Σ|Δτ_m| / T [N·m/s] (``torque_variation``, the chattering
    measure of :meth:`SimulationResult.metrics`). Each term clipped to ±:data:`LOG_CLIP`.
    """
    return (_log10(_worst(row, "rms_error"))
            + TV_WEIGHT * _log10(_worst(row, "torque_variation")))


def objective(rows: Sequence[Mapping[str, Any]]) -> float:
    """The score of one trial's runs (lower is better)::

        J = PENALTY · (runs not kept) + mean of run_cost over the kept runs

    (the worst mean, LOG_CLIP (1 + TV_WEIGHT), if no run is kept). A run that leaves the
    envelope or diverges always costs more than any difference in error: the kept count is
    compared first (:data:`PENALTY`), then the geometric means of E and V.
    """
    if not rows:
        raise ScenarioError("a trial needs at least one run", key="runs", value=0)
    costs = [run_cost(r) for r in rows if kept(r)]
    mean = float(np.mean(costs)) if costs else LOG_CLIP * (1.0 + TV_WEIGHT)
    return PENALTY * (len(rows) - len(costs)) + mean


def trial_metrics(rows: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """What the tables show of a set of runs: runs, kept (count and fraction), the mean over
    the kept runs of the worst joint's RMS error [rad] and torque variation [N·m/s], and the
    objective."""
    ok = [r for r in rows if kept(r)]

    def mean(key: str) -> float | None:
        return float(np.mean([_worst(r, key) for r in ok])) if ok else None

    return {"runs": len(rows), "kept": len(ok), "kept_fraction": len(ok) / len(rows),
            "diverged": sum(r["diverged"] is not None for r in rows),
            "rms_error_worst_joint_mean": mean("rms_error"),
            "torque_variation_worst_joint_mean": mean("torque_variation"),
            "objective": objective(rows)}


# ---------------------------------------------------------------------- the plan
#: Trials per controller when ``--trials`` is not given: a trial of 8 training runs of the
#: paper case takes 5-12 s of one core (noise makes the integrator take more sub-steps), so
#: four controllers at 20 trials stay within the 20 minutes of issue 20 on two cores.
DEFAULT_TRIALS = 16
#: Trials of TPE's random start-up (Optuna's default is 10, for any dimension; the spaces here
#: have 4 to 6): the first trial is the scenario's own gains (enqueued), then 5 random ones,
#: then TPE.
N_STARTUP_TRIALS = 6


class StudyError(OutputError):
    """A study file cannot be used: not an Optuna SQLite file, held by another command, or
    made with other settings (named, with what differs)."""


@dataclass(frozen=True)
class Plan:
    """Everything an optimisation needs, checked before any work (:func:`plan_optimization`).

    Attributes:
        scenario: The scenario whose gains are tuned.
        train, test: The training and test sets (sweeps on ``scenario``, other seeds).
        controllers: Controllers tuned, in order.
        trials: Budget: completed trials per controller, the same for all.
        spaces: Search space per controller.
        study_path: The SQLite file of the studies (one study per controller).
    """

    scenario: Scenario
    train: Sweep
    test: Sweep
    controllers: tuple[str, ...]
    trials: int
    spaces: dict[str, SearchSpace]
    study_path: Path

    def settings(self) -> dict[str, Any]:
        """What every study records and a resume must match: the scenario (a digest of its
        tables), the training set, the objective, the width of the ranges and the sampler.
        The same for every controller (the budget is recorded beside it)."""
        digest = hashlib.sha256(json.dumps(self.scenario.data, sort_keys=True,
                                           default=str).encode()).hexdigest()[:16]
        return {
            "scenario": self.scenario.name, "scenario_digest": digest,
            "train": {"sample": self.train.sample, "runs": self.train.runs,
                      "seed": self.train.seed},
            "objective": {"penalty": PENALTY, "tv_weight": TV_WEIGHT, "log_clip": LOG_CLIP,
                          "formula": "PENALTY * not_kept + mean_kept(log10 E + TV_WEIGHT * "
                                     "log10 V)"},
            "span": SPAN, "digits": DIGITS,
            "sampler": {"name": "TPESampler", "multivariate": True,
                        "n_startup_trials": N_STARTUP_TRIALS, "seed": self.train.seed},
        }


def _int_arg(value: Any, key: str, low: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < low:
        raise ScenarioError(f"expected an integer >= {low}, got {value!r}", key=key,
                            value=value)
    return value


def _on(sweep: Sweep, scenario: Scenario, what: str) -> Sweep:
    """``sweep``'s variations applied to ``scenario`` (checked as ``load_sweep`` checks)."""
    if sweep.gains:
        raise ScenarioError(f"the {what} set samples gains ([gains.{next(iter(sweep.gains))}]);"
                            " optimize searches the gains itself: remove the table",
                            source=sweep.source, key="gains", value=sorted(sweep.gains))
    out = dataclasses.replace(sweep, scenario=scenario,
                              controllers=tuple(sweep.controllers))
    out.check_draws()
    return out


def plan_optimization(scenario: str | Path | Scenario, sweep: str | Path | Sweep,
                      trials: int = DEFAULT_TRIALS, controllers: Sequence[str] | None = None,
                      test: str | Path | Sweep | None = None, test_seed: int | None = None,
                      study: str | Path | None = None, out: str | Path | None = None
                      ) -> Plan:
    """Check every input and build the :class:`Plan` (nothing is run).

    Args:
        scenario: The scenario (file) whose gains are tuned.
        sweep: The training set: a sweep file as ``cdm-arm sweep`` reads it; its
            ``[sample]``, ``runs`` and ``seed`` are applied to ``scenario`` (its own
            scenario and controllers are not used; a ``[gains]`` table is refused).
        trials: Completed trials per controller (>= 1).
        controllers: Controllers to tune (default: the scenario's).
        test: The test set, another sweep file (default: the training set drawn with
            ``test_seed``). Its seed must differ from the training seed.
        test_seed: Seed of the test set (default: the training seed + 1).
        study: The SQLite file of the studies (default: ``out / "study.db"``).
        out: The output folder (for the default study path).
    """
    from .batch import Sweep, load_sweep

    trials = _int_arg(trials, "trials", 1)
    if not isinstance(scenario, Scenario):
        scenario = load_scenario(scenario)
        scenario.validate()
    train = _on(sweep if isinstance(sweep, Sweep) else load_sweep(sweep), scenario,
                "training")
    if test is not None and test_seed is not None:
        raise ScenarioError("give the test set as a file or as a seed, not both",
                            key="test_seed", value=test_seed)
    if test is not None:
        test_set = _on(test if isinstance(test, Sweep) else load_sweep(test), scenario,
                       "test")
    else:
        seed = train.seed + 1 if test_seed is None else _int_arg(test_seed, "test_seed", 0)
        test_set = dataclasses.replace(train, seed=seed, name=f"{train.name}_test")
        test_set.check_draws()
    if test_set.seed == train.seed and test_set.sample == train.sample:
        raise ScenarioError(f"the test set is the training set (same ranges, same seed "
                            f"{train.seed}): hold it out with another seed",
                            key="test_seed", value=test_set.seed)
    names = list(controllers) if controllers else scenario.controller_names()
    if not names:
        raise ScenarioError(f"no controller to tune; choose from {sorted(TUNABLE)}",
                            key="controllers", value=names)
    for c in names:
        if c not in TUNABLE:
            raise ScenarioError(f"unknown controller {c!r}; optimize tunes "
                                f"{sorted(TUNABLE)}", key="controllers", value=c)
    dup = sorted({c for c in names if names.count(c) > 1})
    if dup:
        raise ScenarioError(f"controller {dup[0]!r} listed twice", key="controllers",
                            value=dup[0])
    spaces = {c: search_space(scenario, c) for c in names}
    if study is None:
        if out is None:
            raise ScenarioError("give the study file or the output folder", key="study")
        study_path = Path(out) / "study.db"
    else:
        study_path = Path(study)
    if not str(study_path).strip() or any(ch in str(study_path) for ch in "?#%\0"):
        raise StudyError(f"{study_path}: a study file name may not be empty or hold ?, #, % "
                         "or NUL (it becomes an SQLite URL)")
    if study_path.exists() and not study_path.is_file():
        raise StudyError(f"{study_path}: is not a regular file (a study is an SQLite file)")
    return Plan(scenario, train, test_set, tuple(names), trials, spaces, study_path)


# ---------------------------------------------------------------------- the studies
def _quiet_optuna() -> Any:
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    warnings.filterwarnings("ignore", category=optuna.exceptions.ExperimentalWarning)
    return optuna


class _StudyFile:
    """The SQLite file of the studies, held (``flock``) while a command uses it."""

    def __init__(self, path: Path) -> None:
        optuna = _quiet_optuna()
        self.path = path
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            self._fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW, 0o644)
        except OSError as exc:
            raise StudyError(f"{path}: cannot open the study file ({exc.strerror})") from None
        try:
            fcntl.flock(self._fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(self._fd)
            raise StudyError(f"{path}: another cdm-arm optimize is using this study; wait "
                             "for it or give another --study") from None
        try:
            self.storage = optuna.storages.RDBStorage(f"sqlite:///{path.resolve()}")
            self.names = set(optuna.study.get_all_study_names(self.storage))
        except Exception as exc:  # sqlalchemy's errors: not an SQLite / Optuna file
            self.close()
            first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            raise StudyError(f"{path}: not an Optuna study file ({first})") from None

    def close(self) -> None:
        storage = getattr(self, "storage", None)
        if storage is not None:
            storage.remove_session()
            storage.engine.dispose()
            self.storage = None
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None


def _study_name(controller: str) -> str:
    return controller


def check_study(plan: Plan, file: _StudyFile) -> dict[str, int]:
    """Before any work: each controller's study in the file, if there, was made with the same
    settings and search space (else :class:`StudyError` naming what differs). Returns the
    completed trials per controller."""
    import optuna

    settings = json.loads(json.dumps(plan.settings()))
    done = {}
    for c in plan.controllers:
        name = _study_name(c)
        if name not in file.names:
            done[c] = 0
            continue
        study = optuna.load_study(study_name=name, storage=file.storage)
        attrs = study.user_attrs
        for key, want in (("settings", settings),
                          ("space", json.loads(json.dumps(plan.spaces[c].describe())))):
            have = attrs.get(key)
            if have != want:
                diff = (sorted(k for k in set(want) | set(have or {})
                               if (have or {}).get(k) != want.get(k)) if isinstance(have, dict)
                        else [key])
                raise StudyError(f"{plan.study_path}: the study of {c} was made with other "
                                 f"settings ({key}: {', '.join(diff)} differ); give another "
                                 "--study (or --out) to start afresh")
        done[c] = sum(t.state == optuna.trial.TrialState.COMPLETE for t in study.trials)
    return done


def _open_study(plan: Plan, file: _StudyFile, controller: str) -> Any:
    """The controller's study, created (settings and space recorded, the scenario's own gains
    enqueued as the first trial) or loaded; trials a killed command left running are marked
    failed. The sampler is TPE, seeded from the training seed and the trials so far (a resumed
    study does not replay the random start of the interrupted one)."""
    import optuna

    name = _study_name(controller)
    space = plan.spaces[controller]
    so_far = 0
    if name in file.names:
        so_far = len(optuna.load_study(study_name=name, storage=file.storage).trials)
    seed = (plan.train.seed * 1_000_003 + so_far) % 2**32
    sampler = optuna.samplers.TPESampler(seed=seed, multivariate=True,
                                         n_startup_trials=N_STARTUP_TRIALS)
    study = optuna.create_study(storage=file.storage, study_name=name, sampler=sampler,
                                direction="minimize", load_if_exists=True)
    if name not in file.names:
        study.set_user_attr("settings", plan.settings())
        study.set_user_attr("space", space.describe())
        study.set_user_attr("controller", controller)
        file.names.add(name)
    study.set_user_attr("trials", plan.trials)
    for t in study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.RUNNING,)):
        study.tell(t.number, state=optuna.trial.TrialState.FAIL)
    centre_done = any(t.user_attrs.get("center") for t in study.get_trials(
        deepcopy=False, states=(optuna.trial.TrialState.COMPLETE,
                                optuna.trial.TrialState.WAITING)))
    if not centre_done:
        study.enqueue_trial(space.center_params(), user_attrs={"center": True})
    return study


def study_trials(study: Any, budget: int) -> list[Any]:
    """The first ``budget`` completed trials of a study, by trial number (the budget every
    controller gets, whatever a previous command ran beyond it)."""
    import optuna

    done = [t for t in study.get_trials(deepcopy=False,
                                        states=(optuna.trial.TrialState.COMPLETE,))]
    return sorted(done, key=lambda t: t.number)[:budget]


def _with_gains(variations: Sequence[Variation], gains: Mapping[str, Any]) -> list[Variation]:
    return [dataclasses.replace(v, gains={**v.gains, **gains}) for v in variations]


class Studies:
    """The studies of a plan in their SQLite file, opened and checked (:func:`check_study`)
    before any work; held (``flock``) until :meth:`close`.

    Attributes:
        plan: The plan. file: The study file. before: Completed trials per controller found.
    """

    def __init__(self, plan: Plan) -> None:
        self.plan = plan
        self.file = _StudyFile(plan.study_path)
        try:
            self.before = check_study(plan, self.file)
        except BaseException:
            self.file.close()
            raise
        self._open: dict[str, Any] = {}

    def study(self, controller: str) -> Any:
        """The controller's Optuna study (created or loaded on first use)."""
        if controller not in self._open:
            self._open[controller] = _open_study(self.plan, self.file, controller)
        return self._open[controller]

    def close(self) -> None:
        self.file.close()

    def __enter__(self) -> Studies:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _start_workers(executor: Any) -> None:
    """Start a process pool's workers from this thread. The workers of
    :func:`~cdm_arm.batch.worker_pool` die with the thread that forked them
    (``PR_SET_PDEATHSIG`` follows the creating thread, not the process): forked from a
    short-lived batch thread they would be killed when it ends."""
    from concurrent.futures import ProcessPoolExecutor

    if isinstance(executor, ProcessPoolExecutor):
        n = getattr(executor, "_max_workers", 1)
        for fut in [executor.submit(os.getpid) for _ in range(n)]:
            fut.result()


def run_batches(scenario: Scenario, jobs: Mapping[Any, tuple[str, Sequence[Variation]]],
                executor: Any, done: Callable[[Any, list[dict[str, Any]]], None]) -> None:
    """Run several batches at once: ``jobs`` maps a key to (controller, variations); each
    batch is one :func:`~cdm_arm.batch.simulate_batch` on ``executor``, all submitted
    together (one thread each waits on its chunks), so the pool's workers stay busy across
    batches; ``done(key, rows)`` is called in this thread as each batch finishes.
    ``executor=None``: one after the other, in this process. Interrupted, the waiting
    threads are left to end when the caller stops the pool (``stop_pool``)."""
    from concurrent.futures import FIRST_COMPLETED, ThreadPoolExecutor, wait

    from .batch import simulate_batch

    if executor is None or len(jobs) == 1:
        for key, (controller, variations) in jobs.items():
            done(key, simulate_batch(scenario, controller, variations, executor=executor,
                                     progress=False))
        return
    _start_workers(executor)
    threads = ThreadPoolExecutor(max_workers=len(jobs), thread_name_prefix="cdm-arm-batch")
    try:
        pending = {threads.submit(simulate_batch, scenario, controller, variations,
                                  executor=executor, progress=False): key
                   for key, (controller, variations) in jobs.items()}
        while pending:
            finished, _ = wait(pending, return_when=FIRST_COMPLETED)
            for fut in finished:
                done(pending.pop(fut), fut.result())
    finally:
        threads.shutdown(wait=False, cancel_futures=True)


def run_trials(plan: Plan, studies: Studies, executor: Any = None, progress: bool = True,
               on_trial: Callable[[str, int], None] | None = None) -> dict[str, Any]:
    """Run every controller's study to ``plan.trials`` completed trials, round-robin (one
    trial of each controller in turn, so an interrupted command leaves the controllers within
    one trial of each other). A trial runs the training variations at its gains through
    :func:`~cdm_arm.batch.simulate_batch` on ``executor`` (a process pool: all cores).

    Resumable: finished trials are in the SQLite file as soon as they finish; a rerun with
    the same study runs only the missing ones. Interrupted (Ctrl-C, SIGTERM), the running
    trial is marked failed and the KeyboardInterrupt re-raised.

    Returns ``{"ran": trials run now, "kept_from_before": completed trials found,
    "wall_time_s": ...}``.
    """
    import optuna

    train = {c: plan.train.variations(c) for c in plan.controllers}
    done = dict(studies.before)
    total = plan.trials * len(plan.controllers)
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=total, initial=sum(min(d, plan.trials) for d in done.values()),
                   desc="optimize", unit="trial")
    t0 = time.perf_counter()

    def finished(asked: dict[str, Any], gains: dict[str, Any], c: str,
                 rows: list[dict[str, Any]]) -> None:
        trial = asked.pop(c)
        m = trial_metrics(rows)
        trial.set_user_attr("gains", _plain(gains[c]))
        trial.set_user_attr("metrics", m)
        studies.study(c).tell(trial, m["objective"])
        done[c] += 1
        if bar is not None:
            bar.update(1)
            bar.set_postfix_str(f"{c} J={m['objective']:.4g}")
        if on_trial is not None:
            on_trial(c, trial.number)

    try:
        while any(done[c] < plan.trials for c in plan.controllers):
            todo = [c for c in plan.controllers if done[c] < plan.trials]
            asked = {c: studies.study(c).ask(plan.spaces[c].distributions()) for c in todo}
            gains = {c: plan.spaces[c].gains(t.params) for c, t in asked.items()}
            try:
                run_batches(plan.scenario, {c: (c, _with_gains(train[c], gains[c]))
                                            for c in todo}, executor,
                            functools.partial(finished, asked, gains))
            except BaseException:
                for c, trial in asked.items():  # the trials still running: failed
                    try:
                        studies.study(c).tell(trial, state=optuna.trial.TrialState.FAIL)
                    except Exception:  # pragma: no cover - the storage itself failed
                        pass
                raise
    finally:
        if bar is not None:
            bar.close()
    ran = sum(done.values()) - sum(studies.before.values())
    return {"ran": ran, "kept_from_before": dict(studies.before),
            "wall_time_s": time.perf_counter() - t0}


# ---------------------------------------------------------------------- evaluation
def evaluate_plan(plan: Plan, studies: Studies, executor: Any = None) -> dict[str, Any]:
    """Per controller: the tuned gains (the best of the first ``plan.trials`` completed
    trials) and the scenario's own, each scored on the training set (from the study), the
    held-out test set and the scenario itself (one unvaried run, what ``cdm-arm run`` gives).
    """
    from .batch import Variation, simulate_batch

    entries: dict[str, Any] = {}
    jobs: dict[tuple[str, str, str], tuple[str, list[Variation]]] = {}
    for c in plan.controllers:
        space = plan.spaces[c]
        trials = study_trials(studies.study(c), plan.trials)
        if len(trials) < plan.trials:
            raise ScenarioError(f"the study of {c} has {len(trials)} completed trials, fewer "
                                f"than the budget {plan.trials}", key="trials",
                                value=len(trials))
        best = min(trials, key=lambda t: (t.value, t.number))
        printed = space.gains(space.center_params())
        tuned = space.gains(best.params)
        centre = next((t for t in trials if t.user_attrs.get("center")), None)
        train_printed = (centre.user_attrs["metrics"] if centre is not None else
                         trial_metrics(simulate_batch(plan.scenario, c, _with_gains(
                             plan.train.variations(c), printed), executor=executor,
                             progress=False)))
        entry: dict[str, Any] = {
            "trials": len(trials), "best_trial": best.number, "space": space.describe(),
            "gains_source": space.source,
            "gains": {"printed": _plain(printed), "tuned": _plain(tuned)},
            "train": {"printed": train_printed, "tuned": best.user_attrs["metrics"]},
            "test": {}, "nominal": {},
        }
        entries[c] = entry
        for label, gains in (("printed", printed), ("tuned", tuned)):
            jobs[(c, "test", label)] = (c, _with_gains(plan.test.variations(c), gains))
            jobs[(c, "nominal", label)] = (c, [Variation(gains=dict(gains))])

    def finished(key: tuple[str, str, str], rows: list[dict[str, Any]]) -> None:
        c, which, label = key
        m = trial_metrics(rows)
        if which == "nominal":
            rows[0].pop("variation", None)
            m["run"] = rows[0]
        entries[c][which][label] = m

    run_batches(plan.scenario, jobs, executor, finished)
    return {c: entries[c] for c in plan.controllers}
