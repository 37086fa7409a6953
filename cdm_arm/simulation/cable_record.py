"""What a run through a cable routing records beside the joint-space arrays (issue 26):
:class:`CableRecord` (tensions, commanded tensions, slack flags, distribution saturation,
motor torques, the bounds) and its metrics (:func:`tension_metrics`), saved in
``trajectory.npz`` as the ``cable_*`` arrays."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["CableRecord", "tension_metrics", "CABLE_ARRAYS"]

#: The per-sample arrays, saved as ``cable_<name>`` in trajectory.npz.
CABLE_ARRAYS = ("tensions", "commanded", "slack", "saturated", "motor_torque")
#: The per-cable constants, saved likewise.
CABLE_CONSTANTS = ("tension_min", "tension_max", "open", "routing")


@dataclass
class CableRecord:
    """Per-sample cable records of a run (time along the first axis).

    Attributes:
        cable_names: The cables, the columns of the arrays below.
        tensions: The plant's cable tensions [N], (N, c).
        commanded: The distribution's tensions [N], (N, c).
        slack: True where an open cable carries no tension, (N, c).
        saturated: True where τ was not feasible within the tension bounds, (N,).
        motor_torque: u = Bᵀ t [N·m], (N, m).
        tension_min, tension_max: The bounds [N], (c,).
        open: True for an open cable, (c,).
        routing: R, the routing matrix [m], (c, n) (the viewer draws each cable over the
            joints it crosses).
    """

    cable_names: tuple[str, ...]
    tensions: np.ndarray
    commanded: np.ndarray
    slack: np.ndarray
    saturated: np.ndarray
    motor_torque: np.ndarray
    tension_min: np.ndarray
    tension_max: np.ndarray
    open: np.ndarray
    routing: np.ndarray

    def sliced(self, sl: slice) -> CableRecord:
        """The record of the samples ``sl``."""
        kw = {name: getattr(self, name)[sl].copy() for name in CABLE_ARRAYS}
        return CableRecord(self.cable_names, tension_min=self.tension_min,
                           tension_max=self.tension_max, open=self.open, routing=self.routing,
                           **kw)

    def arrays(self) -> dict[str, np.ndarray]:
        """The ``cable_*`` arrays of trajectory.npz."""
        out = {f"cable_{name}": getattr(self, name) for name in CABLE_ARRAYS + CABLE_CONSTANTS}
        out["cable_names"] = np.array(self.cable_names)
        return out

    @classmethod
    def from_arrays(cls, z: Any) -> CableRecord | None:
        """The record in a loaded trajectory.npz, or None when it holds none."""
        if "cable_tensions" not in z:
            return None
        kw = {name: np.array(z[f"cable_{name}"]) for name in CABLE_ARRAYS + CABLE_CONSTANTS}
        return cls(tuple(str(s) for s in z["cable_names"]), **kw)


def tension_metrics(record: CableRecord, dt: float) -> dict[str, Any]:
    """Tension metrics, per cable (lists in the order of ``cable_names``); ``dt`` [s] the
    time each recorded sample stands for.

    - ``min_tension_N``, ``peak_tension_N``: the plant's extreme tensions;
    - ``peak_over_max``: peak tension over its upper bound (> 1: bound exceeded; 0 unbounded);
    - ``below_min_time_s``: time the plant's tension spent below its lower bound;
    - ``slack_time_s``: time an open cable was slack (s <= 0); ``any_slack``: whether any was;
    - ``saturated_time_s``: time the distribution could not meet the bounds.
    """
    t = record.tensions
    finite = np.isfinite(record.tension_max)
    ratio = np.zeros(t.shape[1])
    ratio[finite] = t.max(axis=0)[finite] / record.tension_max[finite]
    return {
        "cable_names": list(record.cable_names),
        "min_tension_N": t.min(axis=0).tolist(),
        "peak_tension_N": t.max(axis=0).tolist(),
        "peak_over_max": ratio.tolist(),
        "below_min_time_s": ((t < record.tension_min).sum(axis=0) * dt).tolist(),
        "slack_time_s": (record.slack.sum(axis=0) * dt).tolist(),
        "any_slack": bool(record.slack.any()),
        "saturated_time_s": float(record.saturated.sum() * dt),
    }
