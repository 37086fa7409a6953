"""Names are data (issue 21): the name rules, slugs and escapes of :mod:`cdm_arm.names`, the
hostile-names corpus (``tests/data/hostile``) through every writer, tune's Save, and the one
line a dropped connection leaves in the viewer's log.

The sanitiser checks (:func:`check_folder`) hold for every output folder the corpus makes:
nothing written outside ``--out``, every file a plain name listed in a manifest, the user's
files beside it untouched, and ``report.md`` rendered (markdown-it with raw HTML on, as viser
renders markdown) without an element, a link or a table cell that came from the input.
"""

from __future__ import annotations

import hashlib
import io
import json
import logging
import re
import socket
import time
import tomllib
from html.parser import HTMLParser
from pathlib import Path

import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from cdm_arm.cli import main
from cdm_arm.names import (
    _INVISIBLE,
    NAME_MAX,
    PLAIN_MAX,
    SLUG_MAX,
    BadName,
    check_text,
    is_plain,
    md_escape,
    mpl_escape,
    plain_name,
    slug,
    unique_slugs,
)
from cdm_arm.outdir import LOCK_NAME, MANIFEST_NAME, read_manifest, safe_name

from .conftest import ROOT

HOSTILE = ROOT / "tests" / "data" / "hostile"
CASES = tomllib.loads((HOSTILE / "cases.toml").read_text())["case"]
#: The most an error line may take for a 5000-character value [characters].
ERROR_LINE_MAX = 600


# ---------------------------------------------------------------------- the rules
@pytest.mark.parametrize("name", ["tdc", "astmftsm_2", "a.b-c+d", "A" * PLAIN_MAX])
def test_plain_names_accepted(name: str) -> None:
    assert plain_name(name) == name and is_plain(name)


@pytest.mark.parametrize("name", [
    "tdc\n", "\ntdc", "a b", "a/b", "..", ".", ".hidden", "-x", "", "a" * (PLAIN_MAX + 1),
    "report.md", "partial.json", "cdm-arm.manifest.json", "x.png", "notes.JSON", "é", "a\0b",
    "<script>", "a\\b",
])
def test_plain_names_refused(name: str) -> None:
    """Anchored to the whole string (a trailing newline is refused), a length limit, and no
    name of a file cdm-arm writes."""
    with pytest.raises(BadName):
        plain_name(name)
    assert not is_plain(name)


@pytest.mark.parametrize("text,why", [
    ("a\nb", "U+000A"), ("tab\t", "U+0009"), ("\x1b[31m", "U+001B"), ("x\x7f", "U+007F"),
    ("x\x85", "U+0085"), ("rtl\u202e", "U+202E"), ("", "empty"),
    ("j" * (NAME_MAX + 1), "too long"),
])
def test_text_refused_with_a_short_message(text: str, why: str) -> None:
    with pytest.raises(BadName, match=re.escape(why)) as info:
        check_text(text, "joint name")
    assert len(str(info.value)) < 300 and "\n" not in str(info.value)


def test_text_accepts_vendor_names() -> None:
    for name in ("panda joint-1.a", "ns:elbow.v2", "arm/shoulder", "<b>", "ÄÖ 関節", "$x$"):
        assert check_text(name) == name
    assert check_text("two\nlines\tok", multiline=True) == "two\nlines\tok"


@settings(max_examples=300, deadline=None)
@given(st.lists(st.text(max_size=80), min_size=1, max_size=6, unique=True))
def test_slugs_are_plain_and_never_collide(names: list[str]) -> None:
    """Every slug is a plain file-name part of bounded length; different names (also ones
    that differ only in case) never share one."""
    slugs = unique_slugs(names)
    for s in slugs.values():
        assert safe_name(s) == s and len(s) <= SLUG_MAX + 20
    assert len({s.casefold() for s in slugs.values()}) == len(names)
    for n in names:
        assert slug(n) == slug(n)  # deterministic


