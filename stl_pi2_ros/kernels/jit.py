"""The one decorator of the compiled kernels: ``numba.njit`` with a cache keyed on the sources.

numba's ``cache=True`` keys a cached kernel on the source file *that defines it* (its
modification time and size). A kernel compiles its callees into itself, so when a helper in
another module changes (``stl.predicate_v_cols``, inlined by the PPC and rollout kernels) the
caller's cache entry still looks valid and numba loads stale machine code. ``kernel`` puts the
cache of every kernel of this package in a directory named after a hash of the sources of all
modules that hold kernels, so any edit of any of them selects a fresh, empty cache directory
and everything is compiled again.

Where the directory lives (``CACHE_DIR``):

* ``$NUMBA_CACHE_DIR/stl_pi2_ros-<hash>`` if the user set ``NUMBA_CACHE_DIR``;
* else ``stl_pi2_ros/__pycache__/numba-<hash>`` if the package folder is writable (older
  ``numba-*`` siblings are removed, as they can never be used again);
* else ``$XDG_CACHE_HOME/stl_pi2_ros/numba-<hash>`` (``~/.cache``).

Threads: the parallel kernels (``parallel=True``, ``prange``) run on ``numba``'s thread pool
and honour ``numba.set_num_threads`` / ``NUMBA_NUM_THREADS``
(``training.runner.one_thread`` puts them and BLAS on one thread per parallel job).

Every kernel releases the GIL (``nogil=True``): the run directory's episodes are written by a
background thread (``runlog``), which would otherwise wait for each rollout to finish.

``fma(a, b, c)``: ``a * b + c`` rounded once (LLVM's ``llvm.fma.f64``), for kernels that must
give the bits of a BLAS call, whose kernels accumulate with fused multiply-adds on FMA
hardware (``pi2``). numba itself never fuses ``a * b + c``.

``as_int64(x)`` and ``as_float64(i)``: the bits of a float64 as an int64 and back (LLVM's
``bitcast``), for the branch-free ``exp`` and ``log`` of ``vmath``, which build ``2^k`` and
split a number into exponent and mantissa without leaving the vector registers.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import shutil
import warnings
from pathlib import Path

import numba
from llvmlite import ir
from numba.core import cgutils, types
from numba.core import config as _numba_config
from numba.core.compiler_lock import global_compiler_lock
from numba.core.extending import intrinsic

PACKAGE_DIR = Path(__file__).resolve().parent.parent

#: Every module that defines a kernel or holds code a kernel compiles in, relative to the
#: package. Listed, not searched for: a kernel module missing here would keep a stale cache
#: after an edit (test_jit checks that every module using numba or ``kernel`` is listed).
KERNEL_MODULES = (
    "core/control_laws.py",
    "core/dynamics.py",
    "core/pi2.py",
    "core/rollout.py",
    "core/stl/kernels.py",
    "kernels/counter_normals.py",
    "kernels/jit.py",
    "kernels/prefix.py",
    "kernels/vmath.py",
)


def source_hash(package_dir: Path = PACKAGE_DIR, modules=KERNEL_MODULES) -> str:
    """SHA-256 (16 hex digits) of the kernel modules ``modules`` of the package.

    The hash covers the relative path and the bytes of each, in the order given.
    """
    h = hashlib.sha256()
    for rel in modules:
        data = (package_dir / rel).read_bytes()
        h.update(rel.encode() + b"\0")
        h.update(hashlib.sha256(data).digest())
    return h.hexdigest()[:16]


def _writable(d: Path) -> bool:
    try:
        d.mkdir(parents=True, exist_ok=True)
    except OSError:
        return False
    return os.access(d, os.W_OK | os.X_OK)


def cache_dir(digest: str) -> Path:
    """The cache directory for sources of hash ``digest`` (see the module docstring)."""
    user = os.environ.get("NUMBA_CACHE_DIR")
    if user:
        return Path(user) / f"stl_pi2_ros-{digest}"
    pycache = PACKAGE_DIR / "__pycache__"
    if _writable(pycache):
        for old in pycache.glob("numba-*"):
            if old.name != f"numba-{digest}":
                shutil.rmtree(old, ignore_errors=True)
        return pycache / f"numba-{digest}"
    xdg = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    return xdg / "stl_pi2_ros" / f"numba-{digest}"


SOURCE_HASH = source_hash()
CACHE_DIR = cache_dir(SOURCE_HASH)


@contextlib.contextmanager
def _cache_dir_set():
    # numba picks a function's cache locator when it is decorated; setting CACHE_DIR only
    # for that moment leaves the cache of any other numba user alone
    before = _numba_config.CACHE_DIR
    _numba_config.CACHE_DIR = str(CACHE_DIR)
    try:
        yield
    finally:
        _numba_config.CACHE_DIR = before


def kernel(fn=None, **options):
    """``numba.njit(cache=True, nogil=True, **options)`` with the cache in ``CACHE_DIR``.

    Use as ``@kernel`` or ``@kernel(parallel=True)``.
    """
    options.setdefault("nogil", True)

    def wrap(f):
        with _cache_dir_set():
            return _one_compiler_at_a_time(_tolerant_cache(numba.njit(cache=True, **options)(f)))

    return wrap if fn is None else wrap(fn)


#: ``CACHE_DIR / LOCK_NAME``: the file whose exclusive ``flock`` a process holds to compile
LOCK_NAME = ".compile.lock"
_lock_depth = 0                     # nested compiles (a kernel's callees) take it once


@contextlib.contextmanager
def compile_lock():
    """Hold numba's compiler lock, and across processes the cache directory's ``flock``.

    The nodes of a launch start together and, on a cold cache (after an install or an edit of
    a kernel), used to compile every kernel at once: one compile per process on two cores, and
    races on the cache files. Under this lock one process compiles a kernel and saves it, and
    the others, waiting, then load it from the cache. numba's own (reentrant, per process)
    lock is taken first, so every thread takes the two in the same order. Without ``fcntl``
    (Windows) or a writable cache directory only numba's lock is held.
    """
    global _lock_depth
    with global_compiler_lock:
        fd = None
        if _lock_depth == 0:
            fd = _flock(CACHE_DIR / LOCK_NAME)
        _lock_depth += 1
        try:
            yield
        finally:
            _lock_depth -= 1
            if fd is not None:
                os.close(fd)                       # closing the file releases its flock


def _flock(path: Path):
    try:
        import fcntl
        path.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    except (ImportError, OSError):
        return None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
    except OSError:
        os.close(fd)
        return None
    return fd


def _one_compiler_at_a_time(dispatcher):
    """Run the dispatcher's ``compile`` (a cache load or a compile) under ``compile_lock``."""
    compile_ = dispatcher.compile

    def compile(sig):
        with compile_lock():
            return compile_(sig)

    dispatcher.compile = compile
    return dispatcher


