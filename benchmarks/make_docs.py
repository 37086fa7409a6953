"""Regenerate docs/benchmarks.md from the benchmark scripts' own output (``make bench``).

Each script runs as its own process; what it prints goes into the page as written, under a
header with the command, the date, the machine (cores, CPU model) and the load average before
and after it ran. Nothing is edited by hand: the page is rewritten whole each time.

Run: ``.venv/bin/python benchmarks/make_docs.py`` (quick mode: the smallest run of each script
that answers its question, a few minutes) or ``--full`` (every row of every script, much
longer: the batch rows alone take minutes). ``--out PATH`` writes elsewhere;
``--only NAME[,NAME]`` runs only those scripts (their names below).
"""

from __future__ import annotations

import argparse
import os
import platform
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
OUT = ROOT / "docs" / "benchmarks.md"


@dataclass(frozen=True)
class Bench:
    """One script of benchmarks/ and what its table measures.

    Attributes:
        name: The script's file name without ``.py``.
        what: One sentence for the page.
        quick: Arguments of the quick mode (the default of ``make bench``).
        full: Arguments of ``--full``.
    """

    name: str
    what: str
    quick: tuple[str, ...] = ()
    full: tuple[str, ...] = ()


BENCHES = (
    Bench("plant_speed", "µs per `FlexiblePlant.step` called from Python, compiled plant and "
          "NumPy reference, default integrator and RODAS4, on three arms."),
    Bench("integrator_accuracy", "Accuracy and cost of every integrator against a tight SciPy "
          "DOP853 reference (quick mode: the first problem only, fewer rows; `--full` adds the "
          "other problems and the whole-Jacobian-reuse study).", quick=("--quick",)),
    Bench("speed", "Single-run real-time factors (fused engine and reference engine), per-call "
          "costs, the Pinocchio floor, and the aggregate real-time factor of a batch on a "
          "process pool (quick mode: a batch of 20 copies of the paper case).",
          quick=("--sizes", "1,20", "--variations", "copies"), full=()),
    Bench("cables_speed", "Real-time factors of routed cable arms (the paper's 2n and n+1 "
          "rebuilds, with and without slack): the Python cable loop against the compiled one "
          "(quick mode: 2 s of the paper's case, tdc only).",
          quick=("--duration", "2", "--controllers", "tdc")),
)


def cpu_model() -> str:
    """The CPU model from /proc/cpuinfo (Linux), else what ``platform`` knows."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def load() -> str:
    one, five, fifteen = os.getloadavg()
    return f"{one:.2f} / {five:.2f} / {fifteen:.2f}"


def run(bench: Bench, full: bool) -> str:
    """Run one script; its section of the page (header, then its output verbatim)."""
    args = bench.full if full else bench.quick
    cmd = [sys.executable, str(ROOT / "benchmarks" / f"{bench.name}.py"), *args]
    shown = " ".join([".venv/bin/python", f"benchmarks/{bench.name}.py", *args])
    before, start = load(), time.strftime("%Y-%m-%d %H:%M %Z")
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, check=False)
    wall = time.perf_counter() - t0
    print(f"{bench.name}: {wall:.0f} s, exit {proc.returncode}", file=sys.stderr)
    out = proc.stdout.rstrip() or "(no output)"
    if proc.returncode != 0:
        out += f"\n\n# exit {proc.returncode}; stderr:\n" + proc.stderr.strip()[-4000:]
    return "\n".join([
        f"## {bench.name}", "", bench.what, "",
        f"- command: `{shown}`",
        f"- started {start}, took {wall:.0f} s",
        f"- machine: {os.cpu_count()} cores, {cpu_model()}, {platform.system()} "
        f"{platform.machine()}, Python {platform.python_version()}",
        f"- load average (1 / 5 / 15 min) before: {before}, after: {load()}",
        "", "```", out, "```", ""])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--full", action="store_true", help="every row of every script (long)")
    ap.add_argument("--out", type=Path, default=OUT, help=f"page to write ({OUT.name})")
    ap.add_argument("--only", default="", help="comma-separated script names to run")
    args = ap.parse_args(argv)
    only = {n.strip() for n in args.only.split(",") if n.strip()}
    unknown = only - {b.name for b in BENCHES}
    if unknown:
        ap.error(f"unknown script(s) {sorted(unknown)}; choose from "
                 f"{[b.name for b in BENCHES]}")
    t0 = time.perf_counter()
    sections = [run(b, args.full) for b in BENCHES if not only or b.name in only]
    total = time.perf_counter() - t0
    head = [
        "# Benchmarks", "",
        "Generated by `make bench` (`benchmarks/make_docs.py"
        + (" --full" if args.full else "") + "`): every table below is a benchmark script's "
        "own output, run as the command under its heading. Do not edit by hand; rerun.", "",
        f"{'Full' if args.full else 'Quick'} mode; the whole page took {total:.0f} s. The "
        "machine is shared: wall-clock columns move with the load printed in each header, "
        "so compare the rows of one table, not numbers across tables or machines (the CPU "
        "columns are what a dedicated core gives). Longer studies with their own commands: "
        "[integrator.md](integrator.md), [speed_and_robustness.md](speed_and_robustness.md), "
        "[arms.md](arms.md), [viewer.md](viewer.md) (tune latency).", ""]
    args.out.write_text("\n".join(head + sections), encoding="utf-8")
    print(f"wrote {args.out} ({total:.0f} s)", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
