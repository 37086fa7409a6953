"""The plant: the coupled link + cable + motor dynamics and their integrators.

=======================  ====================================================================
``flexible``             :class:`FlexiblePlant`: the dynamics (SPEC section 2), fixed and
                         error-controlled steps
``tableaus``             the Rosenbrock / W-method tableaus (:data:`TABLEAUS`)
``multistep``            abm6, Adams PECE of order 6 for arms not stiff at the period
                         (:data:`MULTISTEP`): one link evaluation per period
``step_control``         the step-size control, the memory between periods, step reports
``stage_system``         the stage systems (I/(hγ) − J) k = r solved with the motor rows
                         eliminated in closed form (one n × n LU per step)
``compiled_step``        the same step on the compiled kernels (``backend="compiled"``)
``kernels/``             numba kernels shared with the fused engine: workspace layout, C calls
                         by address, LU, the structured stage solve (``schur``), Rosenbrock
                         stages, one control period
``native/``              Pinocchio's ABA and its derivatives behind a C ABI (built once)
``reference_solution``   the slow, tight reference solution (SciPy ``solve_ivp``) the
                         integrators are tested against
=======================  ====================================================================

Imports the model layer (:mod:`cdm_arm.model`) and below, never a controller or the engine.
"""
