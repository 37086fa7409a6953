"""cdm_arm: simulation and control of cable-driven manipulators."""
from .arm import Arm, DefaultTransmissionWarning, load_arm
from .errors import CdmArmError, EnvelopeViolation, ModelError, ScenarioError, SimulationDiverged
from .plant import FlexiblePlant, PlantState
from .transmission import Transmission

__all__ = [
    "Arm", "CdmArmError", "DefaultTransmissionWarning", "EnvelopeViolation", "FlexiblePlant",
    "ModelError", "PlantState", "ScenarioError", "SimulationDiverged", "Transmission", "load_arm",
]
