"""The native Pinocchio calls (cdm_arm.plant.native) and the fused engine's compiled time loop.

The shim must give Pinocchio's own numbers (it calls the same compiled library), and the
engine must give the same trajectories whether it calls Pinocchio natively or from Python.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import given, settings

from cdm_arm.engine import Element, Engine
from cdm_arm.experiment.scenario import load_scenario
from cdm_arm.plant import native
from cdm_arm.simulation.closed_loop import Faults

from .conftest import load_quiet
from .strategies import random_q, serial_arm_urdf

ROOT = Path(__file__).resolve().parent.parent
PAPER = ROOT / "benchmarks" / "paper_2dof.toml"

LIB = native.load()
needs_native = pytest.mark.skipif(
    LIB is None, reason=f"optional native calls unavailable (C++ compiler): {native.status()}")


def _same_as_pinocchio(model: pin.Model, seed: int) -> None:
    nm = LIB.model(model)
    d_native, d_py = nm.new_data(), pin.Data(model)
    rng = np.random.default_rng(seed)
    for _ in range(5):
        q = random_q(model.nq, int(rng.integers(1 << 30)))
        q = np.clip(q, model.lowerPositionLimit, model.upperPositionLimit)
        v, tau = rng.normal(size=model.nv), rng.normal(size=model.nv) * 5
        want_ddq = pin.aba(model, d_py, q, v, tau, pin.Convention.WORLD).copy()
        assert np.array_equal(nm.aba(d_native, q, v, tau), want_ddq)
        want = [np.array(a) for a in pin.computeABADerivatives(model, d_py, q, v, tau)]
        ddq, dq, dv, minv = nm.derivatives(d_native, q, v, tau)
        assert np.array_equal(ddq, np.array(d_py.ddq))
        for got, w in zip((dq, dv, minv), want, strict=True):
            assert np.array_equal(got, w)
        # aba + computeMinverse (the Jacobian with reused link derivatives), as from Python.
        ddq2, minv2 = nm.aba_minv(d_native, q, v, tau)
        want_ddq2 = pin.aba(model, d_py, q, v, tau, pin.Convention.WORLD).copy()
        assert np.array_equal(ddq2, want_ddq2)
        assert np.array_equal(minv2, np.array(pin.computeMinverse(model, d_py)))
        np.testing.assert_allclose(minv2, want[2], rtol=1e-9, atol=1e-12 * np.abs(minv).max())


@needs_native
@pytest.mark.parametrize("source", ["cable_arm_2dof", "ur5", "panda"])
def test_native_calls_are_pinocchios(source, arm2):
    """Bit for bit: the rebuilt model and the C ABI add nothing to Pinocchio's numbers."""
    arm = arm2 if source == "cable_arm_2dof" else load_quiet(source)
    _same_as_pinocchio(arm.model, 0)
    heavy = arm.with_payload(1.5)
    _same_as_pinocchio(heavy.model, 1)


@needs_native
@settings(max_examples=15, deadline=None, derandomize=True)
@given(serial_arm_urdf(1, 7))
def test_native_calls_random_arms(urdf_text):
    """Random axes (aligned and unaligned), lengths and masses."""
    _same_as_pinocchio(pin.buildModelFromXML(urdf_text), 2)


@needs_native
def test_unsupported_joint_is_refused_by_name():
    model = pin.Model()
    jid = model.addJoint(0, pin.JointModelTranslation(), pin.SE3.Identity(), "slider3")
    model.appendBodyToJoint(jid, pin.Inertia.Random(), pin.SE3.Identity())
    with pytest.raises(native.NativeUnavailable, match="JointModelTranslation"):
        LIB.model(model)


def _engine(scenario, name, native_calls, faults=None):
    inp = scenario.simulation_inputs(name)
    faults = faults or Faults()
    el = Element(inp["arm"], inp["controller"], inp["disturbance"], faults.noise_std,
                 faults.seed, faults.torque_limit)
    eng = Engine([el], inp["reference"], inp["envelope"], inp["duration"], inp["dt"],
                 inp["reference"](0.0).q.copy(), record=True, parallel=False,
                 native=native_calls)
    from cdm_arm.plant.flexible import FlexiblePlant

    switches = [(t, [FlexiblePlant(a)]) for t, a in faults.arm_schedule(inp["arm"])]
    eng.run(switches=switches)
    return eng


@needs_native
@pytest.mark.parametrize("name", ["astmftsm", "nftsm", "tdc"])
def test_compiled_loop_equals_python_loop(name):
    """The compiled time loop (native calls) and the Python loop give identical records."""
    sc = replace(load_scenario(PAPER), duration=2.0)
    a, b = _engine(sc, name, True), _engine(sc, name, False)
    assert a.native is not None and b.native is None
    assert np.array_equal(a.REC, b.REC)
    assert np.array_equal(a.ACC, b.ACC)


@needs_native
def test_compiled_loop_with_plant_switches(arm2):
    """A payload change and a stiffness drop mid-run: the loop stops at each switch, swaps
    the C++ model, and matches the Python loop exactly."""
    sc = replace(load_scenario(PAPER), duration=1.2)
    faults = Faults(payload_change=(0.4371, 0.3), stiffness_drop=(0.8, 0.5),
                    torque_limit=np.array([6.0, 3.0]))
    a, b = _engine(sc, "astmftsm", True, faults), _engine(sc, "astmftsm", False, faults)
    assert np.array_equal(a.REC, b.REC)
    # the original link model and the one with the payload (the stiffness drop keeps it)
    assert len(a._native_models) == 2
