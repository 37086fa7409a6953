"""How soon a run stops on a signal: from ``os.kill(SIGINT)`` to the KeyboardInterrupt (with
its partial result) in the caller, on the fused engine.

    .venv/bin/python benchmarks/interrupt_latency.py [--repeats 5] [--substeps 1000]

The paper's 2-DOF arm on a 200 s reference with ``substeps`` fixed sub-steps per control
period (the most allowed, ``cdm_arm.plant.MAX_SUBSTEPS``, by default: each period is 1000
Rosenbrock steps), and with error control (``--substeps 0``). Another process sends SIGINT
0.3 s after the engine's loop started; the table gives the latency of each repeat and the
samples the partial result holds. The compiled loop polls the signal pipe every
``cdm_arm.plant.kernels.interrupt.POLL_EVERY`` Rosenbrock attempts (issue 21); before, a signal
waited for the end of a chunk of 1000 control periods. Prints ``uptime``'s load beside it.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))


#: Sends SIGINT to the pid 0.3 s after it starts; prints when (time.time()).
KILLER = """import os, signal, sys, time
time.sleep(0.3)
t = time.time()
os.kill(int(sys.argv[1]), signal.SIGINT)
print(repr(t))
"""


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--substeps", type=int, default=1000,
                        help="fixed sub-steps per period (0: error control)")
    args = parser.parse_args()

    import warnings

    warnings.simplefilter("ignore")
    from cdm_arm.engine import core
    from cdm_arm.experiment.scenario import load_scenario, run_scenario

    sc = load_scenario(ROOT / "benchmarks" / "paper_2dof.toml")
    integrator = {"substeps": args.substeps} if args.substeps else {}
    sc = dataclasses.replace(sc, duration=200.0, data={**sc.data, "integrator": integrator})
    sc.validate()
    run_scenario(dataclasses.replace(sc, duration=0.05), "tdc", progress=False)  # compiled

    original = core._k_run
    rows = []
    for _ in range(args.repeats):
        sent: dict[str, float] = {}

        def k_run(wf, wi, off, k, *a, sent=sent):  # type: ignore[no-untyped-def]
            if "armed" not in sent:  # another process signals (a thread would wait for the
                sent["armed"] = 1.0  # GIL, which the compiled loop holds)
                sent["proc"] = subprocess.Popen(
                    [sys.executable, "-c", KILLER, str(os.getpid())], stdout=subprocess.PIPE,
                    text=True)
            return original(wf, wi, off, k, *a)

        core._k_run = k_run
        try:
            run_scenario(sc, "tdc", progress=False)
            raise SystemExit("the run ended before the signal")
        except KeyboardInterrupt as exc:
            caught = time.time()
            latency = caught - float(sent["proc"].communicate()[0])
            rows.append((latency, len(exc.partial_result.t)))
        finally:
            core._k_run = original
    load = os.getloadavg()
    mode = f"{args.substeps} fixed sub-steps" if args.substeps else "error control"
    print(f"signal to KeyboardInterrupt, paper 2-DOF arm, tdc, {mode} per 1 ms period "
          f"(load {load[0]:.2f}, {load[1]:.2f}, {load[2]:.2f}):")
    print("| repeat | latency [ms] | samples saved |")
    print("|---|---|---|")
    for i, (lat, samples) in enumerate(rows):
        print(f"| {i + 1} | {lat * 1e3:.1f} | {samples} |")
    print(f"median {statistics.median(r[0] for r in rows) * 1e3:.1f} ms")


if __name__ == "__main__":
    main()
