"""Paper case (20 s), fused engine in-process: wall and CPU-time (``time.process_time``: what a
dedicated core gives on a loaded machine) real-time factors, best of 7, for the default
integrator (error-controlled ROS34PW2 reusing its link derivatives), the same with the exact
Jacobian every step, error-controlled RODAS4 (the previous default) and the first version's
one RODAS4 step per period. Run: `.venv/bin/python benchmarks/paper_rtf.py`."""

import os
import time
from pathlib import Path

from cdm_arm.engine import simulate_fast, warmup
from cdm_arm.experiment.scenario import load_scenario
from cdm_arm.plant.flexible import FlexiblePlant

warmup()
sc = load_scenario(Path(__file__).resolve().parent / "paper_2dof.toml")
print(f"# cpu_rtf {time.strftime('%Y-%m-%d %H:%M')} load {os.getloadavg()[0]:.2f}")
for ctrl in ("astmftsm", "nftsm", "tdc"):
    inp = {**sc.simulation_inputs(ctrl), "progress": False}
    for name, plant in (("default (ros34pw2 ec)", FlexiblePlant(inp["arm"])),
                        ("ros34pw2 ec exact J", FlexiblePlant(inp["arm"], jacobian_reuse=0)),
                        ("rodas4 ec", FlexiblePlant(inp["arm"], "rodas4")),
                        ("rodas4 x1 (first)", FlexiblePlant(inp["arm"], "rodas4", 1))):
        w, c = 1e9, 1e9
        for _ in range(7):
            t0, c0 = time.perf_counter(), time.process_time()
            simulate_fast(**{**inp, "plant": plant})
            w, c = min(w, time.perf_counter() - t0), min(c, time.process_time() - c0)
        print(f"{ctrl:9s} {name:22s} wall RTF {20 / w:6.1f}x   CPU-time RTF {20 / c:6.1f}x")
