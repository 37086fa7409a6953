"""Quintic reference, envelopes and the barrier transform: hand-written derivatives against
finite differences, boundary conditions, limits."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cdm_arm.errors import ScenarioError
from cdm_arm.signals.envelope import (
    CallableBound,
    ConstantBound,
    Envelope,
    ExponentialBound,
    barrier,
    barrier_partials,
)
from cdm_arm.signals.trajectory import Quintic


# ---------------------------------------------------------------------- quintic
def test_quintic_boundary_conditions() -> None:
    ref = Quintic([0.0, 0.3], [0.7, -0.2], 1.0, 4.0, v0=[0.1, -0.2], a0=[0.5, 0.0], n=2)
    start, end = ref(1.0), ref(4.0 - 1e-12)
    np.testing.assert_allclose(start.q, [0.0, 0.3], atol=1e-12)
    np.testing.assert_allclose(start.dq, [0.1, -0.2], atol=1e-12)
    np.testing.assert_allclose(start.ddq, [0.5, 0.0], atol=1e-12)
    np.testing.assert_allclose(end.q, [0.7, -0.2], atol=1e-9)
    np.testing.assert_allclose(end.dq, 0.0, atol=1e-9)
    np.testing.assert_allclose(end.ddq, 0.0, atol=1e-8)
    held = ref(10.0)
    np.testing.assert_array_equal(held.q, [0.7, -0.2])
    np.testing.assert_array_equal(held.dq, 0.0)
    np.testing.assert_array_equal(ref(0.0).q, [0.0, 0.3])


@pytest.mark.parametrize("t", [1.3, 2.0, 2.9, 3.7])
def test_quintic_derivatives_by_finite_differences(t: float) -> None:
    ref = Quintic([0.0, 0.3], [0.7, -0.2], 1.0, 4.0, v0=[0.1, -0.2], a0=[0.5, 0.0], n=2)
    h = 1e-6
    np.testing.assert_allclose(ref(t).dq, (ref(t + h).q - ref(t - h).q) / (2 * h), atol=1e-8)
    np.testing.assert_allclose(ref(t).ddq, (ref(t + h).dq - ref(t - h).dq) / (2 * h), atol=1e-7)


def test_quintic_paper_case_is_monotone_to_40_degrees() -> None:
    ref = Quintic(0.0, np.radians(40), 0.0, 5.0, n=2)
    qs = np.array([ref(t).q for t in np.linspace(0, 5, 101)])
    assert np.all(np.diff(qs, axis=0) >= -1e-15)
    np.testing.assert_allclose(ref(2.5).q, np.radians(20), atol=1e-12)  # symmetric profile


def test_quintic_rejects_bad_times() -> None:
    with pytest.raises(ScenarioError, match="t0 < t1"):
        Quintic(0.0, 1.0, 2.0, 1.0, n=1)


# ---------------------------------------------------------------------- barrier
E_H_L = st.tuples(st.floats(0.01, 1.0), st.floats(0.01, 1.0), st.floats(0.02, 0.98))


@settings(max_examples=200, deadline=None, derandomize=True)
@given(E_H_L)
def test_barrier_partials_by_finite_differences(args: tuple[float, float, float]) -> None:
    high, low, frac = args
    e = -low + frac * (high + low)  # strictly inside (−Ω_L, Ω_H)
    E, H, L = np.array([e]), np.array([high]), np.array([low])
    eta, d_h, d_l, gamma = barrier_partials(E, H, L)
    np.testing.assert_allclose(eta, barrier(E, H, L), rtol=1e-14)
    # Step a small fraction of the distance to the nearer bound.
    h = 1e-7 * min(high - e, e + low, high, low)
    for analytic, fd in (
        (gamma, (barrier(E + h, H, L) - barrier(E - h, H, L)) / (2 * h)),
        (d_h, (barrier(E, H + h, L) - barrier(E, H - h, L)) / (2 * h)),
        (d_l, (barrier(E, H, L + h) - barrier(E, H, L - h)) / (2 * h)),
    ):
        np.testing.assert_allclose(analytic, fd, rtol=1e-5, atol=1e-9 * (1 + abs(fd[0])))


def test_barrier_time_derivative_chain_rule() -> None:
    """η̇ = η_Ω + γ ė along e(t) and a time-varying envelope (SPEC eq. 18)."""
    env = Envelope(ExponentialBound(0.1, 0.04, 1e-4, 1), ExponentialBound(0.3, 0.08, 1e-4, 1))

    def e_of(t: float) -> np.ndarray:
        return np.array([0.05 * np.sin(3 * t)])

    def eta_of(t: float) -> np.ndarray:
        s = env(t)
        return barrier(e_of(t), s.high, s.low)

    for t in (0.3, 1.0, 2.5):
        s = env(t)
        eta, d_h, d_l, gamma = barrier_partials(e_of(t), s.high, s.low)
        de = np.array([0.15 * np.cos(3 * t)])
        analytic = d_h * s.dhigh + d_l * s.dlow + gamma * de
        h = 1e-6
        np.testing.assert_allclose(analytic, (eta_of(t + h) - eta_of(t - h)) / (2 * h),
                                   rtol=1e-6)


def test_barrier_tends_to_e_as_envelope_grows() -> None:
    e = np.array([0.05, -0.03, 0.0])
    gaps = [np.abs(barrier(e, np.full(3, w), np.full(3, w)) - e).max()
            for w in (1.0, 10.0, 100.0, 1000.0)]
    assert gaps[0] > gaps[1] > gaps[2] > gaps[3]
    assert gaps[-1] < 1e-8
    # Symmetric form (10): Ω² e / (Ω² − e²).
    np.testing.assert_allclose(barrier(e, np.full(3, 0.1), np.full(3, 0.1)),
                               0.01 * e / (0.01 - e**2))


def test_unconstrained_joint_is_the_limit_case() -> None:
    e = np.array([0.2, -0.4])
    inf = np.full(2, np.inf)
    eta, d_h, d_l, gamma = barrier_partials(e, inf, inf)
    np.testing.assert_array_equal(eta, e)
    np.testing.assert_array_equal(gamma, 1.0)
    np.testing.assert_array_equal(d_h, 0.0)
    np.testing.assert_array_equal(d_l, 0.0)


def test_barrier_blows_up_at_the_bounds() -> None:
    H, L = np.array([0.3]), np.array([0.1])
    assert barrier(np.array([0.3 - 1e-9]), H, L)[0] > 1e6
    assert barrier(np.array([-0.1 + 1e-9]), H, L)[0] < -1e6


# ---------------------------------------------------------------------- envelopes
def test_exponential_bound_values_and_derivative() -> None:
    b = ExponentialBound([0.1, 0.3], [0.04, 0.08], 1e-4, 2)
    v, dv = b.values(2.0)
    np.testing.assert_allclose(v, [0.1 * np.exp(-0.08) + 1e-4, 0.3 * np.exp(-0.16) + 1e-4])
    h = 1e-6
    np.testing.assert_allclose(dv, (b.values(2 + h)[0] - b.values(2 - h)[0]) / (2 * h),
                               rtol=1e-7)


def test_callable_bound_and_inside() -> None:
    env = Envelope(ConstantBound(0.1, 2),
                   CallableBound(lambda t: ([0.2 + t, 0.3], [1.0, 0.0]), 2))
    s = env(1.0)
    np.testing.assert_array_equal(s.high, [1.2, 0.3])
    inside = Envelope.inside(np.array([1.0, -0.2]), s)
    np.testing.assert_array_equal(inside, [True, False])


@pytest.mark.parametrize(("kwargs", "match"), [
    ({"a": 0.1, "b": 0.1, "c": 0.0}, r"low\.c.*> 0"),
    ({"a": -0.1, "b": 0.1, "c": 0.1}, r"low\.a.*>= 0"),
    ({"a": 0.1, "b": np.nan, "c": 0.1}, r"low\.b.*NaN"),
    ({"a": [0.1, 0.2, 0.3], "b": 0.1, "c": 0.1}, r"low\.a.*2 values"),
])
def test_bad_bounds(kwargs: dict, match: str) -> None:
    with pytest.raises(ScenarioError, match=match):
        ExponentialBound(n=2, key="low", **kwargs)


def test_one_sided_joint_is_refused() -> None:
    with pytest.raises(ScenarioError, match="one side"):
        Envelope(ConstantBound([0.1, np.inf], 2), ConstantBound([0.1, 0.2], 2))


def test_vectorised_samples_match_calls() -> None:
    ref = Quintic([0.0, 0.3], [0.7, -0.2], 1.0, 4.0, v0=[0.1, -0.2], a0=[0.5, 0.0], n=2)
    env = Envelope(ExponentialBound([0.1, 0.2], 0.04, 1e-4, 2),
                   CallableBound(lambda t: ([0.2 + t, 0.3], [1.0, 0.0]), 2))
    times = np.linspace(0.0, 6.0, 61)
    r, s = ref.sample(times), env.sample(times)
    for i, t in enumerate(times):
        one, e = ref(float(t)), env(float(t))
        np.testing.assert_array_equal(r[i], [one.q, one.dq, one.ddq])
        np.testing.assert_array_equal(s[i], [e.low, e.high, e.dlow, e.dhigh])
