"""What the fused engine hands back: the envelope violation, the divergence, the full
:class:`~cdm_arm.SimulationResult` of a recorded element, and the metrics of
:meth:`SimulationResult.metrics` from the running accumulators (batches that do not record).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ..errors import EnvelopeViolation, SimulationDiverged, StepSizeTooSmall
from ..plant.kernels.layout import (
    _A_FINE,
    _A_MARG,
    _A_MAXE,
    _A_MAXT,
    _A_SDT,
    _A_SE2,
    _A_ST2,
    _C_ACC,
    _C_MAX,
    _C_REJ,
    _E_MIN,
    _F_DT,
    _F_DV,
    _F_VB,
    _F_VE,
    _R_DQ,
    _R_E,
    _R_K1,
    _R_Q,
    _R_S,
    _R_TAU,
    _R_TD,
    _S_DIDX,
    _S_DKIND,
    _S_DSTEP,
    _S_LAST,
    _S_VJ,
    _S_VK,
)
from ..simulation.result import SimulationResult


class EngineResults:
    """Result accessors of :class:`~cdm_arm.engine.Engine` (a mixin over its buffers)."""

    # ------------------------------------------------------------------ results
    def violation(self, b: int) -> EnvelopeViolation | None:
        vk = int(self.STAT[b, _S_VK])
        if vk < 0:
            return None
        j = int(self.STAT[b, _S_VJ])
        return EnvelopeViolation(self.elements[b].arm.joint_names[j], float(self.T[vk]),
                                 float(self.STATF[b, _F_VE]), float(self.STATF[b, _F_VB]))

    def divergence(self, b: int) -> SimulationDiverged | None:
        kind = int(self.STAT[b, _S_DKIND])
        if kind == 0:
            return None
        names = self.elements[b].arm.joint_names
        i = int(self.STAT[b, _S_DIDX])
        if kind == 3:
            return StepSizeTooSmall(("q", "theta", "dq", "dtheta")[i // self.n],
                                    names[i % self.n], float(self.STATF[b, _F_DT]),
                                    float(self.STATF[b, _F_DV]), float(self.ECP[_E_MIN]),
                                    step=int(self.STAT[b, _S_DSTEP]))
        if kind == 1:
            variable, joint = "tau_m", names[i]
        else:
            variable, joint = ("q", "theta", "dq", "dtheta")[i // self.n], names[i % self.n]
        return SimulationDiverged(variable, joint, float(self.STATF[b, _F_DT]),
                                  float(self.STATF[b, _F_DV]), step=int(self.STAT[b, _S_DSTEP]))

    def integrator(self, b: int) -> dict[str, Any]:
        """The plant's integrator settings and the sub-steps element b took: accepted in
        total, most in one control period, rejected (error control); with the multistep
        method, whether it ran and its steps accepted and rejected."""
        c = self.SUBC[b]
        out = {**self.plants[b].describe(), "substeps_total": int(c[_C_ACC]),
               "substeps_max_per_period": int(c[_C_MAX]), "rejected": int(c[_C_REJ])}
        if self.plants[b].multistep is not None:  # its steps: accepted, rejected (fallback)
            ms = self.MSI[b]
            out.update(multistep_selected=bool(ms[2]), multistep_steps=int(ms[3]),
                       multistep_rejected=int(ms[4]))
        return out

    def last(self, b: int) -> int:
        return int(self.STAT[b, _S_LAST])

    def result(self, b: int, wall: float, meta: dict[str, Any]) -> SimulationResult:
        """The full :class:`SimulationResult` of element b (``record=True``)."""
        if not self.record:
            raise RuntimeError("the engine did not record trajectories")
        every = self.record_every
        sl = slice(0, self.last(b) // every + 1)  # recorded rows
        ts = slice(0, self.last(b) + 1, every)  # their sample indices
        rec = self.REC[b]
        div = self.divergence(b)
        arrs = {
            "q": rec[_R_Q, sl].copy(), "dq": rec[_R_DQ, sl].copy(),
            "q_ref": self.REF[ts, 0].copy(), "dq_ref": self.REF[ts, 1].copy(),
            "e": rec[_R_E, sl].copy(), "tau_m": rec[_R_TAU, sl].copy(),
            "tau_d": rec[_R_TD, sl].copy(), "env_low": self.ENV[ts, 0].copy(),
            "env_high": self.ENV[ts, 1].copy(), "S": rec[_R_S, sl].copy(),
            "k1": rec[_R_K1, sl].copy(),
        }
        e = self.elements[b]
        return SimulationResult(
            t=self.T[ts].copy(), **arrs, joint_names=e.arm.joint_names,
            controller=self.controller_name, duration=self.duration, dt=self.dt,
            violation=self.violation(b), diverged=None if div is None else str(div),
            wall_time_s=wall, meta={**meta, "integrator": self.integrator(b)},
            record_every=every,
        )

    def summary(self, b: int) -> dict[str, Any]:
        """The metrics of element b (keys of :meth:`SimulationResult.metrics`, without the
        wall time), from the running accumulators."""
        last = self.last(b)
        samples = last + 1
        acc = self.ACC[b]
        div = self.divergence(b)
        viol = self.violation(b)
        reached_end = div is None and samples == self.K + 1
        t = self.T
        conv = np.full(self.n, np.nan)
        if reached_end:
            for j in range(self.n):
                la = int(self.LAB[b, j])
                if la < 0:
                    conv[j] = t[0]
                elif la < last:
                    conv[j] = t[la + 1]
        span = float(t[last] - t[0])
        var = acc[_A_SDT] / span if span > 0 else np.zeros(self.n)

        def js(v: np.ndarray) -> list[float | None]:
            return [None if not math.isfinite(x) else float(x) for x in v]

        return {
            "controller": self.controller_name,
            "joint_names": list(self.elements[b].arm.joint_names),
            "completed": viol is None and div is None,
            "reached_end": reached_end,
            "simulated_time_s": float(t[last]),
            "samples": samples,
            "convergence_threshold": self.threshold,
            "rms_error": np.sqrt(acc[_A_SE2] / samples).tolist(),
            "max_abs_error": acc[_A_MAXE].tolist(),
            "final_abs_error": acc[_A_FINE].tolist(),
            "convergence_time": js(conv),
            "rms_torque": np.sqrt(acc[_A_ST2] / samples).tolist(),
            "peak_torque": acc[_A_MAXT].tolist(),
            "torque_variation": var.tolist(),
            "envelope_min_margin": js(acc[_A_MARG]),
            "envelope_violation": None if viol is None else viol.as_dict(),
            "diverged": None if div is None else str(div),
            "integrator": self.integrator(b),
        }

