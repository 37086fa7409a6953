"""Link-side disturbance torques τ_d(t) (SPEC section 1), sampled at the control rate."""

from __future__ import annotations

from abc import ABC, abstractmethod

import numpy as np

from ..errors import ScenarioError, is_numeric

__all__ = ["Disturbance", "NoDisturbance", "CosineDisturbance"]


class Disturbance(ABC):
    """τ_d(t) [N·m], shape ``(n,)``."""

    n: int

    @abstractmethod
    def __call__(self, t: float) -> np.ndarray:
        """τ_d at time ``t`` [s]."""

    def describe(self) -> dict[str, object]:
        return {"kind": type(self).__name__}


class NoDisturbance(Disturbance):
    def __init__(self, n: int) -> None:
        self.n = n
        self._zeros = np.zeros(n)

    def __call__(self, t: float) -> np.ndarray:
        return self._zeros

    def describe(self) -> dict[str, object]:
        return {"kind": "none"}


class CosineDisturbance(Disturbance):
    """τ_d,i = A_i cos(ω_i t + φ_i) + offset_i (the paper's Δd = 0.5 cos(5 t)).

    Args:
        amplitude: A [N·m]. omega: ω [rad/s]. phase: φ [rad]. offset: constant part [N·m].
        Each a scalar or one value per joint.
    """

    def __init__(self, amplitude: object, omega: object, n: int, phase: object = 0.0,
                 offset: object = 0.0, key: str = "disturbance") -> None:
        self.n = n
        vals = {}
        for name, v in (("amplitude", amplitude), ("omega", omega), ("phase", phase),
                        ("offset", offset)):
            if not is_numeric(v):
                raise ScenarioError(f"expected a number or {n} numbers, got {v!r}",
                                    key=f"{key}.{name}", value=v)
            arr = np.asarray(v, dtype=float)
            arr = np.full(n, float(arr)) if arr.ndim == 0 else arr
            if arr.shape != (n,) or not np.all(np.isfinite(arr)):
                raise ScenarioError(f"expected a finite scalar or {n} finite values, got {v!r}",
                                    key=f"{key}.{name}", value=v)
            vals[name] = arr
        self.amplitude, self.omega = vals["amplitude"], vals["omega"]
        self.phase, self.offset = vals["phase"], vals["offset"]

    def __call__(self, t: float) -> np.ndarray:
        return self.amplitude * np.cos(self.omega * t + self.phase) + self.offset

    def describe(self) -> dict[str, object]:
        return {"kind": "cosine", "amplitude": self.amplitude.tolist(),
                "omega": self.omega.tolist(), "phase": self.phase.tolist(),
                "offset": self.offset.tolist()}
