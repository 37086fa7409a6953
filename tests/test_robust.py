"""The robust AST-MFTSM (issue 11): every switch off is the paper's law; each option runs the
same in both engines; the implicit super-twisting step solves its equation; the conditioned
integral is redone only when the plant received something else; k1 stays under its ceiling;
the barrier ablation."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cdm_arm.control import AstMftsm, AstMftsmGains, make_controller
from cdm_arm.control.astmftsm import xi_terms
from cdm_arm.control.astmftsm_robust import PARAMS, _implicit_step, st_solve
from cdm_arm.control.tuning import k1_ceiling
from cdm_arm.engine import simulate_fast
from cdm_arm.errors import ScenarioError
from cdm_arm.experiment.scenario import load_scenario
from cdm_arm.simulation.closed_loop import Faults, simulate

from .test_control import _obs
from .test_law import PAPER

ALL_OFF = {"k1_max": None, "tde_averaged": False, "implicit": False, "conditioned": False}


@pytest.fixture(scope="module")
def inputs():
    inp = load_scenario(PAPER).simulation_inputs("astmftsm")
    return {**inp, "duration": 0.25}


def _run(inputs, name, gains, engine=simulate_fast, **extra):
    arm = inputs["arm"]
    ctrl = make_controller(name, arm.n_joints, inputs["dt"], gains)
    return engine(**{**inputs, **extra, "controller": ctrl}, progress=False)


def test_every_switch_off_is_the_paper_law(inputs) -> None:
    a = _run(inputs, "astmftsm", {})
    b = _run(inputs, "astmftsm_robust", ALL_OFF)
    np.testing.assert_array_equal(a.q, b.q)
    np.testing.assert_array_equal(a.tau_m, b.tau_m)


SAT = Faults(torque_limit=[1.2, 0.5], noise_std=1e-6, seed=3)


@pytest.mark.parametrize(("gains", "faults"), [
    ({}, None),
    ({"implicit": False}, None),
    ({"barrier": False}, None),
    ({"decoupled": True, "tde_delay_steps": 2}, None),
    ({"conditioned": True}, SAT),                    # implicit, under saturation
    ({"conditioned": True, "implicit": False}, SAT),  # explicit
    ({"conditioned": True, "decoupled": True, "k1_max": None}, SAT),
    ({}, SAT),
])
def test_both_engines_run_every_option_alike(inputs, gains, faults) -> None:
    extra = {} if faults is None else {"faults": faults}
    fast = _run(inputs, "astmftsm_robust", gains, **extra)
    ref = _run(inputs, "astmftsm_robust", gains, engine=simulate, **extra)
    assert len(fast.t) == len(ref.t) == 251
    assert np.abs(fast.q - ref.q).max() < 1e-10
    np.testing.assert_allclose(fast.tau_m, ref.tau_m, rtol=0, atol=1e-6)
    if faults is not None:  # the run did saturate
        assert np.any(np.abs(fast.tau_m[:, 0]) == 1.2)


def test_barrier_ablation_both_controllers_both_engines(inputs) -> None:
    for name in ("astmftsm", "astmftsm_robust"):
        on, off = _run(inputs, name, {}), _run(inputs, name, {"barrier": False})
        assert np.abs(on.q - off.q).max() > 0  # the barrier does something
        ref = _run(inputs, name, {"barrier": False}, engine=simulate)
        assert np.abs(off.q - ref.q).max() < 1e-10


def test_barrier_ablation_sliding_variable() -> None:
    """barrier = false: S = e + ϖ e_ω exactly (η = e, γ = 1)."""
    c = AstMftsm(2, 1e-3, AstMftsmGains(barrier=False))
    c.reset(np.zeros(2), np.zeros(2))
    obs = _obs(2, 0.1)
    c.compute(obs)
    e, ew = obs.q - obs.ref.q, obs.dq - obs.ref.dq
    np.testing.assert_allclose(c.diagnostics()["S"], e + 2.0 * ew, rtol=1e-15)


@pytest.mark.parametrize("decoupled", [False, True])
@pytest.mark.parametrize("seed", range(3))
def test_implicit_step_solves_its_equation(decoupled: bool, seed: int) -> None:
    """S⁺ + h k1 ξ1(S⁺) + h² k2 ξ2(S⁺) = w, with the set-valued term in ½ 𝔹 at S⁺ = 0."""
    rng = np.random.default_rng(seed)
    n, h, k3 = 3, 1e-3, np.full(3, 8.0)
    k1 = np.full(n, 10.0) if not decoupled else rng.uniform(1, 20, n)
    k2 = 1.3 * k1
    for scale in (1e-9, 1e-6, 1e-3, 1.0):
        w = rng.normal(size=n) * scale
        S, xi2 = np.empty(n), np.empty(n)
        _implicit_step(w, k1, k2, k3, h, 1.0, decoupled, S, xi2)
        tot = math.sqrt(np.sum(S * S))
        x1 = np.array([xi_terms(S[j], abs(S[j]) if decoupled else tot, k3[j])[0]
                       for j in range(n)])
        np.testing.assert_allclose(S + h * k1 * x1 + h * h * k2 * xi2, w, rtol=1e-9,
                                   atol=1e-15)
        if np.all(S == 0):  # the set-valued term: |½ ν| <= ½
            assert np.all(np.abs(xi2) <= 0.5 + 1e-12) if decoupled else \
                np.linalg.norm(xi2) <= 0.5 + 1e-12
        else:
            x2 = np.array([xi_terms(S[j], abs(S[j]) if decoupled else tot, k3[j])[1]
                           for j in range(n)])
            nz = S != 0
            np.testing.assert_allclose(xi2[nz], x2[nz], rtol=1e-9)


def test_st_solve_roots() -> None:
    r, lam = st_solve(5.0, 2.0, 3.0, 1.0)
    assert lam == 1.0 and abs(2 * r * r + 3 * r + 1 - 5.0) < 1e-12
    assert st_solve(0.5, 2.0, 3.0, 1.0) == (0.0, 0.5)
    r, _ = st_solve(4.0, 0.0, 2.0, 0.0)
    assert r == 2.0


@pytest.mark.parametrize("implicit", [True, False])
def test_conditioning_only_when_the_plant_got_something_else(implicit: bool) -> None:
    n = 2
    c = make_controller("astmftsm_robust", n, 1e-3, {"implicit": implicit,
                                                     "conditioned": True})
    c.reset(np.zeros(n), np.zeros(n))
    obs = _obs(n, 0.1)
    tau = c.compute(obs)
    before = c.X.copy()
    c.applied(tau)  # received as commanded: nothing changes
    np.testing.assert_array_equal(c.X, before)
    z_cmd = c.z
    clipped = np.clip(tau, -1e-3, 1e-3)
    c.applied(clipped)
    z_sat = c.z
    assert np.all(z_sat != z_cmd)
    # The realizable input: the law with z_sat's step would have commanded `clipped`: the
    # integral moved towards it (it got less than asked, so z moves against the command).
    assert np.all(np.sign(z_sat - z_cmd) == -np.sign(tau - clipped))
    # Unconditioned: the applied torque only reaches the TDE.
    u = make_controller("astmftsm_robust", n, 1e-3, {"implicit": implicit,
                                                     "conditioned": False})
    u.reset(np.zeros(n), np.zeros(n))
    u.compute(obs)
    u.applied(clipped)
    np.testing.assert_array_equal(u.z, z_cmd)


@pytest.mark.parametrize("implicit", [True, False])
def test_the_conditioned_step_uses_the_realizable_sliding_variable(implicit: bool) -> None:
    """After a clipped sample the integral steps with the S_r for which the law (its own
    discretisation) would have commanded exactly the clipped torque: S_r found here by a
    root finder on the law's equations, independently of the closed form in ``applied``."""
    from scipy.optimize import fsolve

    from cdm_arm.control.astmftsm_robust import STATE

    n, h = 2, 1e-3
    c = make_controller("astmftsm_robust", n, h, {"implicit": implicit, "conditioned": True})
    c.reset(np.zeros(n), np.zeros(n))
    for k in range(3):
        tau = c.compute(_obs(n, 0.1 + k * h))
        c.applied(tau)
    tau = c.compute(_obs(n, 0.1 + 3 * h))
    base = len(c.X) - STATE.size(n)

    def state(name: str) -> np.ndarray:
        o = base + STATE.offset(name, n)
        return c.X[o:o + n].copy()

    z_k, beta1, k1 = state("z_k"), state("beta1"), state("k1_used")
    k3, alpha = c.k3, c.varpi / c.M_bar
    k2 = c.adaptation["eta_q"] * k1
    clipped = 0.5 * tau
    c.applied(clipped)
    v_a = alpha * clipped + beta1

    def xi(S: np.ndarray, which: int) -> np.ndarray:
        tot = math.sqrt(np.sum(S * S))
        return np.array([xi_terms(S[j], tot, k3[j])[which] for j in range(n)])

    def command(S: np.ndarray) -> np.ndarray:  # v of the law at the measured S
        if not implicit:
            return z_k - k1 * xi(S, 0)
        guess = S / (1.0 + h * k1 * k3)
        S_plus = fsolve(lambda x: (x + h * k1 * xi(x, 0) - S) / scale, guess, xtol=1e-12)
        return z_k - k1 * xi(S_plus, 0)

    scale = 1e-3
    S_r = scale * fsolve(lambda x: (command(scale * x) - v_a) / np.abs(v_a).max(),
                         np.ones(n), xtol=1e-13)
    np.testing.assert_allclose(command(S_r), v_a, rtol=1e-7)
    np.testing.assert_allclose(c.z, z_k - h * k2 * xi(S_r, 1), rtol=1e-6)


