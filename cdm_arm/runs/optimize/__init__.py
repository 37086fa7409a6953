"""Equal tuning effort (issue 20, item 2): every controller's gains tuned with the same
optimiser, the same trial budget and the same objective on a training set of variations, then
evaluated on a held-out test set drawn with another seed. What ``cdm-arm optimize`` runs
(docs/optimize.md).

This is how a careful benchmark compares controllers (safe-control-gym gives every controller
the same hyperparameter-optimisation budget before comparing): a law is not judged at gains
that happen to suit it. One module per piece, each built by one function and inspectable
alone:

* :mod:`.space`: :func:`search_space`, which gains and their ranges, the same rule for every
  controller (:class:`SearchSpace`): the gains :data:`cdm_arm.tuning.TUNABLE` names, each over
  one decade (:data:`SPAN`) centred in log on the scenario's value (printed or automatic); M̄
  per joint, clipped to the joint's stable window from :mod:`cdm_arm.tuning`.
* :mod:`.objective`: :func:`run_cost`, :func:`objective`, the score of a trial's runs,
  envelope kept first (:data:`PENALTY` per run that leaves it), then RMS error with a
  torque-variation penalty (:data:`TV_WEIGHT`).
* :mod:`.plan`: :func:`plan_optimization` checks every input before any work (:class:`Plan`).
* :mod:`.study`: :class:`Studies` and :func:`run_trials`, the Optuna studies (one per
  controller, one SQLite file, TPE seeded), resumable after an interruption.
* :mod:`.evaluate`: :func:`evaluate_plan` scores the scenario's and the tuned gains on the
  training set, the test set and the scenario itself.
* :mod:`.report`: the tuned scenario file, the tables, and :func:`optimize_command` (the CLI's).

Only :mod:`.report`'s command and :mod:`.study` import Optuna (the ``optimize`` extra), and the
batch engine is imported when a plan is made: ``cdm-arm --help`` stays light.
"""

from __future__ import annotations

from .evaluate import evaluate_plan
from .objective import LOG_CLIP, PENALTY, TV_WEIGHT, kept, objective, run_cost, trial_metrics
from .plan import DEFAULT_TRIALS, N_STARTUP_TRIALS, Plan, StudyError, plan_optimization
from .report import OUTPUT_FILES, optimize_command, optimize_table, tuned_scenario_toml
from .space import DIGITS, SPAN, GainParameter, SearchSpace, search_space
from .study import Studies, check_study, run_batches, run_trials, study_trials

__all__ = ["DEFAULT_TRIALS", "DIGITS", "LOG_CLIP", "N_STARTUP_TRIALS", "OUTPUT_FILES", "PENALTY",
           "SPAN", "TV_WEIGHT", "GainParameter", "Plan", "SearchSpace", "Studies", "StudyError",
           "check_study", "evaluate_plan", "kept", "objective", "optimize_command",
           "optimize_table", "plan_optimization", "run_batches", "run_cost", "run_trials",
           "search_space", "study_trials", "trial_metrics", "tuned_scenario_toml"]
