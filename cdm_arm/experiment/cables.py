"""A scenario run through a cable routing (issue 26): the scenario's reference, envelope,
disturbance and gains on its arm with a routed transmission, in
:func:`~cdm_arm.simulation.cable_loop.simulate_cables` (:func:`run_cable_scenario`). The
scenario's own transmission is replaced when a routing file is given, so one scenario (the
paper's case) serves the series-elastic arm and its 2n and n+1 rebuilds alike."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from ..errors import ModelError, ScenarioError
from ..model.arm import load_arm
from ..signals.disturbance import Disturbance
from ..simulation.cable_loop import simulate_cables
from ..simulation.result import SimulationResult
from .scenario import ENGINES, Scenario, load_scenario

__all__ = ["run_cable_scenario"]


def run_cable_scenario(scenario: Scenario | str | Path, controller: str,
                       routing_file: str | Path | None = None, duration: float | None = None,
                       disturbance: Disturbance | Any = None,
                       engine: str = "fast") -> SimulationResult:
    """Run ``controller`` of ``scenario`` through a routing.

    Args:
        scenario: A :class:`Scenario` or a scenario file.
        controller: A controller label of the scenario.
        routing_file: A routing file for the scenario's arm (default: the arm's own
            transmission, which must then be a routing file).
        duration: Simulated time [s] (default the scenario's).
        disturbance: τ_d(t) (default the scenario's).
        engine: ``"fast"`` (:func:`~cdm_arm.engine.cables.simulate_cables_fast`, compiled)
            or ``"reference"`` (:func:`~cdm_arm.simulation.cable_loop.simulate_cables`).

    Raises:
        ScenarioError: a bad routing file or engine, or an arm without a routing.
    """
    if engine not in ENGINES:
        raise ScenarioError(f"unknown engine {engine!r}; choose one of {list(ENGINES)}",
                            key="engine", value=engine)
    if isinstance(scenario, str | Path):
        scenario = load_scenario(scenario)
    inputs = scenario.simulation_inputs(controller)
    arm = inputs["arm"]
    if routing_file is not None:
        try:
            arm = load_arm(scenario.arm, transmission=Path(routing_file))
        except ModelError as exc:
            raise ScenarioError(str(exc), source=scenario.source, key="transmission") from exc
    if arm.routing is None:
        raise ScenarioError("the arm's transmission is not a cable routing file and no "
                            "routing file was given", source=scenario.source,
                            key="transmission")
    from ..engine.cables import simulate_cables_fast

    loop = simulate_cables_fast if engine == "fast" else simulate_cables
    return loop(
        arm, inputs["controller"], inputs["reference"], inputs["envelope"],
        scenario.duration if duration is None else duration, inputs["dt"],
        inputs["disturbance"] if disturbance is None else disturbance, inputs["q0"],
        plant=scenario.build_cable_plant(arm),
        meta={"scenario": scenario.name, "reference_settles_at": scenario.settles_at(),
              "convergence_threshold": scenario.convergence_threshold})
