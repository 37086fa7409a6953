"""Scenario files: the schema, :func:`~.scenario.load_scenario` (a TOML file -> a validated
:class:`~.scenario.Scenario`: arm, trajectory, envelope, disturbance, controllers, faults,
integrator) and :func:`~.scenario.run_scenario`.

The generated page of the schema (docs/scenario.md) is written by :mod:`cdm_arm.scenario_doc`,
one layer up, since it also documents the sweep files of :mod:`cdm_arm.runs.batch`.
"""
