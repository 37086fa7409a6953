"""What an optimisation needs, checked before any work: the scenario, the training and test
sets, the controllers, the budget, the search spaces and the study file
(:func:`plan_optimization` builds the :class:`Plan`)."""

from __future__ import annotations

import dataclasses
import hashlib
import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ...control.tuning import TUNABLE
from ...errors import OutputError, ScenarioError
from ...experiment.scenario import Scenario, load_scenario
from .objective import LOG_CLIP, PENALTY, TV_WEIGHT
from .space import DIGITS, SPAN, SearchSpace, search_space

if TYPE_CHECKING:  # the batch engine (numba) is imported when a plan is made, not by the CLI
    from ..sweep import Sweep

__all__ = ["DEFAULT_TRIALS", "N_STARTUP_TRIALS", "StudyError", "Plan", "plan_optimization"]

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
    from ..sweep import Sweep, load_sweep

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


