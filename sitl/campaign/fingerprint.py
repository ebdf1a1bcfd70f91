"""The code fingerprint: a hash of the sources that decide a run's record -- every ``.py`` file of the
``sitl`` and ``autopilot`` packages and the model data shipped with them (``autopilot/data``), by path
relative to the package root and content.

Every stored record carries it; a resumed campaign accepts only records made by the same code (or, on
request, keeps the others), and a Dask worker checks that it runs the code the campaign was started with
before flying a run, so one campaign's table never mixes the results of two versions of the model.
"""

from __future__ import annotations

import hashlib
from functools import cache
from pathlib import Path

PACKAGES = ("sitl", "autopilot")
DATA_DIRS = ("autopilot/data",)
LENGTH = 16  # hex digits kept


def _files(root: Path):
    for pkg in PACKAGES:
        yield from (p for p in (root / pkg).rglob("*.py") if "__pycache__" not in p.parts)
    for d in DATA_DIRS:
        yield from (p for p in (root / d).rglob("*") if p.is_file() and "__pycache__" not in p.parts)


def source_root() -> Path:
    """The directory holding the ``sitl`` and ``autopilot`` packages."""
    return Path(__file__).resolve().parents[2]


def fingerprint_of(root: Path) -> str:
    h = hashlib.sha256()
    for p in sorted(set(_files(root))):
        rel = p.relative_to(root).as_posix()
        try:
            data = p.read_bytes()
        except OSError:  # a file removed while we look: its absence is part of the identity
            continue
        h.update(f"{rel}\0{len(data)}\0".encode())
        h.update(data)
    return h.hexdigest()[:LENGTH]


@cache
def code_fingerprint() -> str:
    """This process's code fingerprint (computed once: the sources it imported are the ones on disk now)."""
    return fingerprint_of(source_root())