def test_the_semi_implicit_step_adds_its_integral_at_full_weight() -> None:
    """What the tuner models (v ≈ −N S + z, the explicit law's integral gains): with the same
    state but z shifted by δ, the default step commands α τ shifted by exactly δ (the step
    that put z inside the implicit solve, w = S + h z, passed 1 − N h of it, nearly nothing
    near S = 0)."""
    from cdm_arm.control.astmftsm_robust import STATE

    n, h = 2, 1e-3
    a, b = (make_controller("astmftsm_robust", n, h, {}) for _ in range(2))
    for c in (a, b):
        c.reset(np.zeros(n), np.zeros(n))
        for k in range(3):
            c.applied(c.compute(_obs(n, 0.1 + k * h)))
    o = len(b.X) - STATE.size(n) + STATE.offset("z", n)
    delta = np.array([0.3, -0.2])
    b.X[o:o + n] += delta
    obs = _obs(n, 0.1 + 3 * h)
    alpha = a.varpi / a.M_bar
    np.testing.assert_allclose(alpha * (b.compute(obs) - a.compute(obs)), delta, rtol=1e-9)


def test_k1_stays_under_its_ceiling(inputs) -> None:
    """With ε below the noise, k1 grows; the ceiling holds it (the paper's law does not)."""
    grow = {"epsilon": 1e-9, "k1_rate": 2e4, "k1_init": 5.0}
    noisy = Faults(noise_std=1e-4, seed=1)
    r = _run(inputs, "astmftsm_robust", {**grow, "k1_max": 6.0}, faults=noisy)
    k1 = r.k1
    assert k1.max() == 6.0 and k1[-1].min() == 6.0
    p = _run(inputs, "astmftsm", grow, faults=noisy)
    assert p.k1.max() > 6.0


