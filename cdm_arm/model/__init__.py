"""The arm model: URDF reading and checks, the rigid arm (M, C, g from Pinocchio) and its cable
transmissions.

=================  ==========================================================================
``arm``            :class:`Arm` and :func:`load_arm` (URDF or example-robot-data + transmission)
``urdf_model``     the Pinocchio model built from URDF text (end effector, mesh-free copy)
``urdf_check``     URDF text checks before Pinocchio sees it (joints, limits, inertias, meshes)
``model_check``    checks of the built model (mass matrix, bodies that move)
``transmission``   per-joint cable and motor parameters, read from a transmission file
=================  ==========================================================================

Imports only :mod:`cdm_arm.errors` and :mod:`cdm_arm.notices` (the layers are listed in
:mod:`cdm_arm`).
"""
