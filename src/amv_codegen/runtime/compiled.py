"""Compile a generated model directory and call its C functions through ctypes.

The C sources written by ``make derive`` are compiled once with the system C
compiler (``-O3``, tuned for the host CPU unless ``AMV_CODEGEN_NATIVE=0``) into a
shared library cached by content hash and CPU (in
``$AMV_CODEGEN_CACHE`` or ``~/.cache/amv_codegen``), then bound directly with
ctypes and preallocated buffers: CasADi's Python call layer costs tens of
microseconds per call, a ctypes call a few.  A cached library is loaded only
when it matches the sha256 recorded when it was built (:func:`build_cached`).  Without a C compiler the
serialized ``.casadi`` functions are used instead, with one warning.

Calls from Python go through a tiny CPython extension when it builds
(``csrc/fastcall.c``, compiled at first use against this interpreter's and
numpy's headers, cached like the libraries): it takes the function's address
from ctypes, reads float64 numpy inputs in place and returns new output
arrays: ~0.5 us over the kernel itself (~0.9 us through the Model method)
instead of ~5 us for the ctypes path
(:class:`FastCFunction`; :class:`CFunction` remains the fallback).
"""

from __future__ import annotations

import atexit
import ctypes
import hashlib
import json
import os
import platform
import secrets
import shutil
import subprocess
import tempfile
import sys
import time
import warnings
from pathlib import Path

import numpy as np

from amv_codegen.spec import files

__all__ = [
    "CFLAGS",
    "NATIVE_FLAGS",
    "TUNING_FLAGS",
    "host_cflags",
    "build_cached",
    "compile_library",
    "CFunction",
    "FastCFunction",
    "CasadiFunction",
    "bind_c_function",
    "fastcall_module",
    "find_compiler",
    "cache_dir",
]

CSRC = Path(__file__).resolve().parent / "csrc"

CFLAGS = ("-O3", "-fPIC", "-shared", "-std=c99")
# Added when the compiler takes them (probed once): with -fPIC a global function may be
# interposed, so without -fno-semantic-interposition CasADi's casadi_sq and the kernel wrappers
# are called through the PLT and never inlined.
TUNING_FLAGS = ("-fno-semantic-interposition",)
# Code for this machine's CPU (about 10 % faster closed loop, mostly from AVX's three-operand
# encoding); -ffp-contract=off forbids fused multiply-adds, so every operation rounds as in the
# portable build and the numbers are the same.  Only where the CPU can be identified (the cache
# is keyed by it); AMV_CODEGEN_NATIVE=0 turns it off.
NATIVE_FLAGS = ("-march=native", "-ffp-contract=off")
# Straight-line code of several MB (the linearization of a 7-joint arm) takes gcc
# many minutes and GBs at -O3; such files are built at a lower level instead.
LARGE_SOURCE_BYTES = (1_500_000, "-O1"), (4_000_000, "-O0")


def _flags_for(sources) -> tuple:
    size = max(s.stat().st_size for s in sources)
    opt = "-O3"
    for limit, level in LARGE_SOURCE_BYTES:
        if size > limit:
            opt = level
    return (opt, *CFLAGS[1:])
_warned = False


def _native_wanted() -> bool:
    return os.environ.get("AMV_CODEGEN_NATIVE", "1").strip().lower() not in ("0", "false", "no", "off")


def _optional_flags(cc: str) -> tuple[tuple, str]:
    """``(flags, host)``: the optional flags this compiler accepts and the CPU fingerprint they depend on.

    Probed once per compiler and CPU (a marker file in the cache), so a compiler
    without them builds portable code instead of failing.
    """
    host = _cpu_fingerprint() if _native_wanted() else None
    want = (*TUNING_FLAGS, *(NATIVE_FLAGS if host else ()))
    key = (cc, want, host)
    if key not in _PROBED:
        h = hashlib.sha256(repr(key).encode()).hexdigest()[:20]
        marker = cache_dir() / "probe" / h
        ok = marker.exists()
        if not ok:
            with tempfile.TemporaryDirectory() as tmp:
                src = Path(tmp) / "probe.c"
                src.write_text("int amv_probe(void) { return 0; }\n")
                res = subprocess.run([cc, *CFLAGS, *want, "-o", str(Path(tmp) / "probe.so"), str(src)],
                                     capture_output=True)
            ok = res.returncode == 0
            if ok:
                try:
                    marker.parent.mkdir(parents=True, exist_ok=True)
                    files.write_text(marker, " ".join((cc, *want)) + "\n")  # never through a planted link
                except OSError:  # an unwritable cache: the next process probes again
                    pass
        _PROBED[key] = (want, host or "") if ok else ((), "")
    return _PROBED[key]


