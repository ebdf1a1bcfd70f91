"""The campaign file (TOML): what to fly, how often, and which parameters to disperse -- parsed and checked.

A campaign file::

    scenario = "complex-gust"      # a name `python -m sitl.scenarios list` gives
    controller = "nonlinear"       # default "nonlinear"
    feedback = "truth"             # or "ekf" (needs run_scenario(feedback=...)); default "truth"
    vehicle = "ingenuity"          # default "ingenuity"
    runs = 200                     # with sampling = "grid": omitted, or the grid's size
    seed = 1                       # base seed (integer >= 0); default 0
    sampling = "random"            # or "grid": every combination of the `choice` dispersions, in file order
    description = "..."            # optional, free text

    [set]                          # optional: fixed overrides for every run (as --set), SI units
    turbulence_intensity = 0.5

    [dispersions]                  # any parameter `params` lists, by name, SI units (radians)
    air_density = { dist = "uniform", low = 0.0145, high = 0.0185 }
    inertia_xx = { dist = "normal", mean = 0.0, std = 0.05, relative = true }  # value = nominal * (1 + draw)
    inertia_yy = { same_as = "inertia_xx" }   # the same draw as inertia_xx (its own nominal if relative)
    gust_speed = { dist = "truncnormal", mean = 10.0, std = 2.0, low = 5.0, high = 15.0 }
    gust_direction = { dist = "choice", values = [0.0, 1.5708, 3.1416] }

The *nominal* value of a parameter is the vehicle preset's, replaced by the scenario's environment
(e.g. complex-gust's 10 m/s gust) and then by ``[set]``: exactly what ``run_scenario`` flies without
dispersions.  Every value a distribution can give must lie inside the parameter's range (checked here,
before any run): ``normal`` is accepted only if mean +- 6 std is inside (else use ``truncnormal``), and a
``truncnormal``'s [low, high] must come within 30 std of its mean (else it cannot be drawn from).

Seeds and draws (reproducibility): run ``i`` flies with seed ``s_i``, the first 32-bit word of
``SeedSequence(seed, spawn_key=(i,))`` -- i.e. ``SeedSequence(seed).spawn(n)[i]``, independent of ``n``,
so adding runs never changes the earlier ones.  Its drawn values come from ``s_i`` alone: each dispersed
parameter draws from its own generator ``default_rng(SeedSequence([s_i, DRAW_TAG, crc32(name)]))``, so the
values do not depend on the order of the table nor on which other parameters are dispersed, and the
stream is independent of the simulation's own ``default_rng(s_i)`` (turbulence).  A run is therefore
reproduced by ``run_scenario(scenario, controller, vehicle, s_i, sets=[...drawn values...])``.

Errors are :class:`CampaignError` with one line ``FILE:LINE: key path: what is wrong`` for every
malformed value, whatever its type (the line is left out only for a key that is missing altogether);
tests/test_campaign_reliability.py fuzzes the values with hypothesis.
"""

from __future__ import annotations

import difflib
import hashlib
import json
import math
import re
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

try:  # Python >= 3.11
    import tomllib
except ModuleNotFoundError:  # pragma: no cover - Python 3.10 needs the tomli backport
    try:
        import tomli as tomllib
    except ModuleNotFoundError:
        tomllib = None

DRAW_TAG = 0xD15B  # separates the draws' streams from the simulation's own default_rng(seed)
NORMAL_SIGMAS = 6.0  # a normal must stay in range over mean +- this many std
TRUNC_SIGMAS = 30.0  # a truncnormal's [low, high] must come this close to its mean (in std): drawable
SEED_MAX = 2**63 - 1
RUNS_MAX = 1_000_000  # a run index is 4+ digits of a file name; a million runs is days of a large cluster

