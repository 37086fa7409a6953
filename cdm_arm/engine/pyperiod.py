"""The error-controlled control period of the fused engine when Pinocchio is called from
Python (no native shim): the kernels of :mod:`.loop` between ``pinocchio`` calls for the
elements still stepping. The native path does the same in compiled code
(:func:`cdm_arm.plant.kernels.period._period`)."""

from __future__ import annotations

import pinocchio as pin

from .loop import _k_ec_decide, _k_ec_start, _k_stage, _k_stage0

WORLD = pin.Convention.WORLD  # as the native shim and FlexiblePlant.derivative


class PythonCallPeriod:
    """A mixin of :class:`~cdm_arm.engine.Engine` over its buffers."""

    def _ec_period_python(self, k: int, idx: list[int]) -> bool:
        """Advance the elements ``idx`` through control period k with error-controlled
        sub-steps; returns whether one of them stopped (floor or divergence)."""
        wf, wi, off = self.wf, self.wi, self.off
        models, datas = self.models, self.datas
        pq, pv, pt = list(self.PIN[0]), list(self.PIN[1]), list(self.PIN[2])
        stepm, accsel, acca, jage = self.STEPM, self.ACCSEL, self.ACCA, self.JAGE
        stopped = False
        _k_ec_start(wf, wi, off)
        while True:
            step = [b for b in idx if stepm[b]]
            if not step:
                return stopped
            for b in step:  # the link derivatives when due, else q̈ and M⁻¹ (as the kernels)
                if jage[b, 0] == 0:
                    pin.computeABADerivatives(models[b], datas[b], pq[b], pv[b], pt[b])
                else:
                    pin.aba(models[b], datas[b], pq[b], pv[b], pt[b], WORLD)
                    pin.computeMinverse(models[b], datas[b])
            _k_stage0(wf, wi, off, True)
            for i in range(1, self.tab.stages):
                if self.new_eval[i]:
                    for b in step:
                        ddq = pin.aba(models[b], datas[b], pq[b], pv[b], pt[b], WORLD)
                        if accsel[b]:
                            acca[b] = ddq
                _k_stage(wf, wi, off, i, False, True)
            stopped |= bool(_k_ec_decide(wf, wi, off, k))
