"""cdm_arm: simulation and control of cable-driven manipulators.

The public API, all importable from ``cdm_arm`` itself (``__all__``):

* the arm: :func:`load_arm`, :class:`Arm`, :class:`Transmission` (and the notices
  :class:`ArmNotice`, :class:`DefaultTransmissionWarning`, :class:`MissingMeshWarning`);
* the plant: :class:`FlexiblePlant`, :class:`PlantState`;
* routed cables (issue 26, docs/cables.md): :class:`CableRouting`, :class:`CablePlant`,
  :class:`TensionDistribution`, :func:`simulate_cables` (its result's ``cables``, a
  :class:`CableRecord`), :func:`simulate_cables_fast` (the same loop compiled, imported on
  first use);
* the closed loop: :func:`simulate` (Python), :func:`simulate_fast` (the fused engine, imported
  on first use), :class:`SimulationResult`, :class:`Faults`;
* scenario files: :func:`load_scenario`, :func:`run_scenario`, :class:`Scenario`;
* batches: :func:`simulate_batch`, :class:`Variation` (imported on first use);
* errors: :class:`CdmArmError` (the base of every error of ours), :class:`ModelError`,
  :class:`ScenarioError`, :class:`EnvelopeViolation`, :class:`SimulationDiverged`.

Controllers are :mod:`cdm_arm.control` (``make_controller``, ``CONTROLLERS``, one module per
law, the gain tuner :mod:`cdm_arm.control.tuning`); the command line is ``cdm-arm``
(:mod:`cdm_arm.cli`). ``viewer.show.show(result_or_folder)`` serves a result in the web viewer
(the ``viewer`` package and extra; the library never imports it).

The layers, one package each; a module imports only from its own layer and the layers below
(``tests/test_layout.py`` walks every import, module-level and inside functions)::

    10  cli.py, cli_support.py,  the application: `cdm-arm` (its commands' shared parts in
        scenario_doc.py         cli_support.py); the generated docs/scenario.md
     9  runs/                   batches and sweeps on the engine, reports, plot palette
     8  experiment/             scenario files: schema, loading, run_scenario
     7  engine/                 the fused, compiled closed loop (simulate_fast, Engine)
     6  simulation/             the closed loop in Python, its result and faults
     5  control/tuning/         the automatic gain tuner (linearised loops, stable windows)
     4  control/                the controller interface, TDE, one module per law
     3  signals/                reference trajectory, error envelope, disturbance
     2  plant/                  coupled dynamics, integrators, compiled kernels, native
                                calls, the slow reference solution
     1  model/                  URDF reading and checks, the arm, transmissions
     0  errors.py, notices.py,  our exceptions; messages to the user; files written
        atomic.py, outdir.py,   atomically, JSON with unbounded numbers; output folders
        names.py                with manifests; name rules, slugs, escaping

The ``viewer/`` package (the web viewer and the tune page) sits above all of them: it imports
``cdm_arm``, and only the application layer (``cdm-arm view``, ``cdm-arm tune``) imports it.
"""

from __future__ import annotations

from typing import Any

#: The package version (pyproject.toml reads it from here).
__version__ = "0.1.0"

from .control.distribution import TensionDistribution
from .errors import CdmArmError, EnvelopeViolation, ModelError, ScenarioError, SimulationDiverged
from .experiment.scenario import Scenario, load_scenario, run_scenario
from .model.arm import Arm, ArmNotice, DefaultTransmissionWarning, MissingMeshWarning, load_arm
from .model.routing import CableRouting
from .model.transmission import Transmission
from .plant.cables import CablePlant
from .plant.flexible import FlexiblePlant, PlantState
from .simulation.cable_loop import simulate_cables
from .simulation.cable_record import CableRecord
from .simulation.closed_loop import Faults, simulate
from .simulation.result import SimulationResult

__all__ = [
    "Arm", "ArmNotice", "CablePlant", "CableRecord", "CableRouting", "CdmArmError",
    "DefaultTransmissionWarning", "EnvelopeViolation",
    "Faults", "FlexiblePlant", "MissingMeshWarning", "ModelError", "PlantState", "Scenario",
    "ScenarioError",
    "SimulationDiverged", "SimulationResult", "TensionDistribution", "Transmission",
    "Variation", "__version__", "load_arm", "load_scenario", "run_scenario", "simulate",
    "simulate_batch", "simulate_cables", "simulate_cables_fast", "simulate_fast",
]


def __getattr__(name: str) -> Any:
    # The numba engine is imported on first use only (importing numba takes a while).
    if name == "simulate_batch":
        from .runs.batch import simulate_batch

        return simulate_batch
    if name == "Variation":
        from .runs.variation import Variation

        return Variation
    if name == "simulate_fast":
        from .engine import simulate_fast

        return simulate_fast
    if name == "simulate_cables_fast":
        from .engine.cables import simulate_cables_fast

        return simulate_cables_fast
    raise AttributeError(f"module 'cdm_arm' has no attribute {name!r}")