def test_slug_keeps_plain_names_and_hashes_the_rest() -> None:
    assert slug("shoulder") == "shoulder"
    assert slug("x/../../../ESCAPED").startswith("x_.._.._.._ESCAPED-")
    assert "/" not in slug("../..") and slug("../..") != slug("..")
    clash = unique_slugs(["Joint", "joint"])
    assert clash["Joint"] != clash["joint"] and clash["Joint"].casefold() != \
        clash["joint"].casefold()
    twin = unique_slugs(["a b", "a_b"])
    assert twin["a_b"] == "a_b" and twin["a b"] != "a_b"


class _Elements(HTMLParser):
    """The elements, attributes and text of rendered HTML."""

    def __init__(self) -> None:
        super().__init__()
        self.tags: list[str] = []
        self.attrs: list[tuple[str, str | None]] = []
        self.text: list[str] = []

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        self.tags.append(tag)
        self.attrs += attrs

    def handle_data(self, data: str) -> None:
        self.text.append(data)


def render(markdown: str) -> _Elements:
    """``markdown`` rendered as viser renders it (raw HTML on, GFM tables), parsed."""
    from markdown_it import MarkdownIt

    html = MarkdownIt("commonmark", {"html": True}).enable("table").render(markdown)
    parsed = _Elements()
    parsed.feed(html)
    return parsed


PRINTABLE = st.text(st.characters(blacklist_categories=("Cc", "Cs")), min_size=1, max_size=60)


@settings(max_examples=300, deadline=None)
@given(PRINTABLE)
@example("\u2066")  # a bidi isolate (category Cf): shown as U+FFFD, as md_escape documents
@example("a\u2028b\u202ec")
def test_md_escape_is_text_in_a_paragraph_a_heading_and_a_cell(text: str) -> None:
    """Escaped, any text renders as that text and nothing else: no element, attribute or
    link of its own, in a paragraph, a heading and a table cell (which keeps its columns).
    "That text" with the characters that reorder or break a line (bidi controls, line and
    paragraph separators) shown as U+FFFD, as md_escape documents."""
    shown = " ".join("".join("\ufffd" if c in _INVISIBLE else c for c in text).split())
    for markdown, tags in ((f"x {md_escape(text)} x", ["p"]), (f"# {md_escape(text)}", ["h1"]),
                           ("| a | b |\n|---|---|\n| " + md_escape(text) + " | z |",
                            ["table", "thead", "tr", "th", "th", "tbody", "tr", "td", "td"])):
        out = render(markdown)
        assert out.tags == tags, (markdown, out.tags)
        assert out.attrs == []
        joined = " ".join("".join(out.text).split())
        assert shown in joined, (shown, joined)


def test_md_escape_against_known_attacks() -> None:
    for attack in ('<img src=x onerror="window.__pwned=1">',
                   '<iframe srcdoc="<script>parent.__pwned=1</script>"></iframe>',
                   "[l](javascript:alert(1))", "![i](x)", "`code`", "**b** _i_", "# h",
                   "a | b", "<https://example.com>", "line\n# heading"):
        out = render(md_escape(attack))
        assert out.tags == ["p"] and out.attrs == [], attack


def test_mpl_escape_shows_mathtext_as_typed() -> None:
    """A joint name with an unbalanced ``$`` breaks matplotlib's mathtext at draw time (the
    unescaped name raises); escaped, the figure draws and shows the name as typed."""
    from matplotlib.figure import Figure

    name = r"$\frac{a$ joint"
    fig = Figure()
    fig.subplots().set_title(name)
    with pytest.raises(ValueError):
        fig.savefig(io.BytesIO(), format="png")
    fig = Figure()
    title = fig.subplots().set_title(mpl_escape(name))
    fig.savefig(io.BytesIO(), format="png")
    assert not title._preprocess_math(title.get_text())[1]  # noqa: SLF001 - plain text
    assert title._preprocess_math(title.get_text())[0] == name  # noqa: SLF001