DISTRIBUTIONS = {  # name -> (required keys, optional keys)
    "uniform": (("low", "high"), ()),
    "normal": (("mean", "std"), ()),
    "truncnormal": (("mean", "std", "low", "high"), ()),
    "choice": (("values",), ()),
}
COMMON_KEYS = ("dist", "relative")
TOP_KEYS = ("scenario", "controller", "feedback", "vehicle", "runs", "seed", "sampling", "description",
            "set", "dispersions")
FEEDBACKS = ("truth", "ekf")
SAMPLINGS = ("random", "grid")


class CampaignError(ValueError):
    """A campaign file or campaign directory that cannot be used (one line, for exit status 2)."""


@dataclass(frozen=True)
class Dispersion:
    """One dispersed parameter.  ``relative``: value = nominal * (1 + draw); else value = draw (SI)."""

    name: str
    dist: str                      # one of DISTRIBUTIONS, or "same" (tied to ``same_as``)
    args: tuple = ()               # ((key, value), ...) of the distribution, file order
    relative: bool = False
    same_as: str | None = None

    def arg(self, key: str):
        return dict(self.args)[key]

    def draw(self, rng: np.random.Generator) -> float:
        a = dict(self.args)
        if self.dist == "uniform":
            return float(rng.uniform(a["low"], a["high"]))
        if self.dist == "normal":
            return float(rng.normal(a["mean"], a["std"]))
        if self.dist == "truncnormal":
            from scipy.stats import truncnorm

            m, s = a["mean"], a["std"]
            return float(truncnorm.rvs((a["low"] - m) / s, (a["high"] - m) / s, loc=m, scale=s, random_state=rng))
        if self.dist == "choice":
            vals = a["values"]
            return float(vals[int(rng.integers(len(vals)))])
        raise AssertionError(self.dist)

    def span(self) -> tuple[float, float]:
        """Smallest and largest draw the distribution can give (normal: mean +- NORMAL_SIGMAS std)."""
        a = dict(self.args)
        if self.dist in ("uniform", "truncnormal"):
            return a["low"], a["high"]
        if self.dist == "normal":
            return a["mean"] - NORMAL_SIGMAS * a["std"], a["mean"] + NORMAL_SIGMAS * a["std"]
        return min(a["values"]), max(a["values"])


@dataclass(frozen=True)
class Campaign:
    scenario: str
    controller: str = "nonlinear"
    feedback: str = "truth"
    vehicle: str = "ingenuity"
    runs: int = 1
    seed: int = 0
    sampling: str = "random"
    description: str = ""
    fixed: tuple = ()              # ((name, value), ...) from [set]
    dispersions: tuple = ()        # (Dispersion, ...) in file order
    nominal: tuple = ()            # ((name, nominal value), ...) of the dispersed parameters
    source: str = ""               # the file it came from (not part of the identity)

    @property
    def names(self) -> list[str]:
        return [d.name for d in self.dispersions]

    def canonical(self) -> dict:
        """The campaign as plain data (what results directories record and compare)."""
        return {
            "scenario": self.scenario, "controller": self.controller, "feedback": self.feedback,
            "vehicle": self.vehicle, "runs": self.runs, "seed": self.seed, "sampling": self.sampling,
            "set": dict(self.fixed),
            "dispersions": {d.name: ({"same_as": d.same_as} if d.dist == "same" else
                                     {"dist": d.dist, **{k: list(v) if isinstance(v, tuple) else v
                                                         for k, v in d.args}, "relative": d.relative})
                            for d in self.dispersions},
        }

    def fingerprint(self) -> str:
        """Identity of the campaign's runs: everything but ``runs`` (with random sampling, run i does not
        depend on how many runs there are, so a campaign may be extended and resumed)."""
        c = self.canonical()
        if self.sampling == "random":
            c.pop("runs")
        return hashlib.sha256(json.dumps(c, sort_keys=True).encode()).hexdigest()[:16]

    # ---------------------------------------------------------------- seeds and values

    def run_seed(self, index: int) -> int:
        return run_seed(self.seed, index)

    def values(self, index: int) -> dict[str, float]:
        """The parameter values of run ``index`` (SI), in dispersion order."""
        if not 0 <= index < self.runs:
            raise IndexError(index)
        draws: dict[str, float] = {}
        if self.sampling == "grid":
            rem = index
            free = [d for d in self.dispersions if d.dist != "same"]
            for d in reversed(free):  # the first dispersion varies slowest (nested loops in file order)
                vals = d.arg("values")
                rem, k = divmod(rem, len(vals))
                draws[d.name] = float(vals[k])
        else:
            s = self.run_seed(index)
            for d in self.dispersions:
                if d.dist != "same":
                    draws[d.name] = d.draw(draw_rng(s, d.name))
        nominal = dict(self.nominal)
        out = {}
        by_name = {d.name: d for d in self.dispersions}
        for d in self.dispersions:
            src = by_name[d.same_as] if d.dist == "same" else d
            x = draws[src.name]
            out[d.name] = nominal[d.name] * (1.0 + x) if src.relative else x
        return out

    def sets(self, values: dict[str, float]) -> list[str]:
        """``NAME=VALUE`` overrides for ``run_scenario``: ``[set]`` then the drawn values (repr: exact)."""
        return [f"{k}={float(v)!r}" for k, v in (*self.fixed, *values.items())]


