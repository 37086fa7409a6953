"""``docs/scenario.md``, generated from the schema itself: the tables of
:mod:`cdm_arm.experiment.scenario` (every key, its type and whether it is required), the gains
dataclasses (``gains_class``) of :data:`cdm_arm.control.CONTROLLERS` (every gain and its
default), the transmission fields of :data:`cdm_arm.model.transmission.FIELDS` and the sweep
keys of :mod:`cdm_arm.runs.batch`; this module adds one doc line per key (unit, default where
the schema has none, meaning).

    python -m cdm_arm.scenario_doc --write     # rewrite docs/scenario.md
    python -m cdm_arm.scenario_doc --check     # exit 1: a key without doc line, a stale page

``tests/test_scenario_doc.py`` fails when a key is added to the schema without its doc line
here, when a doc line names a key the schema no longer has, or when the page is stale.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Iterator
from dataclasses import MISSING, fields
from pathlib import Path

from .model._routing_file import routing_doc_lines

__all__ = ["schema_keys", "gain_keys", "missing_docs", "stale_docs", "render", "DOC_PATH"]

#: The generated page.
DOC_PATH = Path(__file__).resolve().parent.parent / "docs" / "scenario.md"

# ---------------------------------------------------------------------- the doc lines
# key path -> (unit, default when the schema does not hold one, meaning). Bound keys are
# documented once for both sides ("envelope.<side>.<kind>.<key>"), disturbance keys per kind.
DOC: dict[str, tuple[str, str, str]] = {
    "name": ("", "", "Name of the scenario (report titles, the viewer)."),
    "description": ("", '""', "One line saying what the scenario is."),
    "arm": ("", "", "A URDF path (relative to this file) or an example-robot-data name "
            "(`ur5`, `panda`, ...; `cdm-arm check NAME` tells what loads)."),
    "transmission": ("", "the URDF's sidecar `<urdf stem>.transmission.toml`, else the default "
                     "rule", "A transmission or routing file (relative to this file), see below."),
    "duration": ("s", "", "Simulated time; a multiple of `control_period`."),
    "control_period": ("s", "0.001", "Δt: the controller's sampling period (zero-order hold on "
                       "τ_m), also TDE's delay."),
    "convergence_threshold": ("rad", "1e-4", "The |e| level of the convergence-time metric "
                              "(`metrics.json`, `result.metrics()`)."),
    "q0": ("trajectory.units", "q_d(0)", "Initial link positions, when the arm does not start "
           "on the reference (the initial error must be inside the envelope)."),
    "record_every": ("samples", "1", "Keep every N-th sample in `trajectory.npz` (long runs); "
                     "the metrics still see every sample."),
    "trajectory": ("", "", "The reference: one quintic per joint (docs/paper.md section 2)."),
    "envelope": ("", "unconstrained", "The error envelope −Ω_L(t) < e < Ω_H(t)."),
    "disturbance": ("", "none", "External torque τ_d(t) on the links."),
    "controllers": ("", "all three, default gains", "The controllers `cdm-arm compare` runs, "
                    "with gain overrides."),
    "faults": ("", "none", "Measurement noise and faults injected into every run."),
    "report": ("", "", "What the compare report contains."),
    "integrator": ("", "error-controlled ROS34PW2", "How the plant is integrated inside each "
                   "control period (both engines; docs/integrator.md)."),
    "inertia": ("", "repair up to 2 %, no geometry", "How link inertias the file writes "
                "unphysical or leaves out are made physical (docs/bring_your_own_arm.md, "
                "'Vendor files as they are')."),
    # [trajectory]
    "trajectory.units": ("", '"rad"', '`"rad"` or `"deg"`: the unit of q0, q1, v0, a0 here '
                         "and of the top-level q0 (degrees apply to revolute joints; a "
                         "prismatic joint's values are metres whatever the units)."),
    "trajectory.t0": ("s", "0", "Start of the move; q_d is held at q0 before it."),
    "trajectory.t1": ("s", "", "End of the move; q_d is held at q1 after it."),
    "trajectory.q0": ("units", "", "Start position (one number, or one per joint)."),
    "trajectory.q1": ("units", "", "End position."),
    "trajectory.v0": ("units/s", "0", "Start velocity (the end velocity is 0)."),
    "trajectory.a0": ("units/s²", "0", "Start acceleration (the end acceleration is 0)."),
    # [envelope]
    "envelope.units": ("", '"rad"', "Unit of the bounds' a, c and value (`\"deg\"` applies "
                       "to revolute joints; a prismatic joint's are metres)."),
    "envelope.low": ("", "", "Ω_L, the bound below: e > −Ω_L. Same keys as `high`."),
    "envelope.high": ("", "", "Ω_H, the bound above: e < Ω_H."),
    "envelope.<side>.exponential.kind": ("", "", '`"exponential"`: Ω = a e^(−b t) + c (the '
                                         "paper's form)."),
    "envelope.<side>.exponential.a": ("units", "", "Initial excess a (finite, >= 0, at most "
                                      "1e6 rad)."),
    "envelope.<side>.exponential.b": ("1/s", "", "Decay rate b (finite, >= 0)."),
    "envelope.<side>.exponential.c": ("units", "", "Final width c (at least 1e-8 rad, at most "
                                      "1e6 rad; `inf`: the joint unconstrained)."),
    "envelope.<side>.constant.kind": ("", "", '`"constant"`: Ω = value.'),
    "envelope.<side>.constant.value": ("units", "", "The constant width (at least 1e-8 rad, "
                                       "at most 1e6 rad)."),
    "envelope.<side>.none.kind": ("", "", '`"none"`: unconstrained (Ω = ∞; both sides must '
                                  "be none for a joint)."),
    # [disturbance]
    "disturbance.cosine.kind": ("", "", '`"cosine"`: τ_d = amplitude cos(omega t + phase) + '
                                "offset, per joint."),
    "disturbance.cosine.amplitude": ("N·m", "", "Amplitude (one number, or one per joint)."),
    "disturbance.cosine.omega": ("rad/s", "", "Angular frequency."),
    "disturbance.cosine.phase": ("rad", "0", "Phase."),
    "disturbance.cosine.offset": ("N·m", "0", "Constant part."),
    "disturbance.none.kind": ("", "", '`"none"`: no disturbance.'),
    # [faults]
    "faults.noise_std": ("rad", "0", "Std of Gaussian encoder noise on the measured q (one "
                         "number, or one per joint); q̇ is measured clean."),
    "faults.seed": ("", "none (fresh noise)", "Seed of the noise generator (integer >= 0)."),
    "faults.torque_limit": ("N·m", "none", "Saturation of the applied motor torque."),
    "faults.payload_change": ("[s, kg]", "none", "`[t, m]`: a point payload m at the end "
                              "effector from time t on."),
    "faults.stiffness_drop": ("[s, factor]", "none", "`[t, f]`: every cable stiffness times f "
                              "from time t on."),
    "faults.dropped_samples": ("sample indices", "[]", "Commands lost: the drive holds the "
                               "previous torque."),
    "faults.delayed_samples": ("sample indices", "[]", "Measurements one period late."),
    # [tde]
    "tde": ("", "the paper's form for all (plain, L = 1)", "The one time-delay estimator "
            "every TDE-based controller uses (a controller's own `tde_*` gain overrides it on "
            "purpose, and compare, sweep and the report then print `unequal estimators: ...`)."),
    "tde.delay_steps": ("control periods", "1", "L, the delay of the estimate (integer >= 1, "
                        "shorter than the run); sets `tde_delay_steps` of every controller."),
    "tde.averaged": ("", "false", "true: the torque averaged over the two periods the second "
                     "difference spans (`tde_averaged`); on a rigid joint the plain form has "
                     "a pole at z = −1 for every M̄ when L is even."),
    "tde.filter_hz": ("Hz", "none", "Cut-off of the first-order low-pass on the acceleration "
                      "estimate (`tde_filter_hz`), below the Nyquist frequency."),
    "tde.startup": ("s", "(L + 1) Δt", "T_s of eq. (15): f̂ = τ before it (`tde_startup`), "
                    "shorter than the run."),
    # [inertia]
    "inertia.repair": ("fraction", "0.02", "Largest triangle-inequality deficit (λ_max − λ_a − "
                       "λ_b over λ_max of a link) repaired to the nearest physical inertia, "
                       "with a notice; beyond it the arm is refused with the numbers; 0: no "
                       "repair; at most 0.25."),
    "inertia.from_geometry": ("", "false", "Links with no `<inertial>`, mass 0 or all moments 0 "
                              "get the inertia of their collision (else visual) shapes: box, "
                              "cylinder, sphere, mesh (trimesh); the file's mass is kept when "
                              "given; a notice per link."),
    "inertia.density": ("kg/m³", "1000", "Uniform density of `from_geometry` (the mass of a "
                        "link that has none is density × volume)."),
    # [integrator]
    "integrator.method": ("", '"ros34pw2"', 'Rosenbrock tableau: `"ros34pw2"`, `"ros3pw"` '
                          '(W-methods), `"rodas4"`, `"rodas3"`, `"ros4"`; or Adams `"abm6"`.'),
    "integrator.rtol": ("", "1e-5", "Relative tolerance of the error-controlled sub-steps."),
    "integrator.atol": ("rad, rad/s", "1e-5", "Absolute tolerance of the error-controlled "
                        "sub-steps, on positions and velocities."),
    "integrator.substeps": ("", "none (error control)", "Fixed-step mode instead: this many "
                            "equal steps per control period (no rtol / atol then), at most "
                            "1000 (`cdm_arm.plant.MAX_SUBSTEPS`: h = Δt / 1000 is already "
                            "far finer than any tableau needs; more only multiplies the "
                            "cost)."),
    "integrator.jacobian_reuse": ("steps", "50 (W-methods), 0 (others)", "Most steps the "
                                  "link derivatives ∂q̈/∂q, ∂q̈/∂q̇ of the Jacobian serve (M⁻¹ "
                                  "and the cable and friction terms are new every step; a "
                                  "rejected sub-step renews them); 0: an exact Jacobian every "
                                  "step. Above 1 only with a W-method."),
    # [report]
    "report.paper_claims": ("", "false", "Check the paper's claims in the compare report "
                            "(the paper's case and its variants; needs astmftsm and nftsm)."),
    # [controllers.<label>]
    "controllers.<label>.type": ("", "the label", "The controller a labelled variant runs "
                                 "(`[controllers.astmftsm_lpf]` with `type = \"astmftsm\"`)."),
}

# Gain doc lines: "<controller>.<gain>" or, for a gain every controller shares, "*.<gain>".
GAIN_DOC: dict[str, tuple[str, str]] = {
    "*.M_bar": ("kg·m²", "M̃ (M̄): the constant inertia of TDE's lumped model (paper: 0.12); "
                "must sit inside TDE's stable window for the arm."),
    "*.tde_startup": ("s", "T_s of eq. (15): TDE's acceleration is 0 until then (default "
                      "(L + 1) Δt)."),
    "*.tde_filter_hz": ("Hz", "Cut-off of a first-order low-pass filter on TDE's acceleration "
                        "(noise); off when unset."),
    "*.tde_delay_steps": ("control periods", "L, TDE's delay (1: the paper's Δt)."),
    "*.tde_averaged": ("", "true: TDE pairs q̈(t − LΔt) with the torque averaged over the two "
                       "periods the second difference spans (removes the z = −1 pole of "
                       "L >= 2) [choice]."),
    "astmftsm.k3": ("", "k_q3 of ξ1, ξ2 (Table 2: 8)."),
    "astmftsm.k1_rate": ("", "k̄1, adaptation rate of k1 (Table 2's \"k_q1 = 10\")."),
    "astmftsm.epsilon": ("", "ε of the adaptive law: k1 grows while ‖S‖ > ε (Table 2: 0.01)."),
    "astmftsm.eta_q": ("", "η_q = k2 / k1 (Table 2: 1)."),
    "astmftsm.varpi": ("s", "ϖ, weight of the velocity error in S = η + ϖ e_ω (Table 2: 2)."),
    "astmftsm.mu": ("", "μ, the floor of k1 (Table 2: 0.2); at most k1_init."),
    "astmftsm.k1_init": ("", "k1(0), not given by the paper [choice]."),
    "astmftsm.decoupled": ("", "true: one adaptive gain and norm per joint instead of the "
                           "Euclidean norm over the joints."),
    "astmftsm.barrier": ("", "false: no barrier transform (η = e, γ = 1, η_Ω = 0), the "
                         "ablation of the envelope; the run still stops outside it."),
    "astmftsm_robust.k1_max": ("", "Ceiling of k1 (`inf`: none, the paper's law); automatic: "
                               "the critical k1 of the linearised loop / 4 (12 dB: k1 adapts "
                               "both ways when k1(0) is below it); at least k1_init. The implicit "
                               "multivariable form (the default) takes one value of each "
                               "adaptive gain for every joint."),
    "astmftsm_robust.implicit": ("", "Semi-implicit step: backward Euler on k1 ξ1 (no infinite "
                                 "slope at S = 0), the integral forward Euler on the measured "
                                 "S (keeps its accuracy). `false`: the paper's explicit form."),
    "astmftsm_robust.implicit_integral": ("", "The integral implicit too (needs `implicit`): "
                                          "a one-step deadbeat near S = 0, the least chatter, "
                                          "O(h): post-move error 2-3x the paper law's."),
    "astmftsm_robust.conditioned": ("", "Conditioned integral (no wind-up while clipped)."),
    "astmftsm_robust.guard": ("", "k1's ceiling halved while the band-passed command grows."),
    "nftsm.k1": ("1/s", "Surface gain on e."),
    "nftsm.k2": ("", "Surface gain on sig(e)^α."),
    "nftsm.alpha": ("", "α, the terminal exponent (0 < α < 1)."),
    "nftsm.Delta": ("rad", "Δ, where β switches to its quadratic form."),
    "nftsm.eta": ("", "η, growth of ρ1 at its floor."),
    "nftsm.omega": ("", "ω, adaptation rate of ρ1."),
    "nftsm.mu": ("", "μ, the |s| threshold of the adaptation."),
    "nftsm.rho1_min": ("", "Floor of ρ1 (at most rho1_max)."),
    "nftsm.rho1_max": ("", "Ceiling of ρ1 (at least rho1_min and rho1_init)."),
    "nftsm.theta": ("", "θ of ρ2 = 2θρ1 + 4θ²."),
    "nftsm.rho1_init": ("", "ρ1(0), not printed [choice: ρ1min]."),
    "tdc.Kp": ("1/s²", "K_P of the PD error dynamics [choice: 100]."),
    "tdc.Kd": ("1/s", "K_D [choice: 20, critically damped with K_P]."),
}

TRANSMISSION_DOC: dict[str, str] = {
    "motor_inertia": "J, rotor inertia reflected to the joint (> 0).",
    "motor_damping": "d_m, motor viscous damping.",
    "cable_damping": "d_s, cable damping.",
    "cable_stiffness": "k_s, cable stiffness (> 0).",
    "viscous_friction": "F_v, link-side viscous friction.",
    "coulomb_friction": "F_c, link-side Coulomb friction level.",
    "coulomb_velocity": "v_s, velocity scale of the smooth Coulomb term F_c tanh(q̇ / v_s) (> 0).",
}

SWEEP_DOC: dict[str, tuple[str, str]] = {
    "name": ("file stem", "Name of the sweep (default output folder `out/<name>`)."),
    "description": ('""', "One line saying what the sweep is."),
    "scenario": ("", "The scenario file it varies (relative to this file)."),
    "controllers": ("the scenario's", "Controllers to run (the same variations for each)."),
    "runs": ("100", "Runs per controller."),
    "seed": ("0", "Seed of the draws."),
    "chunk_size": ("automatic", "Variations per engine call (a chunk is one task); a chunk "
                   "may take at most 1 GiB of engine memory (`cdm_arm.runs.batch."
                   "CHUNK_MEMORY_LIMIT`, and its share of the available memory), estimated "
                   "before any run: an automatic size fits, a larger one is refused. Chunks "
                   "are streamed to the workers, two per worker queued at a time."),
    "sample": ("{}", "Distributions of the variation fields below."),
    "gains": ("{}", "`[gains.<controller>]`: distributions of that controller's gains."),
    "tde": ("the scenario's `[tde]`", "The one estimator of every controller of the sweep "
            "(the keys of a scenario's `[tde]`); it replaces the scenario's."),
}

VARIATION_DOC: dict[str, tuple[str, str]] = {
    "payload": ("kg", "Point mass at the end effector."),
    "mass_scale": ("", "Factor on every link mass and inertia."),
    "stiffness_scale": ("", "Factor on every cable stiffness k_s."),
    "damping_scale": ("", "Factor on every cable damping d_s."),
    "disturbance_amplitude": ("N·m", "Amplitude of τ_d = A cos(ω t) (replaces the scenario's)."),
    "disturbance_omega": ("rad/s", "ω of the disturbance."),
    "noise_std": ("rad", "Encoder noise on the measured q."),
    "tde_delay_steps": ("control periods", "TDE delay L (integer >= 1)."),
}


# ---------------------------------------------------------------------- the schema's keys
def _tables() -> Iterator[tuple[str, dict[str, tuple[str, bool]]]]:
    """(prefix, schema table) of every table of a scenario file, bounds and disturbances per
    kind."""
    from .experiment import schema as sc

    yield "", sc._TOP  # noqa: SLF001 - the schema lives there
    yield "trajectory.", sc._TRAJ  # noqa: SLF001
    yield "envelope.", sc._ENV  # noqa: SLF001
    for kind, table in sc._BOUND.items():  # noqa: SLF001
        yield f"envelope.<side>.{kind}.", table
    for kind, table in sc._DIST.items():  # noqa: SLF001
        yield f"disturbance.{kind}.", table
    yield "faults.", sc._FAULTS  # noqa: SLF001
    yield "integrator.", sc._INTEGRATOR  # noqa: SLF001
    yield "tde.", sc._TDE  # noqa: SLF001
    yield "inertia.", sc._INERTIA  # noqa: SLF001
    report = getattr(sc, "_REPORT", None)
    if report is not None:
        yield "report.", report


def schema_keys() -> dict[str, tuple[str, bool]]:
    """Every key path of a scenario file (gains aside) -> (type, required)."""
    out = {f"{prefix}{key}": spec for prefix, table in _tables() for key, spec in table.items()}
    out["controllers.<label>.type"] = ("string", False)
    return out


def gain_keys() -> dict[str, dict[str, object]]:
    """controller -> {gain: default} of every gains dataclass."""
    from .control import CONTROLLERS

    out: dict[str, dict[str, object]] = {}
    for name, cls in CONTROLLERS.items():
        gains = cls.gains_class
        out[name] = {} if gains is None else {
            f.name: (f.default if f.default is not MISSING else None) for f in fields(gains)}
    return out


def _gain_doc(controller: str, gain: str) -> tuple[str, str] | None:
    """The doc line of a gain: the controller's own, else that of the controller whose gains
    class it extends (a variant law inherits its gains' meanings), else the shared one."""
    from .control import CONTROLLERS

    own = GAIN_DOC.get(f"{controller}.{gain}")
    if own is not None:
        return own
    gains = getattr(CONTROLLERS.get(controller), "gains_class", None)
    for base, cls in CONTROLLERS.items():
        other = getattr(cls, "gains_class", None)
        if base != controller and other is not None and gains is not None \
                and issubclass(gains, other) and f"{base}.{gain}" in GAIN_DOC:
            return GAIN_DOC[f"{base}.{gain}"]
    return GAIN_DOC.get(f"*.{gain}")


def _tunable() -> dict[str, tuple[str, ...]]:
    """controller -> its gains that a scenario derives when not given (``tuning.TUNABLE``)."""
    try:
        from .control.tuning import TUNABLE
    except ImportError:
        return {}
    return dict(TUNABLE)


def _sweep_keys() -> tuple[tuple[str, ...], tuple[str, ...]]:
    from .runs import sweep

    return tuple(sweep._SWEEP_KEYS), tuple(sweep._VAR_FIELDS)  # noqa: SLF001


def missing_docs() -> list[str]:
    """Keys of the schema without a doc line here (each one a failure of the test)."""
    from .model.transmission import FIELDS

    missing = [k for k in schema_keys() if k not in DOC]
    missing += [f"controllers.{c}.{g}" for c, gains in gain_keys().items() for g in gains
                if _gain_doc(c, g) is None]
    missing += [f"transmission: joints.<joint>.{f}" for f in FIELDS if f not in TRANSMISSION_DOC]
    sweep, variation = _sweep_keys()
    missing += [f"sweep: {k}" for k in sweep if k not in SWEEP_DOC]
    missing += [f"sweep: sample.{k}" for k in variation if k not in VARIATION_DOC]
    return missing


def stale_docs() -> list[str]:
    """Doc lines here for keys the schema no longer has."""
    from .model.transmission import FIELDS

    keys = schema_keys()
    gains = gain_keys()
    stale = [k for k in DOC if k not in keys]
    for k in GAIN_DOC:
        ctrl, gain = k.split(".", 1)
        owners = list(gains) if ctrl == "*" else [ctrl]
        if not any(gain in gains.get(c, {}) for c in owners):
            stale.append(f"gain {k}")
    stale += [f"transmission {f}" for f in TRANSMISSION_DOC if f not in FIELDS]
    sweep, variation = _sweep_keys()
    stale += [f"sweep {k}" for k in SWEEP_DOC if k not in sweep]
    stale += [f"sweep sample.{k}" for k in VARIATION_DOC if k not in variation]
    return stale


# ---------------------------------------------------------------------- the page
def _cell(text: object) -> str:
    return str(text).replace("|", "\\|")


def _fmt_default(value: object) -> str:
    if value is None:
        return "unset"
    if isinstance(value, bool):
        return str(value).lower()
    return f"{value:g}" if isinstance(value, float) else str(value)


def _key_rows(prefix: str, table: dict[str, tuple[str, bool]]) -> list[str]:
    rows = ["| key | type | required | unit | default | meaning |", "|---|---|---|---|---|---|"]
    for key, (kind, required) in table.items():
        unit, default, meaning = DOC.get(f"{prefix}{key}", ("?", "?", "**undocumented**"))
        rows.append("| " + " | ".join(_cell(x) for x in (
            f"`{key}`", kind, "yes" if required else "no", unit, "" if required else default,
            meaning)) + " |")
    return rows


def render() -> str:
    """The text of docs/scenario.md."""
    from .experiment import schema as sc
    from .model.transmission import FIELDS

    out = [
        "# Scenario files: the reference",
        "",
        "<!-- Generated by `python -m cdm_arm.scenario_doc --write` from the schema in",
        "cdm_arm/experiment/scenario.py, the gains dataclasses of cdm_arm/control and the doc",
        "lines of cdm_arm/scenario_doc.py. Do not edit by hand: tests/test_scenario_doc.py",
        "checks it. -->",
        "",
        "A scenario is a TOML file: the arm, the reference, the envelope, the disturbance, the "
        "timing, the controllers and their gains, faults. Every key is checked before anything "
        "runs: an unknown key, a wrong type or a missing required key is an error naming the "
        "file and the key path (`envelope.low.a`); `cdm-arm check FILE.toml` checks a file "
        "without running it. Paths are relative to the file. Numbers that are per joint take "
        "one number (every joint) or a list of one number per joint. Examples: "
        "`benchmarks/paper_2dof.toml` (the paper's case), `tests/data/arm3/scenario.toml` "
        "(a small arm with its own transmission file). The equations behind each key are in "
        "[paper.md](paper.md).",
        "",
        "## Top level",
        "",
        *_key_rows("", sc._TOP),  # noqa: SLF001
        "",
        "## `[trajectory]`",
        "",
        "q_d(t): a quintic per joint from (q0, v0, a0) at t0 to (q1, 0, 0) at t1, held after "
        "t1.",
        "",
        *_key_rows("trajectory.", sc._TRAJ),  # noqa: SLF001
        "",
        "## `[envelope]`, `[envelope.low]`, `[envelope.high]`",
        "",
        "The envelope −Ω_L(t) < e(t) < Ω_H(t), per joint. `e(0)` must be inside it, and "
        "q_d − Ω_L, q_d + Ω_H within the joint limits (checked before the run). Without "
        "`[envelope]` every joint is unconstrained (AST-MFTSM's barrier becomes η = e).",
        "",
        *_key_rows("envelope.", sc._ENV),  # noqa: SLF001
        "",
    ]
    for kind, table in sc._BOUND.items():  # noqa: SLF001
        out += [f"`kind = \"{kind}\"` (either side):", "",
                *_key_rows(f"envelope.<side>.{kind}.", table), ""]
    out += ["## `[disturbance]`", ""]
    for kind, table in sc._DIST.items():  # noqa: SLF001
        out += [f"`kind = \"{kind}\"`:", "", *_key_rows(f"disturbance.{kind}.", table), ""]
    out += ["## `[faults]`", "", "Injected into every run of the scenario (all optional, "
            "seeded).", "", *_key_rows("faults.", sc._FAULTS), ""]  # noqa: SLF001
    out += ["## `[tde]`: one estimator for every controller", "",
            "The time-delay estimator is a property of the experiment, not of one law: every "
            "TDE-based controller (all four) takes these settings, unless its own table sets "
            "a `tde_*` gain (an explicit override, reported as `unequal estimators: ...` by "
            "compare, sweep and their reports). A sweep file may carry a `[tde]` table of its "
            "own, which replaces the scenario's for every controller "
            "(`benchmarks/robustness_2dof.toml`: averaged).", "",
            *_key_rows("tde.", sc._TDE), ""]  # noqa: SLF001
    out += ["## `[integrator]`", "", "The plant's integrator in both engines (all optional). By "
            "default each control period (torques held) is covered by error-controlled "
            "Rosenbrock sub-steps, as many as `rtol` / `atol` need (most periods: one); "
            "`substeps = N` takes N equal steps instead. `metrics.json` records the sub-steps "
            "taken (`meta.integrator`).", "",
            *_key_rows("integrator.", sc._INTEGRATOR), ""]  # noqa: SLF001
    out += ["## `[inertia]`", "", "How the loader makes link inertias physical (all "
            "optional; every change is a notice naming the link and the numbers).", "",
            *_key_rows("inertia.", sc._INERTIA), ""]  # noqa: SLF001
    report = getattr(sc, "_REPORT", None)
    if report is not None:
        out += ["## `[report]`", "", *_key_rows("report.", report), ""]
    out += [
        "## `[controllers.<label>]`: controllers and gains",
        "",
        "Each table names a controller that `cdm-arm compare` runs, in file order (no table: "
        "all three with their defaults). The label is a controller's name, or a label of your "
        "own with `type` naming the controller (a variant: `[controllers.astmftsm_lpf]`, "
        "`type = \"astmftsm\"`, `tde_filter_hz = 30.0`). The other keys override gains; every "
        "gain takes one number or one per joint. Defaults below (the paper's values where it "
        "gives them; docs/paper.md sections 5 and 6; `benchmarks/paper_2dof.toml` pins them).",
        "",
        *_key_rows("controllers.<label>.", {"type": ("string", False)}),
        "",
    ]
    titles = {"astmftsm": "AST-MFTSM, the paper's controller", "nftsm": "AST-NFTSM, the "
              "paper's baseline", "tdc": "TDC, classical time-delay control",
              "astmftsm_robust": "AST-MFTSM made robust (the paper's law with five fixes, "
              "each a gain; `cdm_arm/control/astmftsm_robust.py`)"}
    tunable = _tunable()
    if tunable:
        out += [
            "**Automatic gains.** The gains marked *auto* below are derived from the arm, the "
            "reference, the envelope and the control period (`cdm_arm/control/tuning/`: the "
            "stable window of M̄ per joint from the sampled two-mass joint closed with TDE, and "
            "gains inside it) when the file does not give them or gives `\"auto\"`; give a number "
            "to pin one. `cdm-arm check FILE.toml` prints the chosen values and windows, and "
            "warns when a pinned M̄ is outside its joint's window. The number after *auto* is "
            "the default of the gains dataclass (Python, `make_controller`).",
            "",
        ]
    for ctrl, gains in gain_keys().items():
        out += [f"### `{ctrl}`: {titles.get(ctrl, ctrl)}", "",
                "| gain | unit | default | meaning |", "|---|---|---|---|"]
        for gain, default in gains.items():
            unit, meaning = _gain_doc(ctrl, gain) or ("?", "**undocumented**")
            shown = _fmt_default(default)
            if gain in tunable.get(ctrl, ()):
                shown = f"*auto* ({shown})"
            out.append("| " + " | ".join(_cell(x) for x in (
                f"`{gain}`", unit, shown, meaning)) + " |")
        out.append("")
    out += [
        "## Transmission files",
        "",
        "The cable transmission of an arm: one table per joint, keyed by joint name "
        "(`[joints.shoulder]`), every joint of the arm present, every field required. "
        "Found as the URDF's sidecar `<urdf stem>.transmission.toml`, or named by the "
        "scenario's `transmission` key; without one a documented default rule is used, with "
        "a warning (`Transmission.default_for`). A top-level `description` string is allowed. "
        "Example: `urdf/cable_arm_2dof.transmission.toml` (the paper's Table 1).",
        "",
        "| field | unit | meaning |", "|---|---|---|",
    ]
    for name, (unit, _positive) in FIELDS.items():
        meaning = TRANSMISSION_DOC.get(name, "**undocumented**")
        out.append(f"| `{name}` | {unit} | {_cell(meaning)} |")
    out += routing_doc_lines()
    sweep, variation = _sweep_keys()
    out += [
        "",
        "## Sweep files (`cdm-arm sweep`)",
        "",
        "A Monte Carlo sweep of one scenario; example `benchmarks/robustness_2dof.toml`. A "
        "distribution is a number (fixed), `{uniform = [lo, hi]}`, `{loguniform = [lo, hi]}`, "
        "`{normal = [mean, std]}` or `{choice = [...]}`; the same draws for every controller.",
        "",
        "| key | default | meaning |", "|---|---|---|",
    ]
    for key in sweep:
        default, meaning = SWEEP_DOC.get(key, ("?", "**undocumented**"))
        out.append(f"| `{key}` | {_cell(default)} | {_cell(meaning)} |")
    out += ["", "`[sample]` fields:", "", "| field | unit | meaning |", "|---|---|---|"]
    for key in variation:
        unit, meaning = VARIATION_DOC.get(key, ("?", "**undocumented**"))
        out.append(f"| `{key}` | {unit} | {_cell(meaning)} |")
    return "\n".join(out) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m cdm_arm.scenario_doc",
                                 description="Write or check docs/scenario.md.")
    ap.add_argument("--write", action="store_true", help="rewrite docs/scenario.md")
    ap.add_argument("--check", action="store_true", help="exit 1 if it is stale")
    args = ap.parse_args(argv)
    problems = [f"no doc line for {k}" for k in missing_docs()]
    problems += [f"doc line for a key the schema does not have: {k}" for k in stale_docs()]
    for p in problems:
        print(f"scenario_doc: {p} (add it in cdm_arm/scenario_doc.py)", file=sys.stderr)
    text = render()
    if args.write and not problems:
        DOC_PATH.write_text(text, encoding="utf-8")
        print(f"wrote {DOC_PATH}")
    if args.check:
        current = DOC_PATH.read_text(encoding="utf-8") if DOC_PATH.is_file() else ""
        if current != text:
            problems.append("stale")
            print(f"scenario_doc: {DOC_PATH} is stale: python -m cdm_arm.scenario_doc --write",
                  file=sys.stderr)
    if not (args.write or args.check):
        sys.stdout.write(text)
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