# ---------------------------------------------------------------------- the corpus
def _listing(root: Path, skip: Path | None = None) -> dict[str, str]:
    out = {}
    for p in sorted(root.rglob("*")):
        if skip is not None and (p == skip or skip in p.parents):
            continue
        key = str(p.relative_to(root))
        out[key] = ("-> " + str(p.readlink())) if p.is_symlink() else (
            hashlib.sha256(p.read_bytes()).hexdigest() if p.is_file() else "dir")
    return out


def check_folder(out: Path) -> None:
    """The sanitiser's checks on an output folder written from hostile input."""
    for folder in [out, *(p for p in out.rglob("*") if p.is_dir())]:
        manifest = read_manifest(folder)
        if manifest is None:
            continue  # a folder of the user's
        assert manifest["state"] == "complete", folder
        listed = set(manifest["files"]) | set(manifest["folders"])
        for p in folder.iterdir():
            if p.name in (LOCK_NAME, MANIFEST_NAME):
                continue
            if p.name in listed:
                assert safe_name(p.name) == p.name and len(p.name) < 120, p
    for report in out.rglob("report.md"):
        if report.read_text().startswith("# my report"):
            continue  # the user's
        check_report(report.read_text())


def check_report(text: str) -> None:
    """No element, attribute or link of the input's in a report.md; the tables keep their
    columns (a ``|`` in a name does not split a cell)."""
    out = render(text)
    allowed = {"h1", "h2", "p", "pre", "code", "table", "thead", "tbody", "tr", "th", "td",
               "em", "strong", "img", "ul", "li", "a"}
    assert set(out.tags) <= allowed, set(out.tags) - allowed
    for key, value in out.attrs:
        assert key in ("src", "alt", "href"), key
        if key == "alt":
            assert value in ("error and envelope", "kept_by_dimension.png")
        else:  # a link or an image: one of our figures, by its slug
            assert value is not None and re.fullmatch(r"[A-Za-z0-9._+-]+\.png", value), value
    for block in re.findall(r"(?m)^(\|.*\|)\n\|[-|]+\|\n((?:\|.*\|\n?)*)", text):
        head, rows = block
        columns = len(re.findall(r"(?<!\\)\|", head))
        for row in rows.strip().splitlines():
            assert len(re.findall(r"(?<!\\)\|", row)) == columns, row


def _scenario_on(urdf: Path, tmp: Path) -> Path:
    """A 0.05 s two-controller scenario on ``urdf`` (a corpus arm)."""
    path = tmp / "scenario.toml"
    path.write_text(f"""name = "on {urdf.stem}"
arm = "{urdf}"
duration = 0.05
control_period = 0.001
[trajectory]
units = "deg"
t1 = 0.5
q0 = [0.0, 0.0]
q1 = [5.0, 5.0]
[controllers.tdc]
[controllers.nftsm]
""")
    return path


USER_FILES = {"holiday/beach.png": "sand\n", "diagram.png": "mine\n", "notes.txt": "mine\n"}


