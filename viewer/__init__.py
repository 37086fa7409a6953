"""Web viewer of cdm_arm runs (the ``viewer`` extra: viser).

``cdm-arm view DIR [DIR ...]`` serves it; in Python::

    from viewer import start_viewer
    app = start_viewer(["out/paper"], host="127.0.0.1", port=8080)
    ...               # app.url, app.set_time(1.0), app.play()
    app.stop()

``cdm-arm tune SCENARIO`` serves the tune page (:mod:`viewer.tune`): change a gain, see the
run again::

    from viewer import start_tune
    tune = start_tune("benchmarks/paper_2dof.toml", ["astmftsm"], port=8080)
    ...               # tune.url; tune.pages (one per browser tab)
    tune.stop()

The library ``cdm_arm`` never imports this package.
"""

from __future__ import annotations

from viewer.data import Run, ViewerError, load_runs

__all__ = ["Run", "ViewerError", "load_runs", "start_viewer", "serve", "ViewerApp",
           "start_tune", "serve_tune"]


def __getattr__(name: str):  # viser is imported only when the server is wanted
    if name in ("start_viewer", "serve", "ViewerApp"):
        from viewer import app

        return getattr(app, name)
    if name in ("start_tune", "serve_tune"):
        from viewer import tune

        return getattr(tune, name)
    raise AttributeError(name)
