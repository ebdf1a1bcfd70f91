"""numba's on-disk kernel cache, kept honest across files.

numba (``cache=True``) keys a cached kernel on the modification stamp of the file that defines it only.  A kernel
that calls helpers from another file -- the plant's tick kernel calling the model and wind kernels, every kernel
calling ``autopilot.mathk`` -- keeps its old machine code when only the helper's file changes: the simulation
then silently runs yesterday's physics (numba issue #6845; found when a changed wind kernel stayed in the cached
tick).  No numba option tracks dependencies, so this module does the coarse, safe thing: the stamps (size,
mtime) of every source file of both packages are hashed at start-up, and when they differ from the stamp saved
beside the cache, the packages' cached kernels are deleted before any is loaded; the next use compiles them
again (the warm-up says so).  Editing any source file of ``autopilot`` or ``sitl`` therefore costs one cold
compile, never a stale kernel.

``check()`` runs once per process from both packages' ``__init__`` (before any kernel module imports numba's
dispatcher).  Errors (a read-only install, a concurrent cleanup) are ignored: at worst numba recompiles.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

_ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("autopilot", "sitl")
STAMP = "mars-heli-kernel-sources.stamp"
_done = False


def source_stamp(root: Path = _ROOT, packages=PACKAGES) -> str:
    """Hash of (relative path, size, mtime_ns) of every .py file of the packages."""
    h = hashlib.sha256()
    for pkg in packages:
        for d, _dirs, files in _walk(root / pkg):
            for name in sorted(files):
                if name.endswith(".py"):
                    try:
                        st = os.stat(os.path.join(d, name))
                    except OSError:
                        continue
                    h.update(f"{os.path.relpath(d, root)}/{name}|{st.st_size}|{st.st_mtime_ns}\n".encode())
    return h.hexdigest()[:32]


def _walk(top: Path):
    """os.walk in a fixed order, not into __pycache__ (it holds the kernels themselves)."""
    for d, dirs, files in os.walk(top):
        dirs[:] = sorted(x for x in dirs if x != "__pycache__")
        yield d, dirs, files


def cache_dirs(root: Path = _ROOT, packages=PACKAGES) -> list[Path]:
    """Where numba keeps the packages' kernels: each source directory's __pycache__, or under NUMBA_CACHE_DIR
    (numba mirrors the source directory's absolute path there)."""
    env = os.environ.get("NUMBA_CACHE_DIR")
    out = []
    for pkg in packages:
        for d, _dirs, _files in _walk(root / pkg):
            out.append(Path(env) / d.lstrip(os.sep) if env else Path(d) / "__pycache__")
    return out


def check() -> bool:
    """Once per process: ``refresh`` for this checkout's two packages."""
    global _done
    if _done:
        return False
    _done = True
    return refresh()


def refresh(root: Path = _ROOT, packages=PACKAGES) -> bool:
    """Delete the packages' cached kernels when any source file changed since they were cached (True if it did)."""
    try:
        stamp = source_stamp(root, packages)
        env = os.environ.get("NUMBA_CACHE_DIR")
        stamp_file = (Path(env) / str(root).lstrip(os.sep) if env else root / packages[0] / "__pycache__") / STAMP
        try:
            if stamp_file.read_text().strip() == stamp:
                return False
        except OSError:
            pass
        for d in cache_dirs(root, packages):
            if d.is_dir():
                for f in d.iterdir():
                    if f.suffix in (".nbi", ".nbc"):
                        try:
                            f.unlink()
                        except OSError:
                            pass
        stamp_file.parent.mkdir(parents=True, exist_ok=True)
        tmp = stamp_file.with_name(f"{STAMP}.{os.getpid()}")
        tmp.write_text(stamp + "\n")
        os.replace(tmp, stamp_file)
        return True
    except OSError:
        return False