@pytest.mark.parametrize("case", CASES, ids=lambda c: c["file"])
def test_hostile_corpus(case: dict, tmp_path: Path, capsys: pytest.CaptureFixture[str],
                        no_simulation: list[str], monkeypatch: pytest.MonkeyPatch) -> None:
    """Each case ends in a clear refusal before any work or a complete run whose folder
    passes the sanitiser's checks; nothing is written outside --out, no file of the user's
    is touched."""
    work = tmp_path / "work"
    work.mkdir()
    monkeypatch.chdir(work)
    file = HOSTILE / case["file"]
    out = work / "deep" / "er" / "out"
    if case["feed"] == "arm":
        args = ["compare", str(_scenario_on(file, tmp_path)), "--no-plots"]
    elif case["feed"] == "scenario":
        args = ["compare", str(file)]
    else:
        args = ["sweep", str(file), "--workers", "1"]
    if case["expect"] == "ok":
        # A folder of a previous command of the same kind, with the user's files beside.
        out.mkdir(parents=True)
        from cdm_arm.outdir import OutDir

        with OutDir(out, kind=args[0]) as d:
            d.write("report.md", "# old\n")
            d.mark_complete()
        for name, text in USER_FILES.items():
            (out / name).parent.mkdir(parents=True, exist_ok=True)
            (out / name).write_text(text)
        args.append("--force")
    before = _listing(tmp_path, skip=out)
    user_before = {k: v for k, v in _listing(out).items() if k in USER_FILES}
    code = main([*args, "--out", str(out), "--quiet"] if args[0] != "sweep" else
                [*args, "--out", str(out)])
    err = capsys.readouterr().err
    assert _listing(tmp_path, skip=out) == before  # nothing outside --out
    if case["expect"] == "refused":
        assert code == 2, err
        line = err.strip().splitlines()[-1]
        assert len(err.strip().splitlines()) == 1 and len(line) < ERROR_LINE_MAX, err
        assert case["file"] in line, line
        for word in case["words"]:
            assert word in line, (word, line)
        assert no_simulation == []
        assert not out.exists()
        return
    assert code == 0, err
    assert "Traceback" not in err
    assert {k: v for k, v in _listing(out).items() if k in USER_FILES} == user_before
    check_folder(out)
    report = (out / "report.md").read_text()
    assert report != "# old\n"
    if case["feed"] == "arm" and case["file"] == "markup_arm.urdf":
        assert "&lt;iframe srcdoc=" in report  # shown, as text


def test_compare_figures_of_hostile_joints(tmp_path: Path) -> None:
    """With plots: a figure per joint and kind, named by the joint's slug (separators and
    '..' never reach a path), the titles drawn with mathtext off; collisions after slugging
    give distinct files."""
    for urdf, n_files in (("joint_slash.urdf", 7), ("joint_case.urdf", 7),
                          ("joint_mathtext.urdf", 7), ("joint_slug_twin.urdf", 7)):
        out = tmp_path / urdf
        code = main(["compare", str(_scenario_on(HOSTILE / urdf, tmp_path)), "--out", str(out),
                     "--quiet", "--controllers", "tdc"])
        assert code == 0
        pngs = sorted(p.name for p in out.glob("*.png"))
        assert len(pngs) == n_files, pngs
        assert set(pngs) <= set(read_manifest(out)["files"])
        check_folder(out)
        assert not list(tmp_path.rglob("ESCAPED*"))


def test_run_folder_keeps_user_files(tmp_path: Path) -> None:
    """`run` into a folder of its own with the user's files beside: they stay; a user's file
    under a name the run writes is refused before any work."""
    sc = HOSTILE / "sc_name_markup.toml"
    out = tmp_path / "out"
    assert main(["run", str(sc), "--controller", "tdc", "--out", str(out), "--quiet"]) == 0
    (out / "diagram.png").write_text("mine\n")
    assert main(["run", str(sc), "--controller", "tdc", "--out", str(out), "--quiet",
                 "--no-plots"]) == 0
    assert (out / "diagram.png").read_text() == "mine\n"
    assert not (out / "error.png").exists()  # the first run's plot, listed: removed
    (out / "error.png").write_text("my own plot\n")
    assert main(["run", str(sc), "--controller", "tdc", "--out", str(out), "--quiet"]) == 2
    assert (out / "error.png").read_text() == "my own plot\n"


