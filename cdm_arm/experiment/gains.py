"""The automatic gains of a scenario's controllers: the warnings a run may raise about them
(:class:`UnstableGainsWarning`, :class:`TuningNotice`) and :class:`ScenarioGains`, the
methods of :class:`~.scenario.Scenario` that tune (or check) a controller's gains on the linear
model of the run (``tuning``, ``gain_report``, ``run_model``, ``check_gains``, ...).
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

from ..control.tuning import (
    TUNABLE,
    RunModel,
    Tuning,
    disturbance_problems,
    evaluate,
    is_auto,
)
from ..errors import ScenarioError
from ..signals.disturbance import CosineDisturbance
from .gain_gaps import GapReport, tune_without_gaps
from .schema import _largest

if TYPE_CHECKING:
    from ..model.arm import Arm

__all__ = ["ScenarioGains", "UnstableGainsWarning", "TuningNotice"]


class UnstableGainsWarning(UserWarning):
    """A controller's automatic gains are not stable on the linear model of the run (a joint
    with no stable window of M̄, or an unstable coupled loop) and no remedy of the tuner
    helped: the line names the joint, the numbers and what would fix it."""


class TuningNotice(UserWarning):
    """The tuner needed a remedy (another estimator form, lower gains, a lower bandwidth) to
    find stable automatic gains; the line says which."""


class ScenarioGains:
    """The gain methods of :class:`~.scenario.Scenario` (a mixin: it reads the scenario's
    controllers, timing and arm)."""

    def _check_timing_gains(self, gains: Mapping[str, Any], prefix: str) -> None:
        """The TDE delay within the run, the TDE filter below the Nyquist frequency, before
        the controller allocates anything."""
        delay = gains.get("tde_delay_steps")
        K = self.steps()
        if isinstance(delay, int) and not isinstance(delay, bool) and delay >= K:
            raise ScenarioError(
                f"TDE delay of {delay} control periods is not shorter than the run "
                f"({K} periods of {self.control_period:g} s)", source=self.source,
                key=f"{prefix}.tde_delay_steps", value=delay)
        startup = _largest(gains.get("tde_startup"))
        if startup is not None and startup >= self.duration:
            raise ScenarioError(
                f"TDE start-up window {startup:g} s is not shorter than the run "
                f"({self.duration:g} s): the estimator would never run", source=self.source,
                key=f"{prefix}.tde_startup", value=gains.get("tde_startup"))
        fc = _largest(gains.get("tde_filter_hz"))
        nyquist = 0.5 / self.control_period
        if fc is not None and fc >= nyquist:
            raise ScenarioError(
                f"TDE filter cut-off {fc:g} Hz is not below the Nyquist frequency "
                f"{nyquist:g} Hz of the control period {self.control_period:g} s",
                source=self.source, key=f"{prefix}.tde_filter_hz",
                value=gains.get("tde_filter_hz"))

    def tuning(self, name: str) -> Tuning | None:
        """The automatic gains of controller label ``name`` (:mod:`cdm_arm.control.tuning`), or
        ``None`` when the file pins every tunable gain (those of ``tuning.TUNABLE``): a gain
        given as ``"auto"``, or not given, is derived from the arm, the reference, the
        envelope and the control period. Cached: compare, run and check share it."""
        if name not in self._tuning_cache:
            table = self.data.get("controllers", {})
            kind, gains = self.controller_gains(name)
            if kind not in TUNABLE:
                return None  # build_controller reports the unknown name
            pinned = all(k in gains and not is_auto(gains[k]) for k in TUNABLE[kind])
            if pinned:
                self._tuning_cache[name] = None
            else:
                key = f"controllers.{name}" if name in table else "controller"
                try:
                    report = tune_without_gaps(kind, self.run_model(), gains)
                except ScenarioError as exc:
                    raise ScenarioError(exc.reason, source=self.source,
                                        key=f"{key}.{exc.key}", value=exc.value) from None
                self._gap_cache[name] = report
                self._tuning_cache[name] = report.tuning
        return self._tuning_cache[name]

    def gain_report(self, name: str) -> GapReport | None:
        """Whether the automatic gains of controller label ``name`` are stable, the remedy
        the tuner applied and the problems left (:mod:`cdm_arm.gain_gaps`); ``None`` when the
        file pins every tunable gain."""
        self.tuning(name)
        return self._gap_cache.get(name)

    def warn_unstable_gains(self, names: list[str] | None = None) -> None:
        """Warn (:class:`UnstableGainsWarning`, once per controller) for each controller
        whose automatic gains needed a remedy or have none stable: before any run, so that
        ``run``, ``compare`` and ``sweep`` say it first."""
        for name in self.controller_names() if names is None else names:
            report = self.gain_report(name)
            if report is None or name in self._warned:
                continue
            self._warned.add(name)
            where = f"{self.source}: " if self.source is not None else ""
            for line in report.problems:
                warnings.warn(f"{where}{name}: {line}", UnstableGainsWarning, stacklevel=2)
            if report.remedy is not None:
                warnings.warn(f"{where}{name}: the first automatic gains were not stable "
                              f"(coupled loop or an empty window); the tuner used "
                              f"{report.remedy}", TuningNotice, stacklevel=2)

    def run_model(self, arm: Arm | None = None) -> RunModel:
        """The arm and run as :mod:`cdm_arm.control.tuning` sees them (cached); with ``arm``,
        the run on that arm instead (a sweep's varied arm; not cached)."""
        if arm is None and self._run_cache:
            return self._run_cache[0]
        model = self.build_arm() if arm is None else arm
        n = model.n_joints
        run = RunModel.of(model, self.build_reference(n), self.build_envelope(n),
                          self.duration, self.control_period, q0=self.initial_position(n))
        if arm is None:
            self._run_cache.append(run)
        return run

    def check_gains(self, name: str) -> tuple[Tuning, list[str]]:
        """The gains of controller label ``name`` (automatic ones resolved) evaluated on the
        stable-window model, and the warnings of ``cdm-arm check``: a joint whose M̄ is outside
        its window, a disturbance larger than the joint can take inside its envelope."""
        tuning = self.tuning(name)
        if tuning is None:
            kind, gains = self.controller_gains(name)
            tuning = evaluate(kind, self.run_model(), gains)
        run = self.run_model()
        report = self.gain_report(name)
        problems = list(report.problems) if report is not None and report.problems else \
            tuning.problems(self.control_period)
        if report is not None and report.remedy is not None:
            problems.append(f"the first automatic gains were not stable; the tuner used "
                            f"{report.remedy}")
        dist = self.build_disturbance(run.n)
        if isinstance(dist, CosineDisturbance):
            problems += disturbance_problems(tuning, run, dist.amplitude, dist.omega)
        return tuning, problems