_PROBED: dict = {}


def host_cflags() -> tuple:
    """The flags a (small) library is built with here: :data:`CFLAGS` plus the optional ones the compiler takes."""
    cc = find_compiler()
    return (*CFLAGS, *(_optional_flags(cc)[0] if cc else ()))


def _cpu_fingerprint() -> str | None:
    """What -march=native depends on (a shared cache may serve several machines); None if unknown."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8", errors="replace") as f:
            keep = [ln for ln in f.read().split("\n\n")[0].splitlines()
                    if ln.split(":")[0].strip() in ("vendor_id", "model name", "flags", "Features", "CPU part")]
        return "\n".join(keep) or None
    except OSError:
        pass
    if platform.system() == "Darwin":
        res = subprocess.run(["sysctl", "-n", "machdep.cpu.brand_string", "machdep.cpu.features"],
                             capture_output=True, text=True)
        if res.stdout.strip():
            return f"{platform.machine()}\n{res.stdout.strip()}"
    return None


def cache_dir() -> Path:
    """Where compiled libraries are kept (``$AMV_CODEGEN_CACHE`` or ``~/.cache/amv_codegen``)."""
    env = os.environ.get("AMV_CODEGEN_CACHE")
    return Path(env) if env else Path.home() / ".cache" / "amv_codegen"


def find_compiler() -> str | None:
    """The C compiler to use: ``$CC``, else ``cc``, ``gcc`` or ``clang`` on PATH."""
    for cand in (os.environ.get("CC"), "cc", "gcc", "clang"):
        if cand and shutil.which(cand):
            return cand
    return None


def compile_library(sources: list[Path], *, tag: str, extra_flags: tuple = (), headers=()) -> Path | None:
    """Compile ``sources`` into one shared library, cached by content hash.

    ``extra_flags`` (e.g. ``("-pthread",)``) are appended to the flags;
    ``headers`` (files the sources include) go into the hash too.
    Returns the library path, or None when no compiler is available.
    """
    cc = find_compiler()
    if cc is None:
        return None
    extra, host = _optional_flags(cc)
    out_name = sources[0].stem + ".so" if len(sources) == 1 else "libamv_model.so"
    return build_cached(cc, sources, (*_flags_for(sources), *extra, *extra_flags), tag=tag, out_name=out_name,
                        key=host, hash_files=headers)


#: Compile throughput of the generated C (bytes of source per CPU second), measured with gcc 12 on
#: x86_64: the pelican_2dof loop (208 kB) takes ~7 s at -O3; -O1 and -O0 are about 3x faster.
_BUILD_BYTES_PER_SECOND = {"-O3": 30_000.0, "-O1": 90_000.0, "-O0": 150_000.0}


def _expected_build_seconds(sources, flags: tuple) -> float:
    """The rough CPU time of compiling ``sources`` with ``flags`` (s), for the first-run message."""
    rate = next((_BUILD_BYTES_PER_SECOND[f] for f in flags if f in _BUILD_BYTES_PER_SECOND), _BUILD_BYTES_PER_SECOND["-O3"])
    return sum(Path(f).stat().st_size for f in sources) / rate


def build_cached(cc: str, sources, flags: tuple, *, tag: str, out_name: str, key: str = "", hash_files=(),
                 what: str = "the generated model") -> Path:
    """``cc flags -o <cache>/<tag>-<hash>/<out_name> sources -lm``, once per content; the path of a verified library.

    The hash covers the compiler and flags, ``key``, and the names and bytes of
    ``sources`` and ``hash_files``.  Beside the library, ``<out_name>.sha256.json``
    records its sha256 and this build hash.  A cached library is returned only
    when its bytes match that record (checked on every call; a file whose size,
    times and inode are unchanged since it was checked in this process is not
    hashed again), so call this right before loading it.  A cache entry that
    does not match (planted, truncated, edited, record missing or unreadable)
    is rebuilt with a RuntimeWarning saying what was wrong.

    A build runs in its own temporary directory inside the cache, with the
    record written after the library, and the complete directory is renamed
    into place: a killed build leaves no entry, and when several processes
    build the same entry the first rename wins and the others load the
    winner's files and delete their own.  When the cache cannot be written
    the build goes to a temporary directory outside it (one warning per cache
    directory), which is removed at exit.

    Returns
    -------
    Path
        The library, checked against its record just now: load it right away.

    Raises
    ------
    RuntimeError
        The compiler failed (its messages included), or the entry was rewritten
        between its installation and the check.

    Warns
    -----
    RuntimeWarning
        A cache entry did not match its record and is rebuilt, or the cache
        directory is not writable.
    """
    h = hashlib.sha256()
    h.update(" ".join((cc, *flags)).encode())
    h.update(key.encode())
    for f in (*sorted(sources), *sorted(hash_files)):
        h.update(Path(f).name.encode())
        h.update(Path(f).read_bytes())
    build_key = h.hexdigest()
    entry = f"{tag}-{build_key[:20]}"
    root = cache_dir()
    lib = root / entry / out_name
    problem = _unverified(lib, build_key)
    if problem is None:
        return lib
    fallback = _FALLBACK_ROOTS.get(str(root))
    if fallback is not None and _unverified(fallback / entry / out_name, build_key) is None:
        return fallback / entry / out_name
    if problem:
        warnings.warn(f"{problem}; rebuilding it", RuntimeWarning, stacklevel=3)
    command = (cc, *flags)
    srcs = [str(s) for s in sorted(sources)]
    seconds = _expected_build_seconds(sources, flags)
    if seconds >= 1.0:  # a first run otherwise sits silent for tens of seconds while a progress bar predicts minutes
        print(f"compiling {tag} (first run, ~{seconds:.0f} s; cached in {root} for later runs)", file=sys.stderr, flush=True)
    try:
        root.mkdir(parents=True, exist_ok=True)
        _remove_stale(root)
        tmp = _new_build_dir(root, entry)
    except OSError as exc:
        root = _fallback_root(root, exc)
        tmp = _new_build_dir(root, entry)
    try:
        _compile(command, srcs, tmp / out_name, build_key, what)
        lib = _install(tmp, root / entry, out_name, build_key)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)  # gone already when it was renamed into place
    problem = _unverified(lib, build_key)
    if problem is not None:  # someone rewrote the entry between the rename and this check
        raise RuntimeError(f"{problem or f'{lib} vanished'} right after it was built; refusing to load it")
    return lib


#: Prefixes of the cache's temporary directories: builds in progress, and entries moved aside to be deleted.
_BUILDING, _DISCARDED = ".build-", ".discard-"
#: Temporary directories older than this are left by killed processes and are removed before a build.  A live
#: build's directory is older only when one compile takes over an hour; the biggest generated files are built at
#: -O1/-O0 (LARGE_SOURCE_BYTES) so that they do not.
STALE_SECONDS = 3600
#: str(library path) -> stat key of the library and its record when they were last found to match (this process).
_VERIFIED: dict = {}
#: str(cache directory) -> the temporary directory built into instead because that cache could not be written.
_FALLBACK_ROOTS: dict = {}


def _record_path(lib: Path) -> Path:
    return lib.with_name(lib.name + ".sha256.json")


def _file_sha256(path: Path) -> str:
    with open(path, "rb") as f:
        return hashlib.file_digest(f, "sha256").hexdigest()


def _unverified(lib: Path, build_key: str) -> str | None:
    """None when ``lib`` matches its record; "" when its cache entry does not exist; else what is wrong."""
    rec = _record_path(lib)
    try:
        st = os.stat(lib)
    except (FileNotFoundError, NotADirectoryError):
        return f"cached library {lib} is missing" if lib.parent.is_dir() else ""
    except OSError as exc:
        return f"cached library {lib} is unreadable ({exc})"
    try:
        rst = os.stat(rec)
    except OSError as exc:
        return f"cached library {lib} has no readable hash record {rec.name} ({exc.strerror or exc})"
    stat_key = tuple((s.st_size, s.st_mtime_ns, s.st_ctime_ns, s.st_ino, s.st_dev) for s in (st, rst))
    if _VERIFIED.get(str(lib)) == stat_key:
        return None
    try:
        record = json.loads(rec.read_text(encoding="utf-8"))
        recorded, recorded_key = record["sha256"], record["build_key"]
    except (OSError, ValueError, TypeError, KeyError) as exc:
        return f"hash record {rec} of cached library {lib.name} is unreadable ({type(exc).__name__}: {exc})"
    if recorded_key != build_key:
        return f"hash record {rec} is for another build ({str(recorded_key)[:20]}, not {build_key[:20]})"
    try:
        actual = _file_sha256(lib)
    except OSError as exc:
        return f"cached library {lib} is unreadable ({exc})"
    if actual != recorded:
        return f"cached library {lib} does not match its hash record (sha256 {actual[:16]}..., recorded {str(recorded)[:16]}...)"
    if len(_VERIFIED) >= 256:
        _VERIFIED.clear()
    _VERIFIED[str(lib)] = stat_key
    return None


def _new_build_dir(root: Path, entry: str) -> Path:
    # os.mkdir, not mkdtemp: the entry keeps the umask's permissions (mkdtemp's 0700 would hide a shared cache).
    d = root / f"{_BUILDING}{entry}-{secrets.token_hex(8)}"
    d.mkdir()
    return d


def _compile(command: tuple, srcs: list, out: Path, build_key: str, what: str) -> None:
    """Compile into ``out``, then write its record beside it (so a record always describes a complete library)."""
    try:
        subprocess.run([*command, "-o", str(out), *srcs, "-lm"], check=True, capture_output=True)
    except subprocess.CalledProcessError as exc:
        raise RuntimeError(f"compiling {what} failed:\n{exc.stderr.decode(errors='replace')}") from None
    record = {"library": out.name, "sha256": _file_sha256(out), "build_key": build_key}
    files.write_text(_record_path(out), json.dumps(record, indent=1) + "\n")


def _install(tmp: Path, final: Path, out_name: str, build_key: str) -> Path:
    """Rename the complete build directory ``tmp`` to ``final``; the library to load (ours or a concurrent winner's)."""
    for _ in range(3):
        try:
            os.rename(tmp, final)  # fails when final exists (not empty, or a file): a winner or a bad entry
            return final / out_name
        except OSError:
            if _unverified(final / out_name, build_key) is None:
                return final / out_name  # a concurrent build of the same entry won; ours is deleted
        # a bad entry: move it aside in one rename (a loader sees the old entry or none), then delete it
        aside = Path(tempfile.mkdtemp(prefix=f"{_DISCARDED}{final.name}-", dir=final.parent))
        try:
            os.rename(final, aside / "entry")
        except FileNotFoundError:
            pass  # another process moved it first
        shutil.rmtree(aside, ignore_errors=True)
    raise RuntimeError(f"could not install the build of {final}: the entry keeps being replaced")


def _remove_stale(root: Path) -> None:
    """Delete the temporary directories of builds killed over :data:`STALE_SECONDS` ago (never loaded)."""
    limit = time.time() - STALE_SECONDS
    with os.scandir(root) as it:
        for d in it:
            if not d.name.startswith((_BUILDING, _DISCARDED)):
                continue
            try:
                old = d.stat(follow_symlinks=False).st_mtime < limit
            except OSError:  # removed meanwhile by another process
                continue
            if old:
                shutil.rmtree(d.path, ignore_errors=True)


def _fallback_root(root: Path, exc: OSError) -> Path:
    """The per-process temporary directory that replaces the unwritable cache ``root`` (warned once per root)."""
    d = _FALLBACK_ROOTS.get(str(root))
    if d is None:
        d = Path(tempfile.mkdtemp(prefix="amv_codegen-cache-"))
        atexit.register(shutil.rmtree, d, True)
        _FALLBACK_ROOTS[str(root)] = d
        warnings.warn(f"cache directory {root} is not writable; building in a temporary directory "
                      f"({d}, removed at exit): {exc.strerror or exc}", RuntimeWarning, stacklevel=4)
    return d


class CFunction:
    """One CasADi-generated C function bound with ctypes and preallocated buffers.

    Parameters
    ----------
    lib : ctypes.CDLL
    symbol : str
        C symbol, e.g. ``amv_pelican_2dof_mass_matrix``.
    in_sizes, out_shapes : list
        Dense input lengths and output shapes (column-major in C).
    """

    def __init__(self, lib: ctypes.CDLL, symbol: str, in_sizes: list[int], out_shapes: list[tuple]):
        cint = ctypes.c_int
        work = getattr(lib, f"{symbol}_work")
        work.restype = cint
        sz = [cint(0) for _ in range(4)]
        work(*[ctypes.byref(s) for s in sz])
        sz_arg, sz_res, sz_iw, sz_w = (max(s.value, 1) for s in sz)
        self._fn = getattr(lib, symbol)
        self._fn.restype = cint
        self._fn.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p, cint]
        self.symbol = symbol
        self.in_bufs = [np.zeros(max(n, 1)) for n in in_sizes]
        self.in_sizes = list(in_sizes)
        self.out_shapes = [tuple(s) for s in out_shapes]
        self._out_sizes = [int(np.prod(s)) for s in self.out_shapes]
        self.out_bufs = [np.zeros(max(n, 1)) for n in self._out_sizes]
        # Views made once: a call only copies (reshape and prod cost microseconds each).
        self._out_views = [b[:n].reshape(s, order="F") for b, n, s in zip(self.out_bufs, self._out_sizes, self.out_shapes)]
        self._in_views = [b[:n] for b, n in zip(self.in_bufs, in_sizes)]
        self._arg = (ctypes.c_void_p * max(sz_arg, len(in_sizes)))(*[b.ctypes.data for b in self.in_bufs])
        self._res = (ctypes.c_void_p * max(sz_res, len(out_shapes)))(*[b.ctypes.data for b in self.out_bufs])
        self._iw = np.zeros(sz_iw, dtype=np.intc)
        self._w = np.zeros(sz_w)
        self._args = (ctypes.addressof(self._arg), ctypes.addressof(self._res), self._iw.ctypes.data, self._w.ctypes.data, 0)

    def __call__(self, *inputs: np.ndarray) -> list[np.ndarray]:
        for view, x in zip(self._in_views, inputs):
            view[:] = x
        if self._fn(*self._args):
            raise RuntimeError(f"{self.symbol} returned an error")
        return [v.copy() for v in self._out_views]