def run_seed(base: int, index: int) -> int:
    """Seed of run ``index``: ``SeedSequence(base).spawn(n)[index]``'s first 32-bit word (any n > index)."""
    return int(np.random.SeedSequence(base, spawn_key=(index,)).generate_state(1, np.uint32)[0])


def draw_rng(run_seed_: int, name: str) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence([run_seed_, DRAW_TAG, zlib.crc32(name.encode())]))


# -------------------------------------------------------------------- parsing and checks

class _Where:
    """Finds the line of a key in the TOML text (tomllib reports lines only for syntax errors)."""

    def __init__(self, path: str, text: str):
        self.path, self.lines = path, text.splitlines()

    def line(self, key: str, table: str | None = None) -> int | None:
        """Line of ``key`` in ``table`` (None: top level): ``key = ...`` in it, a dotted ``table.key = ...``
        at the top level, or a ``[table.key]`` header."""
        full = f"{table}.{key}" if table else key
        own = re.compile(rf'^\s*("{re.escape(key)}"|{re.escape(key)})\s*=')
        dotted = re.compile(rf"^\s*{re.escape(full)}\s*=")
        current = None
        for i, ln in enumerate(self.lines, 1):
            m = re.match(r"^\s*\[\s*([^\]]+?)\s*\]", ln)
            if m:
                current = m.group(1)
                if current == full:
                    return i
                continue
            if (current == table and own.match(ln)) or (current is None and dotted.match(ln)):
                return i
        return self._line_by_parsing(key, table)

    def _line_by_parsing(self, key: str, table: str | None) -> int | None:
        """The same search for keys the patterns miss (quoted with escapes, spaces around dots): each line's
        key is read by the TOML parser itself."""
        want = tuple(table.split(".")) + (key,) if table else (key,)
        current: tuple = ()
        for i, ln in enumerate(self.lines, 1):
            s = ln.strip()
            if s.startswith("["):
                try:
                    current = _path(tomllib.loads(s.strip("[] \t") + " = 0"))
                except (tomllib.TOMLDecodeError, ValueError):
                    continue
                if current == want:
                    return i
                continue
            for eq in (k for k, c in enumerate(s) if c == "="):  # the key ends at one of them (quotes may hold '=')
                try:
                    path = current + _path(tomllib.loads(s[:eq] + "= 0"))
                except (tomllib.TOMLDecodeError, ValueError):
                    continue
                if path == want:
                    return i
                break
        return None


    def error(self, keypath: str, msg: str, *where) -> CampaignError:
        """``where``: (key, table) candidates (or a key and a table), the first found gives the line."""
        if len(where) == 2 and not isinstance(where[0], tuple):
            where = (where,)
        elif len(where) == 1 and not isinstance(where[0], tuple):
            where = ((where[0], None),)
        ln = next((n for k, t in where if k and (n := self.line(k, t))), None)
        loc = f"{self.path}:{ln}" if ln else self.path
        return CampaignError(f"{loc}: {keypath}: {msg}")


