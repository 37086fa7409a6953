"""Controllers: the paper's AST-MFTSM and the baselines AST-NFTSM and TDC, sharing one TDE."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from ..errors import ScenarioError
from .astmftsm import AstMftsm, AstMftsmGains
from .base import Controller, Gains, Observation
from .nftsm import Nftsm, NftsmGains
from .tdc import Tdc, TdcGains
from .tde import TimeDelayEstimator

__all__ = [
    "AstMftsm", "AstMftsmGains", "CONTROLLERS", "Controller", "Gains", "Nftsm", "NftsmGains",
    "Observation", "Tdc", "TdcGains", "TimeDelayEstimator", "make_controller",
]

#: name -> (controller class, gains class)
CONTROLLERS: dict[str, tuple[type[Controller], type[Gains]]] = {
    "astmftsm": (AstMftsm, AstMftsmGains),
    "nftsm": (Nftsm, NftsmGains),
    "tdc": (Tdc, TdcGains),
}


def make_controller(
    name: str, n: int, dt: float, gains: Mapping[str, Any] | Gains | None = None,
    key: str | None = None,
) -> Controller:
    """Build controller ``name`` for ``n`` joints at control period ``dt`` [s].

    ``gains`` overrides the defaults (a mapping of gain names, or the gains dataclass).
    """
    if name not in CONTROLLERS:
        raise ScenarioError(
            f"unknown controller {name!r}; choose one of {sorted(CONTROLLERS)}",
            key=key or "controller", value=name,
        )
    cls, gains_cls = CONTROLLERS[name]
    if gains is None:
        g = gains_cls()
    elif isinstance(gains, Gains):
        g = gains
    else:
        g = gains_cls.from_mapping(gains, key=key or f"controllers.{name}")
    return cls(n, dt, g)  # type: ignore[call-arg]