_FASTCALL: list = []  # [module or None], resolved once per process


def fastcall_module():
    """The ``_amv_fastcall`` extension (``csrc/fastcall.c``), compiled once per content and interpreter.

    Returns None (and the callers use the plain ctypes :class:`CFunction`)
    when there is no compiler or no ``Python.h``, or the build fails;
    ``AMV_CODEGEN_NO_FASTCALL=1`` disables it.
    """
    if _FASTCALL:
        return _FASTCALL[0]
    mod = None
    if not os.environ.get("AMV_CODEGEN_NO_FASTCALL"):
        try:
            mod = _build_fastcall()
        except Exception as exc:  # pragma: no cover - depends on the machine
            warnings.warn(f"fast call extension unavailable ({exc}); using ctypes calls", RuntimeWarning, stacklevel=2)
    _FASTCALL.append(mod)
    return mod


def _build_fastcall():
    import importlib.machinery
    import importlib.util
    import sysconfig

    cc = find_compiler()
    include = sysconfig.get_paths().get("include")
    np_include = np.get_include()
    if cc is None or not include or not (Path(include) / "Python.h").exists():
        return None
    suffix = importlib.machinery.EXTENSION_SUFFIXES[0]
    flags = ("-O2", "-fPIC", "-shared", f"-I{include}", f"-I{np_include}")
    lib = build_cached(cc, [CSRC / "fastcall.c"], flags, tag="fastcall", out_name=f"_amv_fastcall{suffix}",
                       key=f"{suffix} {np.__version__}", what="the call extension")
    spec = importlib.util.spec_from_file_location("_amv_fastcall", lib)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


