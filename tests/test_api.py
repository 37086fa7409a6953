"""The Python API agrees with the CLI (issue 15): the same metrics in Python as in
metrics.json, the package version, the public names, a short scenario repr."""

from __future__ import annotations

import json
import tomllib
from pathlib import Path

import pytest

import cdm_arm
from cdm_arm.cli import main
from cdm_arm.experiment.scenario import load_scenario, run_scenario

from .conftest import ROOT

#: Metrics of one run that differ between two runs of the same inputs (timing) or that only
#: metrics.json carries (its meta and the run's timing inputs).
_TIMING = {"wall_time_s", "real_time_factor"}


def short_paper_scenario(tmp_path: Path, duration: float = 1.5, threshold: str = "") -> Path:
    """The paper's scenario file, shortened to ``duration`` [s] (the arm path made absolute);
    ``threshold`` replaces its convergence_threshold line ("" keeps it)."""
    text = (ROOT / "benchmarks" / "paper_2dof.toml").read_text(encoding="utf-8")
    text = text.replace('arm = "../urdf/', f'arm = "{ROOT}/urdf/')
    text = text.replace("duration = 20.0", f"duration = {duration}")
    if threshold:
        lines = [threshold if ln.startswith("convergence_threshold") else ln
                 for ln in text.splitlines()]
        text = "\n".join(lines) + "\n"
    path = tmp_path / "short.toml"
    path.write_text(text, encoding="utf-8")
    return path


@pytest.mark.parametrize("threshold", ["", "convergence_threshold = 3e-4"])
def test_metrics_in_python_equal_metrics_json(tmp_path: Path, threshold: str) -> None:
    """`cdm-arm run` writes metrics.json; run_scenario in Python gives the same numbers with
    result.metrics() (no threshold passed), also for a scenario with its own threshold, and
    also after SimulationResult.load."""
    path = short_paper_scenario(tmp_path, threshold=threshold)
    out = tmp_path / "run"
    assert main(["run", str(path), "--controller", "nftsm", "--out", str(out), "--quiet",
                 "--no-plots"]) == 0
    written = json.loads((out / "metrics.json").read_text())
    scenario = load_scenario(path)
    result = run_scenario(scenario, "nftsm", progress=False, engine="fast")
    ours = result.metrics()
    assert ours["convergence_threshold"] == scenario.convergence_threshold
    for key, value in ours.items():
        if key not in _TIMING:
            assert written[key] == value, key
    # The convergence time is the metric the thresholds disagreed on (issue 15): it is not
    # trivially 0 on this run.
    assert any(t and t > 0 for t in ours["convergence_time"]), ours["convergence_time"]
    loaded = cdm_arm.SimulationResult.load(out).metrics()
    assert {k: v for k, v in loaded.items() if k not in _TIMING} == {
        k: v for k, v in written.items() if k in loaded and k not in _TIMING}


def test_default_threshold_is_the_scenarios() -> None:
    from cdm_arm.simulation.result import DEFAULT_CONVERGENCE_THRESHOLD

    data = tomllib.loads((ROOT / "benchmarks" / "paper_2dof.toml").read_text())
    assert DEFAULT_CONVERGENCE_THRESHOLD == data["convergence_threshold"]


def test_version_and_public_names() -> None:
    from importlib import metadata

    assert isinstance(cdm_arm.__version__, str) and cdm_arm.__version__[0].isdigit()
    try:
        installed = metadata.version("cdm_arm")
    except metadata.PackageNotFoundError:  # running from a source tree that is not installed
        installed = None
    if installed is not None:
        assert installed == cdm_arm.__version__
    from cdm_arm.runs.variation import Variation

    assert cdm_arm.Variation is Variation
    for name in cdm_arm.__all__:
        assert getattr(cdm_arm, name) is not None, name


def test_scenario_repr_is_short() -> None:
    scenario = load_scenario(ROOT / "benchmarks" / "paper_2dof.toml")
    text = repr(scenario)
    assert str(scenario) == text
    assert "\n" not in text and len(text) < 200, text
    assert text.startswith("Scenario('paper_2dof', arm='cable_arm_2dof.urdf', 20 s at 1000 Hz")
    assert "astmftsm" in text and "envelope" not in text


def test_library_does_not_import_the_viewer() -> None:
    """`import cdm_arm` never imports viser or the viewer package; the viewer's Python hook
    (`viewer.show`) imports viser only when it is called."""
    import subprocess
    import sys

    for imports, prefixes in (("cdm_arm", ("viser", "viewer")),
                              ("cdm_arm, viewer.show", ("viser",))):
        code = (f"import sys, {imports}; "
                f"print(sorted(m for m in sys.modules if m.split('.')[0] in {prefixes!r}))")
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                             cwd=ROOT, timeout=120, check=True)
        assert out.stdout.strip() == "[]", (imports, out.stdout + out.stderr)
