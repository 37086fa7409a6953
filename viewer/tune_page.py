"""One browser tab of the tune page (:class:`TunePage`, built on that client's scene and GUI):
the viewer's arm, plots and metrics, a field per gain, the envelope / disturbance / payload tab,
"save" (:func:`save_target`) and "sweep around here"; its settings are its own. The server
that makes one page per tab is :mod:`viewer.tune`.
"""

from __future__ import annotations

import copy
import dataclasses
import re
import threading
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

import viser

from cdm_arm.names import md_escape, shorten, slug
from viewer.app import ViewerApp
from viewer.data import Run
from viewer.tune_settings import Knob, TuneError
from viewer.tune_worker import Job

if TYPE_CHECKING:
    from viewer.tune import TuneServer

__all__ = ["TunePage", "save_target", "default_save_name"]

_SAVE_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._+-]*\.toml")


PREVIOUS = " (previous)"


#: A comma-separated field is applied when its typing pauses this long [s].
TEXT_PAUSE = 0.4


def _summary(label: str, metrics: dict[str, Any], note: str | None = None) -> str:
    """One line: kept or where it left the envelope, RMS error per joint (4 digits)."""
    rms = ", ".join(f"{x:.4g}" for x in metrics["rms_error"])
    v = metrics.get("envelope_violation")
    if note or metrics.get("diverged"):
        status = f"DIVERGED ({md_escape(note or metrics['diverged'])})"
    elif v is None:
        status = "envelope kept"
    else:
        status = f"ENVELOPE VIOLATED at t = {v['t']:.4f} s on {md_escape(v['joint'])}"
    return f"**{md_escape(label)}**: {status}; RMS error [{rms}] rad"


def default_save_name(scenario_name: str) -> str:
    """``<slug of the scenario name>_tuned.toml``: a plain file name whatever the name holds
    (a name of ``../../x`` cannot lead the file out of its folder)."""
    return f"{slug(scenario_name)}_tuned.toml"


def save_target(name: str, folder: str | Path) -> Path:
    """``folder / name`` for a save: ``name`` a plain file name ending in ``.toml`` (no
    separator, no leading dot), ``folder`` an existing folder; else :class:`TuneError`."""
    name = str(name).strip()
    if not (_SAVE_NAME.fullmatch(name) and len(name) <= 255):
        raise TuneError(f"save: {shorten(name)} is not a plain file name ending in .toml "
                        "(letters, digits and ._+- only; pick the folder in 'Save folder')")
    where = Path(str(folder).strip()).expanduser()
    if not where.is_dir():
        raise TuneError(f"save: {where}: no such folder")
    return where / name


