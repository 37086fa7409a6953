"""Output folders that cannot be corrupted: atomic writes, one writer, no planted symlinks.

* Every file is written atomically (:mod:`cdm_arm.atomic`): a reader sees the old file or
  the new one, never half of one; a symlink planted under its name is replaced.
* :class:`OutDir` holds a lock file (``.cdm-arm.lock``, ``flock``) for the whole command, so a
  second writer on the same folder is refused instead of interleaving its files; subfolders it
  creates are checked not to be symlinks (``O_NOFOLLOW``), so nothing is written outside.
* Only our own files are ever removed: each folder holds a manifest
  (``cdm-arm.manifest.json``, :data:`MANIFEST_NAME`) listing every file and subfolder its
  command created, written before each of them; ``--force`` and reruns remove exactly those
  (never a running job's locked subfolder), a file of the user's is never replaced, and a
  folder with entries but no manifest is refused.
* The folder is checked to be creatable and writable before any work, and marked partial
  (``partial.json``) from the start until the command finishes: a folder whose command was
  interrupted or killed says so.

JSON files hold unbounded values as strings (:func:`cdm_arm.atomic.json_safe`).
"""

from __future__ import annotations

import errno
import fcntl
import json
import os
import re
import signal
import threading
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any, TextIO

from .atomic import _write_all, atomic_write, dumps
from .errors import OutputError
from .names import shorten

__all__ = ["OutDir", "LOCK_NAME", "PARTIAL_NAME", "MANIFEST_NAME", "check_out_arg", "safe_name",
           "read_manifest", "is_complete", "target"]

LOCK_NAME = ".cdm-arm.lock"
PARTIAL_NAME = "partial.json"
_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._+-]*")
_DEFERRED = (signal.SIGINT, signal.SIGTERM)


