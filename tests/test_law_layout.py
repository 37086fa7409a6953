"""The named layout of a law's parameter and state vectors (issue 24): offsets and sizes,
pack / unpack round trips, the compiled accessors read what ``pack`` wrote, each shipped law's
layout matches the vectors it builds, and the guide of ``cdm_arm/control/law.py`` runs as
written in both engines."""

from __future__ import annotations

import numba as nb
import numpy as np
import pytest

from cdm_arm.control import CONTROLLERS, make_controller
from cdm_arm.control import law as law_module
from cdm_arm.control.law import CompiledController
from cdm_arm.control.layout import Layout, N, at, joints
from cdm_arm.control.tde import tde_param_size, tde_state_size
from cdm_arm.control.tde_law import TdeController
from cdm_arm.engine import simulate_fast
from cdm_arm.errors import ScenarioError
from cdm_arm.experiment.scenario import load_scenario
from cdm_arm.simulation.closed_loop import simulate

from .conftest import ROOT

LAYOUT = Layout(a=N, s=1, b=N, pair=2, block=(2, 1))
A, S, B, PAIR, BLOCK = LAYOUT.slots  # as a law reads them: module constants


@pytest.mark.parametrize("n", [1, 2, 7])
def test_offsets_and_sizes(n: int) -> None:
    """Fields end to end: a (n), s (1), b (n), pair (2), block (2n + 1)."""
    assert LAYOUT.names == ("a", "s", "b", "pair", "block")
    assert [LAYOUT.offset(k, n) for k in LAYOUT.names] == [0, n, n + 1, 2 * n + 1, 2 * n + 3]
    assert LAYOUT.size(n) == 4 * n + 4
    assert LAYOUT.slots.b == (1, 1) and LAYOUT.slots.block == (2, 3)


@pytest.mark.parametrize("n", [1, 3])
def test_pack_unpack_round_trip(n: int) -> None:
    rng = np.random.default_rng(n)
    values = {"a": rng.normal(size=n), "s": 2.5, "b": rng.normal(size=n),
              "pair": [1.0, -1.0], "block": rng.normal(size=2 * n + 1)}
    v = LAYOUT.pack(n, **values)
    assert v.shape == (LAYOUT.size(n),) and v.dtype == float
    back = LAYOUT.unpack(v, n)
    assert back["s"] == 2.5
    for k in ("a", "b", "pair", "block"):
        np.testing.assert_array_equal(back[k], values[k])
    # one number for a per-joint field: every joint
    np.testing.assert_array_equal(LAYOUT.unpack(LAYOUT.pack(n, **{**values, "a": 4.0}), n)["a"],
                                  np.full(n, 4.0))


def test_bad_layouts_and_values_name_the_field() -> None:
    with pytest.raises(ScenarioError, match="layout field") as exc:
        Layout(k=0)
    assert exc.value.key == "k"
    with pytest.raises(ScenarioError, match="missing \\['s'"):
        Layout(a=N, s=1).pack(2, a=[1.0, 2.0])
    with pytest.raises(ScenarioError, match="'a' takes 2 values, got 3") as exc:
        Layout(a=N).pack(2, a=[1.0, 2.0, 3.0])
    assert exc.value.key == "a"
    with pytest.raises(ScenarioError, match="has 2 values for 2 joints"):
        Layout(a=N).unpack(np.zeros(3), 2)


@nb.njit(cache=True)
def _read(V, n, base):
    out = np.empty(2 * n + 1)
    out[:n] = joints(V, A, n, base)
    out[n:2 * n] = joints(V, B, n, base)
    out[2 * n] = V[at(S, n, base)]
    return out


@pytest.mark.parametrize("base", [0, 5])
def test_compiled_accessors_read_what_pack_wrote(base: int) -> None:
    n = 3
    values = {"a": [1.0, 2.0, 3.0], "s": 9.0, "b": [4.0, 5.0, 6.0], "pair": [0.0, 0.0],
              "block": np.arange(7.0)}
    V = np.concatenate([np.full(base, np.nan), LAYOUT.pack(n, **values)])
    np.testing.assert_array_equal(_read(V, n, base), [1, 2, 3, 4, 5, 6, 9])


@pytest.mark.parametrize("kind", sorted(CONTROLLERS))
@pytest.mark.parametrize("delay", [1, 2])
def test_each_law_vectors_follow_its_layout(kind: str, delay: int) -> None:
    """P = TDE block + param_layout, X = TDE state + state_layout, for every TDE-based law;
    unpacking P gives back the gains it was packed from."""
    cls = CONTROLLERS[kind]
    if not issubclass(cls, TdeController):
        pytest.skip(f"{kind} is not TDE-based")
    n = 2
    ctrl = make_controller(kind, n, 1e-3, {"tde_delay_steps": delay})
    assert ctrl.P.shape == (tde_param_size(n) + cls.param_layout.size(n),)
    assert ctrl.X.shape == (tde_state_size(n, delay) + cls.state_layout.size(n),)
    params = cls.param_layout.unpack(ctrl.P[tde_param_size(n):], n)
    for name, value in ctrl.law_params().items():
        np.testing.assert_array_equal(params[name], np.broadcast_to(
            np.asarray(value, dtype=float), np.shape(params[name])))
    state = ctrl.state_layout.unpack(ctrl.X[tde_state_size(n, delay):], n)
    for name in ctrl.state_layout.names:
        np.testing.assert_array_equal(ctrl.state(name), state[name])


def test_the_law_guide_runs_as_written() -> None:
    """The PD law of cdm_arm/control/law.py's docstring, exec'd as printed (uncached, since it
    has no file), runs in both engines and they agree."""
    code = law_module.__doc__.split("and the class::\n")[1].split("\nA law on")[0]
    code = "\n".join(line[4:] for line in code.splitlines()).replace("cache=True", "cache=False")
    ns = {"np": np, "nb": nb, "N": N, "Layout": Layout, "joints": joints,
          "CompiledController": CompiledController}
    exec(code, ns)  # noqa: S102 - our own docstring

    class Pd(ns["Pd"]):
        def __init__(self, n: int, dt: float) -> None:
            super().__init__(n, dt)
            self.kp, self.kd = np.full(n, 100.0), np.full(n, 20.0)
            self._setup()

    sc = load_scenario(ROOT / "benchmarks" / "paper_2dof.toml")
    runs = []
    for engine in (simulate_fast, simulate):
        inputs = sc.simulation_inputs("tdc")
        n = inputs["arm"].model.nv
        inputs.update(duration=0.1, controller=Pd(n, sc.control_period))
        runs.append(engine(**inputs))
    np.testing.assert_allclose(runs[0].tau_m, runs[1].tau_m, rtol=1e-9, atol=1e-9)
    assert np.all(np.isfinite(runs[0].tau_m)) and np.any(runs[0].tau_m != 0)
