"""``cdm-arm tune``: the viewer as a workbench. Change a gain, see the whole run again.

Each browser tab gets a page of its own (:class:`~viewer.tune_page.TunePage`, built in
``on_client_connect`` on that client's scene and GUI): the viewer's arm, plots and metrics
(:class:`viewer.app.ViewerApp` drawn for one client) and, on the left, a tab per controller
with a field per gain of its gains dataclass, a tab with the envelope, disturbance and
payload, "save" and "sweep around here". Its settings (:class:`TuneSettings`) are its own:
two tabs never share state.

Any change re-runs the controllers it affects in a warm worker process
(:class:`viewer.tune_worker.WarmPool`; never in the server's threads), cancelling the run of
the same page and controller that the change made stale. When the run is back, the plots,
metrics and arm show it, the run before it overlaid as a ghost ("<label> (previous)"), and
the page shows the latency from the change to the updated plots.
"""

from __future__ import annotations

import sys
import threading
import time
from pathlib import Path
from typing import Any

import viser

from cdm_arm.experiment.scenario import load_scenario
from viewer.app import _start_server, _url, check_port_free
from viewer.data import ViewerError, actuated_index, load_visual_urdf
from viewer.tune_page import TunePage
from viewer.tune_settings import TuneSettings
from viewer.tune_worker import Job, WarmPool

__all__ = ["TuneServer", "start_tune", "serve_tune"]

#: How long the server waits for the first runs before it gives up [s].
FIRST_RUN_TIMEOUT = 300.0
#: Niceness of the worker that computes the stable windows (after each run).
ANALYSIS_NICE = 10


class TuneServer:
    """The tune server: the scenario, its warm workers, the first runs, a page per tab.

    Args:
        scenario_path: The scenario file.
        labels: Controllers of the page (default: the scenario's).
        host, port: Where to serve (127.0.0.1 by default; a busy port is an error).
        workers: Worker processes.
        save_dir: The page's initial save folder (default: the scenario file's folder).
    """

    def __init__(self, scenario_path: str | Path, labels: list[str] | None = None,
                 host: str = "127.0.0.1", port: int = 8080, workers: int = 2,
                 save_dir: str | Path | None = None) -> None:
        check_port_free(host, port)  # before the workers and the first runs
        scenario = load_scenario(scenario_path)
        scenario.validate()
        names = scenario.controller_names() if not labels else list(dict.fromkeys(labels))
        n = scenario.build_arm().n_joints
        for name in names:
            scenario.build_controller(name, n)
        self.settings = TuneSettings(scenario, names)
        self.scenario = scenario
        self.labels = names
        self.arm = self.settings.arm
        self.save_dir = (Path(save_dir) if save_dir is not None else
                         Path(scenario.source).resolve().parent if scenario.source is not None
                         else Path.cwd())
        self.urdf = load_visual_urdf(self.arm)
        actuated_index(self.urdf, tuple(self.arm.joint_names), Path(self.arm.urdf_path))
        self.host = host
        self.pool = WarmPool(self.settings.data, names, workers)
        #: The stable windows of each run's gains, off the critical path (niced).
        self.analysis = WarmPool(self.settings.data, [], 1, nice=ANALYSIS_NICE)
        self.analysis.kill_after = float("inf")  # short jobs: a stale one finishes unseen
        self.pages: dict[int, TunePage] = {}
        self._lock = threading.Lock()
        self.server: viser.ViserServer | None = None
        try:
            self.first = self._first_runs()
            self.server = _start_server(host, port)
        except BaseException:
            self.pool.close()
            self.analysis.close()
            raise
        self.port = self.server.get_port()
        self.url = _url(host, self.port)
        self.server.on_client_connect(self._connect)
        self.server.on_client_disconnect(self._disconnect)

    def _first_runs(self) -> dict[str, Any]:
        """The scenario's run of every controller, shown by every new page."""
        replies: dict[str, Any] = {}
        done = threading.Event()

        def got(label: str, reply: dict[str, Any]) -> None:
            replies[label] = reply
            if len(replies) == len(self.labels):
                done.set()

        for label in self.labels:
            self.pool.submit(Job(("first", label), "run", self.settings.data, label,
                                 lambda r, label=label: got(label, r)))
        deadline = time.monotonic() + FIRST_RUN_TIMEOUT
        while not done.wait(0.2):
            if self.pool.error or time.monotonic() > deadline:
                raise ViewerError(self.pool.error or "the first runs did not finish within "
                                  f"{FIRST_RUN_TIMEOUT:.0f} s")
        bad = [r["error"] for r in replies.values() if not r["ok"]]
        if bad:
            raise ViewerError(bad[0])
        for reply in replies.values():
            reply["run"].arm = self.arm
        return replies

    def _connect(self, client: viser.ClientHandle) -> None:
        try:
            page = TunePage(self, client)
        except Exception as exc:  # one client's page failed: say it, serve the others
            print(f"cdm-arm tune: cannot build the page of client {client.client_id}: "
                  f"{type(exc).__name__}: {exc}", file=sys.stderr, flush=True)
            return
        with self._lock:
            self.pages[client.client_id] = page

    def _disconnect(self, client: viser.ClientHandle) -> None:
        with self._lock:
            page = self.pages.pop(client.client_id, None)
        if page is not None:
            page.close()

    def stop(self) -> None:
        """Stop every page, the workers and the server."""
        with self._lock:
            pages = list(self.pages.values())
            self.pages.clear()
        for page in pages:
            page.close()
        self.pool.close()
        self.analysis.close()
        if self.server is not None:
            self.server.stop()

    def __enter__(self) -> TuneServer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


def start_tune(scenario_path: str | Path, labels: list[str] | None = None,
               host: str = "127.0.0.1", port: int = 8080, workers: int = 2,
               save_dir: str | Path | None = None) -> TuneServer:
    """Check the scenario, start the workers and the first runs, then serve; returns at once
    (the server runs in its own threads). Bad input raises our errors before serving."""
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ViewerError(f"workers must be an integer >= 1, got {workers!r}")
    return TuneServer(scenario_path, labels, host, port, workers, save_dir)


def serve_tune(scenario_path: str | Path, labels: list[str] | None = None,
               host: str = "127.0.0.1", port: int = 8080, workers: int = 2) -> None:
    """Serve until Ctrl-C (``cdm-arm tune``)."""
    tune = start_tune(scenario_path, labels, host, port, workers)
    print(f"tune: {tune.url} - {tune.scenario.name} on {tune.arm.name}, controllers "
          f"{', '.join(tune.labels)}; {workers} worker(s); Ctrl-C to stop", flush=True)
    try:
        while True:
            time.sleep(0.5)
    finally:
        tune.stop()

