"""Controllers whose law is compiled: written once, run by both engines.

A compiled law is two numba functions over plain float64 arrays::

    law(t, dt, q, dq, ref, env, P, X, tau, diag)
        t, dt   sample time and control period [s]
        q, dq   measured link positions [rad] and velocities [rad/s], (n,)
        ref     (3, n): q_d, q̇_d, q̈_d at t
        env     (4, n): Ω_L, Ω_H, Ω̇_L, Ω̇_H at t (inf: an unconstrained joint)
        P       (p,): the law's parameters (gains), read only
        X       (x,): the law's state (TDE memory, integrals, adaptive gains), updated in place
        tau     (n,) out: the motor torque command [N·m]
        diag    (2, n) out: recorded with the run: row 0 the sliding variable S (or any
                error-like signal), row 1 the adaptive gain (0 if none)

    applied(P, X, tau)
        the torque the plant actually received at this sample (after saturation and dropped
        samples); a TDE-based law records it here (SPEC section 4).

A :class:`CompiledController` names the two functions (class attributes ``law`` and
``applied_law``) and packs its gains into ``P`` (:meth:`~CompiledController.params`) and its initial
state into ``X`` (:meth:`~CompiledController.initial_state`). The reference engine
(:func:`cdm_arm.simulate`) calls the law through :meth:`compute`; the fused engine
(:mod:`cdm_arm.engine`) calls the very same compiled code through C function pointers made by
:func:`law_addresses`, so it knows no controller by name.

Adding a controller is one file: a gains dataclass, a ``@numba.njit`` law (and ``applied``),
the layout of its ``P`` (and ``X``) declared once (:class:`~.layout.Layout`), and the class::

    PARAMS = Layout(kp=N, kd=N)             # P = [Kp (n), Kd (n)]; no state
    KP, KD = PARAMS.slots
    @nb.njit(cache=True)
    def pd_law(t, dt, q, dq, ref, env, P, X, tau, diag):
        kp, kd = joints(P, KP, q.size), joints(P, KD, q.size)
        for j in range(q.size):
            diag[0, j] = e = q[j] - ref[0, j]
            tau[j] = -kp[j] * e - kd[j] * (dq[j] - ref[1, j])
            diag[1, j] = 0.0

    class Pd(CompiledController):
        name, law = "pd", pd_law        # `applied_law` defaults to a law without memory
        def params(self):
            return PARAMS.pack(self.n, kp=self.kp, kd=self.kd)

A law on the time-delay estimate derives from :class:`~.tde_law.TdeController` (TDE written
once), as ``examples/custom_controller.py:PdTde`` does (PD + TDE; ``--controller`` takes it).
"""

from __future__ import annotations

from abc import abstractmethod
from typing import Any, ClassVar

import numba as nb
import numpy as np
from numba import types

from .base import Controller, Observation

__all__ = ["CompiledController", "law_addresses", "no_memory", "LAW_SIGNATURE",
           "APPLIED_SIGNATURE"]

_P = types.CPointer(types.float64)
#: C signature of a compiled law: (t, dt, n, p, x, q, dq, ref, env, P, X, tau, diag).
LAW_SIGNATURE = types.void(types.float64, types.float64, types.int64, types.int64,
                           types.int64, _P, _P, _P, _P, _P, _P, _P, _P)
#: C signature of ``applied``: (n, p, x, P, X, tau).
APPLIED_SIGNATURE = types.void(types.int64, types.int64, types.int64, _P, _P, _P)


@nb.njit(cache=True)
def no_memory(P, X, tau):  # noqa: ARG001 - the interface of ``applied``
    """``applied`` of a law that keeps no record of past torques."""
    return


class CompiledController(Controller):
    """A controller defined by a compiled law (see the module docstring).

    Subclasses set ``law`` (and ``applied`` if the law remembers torques, e.g. for TDE) and
    implement :meth:`params` (and :meth:`initial_state` if the law has state); the
    constructor must set whatever those two read, then call ``self._setup()``.
    """

    law: ClassVar[Any]
    applied_law: ClassVar[Any] = no_memory

    def _setup(self) -> None:
        """Pack the parameters once and reset to rest at 0 with zero torque."""
        self.P = np.ascontiguousarray(self.params(), dtype=float)
        self._diag = np.zeros((2, self.n))
        self._tau = np.zeros(self.n)
        self.reset(np.zeros(self.n), np.zeros(self.n))

    @abstractmethod
    def params(self) -> np.ndarray:
        """The law's parameter vector ``P`` (float64)."""

    def initial_state(self, q0: np.ndarray, tau0: np.ndarray) -> np.ndarray:  # noqa: ARG002
        """The law's state ``X`` at rest at ``q0`` with the held command ``tau0`` [N·m]
        (default: a law without state)."""
        return np.zeros(0)

    def reset(self, q0: np.ndarray, tau0: np.ndarray) -> None:
        self.X = np.ascontiguousarray(self.initial_state(np.asarray(q0, dtype=float),
                                                         np.asarray(tau0, dtype=float)),
                                      dtype=float)
        self._diag[:] = 0.0

    def compute(self, obs: Observation) -> np.ndarray:
        ref = np.stack([obs.ref.q, obs.ref.dq, obs.ref.ddq]).astype(float)
        env = np.stack([obs.env.low, obs.env.high, obs.env.dlow, obs.env.dhigh]).astype(float)
        type(self).law(float(obs.t), self.dt, np.ascontiguousarray(obs.q, dtype=float),
                       np.ascontiguousarray(obs.dq, dtype=float), ref, env, self.P, self.X,
                       self._tau, self._diag)
        return self._tau.copy()

    def applied(self, tau: np.ndarray) -> None:
        type(self).applied_law(self.P, self.X, np.ascontiguousarray(tau, dtype=float))

    def diagnostics(self) -> dict[str, np.ndarray]:
        return {"S": self._diag[0].copy(), "k1": self._diag[1].copy()}


_ADDRESSES: dict[tuple[Any, Any], tuple[Any, Any]] = {}


def law_addresses(ctrl: CompiledController) -> tuple[int, int]:
    """C function pointers of ``ctrl``'s law and ``applied`` (compiled once per process and
    law: a thin ``cfunc`` around each, so the fused engine's kernels stay cached)."""
    cls = type(ctrl)
    key = (cls.law, cls.applied_law)
    if key not in _ADDRESSES:
        _ADDRESSES[key] = (_law_cfunc(cls.law), _applied_cfunc(cls.applied_law))
    law_c, applied_c = _ADDRESSES[key]
    return law_c.address, applied_c.address


def _law_cfunc(law: Any) -> Any:
    @nb.cfunc(LAW_SIGNATURE)
    def c_law(t, dt, n, p, x, q, dq, ref, env, P, X, tau, diag):
        law(t, dt, nb.carray(q, (n,)), nb.carray(dq, (n,)), nb.carray(ref, (3, n)),
            nb.carray(env, (4, n)), nb.carray(P, (p,)), nb.carray(X, (x,)),
            nb.carray(tau, (n,)), nb.carray(diag, (2, n)))

    return c_law


def _applied_cfunc(applied: Any) -> Any:
    @nb.cfunc(APPLIED_SIGNATURE)
    def c_applied(n, p, x, P, X, tau):
        applied(nb.carray(P, (p,)), nb.carray(X, (x,)), nb.carray(tau, (n,)))

    return c_applied