class FastCFunction:
    """A generated C function called through the ``_amv_fastcall`` extension: no copies, no ctypes.

    ``fast(*inputs)`` returns the new output array (one output) or a tuple of
    them (Fortran order, as CasADi's dense layout), or None when an input is
    not a contiguous float64 numpy array of the right size with the shapes
    :func:`amv_codegen.runtime.model._vec` accepts; ``run(*inputs, *outputs)`` fills
    preallocated F-contiguous outputs (0, or 1 + the index of the first
    unusable argument).  ``__call__`` has the interface of :class:`CFunction`
    (a list of new outputs; other inputs are converted, wrong sizes raise
    ValueError).
    """

    def __init__(self, lib: ctypes.CDLL, symbol: str, in_sizes: list[int], out_shapes: list[tuple], ext):
        cint = ctypes.c_int
        work = getattr(lib, f"{symbol}_work")
        work.restype = cint
        sz = [cint(0) for _ in range(4)]
        work(*[ctypes.byref(s) for s in sz])
        addr = ctypes.cast(getattr(lib, symbol), ctypes.c_void_p).value
        self._lib = lib  # keeps the library mapped
        self.symbol = symbol
        self.in_sizes = [int(n) for n in in_sizes]
        self.out_shapes = [tuple(s) for s in out_shapes]
        self.fast = ext.Kernel(addr, self.in_sizes, self.out_shapes, *(s.value for s in sz))
        self.run = self.fast.run

    def __call__(self, *inputs) -> list[np.ndarray]:
        if len(inputs) != len(self.in_sizes):
            raise TypeError(f"{self.symbol} takes {len(self.in_sizes)} inputs, got {len(inputs)}")
        res = self.fast(*inputs)
        if res is None:
            conv = []
            for i, (x, n) in enumerate(zip(inputs, self.in_sizes)):
                a = np.ascontiguousarray(x, dtype=float).reshape(-1)
                if a.size != n:
                    raise ValueError(f"{self.symbol}: input {i} must have {n} elements, got {a.size}")
                conv.append(a)
            res = self.fast(*conv)
        return [res] if len(self.out_shapes) == 1 else list(res)


