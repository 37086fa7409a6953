"""docs/bring_your_own_arm.md, run as written (issue 15): its files are written, its commands
run in order in a scratch folder that sees the repository's tests/ folder, and each ```text
block after a command (or a ```python block) must appear, line by line, in what it printed.

Conventions of the guide: a ```toml block whose first line is ``# <path>`` is that file; every
line of a ```sh block is a command (``cdm-arm`` is this checkout's CLI); a command commented
``# serves until Ctrl-C`` is started, waited for (its address printed), then interrupted (exit
130; it gets a free port instead of 8080, which another viewer may hold); a ```python block
runs in the scratch folder."""

from __future__ import annotations

import os
import re
import signal
import socket
import subprocess
import sys
from pathlib import Path

from .conftest import ROOT

GUIDE = ROOT / "docs" / "bring_your_own_arm.md"
BLOCK = re.compile(r"^```(\w+)\n(.*?)^```", re.S | re.M)
SERVES = "# serves until Ctrl-C"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def scratch(tmp_path: Path) -> tuple[Path, dict[str, str]]:
    work = tmp_path / "work"
    work.mkdir()
    (work / "tests").symlink_to(ROOT / "tests")
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    for name, module in (("cdm-arm", "-m cdm_arm.cli"), ("python", "")):
        shim = bin_dir / name
        shim.write_text(f'#!/bin/sh\nexec "{sys.executable}" {module} "$@"\n')
        shim.chmod(0o755)
    env = dict(os.environ, PATH=f"{bin_dir}{os.pathsep}{os.environ.get('PATH', '')}",
               PYTHONPATH=os.pathsep.join(filter(None, [str(ROOT),
                                                        os.environ.get("PYTHONPATH")])))
    return work, env


def serve_then_interrupt(command: str, work: Path, env: dict[str, str]) -> str:
    cmd = command.split(SERVES)[0].strip() + f" --port {free_port()}"
    proc = subprocess.Popen(["bash", "-c", f"exec {cmd}"], cwd=work, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stdout is not None
        line = proc.stdout.readline()  # the first line, or "" at exit
        assert line.startswith("viewer: http://127.0.0.1:"), (cmd, line, proc.poll())
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 130, (cmd, proc.returncode, err)
    return line


def test_the_guide_runs_as_written(tmp_path: Path) -> None:
    text = GUIDE.read_text(encoding="utf-8")
    blocks = BLOCK.findall(text)
    assert blocks, "no code block in the guide"
    work, env = scratch(tmp_path)
    printed = ""
    ran = {"sh": 0, "toml": 0, "text": 0, "python": 0}
    for lang, body in blocks:
        ran[lang] = ran.get(lang, 0) + 1
        if lang == "toml":
            first = body.splitlines()[0]
            assert first.startswith("# "), f"a toml block without its '# <path>' line: {first}"
            path = work / first[2:].strip()
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(body, encoding="utf-8")
        elif lang == "sh":
            printed = ""
            for command in body.splitlines():
                if not command.strip() or command.lstrip().startswith("#"):
                    continue
                if SERVES in command:
                    printed += serve_then_interrupt(command, work, env)
                    continue
                proc = subprocess.run(["bash", "-c", command], cwd=work, env=env,
                                      capture_output=True, text=True, timeout=900)
                assert proc.returncode == 0, (command, proc.returncode, proc.stderr[-2000:])
                printed += proc.stdout + proc.stderr
        elif lang == "text":
            for line in body.splitlines():
                if line.strip():
                    assert line.strip() in printed, (line, printed[-3000:])
        elif lang == "python":
            proc = subprocess.run([sys.executable, "-c", body], cwd=work, env=env,
                                  capture_output=True, text=True, timeout=900)
            assert proc.returncode == 0, proc.stderr[-2000:]
            printed = proc.stdout + proc.stderr  # a ```text block after it checks this
    assert ran["sh"] >= 6 and ran["toml"] >= 3 and ran["text"] >= 3 and ran["python"] >= 1, ran
    # What the guide says of the results.
    report = (work / "out" / "my_arm" / "report.md").read_text(encoding="utf-8")
    rows = [r for r in report.splitlines() if r.startswith("| ") and "| yes |" in r]
    assert len(rows) == 3 * len(list((work / "out" / "my_arm").glob("*/metrics.json"))), (
        "every controller keeps the envelope on every joint")
    assert "claims" not in report.lower()
    sweep = work / "out" / "my_arm_sweep"
    assert sorted(p.name for p in sweep.glob("kept_*.png")) == [
        "kept_by_dimension.png", "kept_vs_payload.png", "kept_vs_stiffness_scale.png"]