# ---------------------------------------------------------------------- tune's Save
def test_tune_save_rules(tmp_path: Path) -> None:
    """Save writes a plain file name into the chosen folder, never the input scenario, an
    existing file only when confirmed; the default name is a slug (a scenario name of
    ``../../x`` cannot escape)."""
    pytest.importorskip("viser")
    import shutil

    from cdm_arm.experiment.scenario import load_scenario
    from viewer.tune_page import default_save_name, save_target
    from viewer.tune_settings import TuneError, TuneSettings

    assert default_save_name("../../x") == f"{slug('../../x')}_tuned.toml"
    assert "/" not in default_save_name("../../x") and not default_save_name("..").startswith(
        ".")
    for bad in ("../x.toml", "/tmp/x.toml", "a/b.toml", ".hidden.toml", "x.txt", "x y.toml",
                "x" * 300 + ".toml"):
        with pytest.raises(TuneError):
            save_target(bad, tmp_path)
    with pytest.raises(TuneError, match="no such folder"):
        save_target("x.toml", tmp_path / "missing")

    src = tmp_path / "sc.toml"
    shutil.copy(HOSTILE / "sc_name_traversal.toml", src)
    src.write_text(src.read_text().replace('"../../../urdf/', f'"{ROOT}/urdf/'))
    settings_ = TuneSettings(load_scenario(src), ["tdc"])
    original = src.read_text()
    with pytest.raises(TuneError, match="is the scenario this page was opened on"):
        settings_.save(save_target("sc.toml", tmp_path), overwrite=True)
    assert src.read_text() == original
    target = save_target(default_save_name("../../x"), tmp_path)
    assert target.parent == tmp_path
    settings_.save(target)
    with pytest.raises(TuneError, match="exists; tick 'Overwrite"):
        settings_.save(target)
    settings_.save(target, overwrite=True)
    link = tmp_path / "link.toml"
    link.symlink_to(tmp_path / "elsewhere.toml")
    with pytest.raises(TuneError, match="symlink"):
        settings_.save(link, overwrite=True)
    assert not (tmp_path / "elsewhere.toml").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(
        ["sc.toml", target.name, "link.toml"])


# ---------------------------------------------------------------------- the viewer's log
def test_dropped_connection_is_one_line(caplog: pytest.LogCaptureFixture) -> None:
    """A client that connects and closes, and one that sends no HTTP: one warning line each
    naming the cause, no traceback (websockets logs about 30 lines for each)."""
    pytest.importorskip("viser")
    from viewer.app import _start_server

    server = _start_server("127.0.0.1", 0)
    try:
        with caplog.at_level(logging.INFO, logger="websockets.server"):
            for payload in (b"", b"garbage\r\n\r\n"):
                with socket.create_connection(("127.0.0.1", server.get_port())) as c:
                    if payload:
                        c.sendall(payload)
            deadline = time.monotonic() + 60
            while len([r for r in caplog.records if "dropped" in r.getMessage()]) < 2:
                assert time.monotonic() < deadline, [r.getMessage() for r in caplog.records]
                time.sleep(0.02)
    finally:
        server.stop()
    dropped = [r for r in caplog.records if "dropped or malformed" in r.getMessage()]
    assert len(dropped) == 2
    for r in dropped:
        assert r.exc_info is None and "\n" not in r.getMessage()
        assert r.levelno == logging.WARNING and "127.0.0.1" in r.getMessage()
    assert "did not receive a valid HTTP request" in dropped[0].getMessage()
    assert "invalid HTTP request line" in dropped[1].getMessage()
    assert not [r for r in caplog.records if r.getMessage() == "opening handshake failed"]


def test_manifest_lists_only_plain_names(tmp_path: Path) -> None:
    """A manifest naming anything but a plain name (``../x``) is not ours: refused, nothing
    removed through it."""
    from cdm_arm.errors import OutputError
    from cdm_arm.outdir import OutDir

    out = tmp_path / "out"
    with OutDir(out, kind="compare") as d:
        d.write("report.md", "x\n")
    (tmp_path / "victim.txt").write_text("precious\n")
    data = json.loads((out / MANIFEST_NAME).read_text())
    data["files"].append("../victim.txt")
    (out / MANIFEST_NAME).write_text(json.dumps(data))
    with pytest.raises(OutputError, match="not a manifest cdm-arm wrote"):
        OutDir(out, kind="compare", fresh=True, force=True)
    assert (tmp_path / "victim.txt").read_text() == "precious\n"


# ---------------------------------------------------------------------- the pages
PWNED = "() => [window.__pwned, document.querySelectorAll('iframe, img[src=\"x\"], [onerror]')" \
        ".length]"
ROBOT = '<img src=x onerror="window.__pwned=1">'
JOINT = '<iframe srcdoc="<script>parent.__pwned=1</script>"></iframe>'
FOLDER = '<img src=x onerror="window.__pwned=2"> run'


