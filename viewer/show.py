"""Look at results in the web viewer from Python, without writing them to disk first.

    from viewer.show import show
    app = show(result)                        # a SimulationResult, or
    app = show({"astmftsm": r1, "tdc": r2})   # several, labelled; or run / compare folders
    ...                                       # app.url; app.set_time(2.0); app.play()
    app.stop()

The viewer needs the ``viewer`` extra (viser); this module imports the server
(:mod:`viewer.app`) only when :func:`show` is called. The library ``cdm_arm`` never imports
this module (it was ``cdm_arm/viewer.py``: there is one viewer, this package).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

from cdm_arm.errors import CdmArmError
from cdm_arm.simulation.result import SimulationResult

__all__ = ["show"]

Shown = SimulationResult | str | Path


def show(what: Shown | Iterable[Shown] | Mapping[str, SimulationResult], *,
         host: str = "127.0.0.1", port: int = 8080, block: bool = False) -> Any:
    """Serve ``what`` in the web viewer on ``host``:``port`` and return the running
    :class:`viewer.app.ViewerApp` (``block=True``: serve until Ctrl-C, as ``cdm-arm view``).

    Args:
        what: A :class:`SimulationResult`, a run or compare folder, a list of these, or a
            mapping ``{label: result}`` (the labels shown on the page; by default a result is
            labelled by its controller).
        host: Address to listen on (127.0.0.1: this machine only).
        port: Port; a busy port is an error (0: any free port).
        block: Serve until Ctrl-C instead of returning at once.

    Raises:
        CdmArmError: the viewer extra is not installed, or the viewer refuses the input
            (:class:`viewer.ViewerError`: runs of different arms, a busy port, ...).
    """
    try:
        from viewer.app import serve, start_viewer
    except ImportError as exc:
        raise CdmArmError("the viewer needs the 'viewer' extra (pip install "
                          f"'cdm_arm[viewer]'): {exc}") from exc
    items: list[Any]
    if isinstance(what, Mapping):
        items = [(str(label), r) for label, r in what.items()]
    elif isinstance(what, SimulationResult | str | Path):
        items = [what]
    else:
        items = list(what)
    if block:
        serve(items, host=host, port=port)
        return None
    app = start_viewer(items, host=host, port=port)
    print(f"viewer: {app.url} - {len(app.runs)} run(s) of {app.arm.name}; app.stop() to stop",
          flush=True)
    return app