def _path(d: dict) -> tuple:
    """The key path of a one-key (nested) table such as {"a": {"b": 0}} -> ("a", "b")."""
    out = []
    while isinstance(d, dict):
        if len(d) != 1:
            raise ValueError(d)
        k, d = next(iter(d.items()))
        out.append(k)
    return tuple(out)


def _number(w: _Where, keypath, where, x) -> float:
    if isinstance(x, bool) or not isinstance(x, int | float):
        raise w.error(keypath, f"expected a number, got {x!r}", *where)
    x = float(x)
    if not math.isfinite(x):
        raise w.error(keypath, f"must be finite, got {x!r}", *where)
    return x


def parameter_table(vehicle: str) -> dict[str, dict]:
    """Every parameter ``params`` lists for the preset, as {name: {value, units, min, max, source}}."""
    from .. import params as P

    return P.describe(*P.preset(vehicle), preset_name=vehicle)


def _check_choice(w, where_key, where_table, raw, keypath, allowed) -> str:
    if not isinstance(raw, str) or raw not in allowed:
        raise w.error(keypath, f"{raw!r} is not one of {', '.join(allowed)}", where_key, where_table)
    return raw


def load_campaign(path: str | Path) -> Campaign:
    """Read and check a campaign file; :class:`CampaignError` (one line) on any problem."""
    path = str(path)
    try:
        text = Path(path).read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise CampaignError(f"{path}: cannot read the campaign file: {exc}") from None
    return parse_campaign(text, path)


