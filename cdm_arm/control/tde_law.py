"""The base of every TDE-based compiled law (``astmftsm``, ``astmftsm_robust``, ``nftsm``,
``tdc``): the time-delay estimator's blocks first in ``P`` and ``X``, the law's own fields after
them, declared once as :class:`~.layout.Layout`\\ s.

A subclass sets ``gains_class`` (a gains dataclass with ``M_bar`` and, optionally, the
``tde_*`` gains: without them, the paper's estimator),
``law``, ``param_layout`` and ``state_layout``, and returns the values of its fields from
:meth:`TdeController.law_params` and :meth:`TdeController.law_state`. Its constructor calls
``super().__init__(n, dt, gains)`` (gains and M̃ per joint), sets what those two read, then
``self._setup()`` (the TDE parameter block from the gains, SPEC section 4, then ``P`` and
``X``). ``applied`` is the estimator's (:func:`~.tde.tde_applied`: the TDE keeps the torque
the plant received). Inside the law, the law's parameters start at ``tde_param_size(n)`` and
its state at ``tde_state_size(n, L)``, L = ``int(P[0])``::

    pb, xb = tde_param_size(n), tde_state_size(n, int(P[0]))
    k3 = joints(P, K3, n, pb)
    z = joints(X, Z, n, xb)
"""

from __future__ import annotations

from abc import abstractmethod
from typing import Any, ClassVar

import numba as nb
import numpy as np

from .base import Gains, per_joint
from .law import CompiledController
from .layout import Layout
from .tde import tde_applied, tde_params, tde_state, tde_state_size

__all__ = ["TdeController", "TwistingState", "tde_law_applied"]


@nb.njit(cache=True)
def tde_law_applied(P, X, tau):
    """``applied`` of a TDE-based law: the TDE keeps the torque the plant received, not the
    command."""
    tde_applied(P, X, tau)


class TdeController(CompiledController):
    """A compiled law on the TDE (see the module docstring).

    Attributes:
        gains: The law's gains (an instance of ``gains_class``).
        M_bar: M̃ per joint [kg·m²], ``(n,)``.
        delay_steps: L, the TDE delay in control periods.
        tde_block: The TDE parameter block at the start of ``P`` (:func:`~.tde.tde_params`).
    """

    applied_law = tde_law_applied
    #: The law's parameters after the TDE block.
    param_layout: ClassVar[Layout]
    #: The law's state after the TDE block.
    state_layout: ClassVar[Layout]

    def __init__(self, n: int, dt: float, gains: Gains | None = None) -> None:
        super().__init__(n, dt)
        self.gains: Any = gains or self.gains_class()
        self.M_bar = per_joint(self.gains.M_bar, n, "M_bar")

    def _setup(self) -> None:
        g = self.gains
        tde = {k: getattr(g, f"tde_{k}", d) for k, d in (
            ("startup", None), ("filter_hz", None), ("delay_steps", 1), ("averaged", False))}
        self.tde_block = tde_params(self.M_bar, self.dt, tde["startup"], tde["filter_hz"],
                                    tde["delay_steps"], tde["averaged"])
        self.delay_steps = int(tde["delay_steps"])
        super()._setup()

    @abstractmethod
    def law_params(self) -> dict[str, Any]:
        """The values of ``param_layout``'s fields, by name."""

    @abstractmethod
    def law_state(self, q0: np.ndarray, tau0: np.ndarray) -> dict[str, Any]:
        """The values of ``state_layout``'s fields at rest at ``q0`` with the held command
        ``tau0`` [N·m], by name."""

    def params(self) -> np.ndarray:
        return np.concatenate([self.tde_block,
                               self.param_layout.pack(self.n, **self.law_params())])

    def initial_state(self, q0: np.ndarray, tau0: np.ndarray) -> np.ndarray:
        return np.concatenate([tde_state(self.n, self.delay_steps, q0, tau0),
                               self.state_layout.pack(self.n, **self.law_state(q0, tau0))])

    def state(self, name: str) -> np.ndarray:
        """A copy of the law's state field ``name`` now (``state_layout``)."""
        base = tde_state_size(self.n, self.delay_steps)
        values = self.state_layout.unpack(self.X[base:], self.n)[name]
        return np.array(values, dtype=float)


class TwistingState:
    """The super-twisting integral z and the adaptive gain k1 of the AST laws (their state
    fields ``z`` and ``k1``)."""

    state: Any  # TdeController.state: the class this is mixed into

    @property
    def z(self) -> np.ndarray:
        """The super-twisting integral z, ``(n,)``."""
        return self.state("z")

    @property
    def k1(self) -> np.ndarray:
        """The adaptive gain k1 (one per joint; equal when multivariable), ``(n,)``."""
        return self.state("k1")