def bind_c_function(lib: ctypes.CDLL, symbol: str, in_sizes: list[int], out_shapes: list[tuple]):
    """:class:`FastCFunction` when the extension builds, else the ctypes :class:`CFunction`."""
    ext = fastcall_module()
    if ext is not None:
        return FastCFunction(lib, symbol, in_sizes, out_shapes, ext)
    return CFunction(lib, symbol, in_sizes, out_shapes)


class CasadiFunction:
    """The same call interface over a serialized CasADi function (fallback without a compiler)."""

    def __init__(self, path: Path, out_shapes: list[tuple]):
        import casadi as ca

        self._f = ca.Function.load(str(path))
        self.out_shapes = [tuple(s) for s in out_shapes]
        self.symbol = self._f.name()

    def __call__(self, *inputs: np.ndarray) -> list[np.ndarray]:
        res = self._f.call([np.asarray(x, dtype=float).reshape(-1, 1) for x in inputs])
        return [np.array(r.full(), dtype=float).reshape(s, order="F") for r, s in zip(res, self.out_shapes)]


def warn_no_compiler() -> None:
    global _warned
    if not _warned:
        warnings.warn(
            "no C compiler found (set CC or install gcc): using the serialized CasADi functions, "
            "which are correct but about 10x slower per call",
            RuntimeWarning,
            stacklevel=3,
        )
        _warned = True