def parse_campaign(text: str, path: str = "<campaign>") -> Campaign:
    if tomllib is None:  # pragma: no cover
        raise CampaignError("reading campaign files needs Python >= 3.11 (tomllib) or the tomli package")
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        msg = str(exc)
        m = re.search(r"\(at line (\d+), column (\d+)\)", msg)
        if m:
            msg = msg[: m.start()].strip()
            raise CampaignError(f"{path}:{m.group(1)}: malformed TOML: {msg} (column {m.group(2)})") from None
        raise CampaignError(f"{path}: malformed TOML: {msg}") from None
    w = _Where(path, text)
    for k in data:
        if k not in TOP_KEYS:
            raise w.error(k, f"unknown key (known: {', '.join(TOP_KEYS)})", k)

    from autopilot.control.registry import controller_names

    from .. import params as P
    from ..scenarios import NAMES, build

    if "scenario" not in data:
        raise CampaignError(f"{path}: scenario: missing (one of {', '.join(NAMES)})")
    scenario = _check_choice(w, "scenario", None, data["scenario"], "scenario", NAMES)
    controller = _check_choice(w, "controller", None, data.get("controller", "nonlinear"), "controller",
                               tuple(controller_names()))
    feedback = _check_choice(w, "feedback", None, data.get("feedback", "truth"), "feedback", FEEDBACKS)
    vehicle = _check_choice(w, "vehicle", None, data.get("vehicle", "ingenuity"), "vehicle",
                            tuple(P.PRESET_SOURCES))
    sampling = _check_choice(w, "sampling", None, data.get("sampling", "random"), "sampling", SAMPLINGS)
    description = data.get("description", "")
    if not isinstance(description, str):
        raise w.error("description", "expected a string", "description")
    seed = data.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed <= SEED_MAX:
        raise w.error("seed", f"expected an integer in [0, 2^63-1], got {seed!r}", "seed")
    if feedback == "ekf":
        import inspect

        from ..scenarios.run import run_scenario

        if "feedback" not in inspect.signature(run_scenario).parameters:
            raise w.error("feedback", '"ekf" needs run_scenario(feedback=...), which this build does not have '
                          'yet (use "truth")', "feedback")

    table = parameter_table(vehicle)

    def unknown(name):
        near = difflib.get_close_matches(name, table, n=1)
        hint = f"did you mean {near[0]}?" if near else f"known: {', '.join(sorted(table))}"
        return f"unknown parameter ({hint}; `python -m sitl.analysis params` lists them)"
    nominal = {k: spec["value"] for k, spec in table.items()}
    nominal.update(build(scenario, 0.0).env_defaults)

    fixed_raw = data.get("set", {})
    if not isinstance(fixed_raw, dict):
        raise w.error("set", "expected a table of NAME = VALUE", "set")
    fixed = []
    for name, x in fixed_raw.items():
        kp = f"set.{name}"
        if name not in table:
            raise w.error(kp, unknown(name), name, "set")
        x = _number(w, kp, ((name, "set"),), x)
        spec = table[name]
        if not spec["min"] <= x <= spec["max"]:
            raise w.error(kp, f"value {x:g} {spec['units']} is outside the range of {name} "
                          f"[{spec['min']:g}, {spec['max']:g}]", (name, "set"))
        fixed.append((name, x))
        nominal[name] = x

    disp_raw = data.get("dispersions", {})
    if not isinstance(disp_raw, dict):
        raise w.error("dispersions", "expected a table of NAME = { dist = ... }", "dispersions")
    disps: list[Dispersion] = []

    def at(name, k=None):  # where to look for the line: the key in a [dispersions.NAME] table, or NAME
        return ((k, f"dispersions.{name}"), (name, "dispersions")) if k else ((name, "dispersions"),)

    for name, spec in disp_raw.items():
        kp = f"dispersions.{name}"
        if name not in table:
            raise w.error(kp, unknown(name), *at(name))
        if name in fixed_raw:
            raise w.error(kp, "is both fixed in [set] and dispersed", *at(name))
        if not isinstance(spec, dict):
            raise w.error(kp, 'expected an inline table such as { dist = "uniform", low = ..., high = ... }',
                          *at(name))
        if "same_as" in spec:
            extra = sorted(set(spec) - {"same_as"})
            if extra:
                raise w.error(f"{kp}.{extra[0]}", "a same_as dispersion takes no other key", *at(name, extra[0]))
            disps.append(Dispersion(name, "same", same_as=spec["same_as"]))
            continue
        dist = spec.get("dist")
        if dist is None:
            raise w.error(f"{kp}.dist", f"missing (one of {', '.join(DISTRIBUTIONS)}, or same_as = NAME)",
                          *at(name))
        if not isinstance(dist, str) or dist not in DISTRIBUTIONS:
            raise w.error(f"{kp}.dist", f"unknown distribution {dist!r} (known: {', '.join(DISTRIBUTIONS)})",
                          *at(name, "dist"))
        req, opt = DISTRIBUTIONS[dist]
        for k in spec:
            if k not in (*COMMON_KEYS, *req, *opt):
                raise w.error(f"{kp}.{k}", f"unknown key for {dist} (known: {', '.join((*COMMON_KEYS, *req))})",
                              *at(name, k))
        for k in req:
            if k not in spec:
                raise w.error(f"{kp}.{k}", f"missing for {dist}", *at(name))
        relative = spec.get("relative", False)
        if not isinstance(relative, bool):
            raise w.error(f"{kp}.relative", f"expected true or false, got {relative!r}", *at(name, "relative"))
        args = []
        for k in req:
            if k == "values":
                vals = spec[k]
                if not isinstance(vals, list) or not vals:
                    raise w.error(f"{kp}.values", "expected a non-empty list of numbers", *at(name, k))
                args.append((k, tuple(_number(w, f"{kp}.values", at(name, k), v) for v in vals)))
            else:
                args.append((k, _number(w, f"{kp}.{k}", at(name, k), spec[k])))
        a = dict(args)
        if "low" in a and not a["low"] < a["high"]:
            raise w.error(kp, f"low ({a['low']:g}) must be below high ({a['high']:g})", *at(name, "low"))
        if "std" in a and not a["std"] > 0:
            raise w.error(f"{kp}.std", f"must be > 0, got {a['std']:g}", *at(name, "std"))
        if dist == "truncnormal":
            lo_s, hi_s = (a["low"] - a["mean"]) / a["std"], (a["high"] - a["mean"]) / a["std"]
            if not (math.isfinite(lo_s) and math.isfinite(hi_s) and lo_s < hi_s and lo_s <= TRUNC_SIGMAS
                    and hi_s >= -TRUNC_SIGMAS):
                raise w.error(kp, f"[low, high] must lie within {TRUNC_SIGMAS:g} std of the mean (and be wider than "
                              f"rounding): it is [{lo_s:.3g}, {hi_s:.3g}] std", *at(name, "mean"))
        if relative and nominal[name] == 0.0:
            raise w.error(f"{kp}.relative", f"the nominal {name} is 0, so a relative dispersion is always 0",
                          *at(name, "relative"))
        disps.append(Dispersion(name, dist, tuple(args), relative))

    by_name = {d.name: d for d in disps}
    for d in disps:
        kp = f"dispersions.{d.name}"
        src = d
        if d.dist == "same":
            if not isinstance(d.same_as, str) or d.same_as not in by_name:
                raise w.error(f"{kp}.same_as", f"{d.same_as!r} is not a dispersed parameter of this file",
                              *at(d.name, "same_as"))
            src = by_name[d.same_as]
            if src.dist == "same":
                raise w.error(f"{kp}.same_as", f"{d.same_as} is itself a same_as dispersion; name the source",
                              *at(d.name, "same_as"))
        spec = table[d.name]
        lo, hi = spec["min"], spec["max"]
        for x in (src.span() if src.dist != "choice" else src.arg("values")):
            value = nominal[d.name] * (1.0 + x) if src.relative else x
            if lo <= value <= hi:
                continue
            what = (f"mean +- {NORMAL_SIGMAS:g} std reaches {value:g} {spec['units']}, outside" if src.dist == "normal"
                    else f"value {value:g} {spec['units']} is outside")
            hint = " (use truncnormal)" if src.dist == "normal" else ""
            raise w.error(kp, f"{what} the range of {d.name} [{lo:g}, {hi:g}]{hint}", *at(d.name))

    runs = data.get("runs")
    if sampling == "grid":
        free = [d for d in disps if d.dist != "same"]
        bad = [d.name for d in free if d.dist != "choice"]
        if bad:
            raise w.error(f"dispersions.{bad[0]}", 'sampling = "grid" needs choice dispersions', bad[0],
                          "dispersions")
        size = math.prod(len(d.arg("values")) for d in free)
        if runs is None:
            runs = size
        elif runs != size:
            raise w.error("runs", f"the grid has {size} combinations; omit runs or set runs = {size}", "runs")
    if runs is None:
        raise CampaignError(f"{path}: runs: missing (the number of runs, an integer >= 1)")
    if isinstance(runs, bool) or not isinstance(runs, int) or not 1 <= runs <= RUNS_MAX:
        raise w.error("runs", f"expected an integer in [1, {RUNS_MAX}], got {runs!r}", "runs")

    camp = Campaign(scenario, controller, feedback, vehicle, runs, seed, sampling, description, tuple(fixed),
                    tuple(disps), tuple((d.name, float(nominal[d.name])) for d in disps), path)
    try:  # the nominal flight's overrides must be consistent as a whole (e.g. collective_min < max)
        v0, e0 = P.preset(vehicle)
        P.with_overrides(v0, e0, dict(fixed))
    except P.ParamError as exc:
        raise w.error("set", str(exc).replace("\n", " "), "set") from None
    return camp
