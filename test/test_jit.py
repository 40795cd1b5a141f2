"""The numba cache follows every edit of the kernel sources, inlined helpers included."""

import shutil
import subprocess
import sys
from pathlib import Path

import numba
import pytest

import stl_pi2_ros
from stl_pi2_ros.core import control_laws
from stl_pi2_ros.core import dynamics
from stl_pi2_ros.kernels import jit
from stl_pi2_ros.core import pi2
from stl_pi2_ros.core import rollout
from stl_pi2_ros.core.stl import kernels as stl_kernels

PKG = Path(stl_pi2_ros.__file__).resolve().parent

# one PPC command through control_laws.ppc_cols, which inlines stl.predicate_v_cols: a linear
# predicate h = v_x - 0 at x = 0 gives xi = (1 - h) / 2 = 0.5 and u_x = S(xi) = xi
PROBE = """
import numpy as np
from stl_pi2_ros.core import control_laws as cl
from stl_pi2_ros.kernels import jit
out = np.zeros((2, 1))
w = np.empty((1, 1))
v = np.empty(1)
cl.ppc_cols(np.zeros((2, 1)), 0, np.array([2]), np.ones((1, 1)), np.zeros((1, 2)), np.zeros(1),
            np.array([[1.0, 0.0]]), np.array([0, 1]), np.array([[-1.0]]), np.ones(1),
            np.array([[1.0, 1.0, 0.0, 0.0, 1.0]]), np.ones(1), 0, 1, w, w.copy(), w.copy(),
            w.copy(), v, v.copy(), v.copy(), v.copy(), out)
hits = sum(cl.ppc_cols.stats.cache_hits.values())
print(out[0, 0], hits, jit.CACHE_DIR)
"""


def _kernels(module):
    return [v for v in vars(module).values() if isinstance(v, numba.core.dispatcher.Dispatcher)]


def test_every_kernel_caches_in_the_hashed_directory():
    found = [k for m in (stl_kernels, control_laws, dynamics, rollout, pi2) for k in _kernels(m)]
    assert len(found) >= 10
    for k in found:
        assert Path(k.stats.cache_path).is_relative_to(jit.CACHE_DIR), k


def test_source_hash_changes_with_any_kernel_module(tmp_path):
    copy = tmp_path / "stl_pi2_ros"
    shutil.copytree(PKG, copy, ignore=shutil.ignore_patterns("__pycache__"))
    before = jit.source_hash(copy)
    assert before == jit.SOURCE_HASH
    (copy / "cli.py").write_text((copy / "cli.py").read_text() + "\n# not a kernel module\n")
    assert jit.source_hash(copy) == before
    stl_py = copy / "core" / "stl" / "kernels.py"
    stl_py.write_text(stl_py.read_text().replace("cx = -C[j, 0]", "cx = 0.5 - C[j, 0]"))
    assert jit.source_hash(copy) != before


def _uses_kernels(path: Path) -> bool:
    """A module that imports numba or this package's ``kernels.jit`` (by the AST, not by text)."""
    import ast
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import) and any(a.name.split(".")[0] == "numba"
                                                for a in node.names):
            return True
        if isinstance(node, ast.ImportFrom):
            mod = node.module or ""
            if mod.split(".")[0] == "numba" or mod.endswith("kernels.jit") or mod == "jit" \
                    or (mod == "" and any(a.name == "jit" for a in node.names)) \
                    or (mod.endswith("kernels") and any(a.name == "jit" for a in node.names)):
                return True
    return False


def test_every_module_with_kernels_is_in_the_hash():
    """A moved or new kernel module that is not listed would run stale machine code."""
    using = {p.relative_to(PKG).as_posix() for p in PKG.rglob("*.py")
             if "__pycache__" not in p.parts and _uses_kernels(p)}
    # modules that only tune numba's threads (set_num_threads), and compile nothing
    threads_only = {"training/runner.py"}
    assert using - threads_only <= set(jit.KERNEL_MODULES), using - set(jit.KERNEL_MODULES)
    for rel in jit.KERNEL_MODULES:
        assert (PKG / rel).is_file(), rel


