"""The fused, compiled closed loop: the same equations as :func:`cdm_arm.simulate`,
fast and batched over a leading axis (the engine of :mod:`cdm_arm.runs.batch`).

What is fused and what is not:

* The rigid-body dynamics stay in Pinocchio: one ``computeABADerivatives`` per Rosenbrock
  step (∂q̈/∂q, ∂q̈/∂q̇, M⁻¹, q̈) and one ``aba`` per further stage evaluation. By default they
  are called from compiled code through :mod:`cdm_arm.plant.native` (a C ABI over
  ``libpinocchio_default``, bit for bit the numbers of the Python bindings), so the whole
  time loop is one numba call; without a C++ compiler the engine calls Pinocchio from Python
  between the kernels.
* The controller is whatever compiled law it provides (:mod:`cdm_arm.control.law`), called
  through a C function pointer: the engine names no controller.
* Everything else of a control sample is a numba kernel on preallocated buffers with a leading
  batch axis: the cable / motor / friction terms, the Jacobian, its LU and the Rosenbrock
  stage solves (the tableaus of :mod:`cdm_arm.plant.flexible`), the envelope check, faults (noise,
  delay, dropped samples, torque limit), recording and the running metrics.

One job per module:

=================  ==========================================================================
``sample``         one control sample (measurement, law, torque, metrics)
``loop``           the kernels' entry points and the compiled time loop
``sampling``       reference, envelope and disturbance sampled before the loop
``core``           :class:`Engine`: builds the workspace, runs the loop
``results``        violation, divergence, results and metrics of the elements
``run``            :func:`simulate_fast` and the one-time compilation
``cable_loop``     routed cable arms: the compiled loop of ``simulate_cables``
``cables``         :func:`simulate_cables_fast`: that loop's arrays, run and result
=================  ==========================================================================

The workspace layout, the C calls by address, the LU and the plant's Rosenbrock stages and
control period are the kernels of :mod:`cdm_arm.plant.kernels`, shared with the plant's own
compiled step (:mod:`cdm_arm.plant.compiled_step`).

Results agree with :func:`~cdm_arm.simulate` to round-off (the LU and a few
elementary functions are not LAPACK's / NumPy's bit for bit): ``tests/test_fast.py``.
"""

from __future__ import annotations

from .cables import simulate_cables_fast
from .core import Element, Engine
from .run import ReferenceEngineNotice, simulate_fast, warmup
from .sampling import sample_envelope, sample_reference

__all__ = ["Element", "Engine", "ReferenceEngineNotice", "sample_envelope", "sample_reference",
           "simulate_cables_fast", "simulate_fast", "warmup"]
