"""Numba kernels of the compiled integrator, shared by the plant's compiled step
(:mod:`cdm_arm.plant.compiled_step`) and the fused engine (:mod:`cdm_arm.engine`).

=================  ==========================================================================
``layout``         names and shapes of the workspace buffers (plant and engine)
``pointers``       calling C functions by address, views from raw addresses
``linalg``         the in-place LU (of the n × n system the stage solve leaves)
``schur``          the stage systems with the motor rows eliminated (plant.stage_system)
``rosenbrock``     the plant's Rosenbrock stages and the divergence check
``period``         one control period of the plant for every active element
``cables``         the routed, slack-capable plant's kink-locating step (dense stage LU)
``adams``          the multistep method's period (plant.multistep), the Rosenbrock's around it
=================  ==========================================================================

They import nothing of cdm_arm (numba and llvmlite only).
"""
