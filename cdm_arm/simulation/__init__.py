"""The closed loop in Python (the reference loop): :func:`~.closed_loop.simulate`, its
:class:`~.closed_loop.SimulationResult` (arrays and metrics, saved and loaded) and
:class:`~.closed_loop.Faults`. The fused engine (:mod:`cdm_arm.engine`) runs the same loop
compiled, with the same checks and result.
"""