def _tolerant_cache(dispatcher):
    """Make a failed *save* of a compiled kernel to the cache a warning, not an error.

    numba compiles a kernel, adds it to the dispatcher, then saves it to the cache, and an
    exception from the save propagates out of the first call although the kernel is ready.
    Several processes that compile into one cold cache at once (the nodes of a launch, the
    first time after an install or an edit) can make the save fail: a kernel that links a
    callee another process has just saved, loaded from the cache, cannot serialise that callee
    ("RuntimeError: no compiled object yet for <Library ...>", seen killing a controller of a
    launch on a cold cache). The kernel then runs uncached this time; a later run caches it.
    ``dispatcher._cache`` is numba's (0.58 to 0.6x); without it nothing changes.
    """
    cache = getattr(dispatcher, "_cache", None)
    save = getattr(cache, "save_overload", None)
    if save is None:
        return dispatcher

    def save_overload(sig, data):
        try:
            save(sig, data)
        except RuntimeError as e:
            warnings.warn(f"numba could not cache {dispatcher.py_func.__qualname__}{sig}: {e}; "
                          "it is compiled and runs, a later run caches it", RuntimeWarning,
                          stacklevel=2)

    cache.save_overload = save_overload
    return dispatcher


@intrinsic
def fma(typingctx, a, b, c):
    """``a * b + c`` with one rounding, in compiled code (float64 arguments)."""
    if not all(x == types.float64 for x in (a, b, c)):
        return None
    sig = types.float64(types.float64, types.float64, types.float64)

    def codegen(context, builder, signature, args):
        double = ir.DoubleType()
        fn = cgutils.get_or_insert_function(builder.module,
                                            ir.FunctionType(double, [double] * 3),
                                            "llvm.fma.f64")
        return builder.call(fn, args)

    return sig, codegen


@intrinsic
def as_int64(typingctx, x):
    """The bits of a float64 as an int64 (no conversion, a reinterpretation)."""
    if x != types.float64:
        return None

    def codegen(context, builder, signature, args):
        return builder.bitcast(args[0], ir.IntType(64))

    return types.int64(types.float64), codegen


@intrinsic
def as_float64(typingctx, i):
    """The float64 whose bits are the int64 ``i``."""
    if i != types.int64:
        return None

    def codegen(context, builder, signature, args):
        return builder.bitcast(args[0], ir.DoubleType())

    return types.float64(types.int64), codegen
