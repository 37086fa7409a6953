"""The result of one closed-loop run: :class:`SimulationResult` (the recorded arrays, its own
metrics: tracking error, convergence times, post-move errors, torque), saved to and loaded from
a run folder (``trajectory.npz``, ``metrics.json``), and the constants its metrics use.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import EnvelopeViolation
from .cable_record import CableRecord, tension_metrics

__all__ = ["SimulationResult", "DEFAULT_CONVERGENCE_THRESHOLD", "TRAJECTORY_ARRAYS",
           "CONVERGENCE_LEVELS", "POST_MOVE_MARGIN"]


#: |e| threshold [rad] of the convergence time metric (a scenario's `convergence_threshold`).
DEFAULT_CONVERGENCE_THRESHOLD = 1e-4


#: Arrays of trajectory.npz, time along the first axis.
TRAJECTORY_ARRAYS = (
    "t",
    "q",
    "dq",
    "q_ref",
    "dq_ref",
    "e",
    "tau_m",
    "tau_d",
    "env_low",
    "env_high",
    "S",
    "k1",
)


#: Convergence times are also reported at these multiples of the run's threshold (the arm
#: starts on the reference, so one threshold only compares the peak error of the move with
#: it: at 1e-4 rad one law may look sooner, at 2e-5 rad another; issue 20).
CONVERGENCE_LEVELS = (10.0, 1.0, 0.2, 0.1)


#: Post-move metrics start this long after the reference settles (the end t1 of the move,
#: ``meta["reference_settles_at"]``) [s]: the same second as the compare report's hold phase.
POST_MOVE_MARGIN = 1.0


def _jsonable(x: float) -> float | None:
    return None if not math.isfinite(x) else float(x)


@dataclass
class SimulationResult:
    """Arrays of one run (time along the first axis) and the metrics computed from them.

    Attributes:
        t: Sample times [s], shape ``(N,)``.
        q, dq: Link positions [rad] and velocities [rad/s], ``(N, n)``.
        q_ref, dq_ref: Reference [rad], [rad/s], ``(N, n)``.
        e: Tracking error q − q_ref [rad], ``(N, n)``.
        tau_m: Motor torque applied from each sample on [N·m], ``(N, n)``. At a violating
            last sample (no law evaluated there) it is the held previous command.
        tau_d: Disturbance torque [N·m], ``(N, n)``.
        env_low, env_high: Ω_L, Ω_H [rad], ``(N, n)`` (``inf``: unconstrained).
        S, k1: Controller diagnostics: sliding variable and adaptive gain, ``(N, n)``
            (zeros where a controller has none).
        joint_names: Joint names, in the order of the columns.
        controller: Controller name.
        duration: Requested simulated duration [s].
        dt: Control period [s].
        violation: The first envelope violation, or ``None``.
        diverged: Message of the divergence that stopped the run, or ``None``.
        wall_time_s: Wall-clock time of the loop [s].
        meta: Free-form description (arm source, scenario...).
        record_every: The recording stride.
        cables: A run through a cable routing: its :class:`~.cable_record.CableRecord`
            (metrics under ``"cables"``, arrays ``cable_*`` in trajectory.npz), else None.
    """

    t: np.ndarray
    q: np.ndarray
    dq: np.ndarray
    q_ref: np.ndarray
    dq_ref: np.ndarray
    e: np.ndarray
    tau_m: np.ndarray
    tau_d: np.ndarray
    env_low: np.ndarray
    env_high: np.ndarray
    S: np.ndarray
    k1: np.ndarray
    joint_names: tuple[str, ...]
    controller: str
    duration: float
    dt: float
    violation: EnvelopeViolation | None = None
    diverged: str | None = None
    wall_time_s: float = 0.0
    meta: dict[str, Any] = field(default_factory=dict)
    record_every: int = 1
    cables: CableRecord | None = None

    # ------------------------------------------------------------------ checks
    @property
    def completed(self) -> bool:
        """The run reached its duration without divergence and kept its envelope."""
        return self.violation is None and self.diverged is None

    @property
    def reached_end(self) -> bool:
        """The run reached its duration (it may have left the envelope on the way)."""
        steps = int(round(self.duration / self.dt))
        return self.diverged is None and len(self.t) == steps // self.record_every + 1

    def inside_envelope(self) -> np.ndarray:
        """Boolean ``(N, n)``: −Ω_L < e < Ω_H at each sample."""
        return (self.e > -self.env_low) & (self.e < self.env_high)

    def envelope_margin(self) -> np.ndarray:
        """min(Ω_H − e, e + Ω_L) [rad] at each sample, ``(N, n)``; negative outside."""
        return np.minimum(self.env_high - self.e, self.e + self.env_low)

    # ------------------------------------------------------------------ metrics
    def _own_threshold(self, threshold: float | None) -> float:
        """``threshold``, else the run's own (``meta["convergence_threshold"]``, set by
        :func:`~cdm_arm.experiment.scenario.run_scenario` from the scenario), else the default."""
        if threshold is not None:
            return float(threshold)
        return float(self.meta.get("convergence_threshold", DEFAULT_CONVERGENCE_THRESHOLD))

    def convergence_time(self, threshold: float | None = None) -> np.ndarray:
        """Per joint, the first time after which |e| stays below ``threshold`` [rad] until the
        end of the run; ``nan`` if it never does (or the run stopped early). Default: the
        run's own threshold (its scenario's, ``meta["convergence_threshold"]``), else
        :data:`DEFAULT_CONVERGENCE_THRESHOLD`."""
        threshold = self._own_threshold(threshold)
        out = np.full(self.e.shape[1], np.nan)
        if not self.reached_end:
            return out
        above = np.abs(self.e) >= threshold
        for j in range(self.e.shape[1]):
            idx = np.flatnonzero(above[:, j])
            if idx.size == 0:
                out[j] = self.t[0]
            elif idx[-1] < len(self.t) - 1:
                out[j] = self.t[idx[-1] + 1]
        return out

    def post_move(self) -> np.ndarray | None:
        """Boolean ``(N,)``: the samples after the reference settled plus
        :data:`POST_MOVE_MARGIN` (``meta["reference_settles_at"]``, the end of the move, set
        by :func:`~cdm_arm.experiment.scenario.run_scenario`); ``None`` when the run does not
        say when its reference settles, or stopped before."""
        settles = self.meta.get("reference_settles_at")
        if settles is None:
            return None
        mask = self.t > float(settles) + POST_MOVE_MARGIN
        return mask if mask.any() else None

    def metrics(self, threshold: float | None = None) -> dict[str, Any]:
        """The metrics of ``metrics.json`` (per-joint values as lists); ``threshold`` as for
        :meth:`convergence_time` (default: the run's own).

        Beside the whole-run numbers: ``post_move_rms_error`` and ``post_move_max_abs_error``
        [rad], over the samples of :meth:`post_move` (from ``post_move_from`` [s]; ``None``
        if unknown or not reached), and ``convergence_times`` [s], one list per threshold of
        ``convergence_thresholds`` [rad] (:data:`CONVERGENCE_LEVELS` times the run's
        threshold). ``torque_variation`` is the total variation of τ_m per second
        [N·m/s], Σ|τ_{k+1} − τ_k| / (t_end − t_0), per joint."""
        threshold = self._own_threshold(threshold)
        post = self.post_move()
        levels = [threshold * f for f in CONVERGENCE_LEVELS]
        e, tau = self.e, self.tau_m
        span = float(self.t[-1] - self.t[0]) if len(self.t) > 1 else 0.0
        variation = (
            np.sum(np.abs(np.diff(tau, axis=0)), axis=0) / span
            if span > 0
            else np.zeros(tau.shape[1])
        )
        margin = self.envelope_margin().min(axis=0)
        simulated = float(self.t[-1]) if len(self.t) else 0.0
        return {
            "controller": self.controller,
            "joint_names": list(self.joint_names),
            "completed": self.completed,
            "reached_end": self.reached_end,
            "simulated_time_s": simulated,
            "samples": int(len(self.t)),
            "convergence_threshold": threshold,
            "rms_error": np.sqrt(np.mean(e**2, axis=0)).tolist(),
            "max_abs_error": np.abs(e).max(axis=0).tolist(),
            "final_abs_error": np.abs(e[-1]).tolist(),
            "convergence_time": [_jsonable(x) for x in self.convergence_time(threshold)],
            "rms_torque": np.sqrt(np.mean(tau**2, axis=0)).tolist(),
            "peak_torque": np.abs(tau).max(axis=0).tolist(),
            "torque_variation": variation.tolist(),
            "post_move_from": (None if post is None else
                               float(self.meta["reference_settles_at"]) + POST_MOVE_MARGIN),
            "post_move_rms_error": (None if post is None else
                                    np.sqrt(np.mean(e[post] ** 2, axis=0)).tolist()),
            "post_move_max_abs_error": (None if post is None else
                                        np.abs(e[post]).max(axis=0).tolist()),
            "convergence_thresholds": levels,
            "convergence_times": [[_jsonable(x) for x in self.convergence_time(level)]
                                  for level in levels],
            "envelope_min_margin": [_jsonable(x) for x in margin],
            "envelope_violation": None if self.violation is None else self.violation.as_dict(),
            "diverged": self.diverged,
            "wall_time_s": self.wall_time_s,
            "real_time_factor": simulated / self.wall_time_s if self.wall_time_s > 0 else None,
            **({} if self.cables is None else
               {"cables": tension_metrics(self.cables, self.dt * self.record_every)}),
        }

    # ------------------------------------------------------------------ files
    def arrays(self) -> dict[str, np.ndarray]:
        return {name: getattr(self, name) for name in TRAJECTORY_ARRAYS}

    def save(self, out_dir: Any, threshold: float | None = None) -> Path:
        """Write ``metrics.json`` and ``trajectory.npz`` (plus ``joint_names``) to ``out_dir``
        (a folder, or a held :class:`cdm_arm.outdir.OutDir`: both listed in its manifest).

        Each file is written to a temporary file and renamed into place (a reader never sees
        half a file; a symlink under either name is replaced, not followed). Unbounded values
        (an ``inf`` torque limit, envelope or threshold) are written as the strings ``"inf"``
        / ``"-inf"`` (``"nan"`` for NaN), which :meth:`load` reads back as floats; per-joint
        metrics that have no finite value (a convergence time never reached, the margin of
        an unconstrained joint) are ``null``."""
        from ..atomic import atomic_open, atomic_write, dumps
        from ..outdir import target

        metrics = self.metrics(threshold)
        metrics["meta"] = self.meta
        metrics["dt"] = self.dt
        metrics["duration"] = self.duration
        metrics["record_every"] = self.record_every
        text = dumps(metrics) + "\n"  # before any file: an unencodable value writes nothing
        with atomic_open(target(out_dir, "trajectory.npz")) as fh:
            np.savez(fh, joint_names=np.array(self.joint_names), **self.arrays(),
                     **({} if self.cables is None else self.cables.arrays()))
        path = target(out_dir, "metrics.json")
        atomic_write(path, text)
        return path.parent

    @classmethod
    def load(cls, run_dir: str | Path) -> SimulationResult:
        """Read a run folder written by :meth:`save`."""
        from ..atomic import json_restore

        run_dir = Path(run_dir)
        metrics = json.loads((run_dir / "metrics.json").read_text(encoding="utf-8"))
        with np.load(run_dir / "trajectory.npz", allow_pickle=False) as z:
            arrays = {name: np.array(z[name]) for name in TRAJECTORY_ARRAYS}
            names = tuple(str(s) for s in z["joint_names"])
            cables = CableRecord.from_arrays(z)
        v = metrics.get("envelope_violation")
        return cls(
            **arrays,
            joint_names=names,
            controller=metrics["controller"],
            duration=float(json_restore(metrics["duration"])),
            dt=float(json_restore(metrics["dt"])),
            violation=None if v is None else EnvelopeViolation(**v),
            diverged=metrics.get("diverged"),
            wall_time_s=metrics["wall_time_s"],
            meta=json_restore(metrics.get("meta", {}), _TEXT_KEYS),
            record_every=int(metrics.get("record_every", 1)),
            cables=cables,
        )


#: Keys of ``meta`` whose values are text (never read back as inf / nan).
_TEXT_KEYS = ("scenario", "scenario_file", "arm", "arm_source", "controller", "description",
              "kind", "tag", "name", "units")
