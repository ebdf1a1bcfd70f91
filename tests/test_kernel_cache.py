"""numba's kernel cache across files (``autopilot/kernel_cache.py``).

numba keys a cached kernel on its own file only: a kernel calling a helper from another file keeps the old
machine code when only the helper changes.  The first test shows that numba behaviour on a two-file package (so
the guard is needed); the others show the guard deletes the cached kernels when any source changes, keeps them
otherwise, and finds them under NUMBA_CACHE_DIR too.
"""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

from autopilot import kernel_cache as kc

HELPER = "from numba import njit\n\n\n@njit(cache=True)\ndef f():\n    return {v}\n"
MAIN = "from numba import njit\n\nfrom .helper import f\n\n\n@njit(cache=True)\ndef g():\n    return f() + 0\n"


def _two_file_package(root: Path, value: int) -> None:
    pkg = root / "kpkg"
    pkg.mkdir(exist_ok=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "helper.py").write_text(HELPER.format(v=value))
    (pkg / "main.py").write_text(MAIN)


def _run(root: Path, guard: bool) -> int:
    code = textwrap.dedent(f"""
        import sys
        sys.path.insert(0, {str(root)!r})
        from pathlib import Path
        if {guard}:
            from autopilot import kernel_cache
            kernel_cache.refresh(Path({str(root)!r}), ("kpkg",))
        from kpkg.main import g
        print(g())
    """)
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, env=env)
    assert out.returncode == 0, out.stderr
    return int(out.stdout.split()[-1])


def _bump(path: Path, text: str) -> None:
    st = path.stat()
    path.write_text(text)
    os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns + 10_000_000_000))     # a later stamp, whatever the fs


def test_numba_alone_keeps_a_stale_kernel_and_the_guard_does_not(tmp_path):
    (tmp_path / "a").mkdir()
    _two_file_package(tmp_path / "a", 1)
    assert _run(tmp_path / "a", guard=False) == 1
    _bump(tmp_path / "a" / "kpkg" / "helper.py", HELPER.format(v=2))
    assert _run(tmp_path / "a", guard=False) == 1          # numba: the caller's cached code, the old helper

    (tmp_path / "b").mkdir()
    _two_file_package(tmp_path / "b", 1)
    assert _run(tmp_path / "b", guard=True) == 1
    _bump(tmp_path / "b" / "kpkg" / "helper.py", HELPER.format(v=2))
    assert _run(tmp_path / "b", guard=True) == 2           # the guard: recompiled against the new helper


def _fake_tree(root: Path) -> list[Path]:
    files = []
    for pkg in ("autopilot", "sitl"):
        (root / pkg / "sub" / "__pycache__").mkdir(parents=True)
        (root / pkg / "__pycache__").mkdir(parents=True, exist_ok=True)
        (root / pkg / "x.py").write_text("x = 1\n")
        (root / pkg / "sub" / "y.py").write_text("y = 1\n")
        for d in (root / pkg / "__pycache__", root / pkg / "sub" / "__pycache__"):
            for suffix in (".nbi", ".nbc"):
                f = d / f"x.k-1.py310{suffix}"
                f.write_bytes(b"k")
                files.append(f)
            (d / "x.cpython-310.pyc").write_bytes(b"p")
    return files


def test_refresh_deletes_cached_kernels_only_when_a_source_changed(tmp_path, monkeypatch):
    monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)
    files = _fake_tree(tmp_path)
    assert kc.refresh(tmp_path) is True                     # no stamp yet: the cache's provenance is unknown
    assert not any(f.exists() for f in files)
    assert all(p.exists() for p in tmp_path.rglob("*.pyc"))   # Python's own bytecode is left alone
    for f in files:
        f.write_bytes(b"k")
    assert kc.refresh(tmp_path) is False                    # nothing changed: kept
    assert all(f.exists() for f in files)
    _bump(tmp_path / "sitl" / "sub" / "y.py", "y = 2\n")    # a helper in the other package changes
    assert kc.refresh(tmp_path) is True
    assert not any(f.exists() for f in files)


def test_refresh_follows_numba_cache_dir(tmp_path, monkeypatch):
    root = tmp_path / "repo"
    _fake_tree(root)
    cache = tmp_path / "numba"
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(cache))
    moved = cache / str(root / "autopilot" / "sub").lstrip(os.sep) / "k.f-1.py310.nbi"
    moved.parent.mkdir(parents=True)
    moved.write_bytes(b"k")
    assert kc.refresh(root) is True
    assert not moved.exists()
    assert (cache / str(root).lstrip(os.sep) / kc.STAMP).exists()
