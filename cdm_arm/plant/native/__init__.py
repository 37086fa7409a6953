"""Pinocchio's ABA and ABA derivatives callable from compiled (numba) code.

The fused engine (:mod:`cdm_arm.engine`) spends most of a step calling Pinocchio from Python
(about 1–2 µs of binding overhead per call, six calls per step). ``pinocchio_calls.cpp`` puts
``pinocchio::aba`` and ``pinocchio::computeABADerivatives`` behind a plain C ABI so that the
whole time loop can run in one numba call. The dynamics are still Pinocchio's: the shim links
``libpinocchio_default`` from the installed ``pin`` wheel and calls its compiled algorithms.

The shim is built once per machine with the system C++ compiler (about 10 s), against the
headers shipped by the ``pin`` and ``cmeel-eigen`` wheels, and cached in
``$CDM_ARM_CACHE`` (default ``~/.cache/cdm_arm``) under a name that hashes the source, the
flags, the compiler and the Pinocchio version, with its SHA-256 beside it (``.so.sha256``; a
damaged cached file is rebuilt, not loaded). ``python -m cdm_arm.plant.native`` builds it ahead of
time (``make`` does). Without a compiler, or with ``CDM_ARM_NATIVE=0``, :func:`load` returns
None and the engine calls Pinocchio from Python as before (same results, slower).

Each rebuilt model is checked against the Python model (ABA and its derivatives at a few
random states, to 1e-12 relative) before the engine uses it: :class:`NativeModel`.
"""

from __future__ import annotations

import ctypes
import fcntl
import hashlib
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pinocchio as pin

__all__ = ["load", "NativeLibrary", "NativeModel", "NativeUnavailable", "JOINT_KINDS",
           "build", "status"]

SOURCE = Path(__file__).with_name("pinocchio_calls.cpp")

#: Pinocchio joint model short names -> kind codes of ``pinocchio_calls.cpp``.
JOINT_KINDS = {
    "JointModelRX": 0, "JointModelRY": 1, "JointModelRZ": 2, "JointModelRevoluteUnaligned": 3,
    "JointModelPX": 4, "JointModelPY": 5, "JointModelPZ": 6, "JointModelPrismaticUnaligned": 7,
}

# pinocchio::pinocchio_headers' INTERFACE_COMPILE_DEFINITIONS (lib/cmake/pinocchio), plus the
# instantiation switch so aba / computeABADerivatives come from libpinocchio_default. No
# -march: Eigen's alignment must match the wheel's generic x86-64 build.
_DEFINES = ["-DPINOCCHIO_ENABLE_TEMPLATE_INSTANTIATION", "-DBOOST_MPL_LIMIT_LIST_SIZE=30",
            "-DBOOST_MPL_LIMIT_VECTOR_SIZE=30", "-DBOOST_MPL_CFG_NO_PREPROCESSED_HEADERS",
            "-DBOOST_FUSION_INVOKE_MAX_ARITY=12", "-DNDEBUG"]
_FLAGS = ["-std=c++17", "-O2", "-fPIC", "-shared"]


class NativeUnavailable(RuntimeError):
    """The shim cannot be built or loaded here (the message says why)."""


def _prefix() -> Path:
    """The cmeel prefix of the installed pin wheel (include/, lib/)."""
    here = Path(pin.__file__).resolve()
    for parent in here.parents:
        if (parent / "include" / "pinocchio").is_dir() and (parent / "lib").is_dir():
            return parent
    raise NativeUnavailable(f"no Pinocchio headers next to {here} (pin installed from a wheel?)")


def _cache_dir() -> Path:
    return Path(os.environ.get("CDM_ARM_CACHE", Path.home() / ".cache" / "cdm_arm"))


def _compiler() -> str:
    cxx = os.environ.get("CXX", "c++")
    path = shutil.which(cxx)
    if path is None:
        raise NativeUnavailable(f"no C++ compiler ({cxx!r} not on PATH)")
    return path


