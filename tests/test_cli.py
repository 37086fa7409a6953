"""`cdm-arm run` / `compare` and the scenario schema: exit codes, files, one-line errors."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import signal
import subprocess
import sys
import time
import tomllib
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from cdm_arm.cli import main
from cdm_arm.cli_support import Interrupted, _on_signal
from cdm_arm.errors import ScenarioError
from cdm_arm.experiment.scenario import load_scenario
from cdm_arm.outdir import LOCK_NAME, MANIFEST_NAME, OutDir, signals_deferred

from .conftest import ROOT

PAPER = ROOT / "benchmarks" / "paper_2dof.toml"


def short_scenario(tmp_path: Path, replace: dict[str, str] | None = None,
                   duration: float = 1.0) -> Path:
    text = PAPER.read_text().replace('arm = "../urdf/', f'arm = "{ROOT}/urdf/')
    text = text.replace("duration = 20.0", f"duration = {duration}")
    for old, new in (replace or {}).items():
        assert old in text, old
        text = text.replace(old, new)
    path = tmp_path / "scenario.toml"
    path.write_text(text)
    return path


def run_cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "cdm_arm.cli", *args], capture_output=True,
                          text=True, timeout=600)


def test_run_writes_files_and_exits_0(tmp_path: Path) -> None:
    sc = short_scenario(tmp_path)
    out = tmp_path / "run"
    assert main(["run", str(sc), "--controller", "astmftsm", "--out", str(out), "--quiet"]) == 0
    m = json.loads((out / "metrics.json").read_text())
    for key in ("rms_error", "max_abs_error", "final_abs_error", "convergence_time",
                "rms_torque", "peak_torque", "torque_variation", "envelope_min_margin",
                "envelope_violation", "wall_time_s", "real_time_factor"):
        assert key in m
    assert m["envelope_violation"] is None and len(m["rms_error"]) == 2
    with np.load(out / "trajectory.npz") as z:
        for name in ("t", "q", "dq", "q_ref", "dq_ref", "e", "tau_m", "env_low", "env_high"):
            assert z[name].shape[0] == 1001
        np.testing.assert_allclose(m["rms_error"], np.sqrt((z["e"] ** 2).mean(axis=0)))
    for png in ("tracking.png", "error.png", "torque.png"):
        assert (out / png).stat().st_size > 1000


def test_run_exits_3_on_violation_and_still_writes(tmp_path: Path) -> None:
    sc = short_scenario(tmp_path, {"a = 0.1\nb = 0.04\nc = 0.0001": "a = 0.0\nb = 0.0\nc = 1e-7",
                                   "amplitude = 0.5": "amplitude = 3.0"})
    out = tmp_path / "run"
    assert main(["run", str(sc), "--controller", "astmftsm", "--out", str(out), "--quiet"]) == 3
    m = json.loads((out / "metrics.json").read_text())
    assert set(m["envelope_violation"]) == {"joint", "t", "error", "bound"}
    with np.load(out / "trajectory.npz") as z:
        assert z["t"][-1] == pytest.approx(m["envelope_violation"]["t"])


def test_compare_writes_report_and_figures(tmp_path: Path) -> None:
    """The report and, unless --no-plots, the comparison figures; --no-plots writes no
    figure at all (nor a report section pointing at one)."""
    sc = short_scenario(tmp_path, duration=6.0)
    out = tmp_path / "cmp"
    assert main(["compare", str(sc), "--out", str(out), "--quiet", "--no-plots"]) == 0
    report = (out / "report.md").read_text()
    assert "| astmftsm | shoulder |" in report and "The paper's claims" in report
    for name in ("astmftsm", "nftsm", "tdc"):
        assert (out / name / "metrics.json").is_file()
    assert not list(out.rglob("*.png")) and "## Figures" not in report
    out = tmp_path / "cmp_plots"
    assert main(["compare", str(sc), "--out", str(out), "--quiet",
                 "--controllers", "astmftsm, nftsm"]) == 0
    figs = sorted(p.name for p in out.glob("fig*.png"))
    assert len(figs) == 6 and "fig2_error_shoulder.png" in figs
    assert (out / "error_envelope.png").is_file()
    assert {p.name for p in (out / "nftsm").glob("*.png")} == {"tracking.png", "error.png",
                                                               "torque.png"}
    assert "## Figures" in (out / "report.md").read_text()


@pytest.mark.parametrize(("replace", "words"), [
    ({'name = "paper_2dof"': 'name = "paper_2dof"\ncolour = "red"'}, ["colour", "unknown key"]),
    ({"t1 = 5.0": 't1 = "five"'}, ["trajectory.t1", "expected a number"]),
    ({"q1 = [40.0, 40.0]\n": ""}, ["trajectory.q1", "missing"]),
    ({"kind = \"exponential\"\na = 0.3": "kind = \"exponential\"\na = -0.3"},
     ["envelope.high.a", ">= 0"]),
    ({"c = 0.0001\n\n[disturbance]": "c = 0.0\n\n[disturbance]"}, ["envelope.high.c", "> 0"]),
    ({"k3 = 8.0": "k3 = nan"}, ["controllers.astmftsm.k3"]),
    ({"k3 = 8.0": "kq3 = 8.0"}, ["controllers.astmftsm.kq3", "unknown gain"]),
    ({"[controllers.tdc]": "[controllers.pid]"}, ["controllers.pid", "unknown controller"]),
    ({"control_period = 0.001": "control_period = 0.0"}, ["control_period"]),
    ({"control_period = 0.001": "control_period = 5.0"}, ["control_period", "duration"]),
    ({"q1 = [40.0, 40.0]": "q1 = [40.0, 40.0, 40.0]"}, ["trajectory.q1", "3 values"]),
    ({"q1 = [40.0, 40.0]": "q1 = [40.0, 40.0]\n[oops"}, ["malformed TOML"]),
])
def test_bad_scenarios_exit_2_with_one_line(tmp_path: Path, replace: dict, words: list[str]
                                           ) -> None:
    sc = short_scenario(tmp_path, replace)
    proc = run_cli("run", str(sc), "--controller", "astmftsm", "--out", str(tmp_path / "o"))
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in proc.stderr
    for w in words:
        assert w in lines[0]
    assert "scenario.toml" in lines[0]
    assert not (tmp_path / "o").exists()  # nothing written before the input was checked


def test_initial_error_outside_envelope_exits_2(tmp_path: Path) -> None:
    sc = short_scenario(tmp_path, {"control_period = 0.001":
                                   "control_period = 0.001\nq0 = [-10.0, 0.0]"})
    proc = run_cli("run", str(sc), "--controller", "astmftsm", "--out", str(tmp_path / "o"))
    assert proc.returncode == 2
    assert len(proc.stderr.strip().splitlines()) == 1
    assert "initial error of joint 'shoulder'" in proc.stderr


def test_unknown_controller_exits_2(tmp_path: Path) -> None:
    proc = run_cli("run", str(short_scenario(tmp_path)), "--controller", "pid", "--out",
                   str(tmp_path / "o"))
    assert proc.returncode == 2 and "unknown controller 'pid'" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1


def test_missing_scenario_and_bad_arm(tmp_path: Path) -> None:
    proc = run_cli("run", str(tmp_path / "nope.toml"), "--controller", "tdc", "--out", "o")
    assert proc.returncode == 2 and "nope.toml" in proc.stderr
    sc = short_scenario(tmp_path, {f'arm = "{ROOT}/urdf/cable_arm_2dof.urdf"':
                                   'arm = "no_such_robot"'})
    proc = run_cli("run", str(sc), "--controller", "tdc", "--out", str(tmp_path / "o"))
    assert proc.returncode == 2 and "no_such_robot" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1


def test_schema_error_object_names_key(tmp_path: Path) -> None:
    sc = short_scenario(tmp_path, {"omega = 5.0": "omega = [5.0, true]"})
    with pytest.raises(ScenarioError) as info:
        load_scenario(sc)
    assert info.value.key == "disturbance.omega"


# ---------------------------------------------------------------------- output folders
VALID = ROOT / "tests" / "data" / "valid"
FOLDERS = ROOT / "tests" / "data" / "folders"
FOLDER_CASES = tomllib.loads((FOLDERS / "cases.toml").read_text())["case"]


def _listing(folder: Path) -> dict[str, str]:
    if not folder.exists() and not folder.is_symlink():
        return {}
    if not folder.is_dir():
        return {"": folder.read_text()}
    out = {}
    for p in sorted(folder.rglob("*")):
        key = str(p.relative_to(folder))
        if p.is_symlink():
            out[key] = "-> " + os.readlink(p)
        elif p.is_file():
            out[key] = hashlib.sha256(p.read_bytes()).hexdigest()
        else:
            out[key] = "dir"
    return out


def _ours(out: Path, kind: str, files: dict[str, str], subs: dict[str, dict] | None = None
          ) -> None:
    """A folder written through OutDir (so with its manifest): ``files`` {name: text},
    ``subs`` {subfolder: {name: text}}."""
    with OutDir(out, kind=kind) as d:
        for name, text in files.items():
            d.write(name, text)
        for sub, content in (subs or {}).items():
            child = d.sub(sub)
            for name, text in content.items():
                child.write(name, text)
        d.mark_complete()


#: Files of the user's (not written by cdm-arm) planted by the user_* setups.
USER_FILES = {"report.md": "# my report\n", "summary.json": "{\"mine\": 1}\n",
              "diagram.png": "my png\n", "error.png": "my error plot\n",
              "holiday/beach.png": "sand\n"}


def _user_files(out: Path, names: list[str]) -> None:
    for name in names:
        (out / name).parent.mkdir(parents=True, exist_ok=True)
        (out / name).write_text(USER_FILES[name])


def _plant(setup: str, tmp_path: Path) -> tuple[str, list]:
    """Prepare tmp_path for a folder case; returns the --out argument and what to keep open."""
    out = tmp_path / "out"
    outside = tmp_path / "outside"
    outside.mkdir()
    (outside / "victim.txt").write_text("precious\n")
    (outside / "folder").mkdir()
    (outside / "folder" / "keep.txt").write_text("keep\n")
    held: list = []
    if setup == "empty_out":
        return "", held
    if setup == "out_is_file":
        out.write_text("a file\n")
    elif setup == "out_under_file":
        out.write_text("a file\n")
        return str(out / "run"), held
    elif setup == "link_lock":
        out.mkdir()
        (out / LOCK_NAME).symlink_to(outside / "victim.txt")
    elif setup == "link_subfolder":
        _ours(out, "compare", {"report.md": "# old\n"}, {"astmftsm": {}})
        shutil.rmtree(out / "astmftsm")
        (out / "astmftsm").symlink_to(outside / "folder")
    elif setup.startswith("link_"):
        name = {"link_metrics": "metrics.json", "link_png": "tracking.png"}[setup]
        _ours(out, "run", {name: "old\n"})
        (out / name).unlink()
        (out / name).symlink_to(outside / "victim.txt")
    elif setup == "used":
        _ours(out, "compare", {"report.md": "# another scenario\n"},
              {"old_controller": {"metrics.json": "{}\n"}})
    elif setup == "locked":
        held.append(OutDir(out))
    elif setup == "locked_sub":
        _ours(out, "compare", {"report.md": "# old\n"}, {"tdc": {"metrics.json": "{}\n"}})
        held.append(OutDir(out / "tdc"))
    elif setup == "rerun":
        _ours(out, "run", dict.fromkeys(("metrics.json", "trajectory.npz", "tracking.png",
                                         "error.png"), "old\n"))
    elif setup == "foreign":
        _ours(out, "compare", {"report.md": "# old\n"}, {"tdc": {"metrics.json": "{}\n"}})
        (out / "notes.txt").write_text("someone's notes\n")
    elif setup == "user_files":  # a folder of the user's: no manifest
        out.mkdir()
        _user_files(out, list(USER_FILES))
    elif setup == "user_files_in_compare":  # the user's files beside a compare's
        _ours(out, "compare", {"report.md": "# old\n"}, {"tdc": {"metrics.json": "{}\n"}})
        _user_files(out, ["summary.json", "diagram.png", "holiday/beach.png"])
        (out / "tdc" / "notes.txt").write_text("mine\n")
    elif setup == "user_error_png":  # a run folder where the user put an error.png
        _ours(out, "run", {"metrics.json": "{}\n"})
        _user_files(out, ["error.png", "diagram.png"])
    return str(out), held


@pytest.mark.parametrize("case", FOLDER_CASES,
                         ids=lambda c: f"{c['setup']}-{c['command']}{''.join(c['args'])}")
def test_folder_corpus(case: dict, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out, held = _plant(case["setup"], tmp_path)
    outside_before = _listing(tmp_path / "outside")
    out_before = _listing(Path(out)) if out else {}
    args = [case["command"], str(VALID / "no_envelope.toml"), "--out", out, "--quiet",
            *case["args"]]
    args += (["--controllers", "astmftsm,tdc", "--no-plots"] if case["command"] == "compare"
             else ["--controller", "tdc"])
    try:
        code = main(args)
    finally:
        for h in held:
            h.close()
    err = capsys.readouterr().err
    assert code == case["exit"], err
    for word in case["words"]:
        assert word in err, (word, err)
    assert _listing(tmp_path / "outside") == outside_before
    if code == 2:
        assert len(err.strip().splitlines()) == 1, err
        if out:
            assert _listing(Path(out)) == out_before
    else:
        folder = Path(out)
        runs = [folder] if case["command"] == "run" else [folder / "astmftsm", folder / "tdc"]
        for run in runs:
            assert not run.is_symlink()
            json.loads((run / "metrics.json").read_text())
        assert not (folder / "partial.json").exists()
        if case["setup"] == "rerun":
            assert sorted(p.name for p in folder.iterdir()) == [
                LOCK_NAME, MANIFEST_NAME, "metrics.json", "trajectory.npz"]
        for name in case.get("keep", []):  # the user's files: untouched
            assert _listing(folder).get(name) == out_before[name], name
        if case["command"] == "compare":
            users = {Path(k).parts[0] for k in case.get("keep", [])} - {"astmftsm", "tdc"}
            assert sorted(p.name for p in folder.iterdir() if p.is_dir()
                          and p.name not in users) == ["astmftsm", "tdc"]


def _popen(*args: str) -> subprocess.Popen[str]:
    return subprocess.Popen([sys.executable, "-m", "cdm_arm.cli", *args],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _wait_for(path: Path, proc: subprocess.Popen[str], timeout: float = 180.0,
              until: Callable[[Any], bool] | None = None) -> None:
    """Wait until ``path`` exists (and, with ``until``, its JSON satisfies it) while ``proc``
    runs. The timeout is a hang guard, not a speed bound."""
    deadline = time.monotonic() + timeout
    while True:
        if path.exists():
            if until is None:
                return
            try:
                if until(json.loads(path.read_text())):
                    return
            except (ValueError, OSError):
                pass  # replaced while read: try again
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline, f"{path} not ready within {timeout} s"
        time.sleep(0.02)


def test_concurrent_writers_one_refused(tmp_path: Path) -> None:
    """A second writer on a folder another process holds is refused (one line, nothing
    written); once the holder is gone the run goes through, and its metrics.json agrees with
    its trajectory.npz."""
    out = tmp_path / "run"
    holder = subprocess.Popen(
        [sys.executable, "-c", "import sys; from cdm_arm.outdir import OutDir; "
         f"d = OutDir({str(out)!r}); print('held', flush=True); sys.stdin.readline()"],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"  # readiness: the lock is taken
        args = ("run", str(VALID / "no_envelope.toml"), "--controller", "tdc", "--out",
                str(out), "--quiet", "--engine", "reference", "--no-plots")
        second = run_cli(*args)
        assert second.returncode == 2, second.stderr
        assert "another cdm-arm is writing" in second.stderr
        assert f"pid {holder.pid}" in second.stderr
        assert len(second.stderr.strip().splitlines()) == 1
        assert sorted(p.name for p in out.iterdir()) == [LOCK_NAME, MANIFEST_NAME]
    finally:
        holder.communicate("\n", timeout=30)
    third = run_cli(*args)
    assert third.returncode == 0, third.stderr
    m = json.loads((out / "metrics.json").read_text())
    assert m["controller"] == "tdc" and not (out / "partial.json").exists()
    with np.load(out / "trajectory.npz") as z:
        np.testing.assert_allclose(m["rms_error"], np.sqrt((z["e"] ** 2).mean(axis=0)))


def test_signal_during_mark_partial_waits_for_the_manifest(tmp_path: Path) -> None:
    """A SIGTERM that arrives while partial.json is written is delivered only once the
    manifest says partial too (CI once caught one between the two writes, outside the
    command's handler): the handler runs after the block, and the folder is consistent."""
    seen: list[str] = []

    def handler(signum: int, frame: object) -> None:
        seen.append(json.loads((out / MANIFEST_NAME).read_text())["state"])
        raise KeyboardInterrupt("SIGTERM")

    out = tmp_path / "o"
    previous = signal.signal(signal.SIGTERM, handler)
    try:
        with OutDir(out, kind="run") as d:
            with pytest.raises(KeyboardInterrupt):
                with signals_deferred():
                    os.kill(os.getpid(), signal.SIGTERM)
                    assert seen == []  # held, not delivered inside the block
                    d.mark_partial("running")
            assert seen == ["partial"]
            assert json.loads((out / "partial.json").read_text())["reason"] == "running"
    finally:
        signal.signal(signal.SIGTERM, previous)


def test_signal_inside_the_compiler_is_delivered_once_out_of_it() -> None:
    """SIGTERM while numba or llvmlite code is on the stack (CI once sent it while llvmlite's
    object cache ran inside a ctypes callback: the exception was lost there and the process
    segfaulted) is not raised there: it is sent again, and raised once our code runs."""
    compiler_code = {"__name__": "llvmlite.binding.executionengine", "os": os,
                     "signal": signal}
    previous = signal.signal(signal.SIGTERM, _on_signal)
    try:
        # The handler runs inside this "llvmlite" frame, at the call's next bytecode.
        exec("os.kill(os.getpid(), signal.SIGTERM)\nreached = True", compiler_code)
        assert compiler_code["reached"]  # not raised inside the compiler
        with pytest.raises(Interrupted) as info:
            deadline = time.monotonic() + 120.0  # a guard against a lost signal, not a timing
            while time.monotonic() < deadline:
                time.sleep(0.01)  # the re-sent signal raises here
        assert info.value.signum == signal.SIGTERM
    finally:
        signal.signal(signal.SIGTERM, previous)


@pytest.mark.parametrize("command", ["run", "compare"])
def test_sigterm_marks_partial(tmp_path: Path, command: str) -> None:
    """SIGTERM during a run or a compare: exit 143, the runs that finished are kept,
    partial.json says what happened (a compare also lists what finished)."""
    sc = short_scenario(tmp_path, duration=6.0)
    out = tmp_path / "o"
    if command == "run":
        proc = _popen("run", str(sc), "--controller", "tdc", "--out", str(out), "--quiet",
                      "--engine", "reference", "--no-plots")
        _wait_for(out / "partial.json", proc)
    else:
        proc = _popen("compare", str(sc), "--out", str(out), "--quiet", "--engine",
                      "reference", "--no-plots", "--controllers", "tdc,nftsm")
        # Ready once the compare has recorded tdc as finished (its metrics.json is written a
        # moment before that, inside the run).
        _wait_for(out / "partial.json", proc, until=lambda m: m.get("finished") == ["tdc"])
    proc.send_signal(signal.SIGTERM)
    # The timeout catches a process that ignores SIGTERM (a hang), not a slow exit: on a
    # loaded machine the interpreter's shutdown alone took more than 5 s.
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 143, err
    assert "Traceback" not in err and "marked partial" in err
    marker = json.loads((out / "partial.json").read_text())
    assert marker["partial"] and "SIGTERM" in marker["reason"]
    if command == "compare":
        assert marker["finished"] == ["tdc"]
        json.loads((out / "tdc" / "metrics.json").read_text())
        assert not (out / "report.md").exists()
    elif (out / "metrics.json").exists():  # an engine that hands back the finished samples
        assert "saved" in marker["reason"]
        json.loads((out / "metrics.json").read_text())
    else:
        assert "no samples saved" in marker["reason"]


def test_full_stdout_is_not_an_error(tmp_path: Path) -> None:
    """A full stdout after a saved run: exit 0, the files are there."""
    out = tmp_path / "run"
    with open("/dev/full", "w") as full:
        proc = subprocess.run([sys.executable, "-m", "cdm_arm.cli", "run",
                               str(VALID / "no_envelope.toml"), "--controller", "tdc", "--out",
                               str(out), "--no-plots", "--engine", "reference"], stdout=full,
                              stderr=subprocess.PIPE,
                              text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert "Traceback" not in proc.stderr
    json.loads((out / "metrics.json").read_text())


def test_no_space_names_the_file(tmp_path: Path) -> None:
    """A write that fails (here: a 20 kB file-size limit, as a full disk would) names the file,
    on one line, and leaves no temporary file behind."""
    import resource

    def limit() -> None:
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (20_000, 20_000))

    out = tmp_path / "run"
    proc = subprocess.run([sys.executable, "-m", "cdm_arm.cli", "run",
                           str(VALID / "no_envelope.toml"), "--controller", "tdc", "--out",
                           str(out), "--no-plots", "--quiet", "--engine", "reference"],
                          capture_output=True, text=True,
                          timeout=120, preexec_fn=limit)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "trajectory.npz" in lines[0] and "File too large" in lines[0]
    assert not [p for p in out.iterdir() if p.name.endswith(".tmp")]


def test_view_on_all_interfaces_warns(monkeypatch: pytest.MonkeyPatch,
                                      capsys: pytest.CaptureFixture[str]) -> None:
    viewer_app = pytest.importorskip("viewer.app")  # the optional 'viewer' extra
    calls = []
    monkeypatch.setattr(viewer_app, "serve", lambda dirs, host, port, **kw: calls.append(host))
    assert main(["view", "some_folder", "--host", "0.0.0.0"]) == 0
    assert calls == ["0.0.0.0"] and "no authentication" in capsys.readouterr().err
    assert main(["view", "some_folder"]) == 0
    assert "authentication" not in capsys.readouterr().err