def _chromium() -> str:
    pytest.importorskip("viser")
    pytest.importorskip("playwright")
    from viewer.screenshot import find_chromium

    exe = find_chromium()
    if exe is None:
        pytest.skip("needs Debian's chromium (apt-get install chromium)")
    return exe


def test_hostile_names_run_no_script_in_view_and_tune(tmp_path: Path) -> None:
    """The markup arm (robot, link and joint names holding ``<img onerror>``, ``<iframe
    srcdoc=<script>>``, markdown and mathtext) and the markup scenario in `cdm-arm view` and
    `cdm-arm tune` in headless Chromium: no script from them runs (``window.__pwned`` stays
    unset, no iframe or onerror element exists), the names are shown as text, and tune's
    Save field holds a slug in the scenario's folder; nothing is saved without a click."""
    exe = _chromium()
    import shutil

    from viewer.app import start_viewer
    from viewer.screenshot import browser_page
    from viewer.tune import start_tune
    from viewer.tune_page import default_save_name

    scenario = HOSTILE / "markup_scenario.toml"
    out = tmp_path / "cmp"
    assert main(["compare", str(scenario), "--out", str(out), "--quiet", "--no-plots"]) == 0
    # A run folder whose own name is markup (folder names are shown as run labels).
    folder = tmp_path / FOLDER
    shutil.copytree(out / "tdc", folder)
    timeout = 120_000
    app = start_viewer([out, folder], port=0)
    try:
        with browser_page(1280, 800, exe, max_fps=5) as page:
            page.goto(app.url, wait_until="domcontentloaded", timeout=timeout)
            page.get_by_text("Envelope usage now").first.wait_for(timeout=timeout)
            page.get_by_text(JOINT).first.wait_for(timeout=timeout)  # shown, as text
            text = page.locator("body").inner_text()
            assert ROBOT in text and "x/../../../ESCAPED" in text and FOLDER in text
            assert page.evaluate(PWNED) == [None, 0]
    finally:
        app.stop()

    before = sorted(p.name for p in HOSTILE.iterdir())
    save_dir = tmp_path / "save"
    save_dir.mkdir()
    with start_tune(scenario, ["tdc"], port=0, workers=1, save_dir=save_dir) as tune, \
            browser_page(1280, 800, exe, max_fps=5) as page:
        page.goto(tune.url, wait_until="domcontentloaded", timeout=timeout)
        page.get_by_text("change a field").first.wait_for(timeout=timeout)
        page.get_by_text(JOINT).first.wait_for(timeout=timeout)
        assert page.evaluate(PWNED) == [None, 0]
        (p,) = tune.pages.values()
        assert p._save_path.value == default_save_name(tune.scenario.name)  # noqa: SLF001
        assert "/" not in p._save_path.value and p._save_dir.value == str(save_dir)  # noqa: SLF001
        assert page.locator("body").inner_text().count(ROBOT) >= 1
    assert list(save_dir.iterdir()) == []
    assert sorted(p.name for p in HOSTILE.iterdir()) == before


def test_view_tells_a_partial_folder(tmp_path: Path) -> None:
    """`view` reads the manifest's state: a run whose command was interrupted (partial.json)
    or killed (the manifest still says running) is partial; a finished one is not."""
    pytest.importorskip("viser")
    from cdm_arm.outdir import OutDir
    from viewer.data import load_run

    out = tmp_path / "run"
    sc = HOSTILE / "sc_name_traversal.toml"
    assert main(["run", str(sc), "--controller", "tdc", "--out", str(out), "--quiet",
                 "--no-plots"]) == 0
    assert not load_run(out).partial
    with OutDir(out, kind="run") as d:  # a command that was killed: never marked complete
        pass
    assert read_manifest(out)["state"] == "running" and load_run(out).partial
    with OutDir(out, kind="run") as d:
        d.mark_partial("interrupted (SIGTERM)")
    assert load_run(out).partial
    with OutDir(out, kind="run") as d:
        d.mark_complete()
    assert not load_run(out).partial and not (out / "partial.json").exists()