def _command(cxx: str, prefix: Path, out: Path) -> list[str]:
    eigen = prefix / "include" / "eigen3"
    if not (eigen / "Eigen" / "Core").is_file():
        raise NativeUnavailable(f"no Eigen headers in {eigen} (pip install cmeel-eigen)")
    lib = prefix / "lib"
    return [cxx, *_FLAGS, *_DEFINES, f"-I{prefix / 'include'}", f"-I{eigen}", str(SOURCE),
            "-o", str(out), f"-L{lib}", "-lpinocchio_default", f"-Wl,-rpath,{lib}"]


def _target(cxx: str, prefix: Path) -> Path:
    version = subprocess.run([cxx, "--version"], capture_output=True, text=True).stdout
    key = hashlib.sha256()
    for part in (SOURCE.read_bytes(), " ".join(_FLAGS + _DEFINES).encode(), version.encode(),
                 pin.__version__.encode(), str(prefix).encode()):
        key.update(part)
    return _cache_dir() / f"pinocchio_calls-{key.hexdigest()[:16]}.so"


def _checksum_path(target: Path) -> Path:
    return target.with_name(target.name + ".sha256")


def _elf_complete(data: bytes) -> bool:
    """A 64-bit little-endian ELF file whose section header table fits in the file (a
    truncated copy does not)."""
    if len(data) < 64 or data[:4] != b"\x7fELF" or data[4] != 2 or data[5] != 1:
        return False
    shoff = int.from_bytes(data[0x28:0x30], "little")
    shentsize = int.from_bytes(data[0x3A:0x3C], "little")
    shnum = int.from_bytes(data[0x3C:0x3E], "little")
    return shoff + shentsize * shnum <= len(data)


def _intact(target: Path) -> bool:
    """The cached shim is there and whole: its SHA-256 equals the one written beside it at
    build time (``<name>.so.sha256``). A cached file from before the checksums is accepted
    if its ELF headers are complete, and its checksum written then."""
    try:
        data = target.read_bytes()
    except OSError:
        return False
    digest = hashlib.sha256(data).hexdigest()
    sums = _checksum_path(target)
    try:
        return sums.read_text(encoding="ascii").split()[0] == digest
    except (OSError, IndexError, UnicodeDecodeError):
        pass
    if not _elf_complete(data):
        return False
    _write_checksum(target, digest)
    return True


def _write_checksum(target: Path, digest: str) -> None:
    sums = _checksum_path(target)
    tmp = sums.with_name(f"{sums.name}.{os.getpid()}.tmp")
    try:
        tmp.write_text(f"{digest}  {target.name}\n", encoding="ascii")
        os.replace(tmp, sums)
    except OSError:
        tmp.unlink(missing_ok=True)