def test_gains_checked() -> None:
    with pytest.raises(ScenarioError, match="one k3 for every joint"):
        make_controller("astmftsm_robust", 2, 1e-3, {"k3": [8.0, 4.0]})
    make_controller("astmftsm_robust", 2, 1e-3, {"k3": [8.0, 4.0], "decoupled": True})
    with pytest.raises(ScenarioError, match="k1_max"):
        make_controller("astmftsm_robust", 2, 1e-3, {"k1_max": -1.0})
    unbounded = make_controller("astmftsm_robust", 2, 1e-3, {"k1_max": math.inf})
    o = len(unbounded.P) - PARAMS.size(2) + PARAMS.offset("k1_max", 2)
    assert np.all(unbounded.k1_max == math.inf) and np.all(unbounded.P[o:o + 2] == math.inf)
    with pytest.raises(ScenarioError, match="barrier"):
        make_controller("astmftsm", 2, 1e-3, {"barrier": "no"})


def test_k1_ceiling_of_the_paper_arm_is_above_the_default() -> None:
    """The linearised loop's critical k1 on the paper's arm, from cdm_arm.control.tuning."""
    from cdm_arm.control.tuning import RunModel

    inp = load_scenario(PAPER).simulation_inputs("astmftsm")
    run = RunModel.of(inp["arm"], inp["reference"], inp["envelope"], inp["duration"],
                      inp["dt"], poses=3)
    crit = k1_ceiling(run, rtol=0.05)
    assert 20.0 < crit < 40.0  # measured 20-40 by hand (issue 11: 5.9-43 in failing runs)
    assert crit > 2 * 10.0  # the default k1_max keeps a factor 2


@pytest.mark.parametrize("name", ["nftsm", "tdc", "astmftsm"])
def test_baselines_take_the_averaged_tde_in_both_engines(inputs, name) -> None:
    extra = {"faults": Faults(noise_std=1e-6, seed=2)}
    g = {"tde_averaged": True, "tde_delay_steps": 2}
    fast = _run(inputs, name, g, **extra)
    ref = _run(inputs, name, g, engine=simulate, **extra)
    assert np.abs(fast.q - ref.q).max() < 1e-10
    plain = _run(inputs, name, {"tde_delay_steps": 2}, **extra)
    assert np.abs(plain.q - fast.q).max() > 0


def test_binding_envelope_b8_the_barrier_keeps_it_tdc_does_not() -> None:
    """benchmarks/binding_envelope.toml (b = 8), its first 0.3 s: the envelope binds within
    0.03 s; the barrier laws keep it, TDC at its printed gains leaves it, retuned it keeps it;
    without the barrier the paper's law leaves it."""
    sc = load_scenario(PAPER.parent / "binding_envelope.toml")
    sc.validate()
    kept = {}
    for label in ("astmftsm", "astmftsm_robust", "tdc", "tdc_retuned", "astmftsm_nobarrier"):
        inp = {**sc.simulation_inputs(label), "duration": 0.3}
        r = simulate_fast(**inp, progress=False)
        kept[label] = r.violation is None
        if label == "astmftsm":
            share = np.max(np.abs(r.e) / r.env_high)
            assert share > 0.9  # it does bind: over 90 % of the envelope used
    assert kept == {"astmftsm": True, "astmftsm_robust": True, "tdc": False,
                    "tdc_retuned": True, "astmftsm_nobarrier": False}


def test_implicit_integral_needs_implicit() -> None:
    """The fully implicit switch without the implicit one is refused, naming the gain (it
    would otherwise run the explicit law in silence)."""
    with pytest.raises(ScenarioError, match="implicit_integral"):
        make_controller("astmftsm_robust", 2, 1e-3, {"implicit": False,
                                                     "implicit_integral": True})
    make_controller("astmftsm_robust", 2, 1e-3, {"implicit_integral": True})
