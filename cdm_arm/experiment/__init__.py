"""Scenario files: a TOML file -> a validated :class:`~.scenario.Scenario` (arm, trajectory,
envelope, disturbance, controllers, faults, integrator), run by :func:`~.scenario.run_scenario`.

=================  ==========================================================================
``scenario``       :class:`Scenario`, :func:`load_scenario`, :func:`run_scenario`
``schema``         the tables, their keys and types, the checks that name a bad key
``build``          what a scenario builds from its tables (arm, reference, envelope, ...)
``gains``          its controllers' automatic gains: tuning, checks, warnings
``gain_gaps``      gains for every joint where the tuner finds gaps (issue 23)
``memory``         what a run's recording may take of the memory
=================  ==========================================================================

The generated page of the schema (docs/scenario.md) is written by :mod:`cdm_arm.scenario_doc`,
one layer up, since it also documents the sweep files of :mod:`cdm_arm.runs.sweep`.
"""