def build(verbose: bool = True) -> Path:
    """Compile the shim if its cached build is missing or damaged (its checksum does not
    match: a truncated or overwritten file is rebuilt, never loaded); returns the shared
    library's path.

    Safe to call from several processes at once (a lock file serialises the build)."""
    cxx, prefix = _compiler(), _prefix()
    target = _target(cxx, prefix)
    if _intact(target):
        return target
    target.parent.mkdir(parents=True, exist_ok=True)
    with open(target.with_suffix(".lock"), "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if _intact(target):
            return target
        if target.exists():
            print(f"cdm-arm: the cached shim {target} is damaged (checksum mismatch); "
                  "rebuilding it", file=sys.stderr)
            target.unlink()
        tmp = target.with_suffix(f".{os.getpid()}.tmp")
        cmd = _command(cxx, prefix, tmp)
        if verbose:
            print("cdm-arm: compiling the Pinocchio call shim for the fast engine "
                  "(once per machine, about 10 s)", file=sys.stderr)
        t0 = time.perf_counter()
        proc = subprocess.run(cmd, capture_output=True, text=True)
        if proc.returncode != 0:
            tmp.unlink(missing_ok=True)
            tail = "\n".join(proc.stderr.strip().splitlines()[-5:])
            raise NativeUnavailable(f"compiling {SOURCE.name} failed:\n{tail}")
        digest = hashlib.sha256(tmp.read_bytes()).hexdigest()
        os.replace(tmp, target)
        _write_checksum(target, digest)
        if verbose:
            print(f"cdm-arm: built {target} in {time.perf_counter() - t0:.0f} s",
                  file=sys.stderr)
    return target


class NativeLibrary:
    """The loaded shim: the C functions' addresses for numba, and model construction."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._lib = ctypes.CDLL(str(path))
        i = ctypes.c_int64
        for name, nargs in (("cdm_model_new", 8), ("cdm_model_free", 1), ("cdm_model_nv", 1),
                            ("cdm_data_new", 1), ("cdm_data_free", 1), ("cdm_aba", 6),
                            ("cdm_aba_derivatives", 6), ("cdm_aba_minv", 6)):
            fn = getattr(self._lib, name)
            fn.argtypes = [i] * nargs
            fn.restype = i if name.endswith(("_new", "_nv")) else None
        self.aba_address = ctypes.cast(self._lib.cdm_aba, ctypes.c_void_p).value
        self.derivatives_address = ctypes.cast(self._lib.cdm_aba_derivatives,
                                               ctypes.c_void_p).value
        self.aba_minv_address = ctypes.cast(self._lib.cdm_aba_minv, ctypes.c_void_p).value

    def model(self, model: pin.Model) -> NativeModel:
        return NativeModel(self, model)


class NativeModel:
    """A C++ copy of a Pinocchio model (rebuilt from its numbers, then checked against it),
    with Data objects on demand. Freed with this object."""

    def __init__(self, lib: NativeLibrary, model: pin.Model) -> None:
        self.lib = lib
        self._datas: list[int] = []
        self.handle = 0
        if model.nq != model.nv:
            raise NativeUnavailable(f"the shim handles nq == nv models only (nq={model.nq}, "
                                    f"nv={model.nv})")
        n = model.njoints - 1
        kinds = np.zeros(n, dtype=np.int64)
        parents = np.zeros(n, dtype=np.int64)
        axes = np.zeros((n, 3))
        placements = np.zeros((n, 12))
        inertias = np.zeros((n, 10))
        for i in range(n):
            joint = model.joints[i + 1]
            name = joint.shortname()
            if name not in JOINT_KINDS:
                raise NativeUnavailable(f"joint type {name} is not in the shim")
            kinds[i] = JOINT_KINDS[name]
            if name.endswith("Unaligned"):
                axes[i] = joint.extract().axis
            parents[i] = model.parents[i + 1]
            pl = model.jointPlacements[i + 1]
            placements[i, :9] = pl.rotation.reshape(-1)
            placements[i, 9:] = pl.translation
            Y = model.inertias[i + 1]
            Ic = Y.inertia
            inertias[i] = [Y.mass, *Y.lever, Ic[0, 0], Ic[0, 1], Ic[0, 2], Ic[1, 1], Ic[1, 2],
                           Ic[2, 2]]
        armature = np.ascontiguousarray(model.armature, dtype=float)
        gravity = np.ascontiguousarray(model.gravity.linear, dtype=float)
        self._arrays = (parents, kinds, axes, placements, inertias, armature, gravity)
        self.handle = lib._lib.cdm_model_new(n, *(a.ctypes.data for a in self._arrays))
        if not self.handle:
            raise NativeUnavailable("the shim could not rebuild the model")
        self.nv = model.nv
        self._check(model)

    def new_data(self) -> int:
        d = self.lib._lib.cdm_data_new(self.handle)
        self._datas.append(d)
        return d

    def aba(self, data: int, q: np.ndarray, v: np.ndarray, tau: np.ndarray) -> np.ndarray:
        out = np.zeros(self.nv)
        args = [np.ascontiguousarray(a, dtype=float) for a in (q, v, tau)]
        self.lib._lib.cdm_aba(self.handle, data, *(a.ctypes.data for a in args),
                              out.ctypes.data)
        return out

    def derivatives(self, data: int, q: np.ndarray, v: np.ndarray, tau: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        n = self.nv
        out = np.zeros(n + 3 * n * n)
        args = [np.ascontiguousarray(a, dtype=float) for a in (q, v, tau)]
        self.lib._lib.cdm_aba_derivatives(self.handle, data, *(a.ctypes.data for a in args),
                                          out.ctypes.data)
        mats = out[n:].reshape(3, n, n)
        return out[:n], mats[0], mats[1], mats[2]

    def aba_minv(self, data: int, q: np.ndarray, v: np.ndarray, tau: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray]:
        """(q̈, M⁻¹) of one ``cdm_aba_minv`` call."""
        n = self.nv
        out = np.zeros(n + 3 * n * n)
        args = [np.ascontiguousarray(a, dtype=float) for a in (q, v, tau)]
        self.lib._lib.cdm_aba_minv(self.handle, data, *(a.ctypes.data for a in args),
                                   out.ctypes.data)
        return out[:n], out[n + 2 * n * n:].reshape(n, n)

    def _check(self, model: pin.Model) -> None:
        """ABA and its derivatives against the Python model at random states."""
        data = pin.Data(model)
        nd = self.new_data()
        rng = np.random.default_rng(0)
        lo = np.where(np.isfinite(model.lowerPositionLimit), model.lowerPositionLimit, -3.0)
        hi = np.where(np.isfinite(model.upperPositionLimit), model.upperPositionLimit, 3.0)
        for _ in range(3):
            q = rng.uniform(np.maximum(lo, -3.0), np.minimum(hi, 3.0))
            v, tau = rng.normal(size=model.nv), rng.normal(size=model.nv)
            want = [pin.aba(model, data, q, v, tau, pin.Convention.WORLD).copy()]
            want += [np.array(m) for m in pin.computeABADerivatives(model, data, q, v, tau)]
            got = [self.aba(nd, q, v, tau), *self.derivatives(nd, q, v, tau)[1:]]
            ddq2, minv2 = self.aba_minv(nd, q, v, tau)
            want += [want[0], want[3]]
            got += [ddq2, minv2]
            for name, w, g in zip(("ddq", "ddq_dq", "ddq_dv", "Minv", "ddq (aba+Minv)",
                                   "Minv (aba+Minv)"), want, got, strict=True):
                scale = max(1.0, float(np.max(np.abs(w))))
                if not np.all(np.abs(w - g) <= 1e-12 * scale):
                    raise NativeUnavailable(
                        f"the rebuilt model disagrees with Pinocchio's on {name} "
                        f"(max diff {float(np.max(np.abs(w - g))):.3g})")

    def __del__(self) -> None:
        lib = getattr(self, "lib", None)
        if lib is None:
            return
        for d in self._datas:
            lib._lib.cdm_data_free(d)
        self._datas = []
        if self.handle:
            lib._lib.cdm_model_free(self.handle)
            self.handle = 0


_LIB: NativeLibrary | None = None
_REASON: str | None = None


def load() -> NativeLibrary | None:
    """The shim, built if needed; None (reason in :func:`status`) where it cannot be."""
    global _LIB, _REASON
    if _LIB is not None or _REASON is not None:
        return _LIB
    if os.environ.get("CDM_ARM_NATIVE", "1") == "0":
        _REASON = "disabled by CDM_ARM_NATIVE=0"
        return None
    try:
        _LIB = NativeLibrary(build())
    except (NativeUnavailable, OSError) as exc:
        _REASON = str(exc)
        print(f"cdm-arm: fast engine without the compiled Pinocchio calls ({_REASON}); "
              "results are the same, steps are slower", file=sys.stderr)
    return _LIB


def status() -> str:
    """One line: where the shim is loaded from, or why not."""
    lib = load()
    return f"native Pinocchio calls: {lib.path}" if lib else f"no native calls: {_REASON}"
