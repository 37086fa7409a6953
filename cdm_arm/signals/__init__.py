"""The signals a run is given: the reference trajectory to follow, the envelope the tracking
error must stay in, and the disturbance torque.

=================  ==========================================================================
``trajectory``     the reference trajectory (quintic rest-to-rest, SPEC section 3)
``envelope``       error envelopes (bounds, the barrier terms the laws use)
``disturbance``    external joint torques τ_d(t)
=================  ==========================================================================

Imports only :mod:`cdm_arm.errors`: controllers, the closed loop and the engine read them.
"""