@contextmanager
def signals_deferred() -> Iterator[None]:
    """Hold SIGINT and SIGTERM until the block ends (main thread only; elsewhere a no-op).

    ``partial.json`` and the manifest change together: a signal between the two writes would
    leave files that disagree, raised outside the command's handler. A holding handler records
    the signal; afterwards the first one held goes to the previous handler (the CLI's raises
    KeyboardInterrupt; the default one ends the process). Not a signal mask: that is per
    thread, and a process-directed signal goes to any thread that does not block it."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    held: list[tuple[int, Any]] = []
    # A handler installed outside Python (getsignal gives None) cannot be put back: left alone.
    previous = {s: h for s in _DEFERRED if (h := signal.getsignal(s)) is not None}
    for s in previous:
        signal.signal(s, lambda signum, frame: held.append((signum, frame)))
    try:
        yield
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
        if held:
            signum, frame = held[0]
            handler = previous[signum]
            if callable(handler):
                handler(signum, frame)
            elif handler == signal.SIG_DFL:
                signal.raise_signal(signum)


def safe_name(name: str, what: str = "name") -> str:
    """``name`` if it is a plain file or folder name (letters, digits, ``._+-``, no leading
    dot, no separator, over the whole string: :data:`_NAME` with ``re.fullmatch``), else
    :class:`OutputError`. File names are ours (``metrics.json``, a plot's slug); a subfolder
    named from input passes :func:`cdm_arm.names.plain_name` first."""
    if not isinstance(name, str) or len(name) > 255 or not _NAME.fullmatch(name):
        raise OutputError(f"{what} {shorten(name)} is not a plain file or folder name "
                          "(letters, digits and ._+- only, no '/' or leading '.')")
    return name


def check_out_arg(value: str) -> Path:
    """An ``--out`` argument as a path; an empty one is refused."""
    if not value or not value.strip():
        raise OutputError("--out is empty; give an output folder")
    if "\0" in value:
        raise OutputError("--out contains a NUL byte")
    return Path(value)


# ---------------------------------------------------------------------- folders
#: The manifest of an output folder: what cdm-arm created there (the only entries it ever
#: removes), which command, and whether it finished.
MANIFEST_NAME = "cdm-arm.manifest.json"
_MANIFEST_TAG = "cdm-arm output folder manifest"
#: A temporary file of :func:`atomic_open` for file ``\1``.
_TMP = re.compile(r"\.(.+)\.\d+\.[0-9a-f]{8}\.tmp")
#: Kinds of output folder (the command that writes one).
KINDS = ("run", "compare", "sweep", "optimize")


def _shown(names: Iterable[str]) -> str:
    names = sorted(names)
    return ", ".join(shorten(n, 40) for n in names[:4]) + (", ..." if len(names) > 4 else "")


def read_manifest(folder: str | Path) -> dict[str, Any] | None:
    """The manifest of ``folder`` (:data:`MANIFEST_NAME`), or ``None`` if it has none.

    Raises:
        OutputError: the manifest is a symlink, not a regular file or not one of ours.
    """
    path = Path(folder) / MANIFEST_NAME
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK)
    except FileNotFoundError:
        return None
    except OSError as exc:
        why = "is a symlink" if exc.errno == errno.ELOOP else exc.strerror
        raise OutputError(f"{path}: {why}; not a manifest cdm-arm wrote") from None
    try:
        with os.fdopen(fd, "rb") as fh:
            raw = fh.read(1 << 22)
        data = json.loads(raw.decode("utf-8"))
    except (OSError, ValueError) as exc:
        raise OutputError(f"{path}: unreadable manifest ({exc}); remove it, or choose "
                          "another --out") from None
    ok = (isinstance(data, dict) and data.get("manifest") == _MANIFEST_TAG
          and data.get("kind") in KINDS
          and all(isinstance(data.get(k), list) and all(
              isinstance(n, str) and _NAME.fullmatch(n) and len(n) <= 255 for n in data[k])
              for k in ("files", "folders")))  # plain names only: nothing outside the folder
    if not ok:
        raise OutputError(f"{path}: not a manifest cdm-arm wrote; remove it, or choose "
                          "another --out")
    return data


def is_complete(folder: str | Path) -> bool:
    """Whether the command that wrote ``folder`` finished: no ``partial.json`` and, if the
    folder has a manifest, its state is ``complete`` (a killed command leaves ``running``)."""
    folder = Path(folder)
    if (folder / PARTIAL_NAME).exists():
        return False
    try:
        manifest = read_manifest(folder)
    except OutputError:
        return False
    return manifest is None or manifest.get("state") == "complete"


def _try_lock(folder: Path, shown: Path) -> int:
    """The lock of ``folder`` taken (its fd), or :class:`OutputError` if another cdm-arm
    holds it."""
    try:
        fd = os.open(folder / LOCK_NAME, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW, 0o644)
    except OSError as exc:
        if exc.errno == errno.ELOOP:
            raise OutputError(f"{shown / LOCK_NAME}: is a symlink; refusing to follow it"
                              ) from None
        raise OutputError(f"{shown}: output folder is not writable ({exc.strerror})"
                          ) from None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        try:
            holder = os.read(fd, 64).decode("ascii", "replace").strip()
        finally:
            os.close(fd)
        raise OutputError(f"{shown}: another cdm-arm is writing to this folder (pid "
                          f"{holder or '?'}); wait for it or choose another --out") from None
    return fd


class OutDir:
    """An output folder held for writing by this process, with its manifest.

    The manifest (:data:`MANIFEST_NAME`) lists every file and subfolder this folder's
    commands created, before each is written. ``--force`` and reruns remove exactly the
    entries it lists (a listed subfolder by its own manifest, and only if no running command
    holds its lock); anything else in the folder is the user's and is never removed or
    replaced. A folder that holds entries but no manifest is refused, naming the folder.

    Args:
        path: The folder (created with its parents if missing). A symlink given by the user
            as ``path`` itself is followed once, at open; nothing inside is ever followed.
        kind: The command writing it (``run``, ``compare``, ``sweep``): a folder of another
            command's results is refused unless ``force``.
        fresh: The folder must not hold results yet (``compare``, ``sweep``): a folder whose
            manifest lists existing entries is refused, unless ``force``, which removes them.
        force: Remove the listed entries (with ``fresh``, or over another command's folder).
        names: Files the command will write: refused if one exists and is not listed (the
            user's), or is a symlink or a folder.
        command: The command line, recorded in the manifest.

    Raises:
        OutputError: not creatable, not a folder, not writable, held by another writer, a
            folder with entries but no manifest, a used folder without ``force``, a file of
            the user's under a name the command writes, or a planted symlink.
    """

    def __init__(self, path: str | Path, kind: str = "run", fresh: bool = False,
                 force: bool = False, names: Iterable[str] = (), command: str | None = None,
                 _parent: OutDir | None = None) -> None:
        if kind not in KINDS:
            raise OutputError(f"unknown output folder kind {kind!r}; one of {list(KINDS)}")
        self.given = Path(path)
        self.kind = kind
        self._lock_fd: int | None = None
        self._children: list[OutDir] = []
        self.path = self._create_root(self.given) if _parent is None else self.given
        names = tuple(names)
        # Checked before the lock file is created (a refused folder gets nothing new), then
        # again under the lock (no other cdm-arm can change it in between).
        self._check(fresh, force, names)
        self._lock()
        try:
            old = self._check(fresh, force, names)
            self._manifest: dict[str, Any] = {
                "manifest": _MANIFEST_TAG, "kind": kind, "command": command,
                "state": "running", "pid": os.getpid(),
                "files": list((old or {}).get("files", [])),
                "folders": list((old or {}).get("folders", []))}
            if force and self.ours():
                self.clear()  # takes the listed subfolders' locks before removing anything
            self._save_manifest()
        except BaseException:
            self.close()
            raise

    def _check(self, fresh: bool, force: bool, names: tuple[str, ...]
               ) -> dict[str, Any] | None:
        manifest = read_manifest(self.path)
        entries = self.contents()
        if manifest is None:
            if entries:
                raise OutputError(
                    f"{self.given}: holds entries cdm-arm did not write ({_shown(entries)}) "
                    f"and no manifest ({MANIFEST_NAME}); refusing to write there (nothing "
                    "in it is replaced or deleted, even with --force): choose a new or "
                    "empty --out")
        else:
            ours = self._listed(manifest, entries)
            if ours and manifest["kind"] != self.kind and not force:
                raise OutputError(
                    f"{self.given}: holds the results of a 'cdm-arm {manifest['kind']}' "
                    f"({_shown(ours)}); choose another --out" + (
                        ", or use --force to replace them" if fresh else ""))
            if fresh and ours and not force:
                raise OutputError(
                    f"{self.given}: output folder already holds results ({_shown(ours)}); "
                    "use --force to replace them (only what cdm-arm listed in its "
                    f"{MANIFEST_NAME} is removed), or choose another --out")
        self._refuse_unlisted(set() if manifest is None else set(manifest["files"]), names)
        return manifest

    @staticmethod
    def _listed(manifest: dict[str, Any], entries: Iterable[str]) -> list[str]:
        """The entries (names in the folder) that ``manifest`` lists."""
        listed = set(manifest["files"]) | set(manifest["folders"])
        return [e for e in entries if e in listed
                or ((m := _TMP.fullmatch(e)) is not None and m.group(1) in listed)]

    # -------------------------------------------------------------- set-up
    @staticmethod
    def _create_root(given: Path) -> Path:
        if given.is_symlink() and not given.exists():
            raise OutputError(f"{given}: output folder is a dangling symlink")
        if given.exists() and not given.is_dir():
            raise OutputError(f"{given}: exists and is not a folder")
        try:
            given.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise OutputError(f"{given}: cannot create the output folder "
                              f"({exc.strerror})") from None
        real = Path(os.path.realpath(given))
        if not os.access(real, os.W_OK | os.X_OK):
            raise OutputError(f"{given}: output folder is not writable")
        return real

    def _lock(self) -> None:
        fd = _try_lock(self.path, self.given)
        try:
            os.ftruncate(fd, 0)
            _write_all(fd, f"{os.getpid()}\n".encode())
        except OSError as exc:
            os.close(fd)
            raise OutputError(f"{self.given}: output folder is not writable "
                              f"({exc.strerror})") from None
        self._lock_fd = fd

    def _save_manifest(self) -> None:
        self._manifest["files"] = sorted(set(self._manifest["files"]))
        self._manifest["folders"] = sorted(set(self._manifest["folders"]))
        atomic_write(self.path / MANIFEST_NAME, dumps(self._manifest) + "\n")

    def sub(self, name: str, fresh: bool = False, names: Iterable[str] = ()) -> OutDir:
        """Subfolder ``name`` (a plain name), listed in this manifest, created if missing,
        locked like this one, with a manifest of its own; a symlink or a file under that
        name, or a folder of the user's, is refused."""
        safe_name(name, "subfolder")
        target = self.path / name
        if name not in self._manifest["folders"]:
            if os.path.lexists(target):
                raise OutputError(f"{self.given / name}: exists and cdm-arm did not create "
                                  "it (not in its manifest); refusing to write into it")
            self._manifest["folders"].append(name)
            self._save_manifest()
        try:
            os.mkdir(target)
        except FileExistsError:
            pass
        except OSError as exc:
            raise OutputError(f"{self.given / name}: cannot create ({exc.strerror})") from None
        try:
            fd = os.open(target, os.O_RDONLY | os.O_DIRECTORY | os.O_NOFOLLOW)
            os.close(fd)
        except OSError as exc:
            if exc.errno in (errno.ELOOP, errno.ENOTDIR):
                kind = "a symlink" if target.is_symlink() else "not a folder"
                raise OutputError(f"{self.given / name}: is {kind}; refusing to write "
                                  "through it") from None
            raise OutputError(f"{self.given / name}: {exc.strerror}") from None
        child = OutDir(target, kind="run", fresh=fresh, names=names, force=False,
                       command=self._manifest.get("command"), _parent=self)
        child.given = self.given / name
        self._children.append(child)
        return child

    # -------------------------------------------------------------- contents
    def contents(self) -> list[str]:
        """Names in the folder other than the lock file and the manifest."""
        return [n for n in os.listdir(self.path) if n not in (LOCK_NAME, MANIFEST_NAME)]

    def ours(self) -> list[str]:
        """Entries of the folder that its manifest lists (cdm-arm wrote them)."""
        return sorted(self._listed(self._manifest, self.contents()))

    def foreign(self) -> list[str]:
        """Entries the manifest does not list (the user's): never removed or replaced."""
        ours = set(self.ours())
        return sorted(n for n in self.contents() if n not in ours)

    def clear(self) -> None:
        """Remove exactly what the manifest lists: its files (a symlink planted under a
        listed name is removed, never followed) and its subfolders, each by its own
        manifest and removed only once empty. Every listed subfolder's lock is taken first:
        if a running cdm-arm holds one, nothing is removed. The user's entries stay."""
        held: list[tuple[Path, Path, int]] = []
        try:
            for name in self._manifest["folders"]:
                folder = self.path / name
                if folder.is_dir() and not folder.is_symlink():
                    held += self._lock_tree(folder, self.given / name)
            for folder, shown, _ in reversed(held):  # deepest first
                self._clear_folder(folder, shown, read_manifest(folder))
            self._clear_folder(self.path, self.given, self._manifest)
        finally:
            for _, _, fd in held:
                os.close(fd)
        self._manifest["files"] = [n for n in self._manifest["files"]
                                   if os.path.lexists(self.path / n)]
        self._manifest["folders"] = [n for n in self._manifest["folders"]
                                     if os.path.lexists(self.path / n)]
        self._save_manifest()

    @staticmethod
    def _lock_tree(folder: Path, shown: Path) -> list[tuple[Path, Path, int]]:
        """Lock ``folder`` and the subfolders its manifest lists (parents first)."""
        out = [(folder, shown, _try_lock(folder, shown))]
        try:
            manifest = read_manifest(folder)
            for name in (manifest or {}).get("folders", []):
                sub = folder / name
                if sub.is_dir() and not sub.is_symlink():
                    out += OutDir._lock_tree(sub, shown / name)
        except BaseException:
            for _, _, fd in out:
                os.close(fd)
            raise
        return out

    @staticmethod
    def _clear_folder(folder: Path, shown: Path, manifest: dict[str, Any] | None) -> None:
        """Remove the files ``manifest`` lists in ``folder`` and its listed subfolders that
        are left empty (of anything but their lock and manifest)."""
        if manifest is None:
            return
        files = set(manifest["files"])
        for name in os.listdir(folder):
            m = _TMP.fullmatch(name)
            if name in files or (m is not None and m.group(1) in files):
                p = folder / name
                if p.is_dir() and not p.is_symlink():
                    continue  # a folder where our file was: not ours to remove
                try:
                    p.unlink()
                except FileNotFoundError:
                    pass
                except OSError as exc:
                    raise OutputError(f"{shown / name}: cannot remove ({exc.strerror})"
                                      ) from None
        for name in manifest["folders"]:
            sub = folder / name
            if not sub.is_dir() or sub.is_symlink():
                if sub.is_symlink():
                    sub.unlink()
                continue
            left = [n for n in os.listdir(sub) if n not in (LOCK_NAME, MANIFEST_NAME)]
            if left:
                continue  # the user's files are in it: it stays
            for n in (MANIFEST_NAME, LOCK_NAME):
                try:
                    os.unlink(sub / n)
                except FileNotFoundError:
                    pass
            try:
                os.rmdir(sub)
            except OSError:
                pass

    def check_names(self, names: Iterable[str]) -> None:
        """Refuse if any of ``names`` (files this command will write) is a symlink or a
        folder (a planted trap), before any work."""
        for name in names:
            p = self.path / name
            if p.is_symlink():
                raise OutputError(f"{self.given / name}: is a symlink planted in the output "
                                  "folder; refusing to write through it")
            if p.is_dir():
                raise OutputError(f"{self.given / name}: is a folder where a file goes")

    def expect(self, names: Iterable[str]) -> None:
        """Refuse, before any work, if a file this command will write (``names``) exists
        and is not listed (the user's), or is a symlink or a folder."""
        self._refuse_unlisted(set(self._manifest["files"]), names)

    def _refuse_unlisted(self, listed: set[str], names: Iterable[str]) -> None:
        """Refuse a file of ``names`` that exists but is not in ``listed`` (a manifest's
        files: the user's, never replaced), then :meth:`check_names`."""
        names = tuple(names)
        for name in names:
            if name not in listed and os.path.lexists(self.path / name):
                raise OutputError(f"{self.given / name}: exists and cdm-arm did not write it "
                                  "(not in its manifest); refusing to replace it: move it "
                                  "or choose another --out")
        self.check_names(names)

    def claim(self, name: str) -> Path:
        """The path of file ``name`` in this folder, listed in the manifest before it is
        written (for writers that take a path). A file of the user's under that name is
        refused (:meth:`expect` refuses it before any work)."""
        path = self.path / safe_name(name, "file")
        if name not in self._manifest["files"]:
            if os.path.lexists(path):
                raise OutputError(f"{self.given / name}: exists and cdm-arm did not write it "
                                  "(not in its manifest); refusing to replace it")
            self._manifest["files"].append(name)
            self._save_manifest()
        return path

    def file(self, name: str) -> Path:
        """Same as :meth:`claim`."""
        return self.claim(name)

    # -------------------------------------------------------------- writing
    def write(self, name: str, data: bytes | str) -> Path:
        """Atomically write file ``name`` (see :func:`atomic_write`), listed first."""
        try:
            return atomic_write(self.claim(name), data)
        except OutputError as exc:
            raise OutputError(str(exc).replace(str(self.path), str(self.given), 1)) from None

    def stream(self, name: str) -> TextIO:
        """File ``name`` opened for writing lines as they come (truncated first; a symlink
        under that name is refused, never followed). Not atomic: for logs such as
        ``runs.jsonl`` that must keep what was written before an interruption."""
        path = self.claim(name)
        try:
            fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | os.O_NOFOLLOW, 0o644)
        except OSError as exc:
            why = ("is a symlink; refusing to follow it" if exc.errno == errno.ELOOP
                   else f"cannot write: {exc.strerror}")
            raise OutputError(f"{self.given / name}: {why}") from None
        return os.fdopen(fd, "w", encoding="utf-8")

    def write_json(self, name: str, obj: Any) -> Path:
        return self.write(name, dumps(obj) + "\n")

    def mark_partial(self, reason: str, **info: Any) -> None:
        """Write ``partial.json``: this folder's command did not finish (``reason``); the
        manifest's state says ``partial``. Signals wait until both are written."""
        with signals_deferred():
            self.write_json(PARTIAL_NAME, {"partial": True, "reason": reason,
                                           "pid": os.getpid(), **info})
            if self._manifest.get("state") != "partial":
                self._manifest["state"] = "partial"
                self._save_manifest()

    def mark_complete(self) -> None:
        """Remove ``partial.json`` and mark the manifest ``complete``: the command finished
        (its subfolders too). Signals wait until the folder is consistent."""
        with signals_deferred():
            try:
                os.unlink(self.path / PARTIAL_NAME)
            except FileNotFoundError:
                pass
            self._manifest["files"] = [n for n in self._manifest["files"]
                                       if n != PARTIAL_NAME]
            self._manifest["state"] = "complete"
            self._save_manifest()
            for child in self._children:
                child.mark_complete()

    def close(self) -> None:
        """Release the lock (and those of the subfolders)."""
        for child in self._children:
            child.close()
        self._children = []
        if self._lock_fd is not None:
            os.close(self._lock_fd)
            self._lock_fd = None

    def __enter__(self) -> OutDir:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"OutDir({str(self.given)!r})"


def target(out: str | Path | OutDir, name: str) -> Path:
    """Where a writer puts file ``name``: listed in the manifest of a held :class:`OutDir`
    (:meth:`OutDir.claim`), or in the folder ``out`` (created if missing)."""
    if isinstance(out, OutDir):
        return out.claim(name)
    folder = Path(out)
    folder.mkdir(parents=True, exist_ok=True)
    return folder / name
