"""Controllers and TDE: ξ2 = Dξ1·ξ1, the TDE start-up rule and its estimates on a rigid 1-DOF
plant, the filter, gains validation, reset."""

from __future__ import annotations

import numpy as np
import pytest

from cdm_arm.control import (
    AstMftsm,
    AstMftsmGains,
    Nftsm,
    Observation,
    Tdc,
    TimeDelayEstimator,
    make_controller,
)
from cdm_arm.control.astmftsm import xi1, xi2
from cdm_arm.errors import ScenarioError
from cdm_arm.signals.envelope import Envelope, ExponentialBound
from cdm_arm.signals.trajectory import Quintic


def jacobian_fd(f, S: np.ndarray, h: float = 1e-7) -> np.ndarray:
    cols = []
    for i in range(S.size):
        d = np.zeros_like(S)
        d[i] = h
        cols.append((f(S + d) - f(S - d)) / (2 * h))
    return np.column_stack(cols)


@pytest.mark.parametrize("decoupled", [False, True])
@pytest.mark.parametrize("seed", range(4))
def test_xi2_is_jacobian_of_xi1_times_xi1(decoupled: bool, seed: int) -> None:
    rng = np.random.default_rng(seed)
    S = rng.normal(size=3) * rng.choice([1e-2, 1.0, 10.0])
    k3 = np.full(3, 8.0)
    D = jacobian_fd(lambda s: xi1(s, k3, decoupled), S, h=1e-7 * np.abs(S).min())
    np.testing.assert_allclose(xi2(S, k3, decoupled), D @ xi1(S, k3, decoupled), rtol=1e-5)


def test_xi_vanish_at_zero() -> None:
    z = np.zeros(2)
    k3 = np.full(2, 8.0)
    for dec in (False, True):
        assert np.all(xi1(z, k3, dec) == 0) and np.all(xi2(z, k3, dec) == 0)
        assert np.all(np.isfinite(xi2(np.array([0.0, 1e-300]), k3, dec)))


# ---------------------------------------------------------------------- TDE
def rigid_1dof(inertia: float, dt: float, taus, disturbance, steps: int):
    """Exact samples of I q̈ = τ − d(t) with τ and d held over each period."""
    q, v, qs, ds = 0.0, 0.0, [0.0], []
    for k in range(steps):
        d = disturbance(k * dt)
        a = (taus(k * dt) - d) / inertia
        q, v = q + v * dt + 0.5 * a * dt * dt, v + a * dt
        qs.append(q)
        ds.append(d)
    return np.array(qs), np.array(ds)


def test_tde_startup_rule_returns_held_command() -> None:
    tde = TimeDelayEstimator(np.array([0.12]), 1e-3, startup=5e-3)
    tde.reset(np.array([0.0]), np.array([1.5]))
    for k in range(6):
        f = tde.estimate(k * 1e-3, np.array([0.01 * k * k]))  # accelerating, but t <= T_s
        np.testing.assert_array_equal(f, [1.5])
        np.testing.assert_array_equal(tde.acceleration, [0.0])
        tde.record(np.array([1.5]))
    assert tde.estimate(6e-3, np.array([0.36]))[0] != 1.5


def test_tde_rejects_short_startup() -> None:
    with pytest.raises(ScenarioError, match="start-up"):
        TimeDelayEstimator(np.array([0.1]), 1e-3, startup=1e-3)


@pytest.mark.parametrize("kind", ["constant", "slow"])
def test_tde_recovers_disturbance_on_rigid_plant(kind: str) -> None:
    """Lumped model M̃ q̈ + f = τ on I q̈ = τ − d: f = τ − M̃ (τ − d)/I.

    Constant τ and d: TDE recovers f exactly (to round-off). Slowly varying τ(t), d(t): the
    second difference of exact samples is the mean acceleration of the last two periods, so
    f̂(t) − f(t − Δt) is bounded by M̃/(2I) Δt max|τ̇ − ḋ|."""
    inertia, m_bar, dt, steps = 0.5, 0.12, 1e-3, 3000
    if kind == "constant":
        dist, tau = (lambda t: 0.7), (lambda t: 0.3)
        bound = 1e-10
    else:
        dist = lambda t: 0.7 * np.sin(0.5 * t)  # noqa: E731
        tau = lambda t: 0.3 + 0.2 * np.sin(2.0 * t)  # noqa: E731
        bound = m_bar / (2 * inertia) * dt * (0.2 * 2.0 + 0.7 * 0.5) * 1.01
    qs, ds = rigid_1dof(inertia, dt, tau, dist, steps)
    tde = TimeDelayEstimator(np.array([m_bar]), dt)
    tde.reset(np.zeros(1), np.array([tau(0.0)]))
    errs = []
    for k in range(1, steps):
        f_hat = tde.estimate(k * dt, qs[k : k + 1])
        tde.record(np.array([tau(k * dt)]))
        if k > 3:
            t_prev = (k - 1) * dt  # f̂(t) estimates f(t − Δt)
            f_true = tau(t_prev) - m_bar * (tau(t_prev) - ds[k - 1]) / inertia
            errs.append(abs(f_hat[0] - f_true))
    assert max(errs) < bound
    f_range = 0.3 + 0.2 + 0.12 / 0.5 * 1.2 if kind == "slow" else 0.0
    assert kind == "constant" or max(errs) < 1e-3 * f_range  # small against f itself