class TunePage:
    """One tab's page: its settings, its runs, its fields.

    Attributes:
        settings: This page's :class:`TuneSettings` (a copy of the server's).
        current: Per controller label, the run shown. previous: the runs before the last
            change, overlaid as ghosts.
        latency: Seconds from the last change to its updated plots (``None`` before one).
        runs_done: Runs shown since the page opened (the first runs excluded).
    """

    def __init__(self, tune: TuneServer, client: viser.ClientHandle) -> None:
        self.tune, self.client = tune, client
        self.settings = copy.copy(tune.settings)
        self.settings.data = copy.deepcopy(tune.settings.data)
        self.settings.original = copy.deepcopy(tune.settings.original)
        self.settings.windows = dict(tune.settings.windows)
        self.settings.k1_ceiling = dict(tune.settings.k1_ceiling)
        self._good = copy.deepcopy(self.settings.data)
        self.current: dict[str, Run] = {k: tune.first[k]["run"] for k in tune.labels}
        self.metrics: dict[str, dict[str, Any]] = {k: tune.first[k]["metrics"]
                                                   for k in tune.labels}
        self.previous: dict[str, Run] = {}
        self.version: dict[str, int] = dict.fromkeys(tune.labels, 0)
        self.pending: dict[str, int] = {}
        self.latency: float | None = None
        self.worker_s: float | None = None
        self.worker_cpu_s: float | None = None
        #: Of the last latency: change to the last reply [s], and drawing the plots [s].
        self.reply_s: float | None = None
        self.draw_s: float | None = None
        self.runs_done = 0
        self.cancelled = 0
        self.message = ""
        self.sweep_text = ""
        self._change_t = 0.0
        self._change_labels: list[str] = []
        self._lock = threading.RLock()
        self._closed = False
        self.view = ViewerApp(tune.server, list(self.current.values()), tune.urdf, tune.host,
                              client=client)
        self._fields: list[tuple[Knob, Any]] = []
        self._timers: dict[str, threading.Timer] = {}
        self._window_md: dict[str, Any] = {}
        self._failed = False  # a run of the change in progress was refused
        self._before = (dict(self.current), dict(self.previous), dict(self.metrics))
        with client.atomic():
            self._build()

    # ------------------------------------------------------------------ GUI
    def _build(self) -> None:
        gui = self.client.gui
        with gui.add_folder("Tune", order=-1000.0):
            self._status_md = gui.add_markdown(self._status_text())
            self._message_md = gui.add_markdown("")
            tabs = gui.add_tab_group()
            for label in self.tune.labels:
                with tabs.add_tab(label):
                    self._window_md[label] = gui.add_markdown(self._windows_text(label))
                    for knob in self.settings.controller_knobs(label):
                        self._add_field(knob)
            with tabs.add_tab("scenario"):
                for knob in self.settings.scenario_knobs():
                    self._add_field(knob)
            self._save_dir = gui.add_text("Save folder", initial_value=str(self.tune.save_dir),
                                          hint="the folder the scenario is saved in")
            self._save_path = gui.add_text("Save as", initial_value=default_save_name(
                self.tune.scenario.name), hint="a file name ending in .toml (no folder)")
            self._overwrite = gui.add_checkbox("Overwrite an existing file",
                                               initial_value=False)
            self._save_btn = gui.add_button("Save scenario", icon=viser.Icon.DEVICE_FLOPPY)
            self._save_btn.on_click(lambda _: self.save(
                self._save_path.value, self._save_dir.value, bool(self._overwrite.value)))
            self._sweep_runs = gui.add_number("Sweep runs", initial_value=16, min=2, max=200,
                                              step=1)
            self._sweep_btn = gui.add_button("Sweep around here",
                                             icon=viser.Icon.ARROWS_SHUFFLE)
            self._sweep_btn.on_click(lambda _: self.sweep(int(self._sweep_runs.value)))
            self._sweep_md = gui.add_markdown("")

    def _add_field(self, knob: Knob) -> None:
        gui = self.client.gui
        value = self.settings.value(knob)
        if knob.kind == "bool":
            h = gui.add_checkbox(knob.label, initial_value=bool(value), hint=knob.hint)
        elif knob.kind in ("vector", "optional"):  # optional: "unset" until a number is typed
            h = gui.add_text(knob.label, initial_value=str(value), hint=knob.hint)
        else:
            v = float(value)
            step = 1.0 if knob.key[-1] == "tde_delay_steps" else 1e-7
            h = gui.add_number(knob.label, initial_value=int(v) if step == 1.0 else v,
                               step=step, hint=knob.hint)
        h.on_update(lambda event, knob=knob, h=h: self._on_field(event, knob, h))
        self._fields.append((knob, h))

    def _on_field(self, event: Any, knob: Knob, handle: Any) -> None:
        if event.client is None or self._closed:  # set by the server: no run
            return
        if knob.kind not in ("vector", "optional"):
            self.change(knob, handle.value)
            return
        # Text is typed over several keystrokes ("0.1, 0.0" is on its way to "0.1, 0.05"):
        # applied once the typing pauses.
        with self._lock:
            timer = self._timers.pop(knob.name, None)
            if timer is not None:
                timer.cancel()
            timer = threading.Timer(TEXT_PAUSE, self.change, args=(knob, handle.value))
            timer.daemon = True
            self._timers[knob.name] = timer
            timer.start()

    # ------------------------------------------------------------------ changes
    def knob(self, name: str) -> Knob:
        """The knob of dotted name ``name`` (``controllers.tdc.M_bar[1]``)."""
        for knob, _ in self._fields:
            if knob.name == name:
                return knob
        raise TuneError(f"no field {name!r} on this page")

    def change(self, knob: Knob, raw: Any) -> None:
        """Take a new value for ``knob`` (from the page or a test) and re-run what it
        affects; a refused value is a message in the page and the field goes back."""
        t_change = time.monotonic()
        with self._lock:
            try:
                labels = self.settings.set(knob, raw)
            except TuneError as exc:  # the field keeps what is typed (typing goes on)
                self._say(f"⚠ {exc} (not applied: the runs shown keep the last accepted "
                          "value)")
                return
            self._say("")
            self._change_t, self._change_labels = t_change, labels
            self._failed = False
            self._before = (dict(self.current), dict(self.previous), dict(self.metrics))
            self._submit(labels)

    def _submit(self, labels: list[str]) -> None:
        for label in labels:
            self.version[label] += 1
            if label in self.pending:
                self.cancelled += 1
            self.pending[label] = self.version[label]
            version = self.version[label]
            self.tune.pool.submit(Job(
                (id(self), label), "run", self.settings.data, label,
                lambda r, label=label, v=version: self._done(label, v, r)))
        self._status_md.content = self._status_text(running=True)

    def _done(self, label: str, version: int, reply: dict[str, Any]) -> None:
        with self._lock:
            if self._closed or self.version[label] != version:
                return  # a newer change made this run stale
            self.pending.pop(label, None)
            if not reply["ok"]:
                self._say(f"⚠ {reply['error']} (not applied: the runs shown keep the last "
                          "accepted settings)")
                self.settings.data = copy.deepcopy(self._good)
                self._failed = True
            else:
                run: Run = reply["run"]
                run.arm = self.tune.arm
                old = self.current[label]
                self.previous[label] = dataclasses.replace(old, label=label + PREVIOUS,
                                                           ghost=True)
                self.current[label] = run
                self.metrics[label] = reply["metrics"]
                if self.settings.windows.get(label) is not None:  # M̄ windows, later
                    data = copy.deepcopy(self.settings.data)
                    self.tune.analysis.submit(Job(
                        (id(self), label), "windows", data, label,
                        lambda r, label=label, v=version: self._windows(label, v, r)))
                self.worker_s = reply.get("worker_s")
                self.worker_cpu_s = reply.get("worker_cpu_s")
                self.runs_done += 1
                if reply.get("diverged"):
                    self._say(f"⚠ {label}: {reply['diverged']}")
            if self.pending:
                self._status_md.content = self._status_text(running=True)
                return
            if self._failed:  # a run refused the change: back to the runs before it
                self._failed = False
                self.current, self.previous, self.metrics = self._before
                self._status_md.content = self._status_text()
                return
            self._good = copy.deepcopy(self.settings.data)
            t_draw = time.monotonic()

            def plots_sent() -> None:  # before the 3D scene's update
                self.draw_s = time.monotonic() - t_draw
                self.reply_s = t_draw - self._change_t
                self.latency = time.monotonic() - self._change_t
                self._status_md.content = self._status_text()

            self.view.set_runs(self._shown(), driver=self._change_labels[0]
                               if self._change_labels else None, then=plots_sent)

    def _windows(self, label: str, version: int, reply: dict[str, Any]) -> None:
        """The stable windows of the gains of a finished run (after its plots)."""
        with self._lock:
            if self._closed or self.version[label] != version or not reply.get("ok"):
                return
            if reply.get("windows") is not None:
                self.settings.windows[label] = reply["windows"]
                self.settings.k1_ceiling[label] = reply.get("k1_ceiling")
                self._window_md[label].content = self._windows_text(label)
            if not self.pending:
                self._status_md.content = self._status_text()

    def _windows_text(self, label: str) -> str:
        """The range of M̄ per joint from the stability analysis, for the gains now set."""
        windows = self.settings.windows.get(label)
        if not windows:
            return ("<small>ranges: half a decade either side of each value (no stability "
                    "analysis for this controller)</small>")
        cells = []
        for w in windows:
            win = w["window"]
            inside = win is not None and win[0] <= w["M_bar"] <= win[1]
            text = "none" if win is None else f"[{win[0]:.2g}, {win[1]:.2g}]"
            cells.append(f"{md_escape(w['joint'])} {text}" + ("" if inside else " ⚠"))
        text = ("stable window of M_bar per joint (cdm_arm.control.tuning, for these gains; ⚠: "
                "M_bar outside it): " + "; ".join(cells))
        ceiling = self.settings.k1_ceiling.get(label)
        if ceiling is not None:
            text += (f". k1 stable up to {ceiling:.3g} (k1_ceiling: the linearised law with k1 "
                     "held; k1_init and k1's growth should stay below it)" if ceiling > 0 else
                     ". No k1 is stable with these M_bar (k1_ceiling = 0)")
        return f"<small>{text}</small>"

    def _shown(self) -> list[Run]:
        runs = list(self.current.values())
        runs += [self.previous[k] for k in self._change_labels if k in self.previous]
        return runs

    def _say(self, text: str) -> None:
        """Show ``text`` in the page, as text (it quotes names, paths and errors from the
        input: escaped, :func:`cdm_arm.names.md_escape`)."""
        self.message = text
        self._message_md.content = md_escape(text)

    def _status_text(self, running: bool = False) -> str:
        lines = [_summary(k, self.metrics[k]) for k in self.tune.labels]
        if running:
            head = f"running {md_escape(', '.join(sorted(self.pending)))} ..."
        elif self.latency is None:
            head = "change a field: the run is repeated with it"
        else:
            head = (f"run {self.runs_done} shown: change to updated plots "
                    f"**{self.latency:.3f} s** (the run: {self.worker_s:.3f} s in its worker, "
                    f"{self.worker_cpu_s:.3f} s of CPU)")
        if self.cancelled:
            head += f"; stale runs cancelled: {self.cancelled}"
        problems = self._window_lines()
        return "\n\n".join([head, *lines, *problems])

    def _window_lines(self) -> list[str]:
        out = []
        for label in self.tune.labels:
            windows = self.settings.windows.get(label)
            if not windows:
                continue
            bad = [w for w in windows if w["window"] is None
                   or not w["window"][0] <= w["M_bar"] <= w["window"][1]]
            for w in bad:
                win = ("no stable window" if w["window"] is None else
                       f"outside its stable window [{w['window'][0]:.2g}, "
                       f"{w['window'][1]:.2g}]")
                out.append(f"{md_escape(label)}: M_bar {w['M_bar']:.3g} of "
                           f"{md_escape(w['joint'])} is {win}")
        return out

    # ------------------------------------------------------------------ save, sweep
    def save(self, name: str, folder: str | Path | None = None,
             overwrite: bool = False) -> Path | None:
        """Write the page's settings as scenario file ``name`` (a plain file name ending in
        ``.toml``, no folder) in ``folder`` (default: the server's save folder, the
        scenario's own); an existing file only with ``overwrite`` (the page's checkbox,
        unticked again after each save), never the scenario the page was opened on.
        The outcome is a message in the page."""
        with self._lock:
            try:
                target = save_target(name, self.tune.save_dir if not folder else folder)
                out = self.settings.save(target, overwrite=overwrite)
            except TuneError as exc:
                self._say(f"⚠ {exc}")
                return None
            finally:
                if overwrite and hasattr(self, "_overwrite"):
                    self._overwrite.value = False  # a confirmation is for one save
            changed = self.settings.changes()
            label = self._change_labels[0] if self._change_labels else self.tune.labels[0]
            self._say(f"saved {out} ({len(changed)} change(s)); `cdm-arm run {out} "
                      f"--controller {label} --out DIR` reproduces the run")
            return out

    def sweep(self, runs: int, label: str | None = None, spread: float = 1.25) -> None:
        """A batch of ``runs`` variations around the current settings of ``label`` (default:
        the last changed controller) in a worker; the envelope-kept rate in the page."""
        if not (isinstance(runs, int) and 2 <= runs <= 200):
            self._say(f"⚠ sweep runs must be an integer in 2..200, got {runs!r}")
            return
        if label is None:
            label = self._change_labels[0] if self._change_labels else self.tune.labels[0]
        t0 = time.monotonic()
        self.sweep_text = f"sweep of {md_escape(label)}: {runs} runs ..."
        self._sweep_md.content = self.sweep_text

        def done(reply: dict[str, Any]) -> None:
            if not reply["ok"]:
                text = f"⚠ sweep: {md_escape(reply['error'])}"
            else:
                k, n = reply["kept"], reply["runs"]
                s = reply["spread"]
                text = (f"sweep of **{md_escape(label)}** around here: envelope kept in "
                        f"**{k} / {n}** "
                        f"runs ({100.0 * k / n:.1f} %); its tunable gains and the "
                        f"disturbance amplitude x [{1 / s:.2f}, {s:.2f}], payload "
                        f"{reply['payload']:g} + 0..{s - 1:.2f} kg; "
                        f"{time.monotonic() - t0:.1f} s")
                if reply["left_out"]:
                    text += "; not in the batch: " + md_escape(", ".join(reply["left_out"]))
            with self._lock:
                self.sweep_text = text
                if not self._closed:
                    self._sweep_md.content = text

        self.tune.pool.submit(Job((id(self), f"sweep:{label}"), "sweep", self.settings.data,
                                  label, done, extra={"runs": runs, "spread": spread,
                                                      "seed": 0}))

    def close(self) -> None:
        """The tab went away: cancel its runs, stop its playback."""
        with self._lock:
            self._closed = True
            for timer in self._timers.values():
                timer.cancel()
        self.tune.pool.cancel(page=id(self))
        self.tune.analysis.cancel(page=id(self))
        self.view.stop()
