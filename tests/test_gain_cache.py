"""The on-disk cache of tuned gains (``autopilot.control.tuning_defaults``): a cached result is the fresh
tuning, field for field; a corrupt entry is retuned; the key follows the data the gains come from."""

from __future__ import annotations

import dataclasses
import math

import pytest

from autopilot.control import tuning_defaults as td


def _flat(g, prefix=""):
    out = {}
    for f in dataclasses.fields(g):
        v = getattr(g, f.name)
        if dataclasses.is_dataclass(v):
            out.update(_flat(v, prefix + f.name + "."))
        else:
            out[prefix + f.name] = v
    return out


def _same(a, b) -> bool:
    fa, fb = _flat(a), _flat(b)
    return fa.keys() == fb.keys() and all(
        (isinstance(fa[k], float) and math.isnan(fa[k]) and math.isnan(fb[k])) or fa[k] == fb[k] for k in fa)


@pytest.mark.parametrize("controller", ["nonlinear", "baseline"])
def test_cached_gains_are_the_fresh_tuning(tmp_path, monkeypatch, controller):
    monkeypatch.setenv("MARS_HELI_CACHE_DIR", str(tmp_path))
    fresh = td._tune(controller, "ingenuity")
    first = td.cached_tuning(controller, "ingenuity")          # tunes and writes
    files = list(tmp_path.glob(f"gains-{controller}-ingenuity-*.pickle"))
    assert len(files) == 1
    calls = []
    monkeypatch.setattr(td, "_tune", lambda *a: calls.append(a))
    second = td.cached_tuning(controller, "ingenuity")         # reads
    assert calls == []
    assert _same(fresh, first) and _same(fresh, second)


def test_corrupt_entry_is_retuned_and_rewritten(tmp_path, monkeypatch):
    monkeypatch.setenv("MARS_HELI_CACHE_DIR", str(tmp_path))
    key = td.cache_key("baseline", "ingenuity")
    path = tmp_path / f"gains-baseline-ingenuity-{key}.pickle"
    path.write_bytes(b"not a pickle")
    g = td.cached_tuning("baseline", "ingenuity")
    assert isinstance(g, td.BaselineGains)
    assert path.read_bytes() != b"not a pickle"


def test_key_depends_on_controller_vehicle_and_cache_can_be_off(monkeypatch):
    keys = {td.cache_key(c, v) for c in ("baseline", "nonlinear") for v in ("ingenuity", "demonstrator")}
    assert len(keys) == 4
    monkeypatch.setenv("MARS_HELI_CACHE_DIR", "off")
    assert td.cache_dir() is None