def test_tde_low_pass_filter_smooths_a_step() -> None:
    dt, fc = 1e-3, 20.0
    tde = TimeDelayEstimator(np.array([1.0]), dt, filter_hz=fc)
    tde.reset(np.zeros(1), np.zeros(1))
    a = 10.0
    for k in range(1, 200):
        tde.estimate(k * dt, np.array([0.5 * a * (k * dt) ** 2]))
        tde.record(np.zeros(1))
        if k == 3:  # the first sample after the start-up window T_s = 2 Δt
            first = tde.acceleration[0]
    alpha = dt / (1 / (2 * np.pi * fc) + dt)
    assert first == pytest.approx(alpha * a, rel=1e-6)
    assert tde.acceleration[0] == pytest.approx(a, rel=1e-3)


# ---------------------------------------------------------------------- controllers
def _obs(n: int, t: float = 0.1) -> Observation:
    ref = Quintic(0.0, 0.5, 0.0, 1.0, n=n)
    env = Envelope(ExponentialBound(0.1, 0.04, 1e-4, n), ExponentialBound(0.3, 0.08, 1e-4, n))
    r = ref(t)
    return Observation(t, r.q + 0.01, r.dq - 0.02, r, env(t))


@pytest.mark.parametrize("cls", [AstMftsm, Nftsm, Tdc])
@pytest.mark.parametrize("n", [1, 3, 7])
def test_controllers_any_n_and_reset(cls, n: int) -> None:
    c = cls(n, 1e-3)
    c.reset(np.zeros(n), np.ones(n))
    taus = [c.compute(_obs(n, 0.1 + k * 1e-3)) for k in range(5)]
    assert all(t.shape == (n,) and np.all(np.isfinite(t)) for t in taus)
    c.reset(np.zeros(n), np.ones(n))
    again = [c.compute(_obs(n, 0.1 + k * 1e-3)) for k in range(5)]
    np.testing.assert_array_equal(np.array(taus), np.array(again))


def test_astmftsm_equations_at_one_sample() -> None:
    """τ_m = α⁻¹(−β1 − k1 ξ1(S) + z) written out by hand for one sample after reset."""
    n = 2
    c = AstMftsm(n, 1e-3)
    tau0 = np.array([1.0, 0.4])
    c.reset(np.zeros(n), tau0)
    obs = _obs(n, t=0.0)
    tau = c.compute(obs)
    g = AstMftsmGains()
    e, ew = obs.q - obs.ref.q, obs.dq - obs.ref.dq
    H, L = obs.env.high, obs.env.low
    eta = H * L * e / ((H - e) * (L + e))
    gamma = H * L * (e**2 + H * L) / ((H - e) ** 2 * (L + e) ** 2)
    eta_omega = (-L * e**2 / ((H - e) ** 2 * (L + e))) * obs.env.dhigh + (
        H * e**2 / ((H - e) * (L + e) ** 2)) * obs.env.dlow
    S = eta + g.varpi * ew
    f_hat = tau0  # start-up: q̈ estimate is 0
    beta1 = eta_omega + gamma * ew - g.varpi / g.M_bar * f_hat - g.varpi * obs.ref.ddq
    nrm = np.linalg.norm(S)
    xi = S / np.sqrt(nrm) + g.k3 * S
    expected = (-beta1 - g.k1_init * xi + 0.0) * g.M_bar / g.varpi
    np.testing.assert_allclose(tau, expected, rtol=1e-12)
    np.testing.assert_allclose(c.diagnostics()["S"], S)


@pytest.mark.parametrize(("gains", "words"), [
    ({"k3": float("nan")}, ["k3", "not finite"]),
    ({"M_bar": -1.0}, ["M_bar", "> 0"]),
    ({"kq3": 8.0}, ["unknown gain", "kq3"]),
    ({"k3": "eight"}, ["k3", "number"]),
])
def test_bad_gains(gains: dict, words: list[str]) -> None:
    with pytest.raises(ScenarioError) as info:
        make_controller("astmftsm", 2, 1e-3, gains)
    for w in words:
        assert w in str(info.value)


def test_unknown_controller() -> None:
    with pytest.raises(ScenarioError, match="unknown controller 'pid'"):
        make_controller("pid", 2, 1e-3)
