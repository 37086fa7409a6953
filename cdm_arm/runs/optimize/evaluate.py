"""Scoring the result of ``cdm-arm optimize``: per controller, the scenario's gains and the
tuned ones on the training set, the held-out test set and the scenario itself."""

from __future__ import annotations

from typing import Any

from ...errors import ScenarioError
from .objective import trial_metrics
from .plan import Plan
from .space import plain
from .study import Studies, run_batches, study_trials, with_gains

__all__ = ["evaluate_plan"]


def evaluate_plan(plan: Plan, studies: Studies, executor: Any = None) -> dict[str, Any]:
    """Per controller: the tuned gains (the best of the first ``plan.trials`` completed
    trials) and the scenario's own, each scored on the training set (from the study), the
    held-out test set and the scenario itself (one unvaried run, what ``cdm-arm run`` gives).
    """
    from ..batch import simulate_batch
    from ..variation import Variation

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
                         trial_metrics(simulate_batch(plan.scenario, c, with_gains(
                             plan.train.variations(c), printed), executor=executor,
                             progress=False)))
        entry: dict[str, Any] = {
            "trials": len(trials), "best_trial": best.number, "space": space.describe(),
            "gains_source": space.source,
            "gains": {"printed": plain(printed), "tuned": plain(tuned)},
            "train": {"printed": train_printed, "tuned": best.user_attrs["metrics"]},
            "test": {}, "nominal": {},
        }
        entries[c] = entry
        for label, gains in (("printed", printed), ("tuned", tuned)):
            jobs[(c, "test", label)] = (c, with_gains(plan.test.variations(c), gains))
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