def test_moved_kernel_module_edit_changes_the_key(tmp_path):
    """Every listed module, edited, changes the cache key (one at a time)."""
    copy = tmp_path / "stl_pi2_ros"
    shutil.copytree(PKG, copy, ignore=shutil.ignore_patterns("__pycache__"))
    before = jit.source_hash(copy)
    for rel in jit.KERNEL_MODULES:
        f = copy / rel
        text = f.read_text()
        f.write_text(text + "\n# edited\n")
        assert jit.source_hash(copy) != before, rel
        f.write_text(text)
    assert jit.source_hash(copy) == before


def _probe(root: Path):
    env = {"PATH": "/usr/bin:/bin", "PYTHONPATH": str(root), "HOME": str(root)}
    r = subprocess.run([sys.executable, "-c", PROBE], cwd=root, env=env, capture_output=True,
                       text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    value, hits, cache = r.stdout.split()
    return float(value), int(hits), Path(cache)


@pytest.mark.slow
def test_editing_an_inlined_helper_recompiles_its_callers(tmp_path):
    """Compile, edit ``stl.predicate_v_cols`` (inlined in ``control_laws.ppc_cols``), run again."""
    shutil.copytree(PKG, tmp_path / "stl_pi2_ros", ignore=shutil.ignore_patterns("__pycache__"))
    value, hits, cache1 = _probe(tmp_path)
    assert (value, hits) == (0.5, 0)
    assert cache1.is_relative_to(tmp_path) and cache1.is_dir()
    assert _probe(tmp_path) == (0.5, 1, cache1)               # the cache is used
    stl_py = tmp_path / "stl_pi2_ros" / "core" / "stl" / "kernels.py"
    text = stl_py.read_text()
    assert text.count("cx = -C[j, 0]") == 1
    stl_py.write_text(text.replace("cx = -C[j, 0]", "cx = 0.5 - C[j, 0]"))
    value, hits, cache2 = _probe(tmp_path)                    # h = 0.5: xi = 0.25
    assert (value, hits) == (0.25, 0) and cache2 != cache1
    assert not cache1.exists()                                # the stale cache is gone


def test_a_failed_cache_save_warns_and_the_kernel_runs(monkeypatch):
    # the save of a freshly compiled kernel can fail when processes share a cold cache
    # ("no compiled object yet"); the kernel is ready, so its first call must still return
    from numba.core import caching

    def fail(self, sig, data):
        raise RuntimeError("no compiled object yet for <Library 'probe'>")

    monkeypatch.setattr(caching.Cache, "_save_overload", fail)

    def probe(x):
        return 2.0 * x + 1.0

    probe.__qualname__ = f"probe_{id(probe)}"       # a name no cache file has
    k = jit.kernel(probe)
    with pytest.warns(RuntimeWarning, match="could not cache .*no compiled object yet"):
        assert k(3.0) == 7.0
    assert k(4.0) == 9.0                              # compiled once, kept in the dispatcher


HOLD = """
import fcntl, os, sys, time
fd = os.open(sys.argv[1], os.O_RDWR | os.O_CREAT, 0o644)
fcntl.flock(fd, fcntl.LOCK_EX)
print("held", flush=True)
time.sleep(float(sys.argv[2]))
"""


def test_a_kernel_compiles_only_while_no_other_process_compiles(tmp_path):
    # another process holds the cache's compile lock: a first call (compile or cache load)
    # waits for it; nested compiles (a kernel calling a fresh kernel) take the lock once
    pytest.importorskip("fcntl")
    import time

    def inner(x):
        return x + 1.0

    inner.__qualname__ = f"inner_{id(inner)}"
    inner_k = jit.kernel(inner)

    def outer(x):
        return 2.0 * inner_k(x)

    outer.__qualname__ = f"outer_{id(outer)}"
    outer_k = jit.kernel(outer)
    holder = subprocess.Popen([sys.executable, "-c", HOLD, str(jit.CACHE_DIR / jit.LOCK_NAME),
                               "6.0"], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        t0 = time.monotonic()
        assert outer_k(1.0) == 4.0
        waited = time.monotonic() - t0
    finally:
        holder.wait(timeout=30)
    # (two trivial kernels compile in well under a second, even on a loaded machine)
    assert waited >= 5.0, f"compiled while another process held the lock ({waited:.2f} s)"
    assert jit._lock_depth == 0
    t0 = time.monotonic()
    assert outer_k(2.0) == 6.0 and time.monotonic() - t0 < 1.0     # compiled: no lock again
