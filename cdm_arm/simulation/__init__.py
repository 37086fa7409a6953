"""The closed loop in Python (the reference loop): :func:`~.closed_loop.simulate` and its
:class:`~.closed_loop.Faults`; its :class:`~.result.SimulationResult` (arrays and metrics,
saved and loaded). The fused engine (:mod:`cdm_arm.engine`) runs the same loop compiled, with
the same checks and result.
"""
