"""cdm_arm: simulation and control of cable-driven manipulators.

Arms from URDF or example-robot-data on Pinocchio (:func:`load_arm`), the cable-driven plant
(:class:`FlexiblePlant`), the paper's AST-MFTSM controller and baselines
(:mod:`cdm_arm.control`), the closed loop (:func:`simulate`), scenario files
(:func:`load_scenario`, :func:`run_scenario`), batches (:func:`simulate_batch`).
"""

from __future__ import annotations

from typing import Any

from .arm import Arm, DefaultTransmissionWarning, load_arm
from .errors import CdmArmError, EnvelopeViolation, ModelError, ScenarioError, SimulationDiverged
from .plant import FlexiblePlant, PlantState
from .scenario import Scenario, load_scenario, run_scenario
from .simulate import Faults, SimulationResult, simulate
from .transmission import Transmission

__all__ = [
    "Arm", "CdmArmError", "DefaultTransmissionWarning", "EnvelopeViolation", "Faults",
    "FlexiblePlant", "ModelError", "PlantState", "Scenario", "ScenarioError",
    "SimulationDiverged", "SimulationResult", "Transmission", "load_arm", "load_scenario",
    "run_scenario", "simulate", "simulate_batch", "simulate_fast",
]


def __getattr__(name: str) -> Any:
    # The numba engine is imported on first use only (importing numba takes a while).
    if name == "simulate_batch":
        from .batch import simulate_batch

        return simulate_batch
    if name == "simulate_fast":
        from .fast import simulate_fast

        return simulate_fast
    raise AttributeError(f"module 'cdm_arm' has no attribute {name!r}")
