"""The tuner itself: which gains each law lets it choose (:data:`TUNABLE`, ``"auto"``), the
candidate gains and margins, :func:`tune` (M̄ in the joints' stable windows, the law's gains
from the candidates, k1_max from the critical k1), :func:`evaluate` (given gains, checked) and
their result :class:`Tuning`; the model they analyse is :mod:`.loop_model`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from ...errors import ScenarioError, did_you_mean
from .loop_model import (
    JointModel,
    _Affine,
    _delay,
    _joint_filter,
    _joint_loop,
)
from .run_model import RunModel, k1_ceiling
from .windows import _SCAN, GAIN_MARGIN, JointWindow, joint_windows, pick_in_window

__all__ = ["Tuning", "tune", "evaluate", "disturbance_problems", "is_auto", "TUNABLE", "AUTO",
           "K1_MARGIN", "K1_HEADROOM", "GAIN_SCALES"]


# ---------------------------------------------------------------------- the arm and its run
#: Gains that :func:`tune` may choose, per controller (any other gain is taken as given or as
#: the controller's default).
TUNABLE: dict[str, tuple[str, ...]] = {
    "astmftsm": ("M_bar", "k1_init", "k3"),
    "astmftsm_robust": ("M_bar", "k1_init", "k3", "k1_max"),
    "nftsm": ("M_bar", "rho1_max", "k1", "k2"),
    "tdc": ("M_bar", "Kp", "Kd"),
}
#: The robust AST-MFTSM's automatic k1 ceiling is the critical k1 of its linearised loop
#: (:func:`cdm_arm.control.tuning.k1_ceiling`, on the nominal arm) divided by this factor: 4,
#: a 12 dB gain margin. 2 (6 dB, as :data:`GAIN_MARGIN` keeps on M̄) was not enough for an arm
#: that differs from the nominal one: on benchmarks/robustness_2dof_wide.toml's run 44 (cable
#: stiffness x0.48, damping x0.42, encoder noise 3e-5 rad keeping ‖S‖ above ε) k1 climbed
#: from 10 to its ceiling, and ceilings of 20 and above lost the envelope (33 = 66 / 2 at 11.4
#: s), 19 kept it with 0.028 rad of error, 16.5 = 66 / 4 with 0.001 rad; that arm's own
#: critical k1 is 9.9.
K1_MARGIN = 4.0
#: An automatic k1(0) of the robust AST-MFTSM within 6 dB (:data:`GAIN_MARGIN`) of the critical
#: k1 is lowered to this factor under its ceiling k1_max (6 dB), so that the adaptation (27)
#: can raise k1 when the disturbance grows. Without it the ladder's k1(0) = 20 sat at the
#: explicit law's critical k1 (19.2 on the paper case at k3 = 32) and the shoulder torque
#: chattered at 60 Hz (torque variation 5.1 N·m/s, NFTSM's 1.65; with it 1.67). A k1(0)
#: further from the critical k1 is kept: lowering UR5e's 5 (k1_crit 10.7) to 1.3 multiplied
#: its RMS error by 8 with no less chatter.
K1_HEADROOM = 2.0
#: The word that asks for an automatic gain in a scenario file.
AUTO = "auto"
#: One rule for every law (issue 20): its automatic gains are the fastest of the same ladder
#: of multiples of its own printed / default gains, from GAIN_SCALES[0] = 4x above down to
#: 1/20, that leaves the margin :data:`GAIN_MARGIN` (else the candidate with the largest
#: margin). No law is capped at its default while another may rise: TDC's natural frequency
#: ω (K_P = ω², K_D = 2ω) from 4 x 10 rad/s, AST-NFTSM's ρ1max from 4 x 30 and its surface
#: gains k1 = k2 from 4 x 1.4 (per joint), AST-MFTSM's (k1(0), k3) from 4 x Table 2's
#: (10, 8). [choice] 4x: the largest rise the earlier NFTSM surface ladder allowed (6 / 1.4).
GAIN_SCALES = (4.0, 2.0, 1.0, 0.5, 0.2, 0.1, 0.05)
_MFTSM_CANDIDATES = tuple((10.0 * f, 8.0 * f) for f in GAIN_SCALES)
_NFTSM_CANDIDATES = tuple(30.0 * f for f in GAIN_SCALES)
_TDC_CANDIDATES = tuple(10.0 * f for f in GAIN_SCALES)
_NFTSM_SURFACE = tuple(1.4 * f for f in GAIN_SCALES)


@dataclass(frozen=True)
class Tuning:
    """The gains of one controller for one arm and run, and the evidence for them.

    Attributes:
        controller: Controller type (``"astmftsm"``, ``"nftsm"``, ``"tdc"``).
        gains: Every gain of the controller, as numbers (what the controller is built with).
        auto: Names of the gains chosen here (the others were given).
        windows: Per joint, the stable window of M̄ for these gains.
        coupled_radius: Spectral radius of the coupled linear loop (< 1: stable).
        amplitude: The S amplitude [rad] per joint of the describing-function gains.
    """

    controller: str
    gains: dict[str, Any]
    auto: tuple[str, ...]
    windows: list[JointWindow]
    coupled_radius: float
    amplitude: np.ndarray

    def problems(self, dt: float) -> list[str]:
        """One line per joint whose M̄ is outside its stable window (empty: none)."""
        Mb = np.broadcast_to(np.asarray(self.gains["M_bar"], dtype=float), (len(self.windows),))
        out = []
        for w, m in zip(self.windows, Mb, strict=True):
            inertia = (f"J + M_ii = {w.inertia[0]:.3g}" if w.inertia[1] <= 1.005 * w.inertia[0]
                       else f"J + M_ii = {w.inertia[0]:.3g} .. {w.inertia[1]:.3g}")
            if w.window is None:
                plain_delay = (_delay(self.gains) > 1
                               and not bool(self.gains.get("tde_averaged", False)))
                even = _delay(self.gains) % 2 == 0
                hint = (("with an even tde_delay_steps the plain estimator has a pole at "
                         "z = -1 for every M_bar" if even else
                         "with tde_delay_steps > 1 the plain estimator is mostly unstable on "
                         "a flexible joint") + ": set tde_averaged = true ([tde] averaged = "
                        "true, for every controller)" if plain_delay else
                        "no M_bar fits: a transmission whose motor inertia J is nearer the "
                        "link inertia, a shorter control_period or lower gains"
                        if "M_bar" in self.auto else
                        "lower the gains or use M_bar = \"auto\"")
                out.append(f"joint {w.joint}: no M_bar is stable for {self.controller} with "
                           f"these gains ({inertia} at dt = {dt:g} s); {hint}")
            elif not w.contains(float(m)):
                out.append(f"joint {w.joint}: M_bar {m:.3g} is outside the stable window "
                           f"[{w.window[0]:.2g}, {w.window[1]:.2g}] for {inertia} at "
                           f"dt = {dt:g} s; M_bar = \"auto\" picks {pick_in_window(*w.window):.2g}")
        if self.coupled_radius >= 1.0 and not out:
            out.append(f"the coupled arm's linear loop is unstable (spectral radius "
                       f"{self.coupled_radius:.6f}) although every joint is inside its window")
        return out

    def summary(self, label: str | None = None) -> list[str]:
        """Lines for ``cdm-arm check``: the automatic gains (to pin them) and each joint's
        M̄ against its stable window."""
        label = label or self.controller
        head = (f"{label}: automatic gains ({', '.join(self.auto)}); pin them in "
                f"[controllers.{label}] to keep them:" if self.auto else
                f"{label}: gains as given:")
        lines = [head]
        others = [k for k in self.auto if k != "M_bar"]
        if others:
            lines.append("  " + ", ".join(f"{k} = {_fmt(self.gains[k])}" for k in others))
        Mb = np.broadcast_to(np.asarray(self.gains["M_bar"], dtype=float), (len(self.windows),))
        lines.append("  M_bar = " + _fmt(Mb.tolist()))
        for w, m in zip(self.windows, Mb, strict=True):
            win = "none" if w.window is None else f"[{w.window[0]:.2g}, {w.window[1]:.2g}]"
            lines.append(f"    {w.joint}: M_bar {m:.3g}, stable window {win}, J + M_ii "
                         f"{w.inertia[0]:.3g} .. {w.inertia[1]:.3g} kg·m²")
        lines.append(f"  coupled arm, linear loop: spectral radius {self.coupled_radius:.6f}"
                     f" ({'stable' if self.coupled_radius < 1 else 'UNSTABLE'})")
        return lines

    def describe(self) -> dict[str, Any]:
        """A JSON-able summary: gains, which were automatic, windows and margins."""
        Mb = np.broadcast_to(np.asarray(self.gains["M_bar"], dtype=float), (len(self.windows),))
        return {
            "controller": self.controller,
            "auto": list(self.auto),
            "coupled_spectral_radius": self.coupled_radius,
            "amplitude": np.asarray(self.amplitude).tolist(),
            "joints": [{
                "joint": w.joint, "M_bar": float(m), "inertia": list(w.inertia),
                "window": None if w.window is None else list(w.window),
            } for w, m in zip(self.windows, Mb, strict=True)],
        }


def _fmt(value: Any) -> str:
    """A gain for a message: 3 significant digits, lists in brackets."""
    if np.ndim(value):
        return "[" + ", ".join(f"{float(v):.3g}" for v in np.ravel(value)) + "]"
    return f"{float(value):.3g}"


def is_auto(value: object) -> bool:
    return isinstance(value, str) and value.strip().lower() == AUTO


def _candidates(kind: str, auto: set[str], given: Mapping[str, Any]) -> list[dict[str, Any]]:
    """Gain overrides to try, most aggressive first (only the gains in ``auto``)."""
    out: list[dict[str, Any]] = []
    if kind in ("astmftsm", "astmftsm_robust") and auto & {"k1_init", "k3"}:
        # k1(0) never below its floor μ, never above the robust law's ceiling k1_max.
        floor = float(np.max(given.get("mu", 0.0)))
        top = given.get("k1_max")
        top = math.inf if top is None else float(np.min(top))
        for k1, k3 in _MFTSM_CANDIDATES:
            k1 = min(max(k1, floor), top)
            c = {k: v for k, v in (("k1_init", k1), ("k3", k3)) if k in auto}
            if c not in out:
                out.append(c)
    elif kind == "nftsm" and auto & {"rho1_max"}:
        # ρ1max never below ρ1min nor ρ1(0).
        floor = float(max(np.max(given["rho1_min"]), np.max(given.get("rho1_init", 0.0))))
        for r in _NFTSM_CANDIDATES:
            c = {"rho1_max": max(r, floor)}
            if c not in out:
                out.append(c)
    elif kind == "tdc" and auto & {"Kp", "Kd"}:
        if "Kp" not in auto:  # K_D for a critically damped loop
            out.append({"Kd": 2.0 * np.sqrt(np.asarray(given["Kp"], dtype=float)).tolist()})
        elif "Kd" not in auto:
            out.append({"Kp": (np.asarray(given["Kd"], dtype=float) ** 2 / 4.0).tolist()})
        else:
            out.extend({"Kp": w * w, "Kd": 2.0 * w} for w in _TDC_CANDIDATES)
    return out or [{}]


def _margin(windows: list[JointWindow], M_bar: Any) -> float:
    """The smallest multiplicative margin over joints: of a given M̄ to its window's ends, or
    (M̄ to be chosen) the geometric mean's, √(hi / lo). Below 1 when the cases' windows do not
    overlap (how far apart they are) or a given M̄ is outside; 0 if a case has no window."""
    worst = math.inf
    Mb = None if M_bar is None else np.broadcast_to(np.asarray(M_bar, dtype=float),
                                                      (len(windows),))
    for i, w in enumerate(windows):
        if w.ends is None:
            return 0.0
        lo, hi = w.ends
        if Mb is None:
            worst = min(worst, math.sqrt(hi / lo))
        else:
            m = float(Mb[i])
            worst = min(worst, min(m / lo, hi / m))
    return worst


def _least_unstable(run: RunModel, kind: str, gains: Mapping[str, Any], i: int) -> float:
    """M̄ of joint ``i`` minimising the worst spectral radius (over cases and inertias) on the
    scan grid: the choice when no M̄ is stable."""
    loops = run.loops(kind, gains)
    affines = [_Affine(JointModel.single(run.J[i], m, run.k_s[i], run.d_s[i], run.d_m[i],
                                         run.f_v[i]), _joint_loop(loop, i), run.dt,
                       _delay(gains), _joint_filter(gains.get("tde_filter_hz"), i),
                       bool(gains.get("tde_averaged", False)))
               for loop in loops for m in run.m_range[i]]
    grid = (run.J[i] + run.m_range[i, 0]) * np.geomspace(*_SCAN, 60)
    radii = np.max([a.radii(grid) for a in affines], axis=0)
    return float(grid[int(np.argmin(radii))])


def tune(kind: str, run: RunModel, given: Mapping[str, Any] | None = None) -> Tuning:
    """The gains of controller ``kind`` for ``run``: those ``given`` (numbers) are kept, the
    tunable ones (:data:`TUNABLE`) given as ``"auto"`` or not given at all are chosen.

    Rule, the same for every controller (:data:`GAIN_SCALES`): the candidates are the law's
    printed / default gains times 4, 2, 1, 0.5, 0.2, 0.1, 0.05 (:data:`_MFTSM_CANDIDATES`
    etc.), tried fastest first; the first whose every joint has a window of M̄ leaving the margin
    :data:`GAIN_MARGIN` (to the given M̄, or to the one to be chosen) is taken, else the one
    with the largest margin (a candidate is dropped at its first joint that cannot beat the
    best so far). An automatic M̄ is :func:`pick_in_window` of the joint's window, raised
    where the coupled arm allows (:func:`_raise_on_coupled`). TDC's K_P, K_D (per-joint
    gains) are chosen joint by joint, and made faster where M̄ was raised.
    """
    from .. import CONTROLLERS  # the controllers' own defaults

    if kind not in TUNABLE:
        raise ScenarioError(f"unknown controller {kind!r}; choose one of {sorted(TUNABLE)}",
                            key="controller", value=kind)
    given = dict(given or {})
    for key, value in given.items():
        if isinstance(value, str) and not is_auto(value):
            raise ScenarioError(f"expected a number, a list of numbers or \"auto\", got "
                                f"{value!r}", key=key, value=value)
        if is_auto(value) and key not in TUNABLE[kind]:
            raise ScenarioError(f"\"auto\" is available for {list(TUNABLE[kind])} of {kind}",
                                key=key, value=value)
    fixed = {k: v for k, v in given.items() if not is_auto(v)}
    gains_cls = CONTROLLERS[kind].gains_class
    defaults = gains_cls().as_dict()
    unknown = sorted(set(fixed) - set(defaults))
    if unknown:
        raise ScenarioError(f"unknown gain name(s) {unknown}"
                            f"{did_you_mean(unknown[0], defaults)}; {gains_cls.__name__} has "
                            f"{sorted(defaults)}", key=unknown[0], value=unknown[0])
    gains_cls(**fixed)  # types and signs, as the controller will check them
    for k, v in fixed.items():
        if np.ndim(v) == 1 and len(v) != run.n:
            raise ScenarioError(f"gain has {len(v)} values, the arm {run.n} joints", key=k,
                                value=v)
    auto = {k for k in TUNABLE[kind] if k not in fixed}
    base = {**defaults, **fixed}
    M_fixed = None if "M_bar" in auto else np.broadcast_to(
        np.asarray(base["M_bar"], dtype=float), (run.n,))
    best: tuple[float, dict[str, Any]] | None = None
    order = list(range(run.n))  # the joint that failed last is tried first
    chosen = None

    def fixed_at(i: int) -> Any:
        return None if M_fixed is None else M_fixed[i:i + 1]

    if kind == "tdc" and {"Kp", "Kd"} <= auto:
        # K_P, K_D are per joint and a joint's window depends on its own gains only: each
        # joint takes the fastest ω that leaves it the margin (or its best one).
        chosen = {**base, "Kp": [], "Kd": []}
        for i in range(run.n):
            pick: tuple[float, dict[str, Any]] | None = None
            for cand in _candidates(kind, auto, base):
                margin = _margin(run.windows(kind, {**base, **cand}, [i]), fixed_at(i))
                if pick is None or margin > pick[0]:
                    pick = (margin, cand)
                if margin >= GAIN_MARGIN:
                    pick = (margin, cand)
                    break
            assert pick is not None
            chosen["Kp"].append(float(pick[1]["Kp"]))
            chosen["Kd"].append(float(pick[1]["Kd"]))
    for cand in _candidates(kind, auto, base) if chosen is None else ():
        gains = {**base, **cand}
        margin = math.inf
        for i in list(order):
            w = run.windows(kind, gains, [i])
            margin = min(margin, _margin(w, fixed_at(i)))
            if margin < GAIN_MARGIN:
                order.remove(i)
                order.insert(0, i)
                if best is not None and margin <= best[0]:
                    break  # cannot beat the best so far
        if best is None or margin > best[0]:
            best = (margin, gains)
        if margin >= GAIN_MARGIN:
            chosen = gains
            break
    if chosen is None:
        assert best is not None
    gains = chosen if chosen is not None else best[1]
    if kind == "nftsm" and {"k1", "k2"} <= auto:
        gains = _nftsm_surface(run, gains, fixed_at)
    windows = run.windows(kind, gains)
    if "M_bar" in auto:
        # No window: the middle of the gap between the cases' windows (each end as far,
        # in ratio, from the M̄ it needs), or, if a case has none, the least unstable M̄.
        Mb = np.array([pick_in_window(*w.window) if w.window is not None
                       else math.sqrt(w.ends[0] * w.ends[1]) if w.ends is not None
                       else _least_unstable(run, kind, gains, i)
                       for i, w in enumerate(windows)])
        gains["M_bar"] = Mb.tolist()
        windows = _raise_on_coupled(run, kind, gains, windows)
        if kind == "tdc" and {"Kp", "Kd"} <= auto:
            windows = _faster_where_raised(run, gains, windows, base)
    if kind == "astmftsm_robust" and "k1_max" in auto:
        # No stable k1 at all (the linearised loop is unstable for every k1: e.g. an envelope
        # far tighter than the law can hold), or a derived ceiling below k1(0) (pinned, or
        # automatic and more than 6 dB under k1_crit): no ceiling above k1(0) can be derived;
        # k1 is held at its start and only adapts down (k1_max = k1(0), k1_init <= k1_max).
        crit = k1_ceiling(run, gains, rtol=0.02)
        ceiling = crit / K1_MARGIN
        if "k1_init" in auto and 0.0 < crit < GAIN_MARGIN * float(np.max(gains["k1_init"])):
            # The candidate's k1(0) is within 6 dB (GAIN_MARGIN, as on M̄) of the critical
            # k1: it starts K1_HEADROOM under the ceiling instead, so that k1 can rise. M̄
            # stays (its window only widens as k1(0) falls), and so does the ceiling (it
            # depends on M̄ and k3, not on k1(0)).
            gains["k1_init"] = max(ceiling / K1_HEADROOM, float(np.max(gains["mu"])))
            windows = run.windows(kind, gains)
        start = max(float(np.max(gains["k1_init"])), float(np.max(gains["mu"])))
        gains["k1_max"] = ceiling if ceiling >= start else start
    radius = run.coupled_radius(kind, gains)
    return Tuning(kind, gains, tuple(k for k in TUNABLE[kind] if k in auto), windows, radius,
                  run.amplitude)


def _nftsm_surface(run: RunModel, gains: dict[str, Any], fixed_at: Any) -> dict[str, Any]:
    """AST-NFTSM: per joint, the fastest surface k1 = k2 of :data:`_NFTSM_SURFACE` whose
    window (with the ρ1 chosen) leaves the margin :data:`GAIN_MARGIN`; the printed 1.4 if
    none does."""
    k1 = []
    for i in range(run.n):
        pick = 1.4
        for k in _NFTSM_SURFACE:
            if _margin(run.windows("nftsm", {**gains, "k1": k, "k2": k}, [i]),
                       fixed_at(i)) >= GAIN_MARGIN:
                pick = k
                break
        k1.append(pick)
    return {**gains, "k1": k1, "k2": list(k1)}


def _faster_where_raised(run: RunModel, gains: dict[str, Any], windows: list[JointWindow],
                         base: Mapping[str, Any]) -> list[JointWindow]:
    """TDC: a joint whose M̄ the coupled check raised takes the fastest ω whose lower edge
    still leaves that M̄ the margin :data:`GAIN_MARGIN` (the raise moved M̄ away from it).
    Updates ``gains``."""
    out = list(windows)
    for i, w in enumerate(windows):
        if "coupled arm" not in w.cases:
            continue
        m = float(gains["M_bar"][i])
        for cand in _candidates("tdc", {"Kp", "Kd"}, base):
            one = run.windows("tdc", {**base, **cand}, [i])[0]
            if one.ends is not None and m >= GAIN_MARGIN * one.ends[0]:
                if cand["Kp"] > gains["Kp"][i]:
                    gains["Kp"][i], gains["Kd"][i] = float(cand["Kp"]), float(cand["Kd"])
                    top = w.window[1] if w.window is not None else one.ends[1]
                    out[i] = JointWindow(w.joint, w.inertia, (one.ends[0], top),
                                         {**one.cases, "coupled arm": (one.ends[0], top)},
                                         (one.ends[0], top))
                break
    return out


def _raise_on_coupled(run: RunModel, kind: str, gains: dict[str, Any],
                      windows: list[JointWindow], steps: int = 3) -> list[JointWindow]:
    """Raise an automatic M̄ the free inertia held down, where the coupled arm allows it.

    A joint's upper edge is taken at the smallest inertia it may see, 1 / (M⁻¹)_ii (the other
    links free), which on some arms is far below what the coupled arm tolerates (the other
    links are held by their own cables and TDE). For each joint whose window over the held
    inertias M_ii alone would pick a larger M̄, try that M̄ (then ``steps`` values between it
    and the current one): take the first whose coupled linear loop at every sampled pose
    stays stable with M̄ × :data:`GAIN_MARGIN` on that joint (the margin kept on the coupled
    arm). Its window is widened to what the coupled check proved. Updates ``gains``."""
    Mb = np.array(gains["M_bar"], dtype=float)
    held = joint_windows(run.joint_names, run.J, run.m_range[:, 1:], run.k_s, run.d_s,
                         run.d_m, run.f_v, run.loops(kind, gains),
                         run.dt, _delay(gains), gains.get("tde_filter_hz"),
                         bool(gains.get("tde_averaged", False)))
    out = list(windows)
    for i, (w, h) in enumerate(zip(windows, held, strict=True)):
        if w.window is None or h.window is None:
            continue
        target = pick_in_window(*h.window)
        if target <= 1.05 * Mb[i]:
            continue
        for m in np.geomspace(target, Mb[i], steps + 1)[:-1]:
            trial = Mb.copy()
            trial[i] = m * GAIN_MARGIN
            if run.coupled_radius(kind, {**gains, "M_bar": trial.tolist()}) < 1.0:
                Mb[i] = m
                top = max(w.window[1], m * GAIN_MARGIN)
                out[i] = JointWindow(w.joint, w.inertia, (w.window[0], top),
                                     {**w.cases, "coupled arm": (w.window[0], top)},
                                     (w.window[0], top))
                break
    gains["M_bar"] = Mb.tolist()
    return out


def disturbance_problems(tuning: Tuning, run: RunModel, amplitude: np.ndarray,
                         omega: np.ndarray) -> list[str]:
    """One line per joint whose cosine disturbance (``amplitude`` [N·m] at ``omega``
    [rad/s]) exceeds what the joint can take inside its envelope.

    Criterion: the linear loop of :meth:`RunModel.error_gain` (the joint's inertia J + M_ii, its
    cable, the TDE and the law) turns a disturbance of amplitude A into a steady error of
    amplitude |G(e^(jωΔt))| A. That must stay below half the tightest envelope width c of the
    run (the other half for the transient of the move and the sliding-mode terms the linear
    model leaves out): the joint takes at most A_max = c / (2 |G|).
    """
    amplitude = np.abs(np.broadcast_to(np.asarray(amplitude, dtype=float), (run.n,)))
    omega = np.broadcast_to(np.asarray(omega, dtype=float), (run.n,))
    gain = run.error_gain(tuning.controller, tuning.gains, omega)
    out = []
    for i, w in enumerate(tuning.windows):
        c = run.width[i]
        if not np.isfinite(c) or amplitude[i] == 0 or not np.isfinite(gain[i]):
            continue
        a_max = c / (2.0 * gain[i])
        if amplitude[i] > a_max:
            out.append(f"joint {w.joint}: disturbance amplitude {amplitude[i]:.3g} N·m at "
                       f"{omega[i]:.3g} rad/s exceeds what it can take inside the envelope "
                       f"with {tuning.controller}: predicted error amplitude "
                       f"{gain[i] * amplitude[i]:.2g} rad against the tightest envelope width "
                       f"{c:.2g} rad (at most {a_max:.2g} N·m for J + M_ii = "
                       f"{w.inertia[1]:.3g} kg·m²)")
    return out


def evaluate(kind: str, run: RunModel, gains: Mapping[str, Any]) -> Tuning:
    """The windows and coupled check of gains as given (no choice made): what
    ``cdm-arm check`` reports for a scenario that pins its gains."""
    from .. import CONTROLLERS

    full = {**CONTROLLERS[kind].gains_class().as_dict(), **gains}
    windows = run.windows(kind, full)
    return Tuning(kind, full, (), windows, run.coupled_radius(kind, full), run.amplitude)
