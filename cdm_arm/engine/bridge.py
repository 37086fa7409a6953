"""How the fused engine reaches Pinocchio: per element, the addresses of its Data buffers
(Python-call fallback) or a C++ copy of its model and Data for the native shim
(:mod:`cdm_arm.plant.native`), and the plant parameters of the kernels; also used when a scheduled
fault swaps an element's plant."""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np

from ..plant import native as _native
from ..plant.flexible import FlexiblePlant
from ..plant.kernels.layout import (
    _J_AGE,
    _J_CARRY,
    _OUT,
    _PIN,
)


class PinocchioBridge:
    """Pinocchio access of :class:`~cdm_arm.engine.Engine` (a mixin over its buffers)."""

    def _set_plant(self, b: int, plant: FlexiblePlant) -> None:
        self.plants[b] = plant
        # A new plant starts with a new integrator memory, as FlexiblePlant does.
        self.JAGE[b, _J_AGE] = 0
        self.JW[b, _J_CARRY] = 0.0
        self.MSI[b] = 0  # the multistep method off (Engine.reset chooses it at the start)
        self.models[b] = plant._model
        self.datas[b] = plant._data
        self.PP[b] = np.stack([plant._J, plant._dm, plant._ds, plant._ks, plant._Fv,
                               plant._Fc, plant._vs])
        if self.native is not None:
            self._set_native(b, plant)
            return
        d = plant._data
        arrs = [d.ddq_dq, d.ddq_dv, d.Minv, d.ddq]
        for i, a in enumerate(arrs):
            self.PTRS[b, i] = a.ctypes.data
        ref = arrs[0]
        self.STRD[b] = [ref.strides[0] // 8, ref.strides[1] // 8]
        for a in arrs[1:3]:
            if a.strides != ref.strides:
                raise RuntimeError("unexpected layout of Pinocchio's derivative matrices")
        self._keep = getattr(self, "_keep", {})
        self._keep[b] = arrs  # keep the views (and so the Data buffers) referenced

    def _native_library(self) -> Any:
        """The native shim if it loads and takes every plant's model, else None (the engine
        then calls Pinocchio from Python)."""
        lib = _native.load()
        if lib is None:
            return None
        try:
            for p in self.plants:
                self._native_model(lib, p)
        except _native.NativeUnavailable as exc:
            self._native_models.clear()
            warnings.warn(f"fast engine: Pinocchio called from Python ({exc})", stacklevel=3)
            return None
        return lib

    def _native_model(self, lib: Any, plant: FlexiblePlant) -> Any:
        """The C++ copy of the plant's link model, one per distinct model (kept with it)."""
        key = id(plant._model)
        if key not in self._native_models:
            self._native_models[key] = (plant._model, lib.model(plant._model))
        return self._native_models[key][1]

    def _set_native(self, b: int, plant: FlexiblePlant) -> None:
        """Element b calls the C++ copy of its plant's model (one per distinct model, one
        Data per element); Pinocchio's outputs land in OUT[b] = [q̈, ∂q̈/∂q, ∂q̈/∂q̇, M⁻¹]."""
        nmodel = self._native_model(self.native, plant)
        n, B = self.n, self.B
        base, ptr = self.wf.ctypes.data, lambda i: base + 8 * int(i)
        out = self.off[_OUT] + b * (n + 3 * n * n)
        self.PTRS[b] = [ptr(out + n), ptr(out + n + n * n), ptr(out + n + 2 * n * n), ptr(out)]
        self.STRD[b] = [n, 1]
        pin_rows = [self.off[_PIN] + (r * B + b) * n for r in range(3)]
        self.NAT[b] = [nmodel.handle, nmodel.new_data(), *map(ptr, pin_rows), ptr(out),
                       ptr(out)]
