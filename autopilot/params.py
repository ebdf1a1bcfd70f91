"""The vehicle's MAVLink parameter table, assembled from the frozen parameter dataclasses of its components.

Every component keeps its parameters as a frozen dataclass (``sitl/params.py`` pattern: field metadata with
``units``, ``min``, ``max``, ``source``/``description`` and, for the MAVLink name, ``mav_name``).  This
module walks such a dataclass generically (nested dataclasses, e.g. a ``PIDGains`` block inside the
controller gains, become one parameter per numeric field) and builds a :class:`ParamStore`:

* names are at most 16 characters (MAVLink ``param_id``): ``mav_name`` when the field carries one, otherwise
  derived as ``PREFIX_FIELD_SUBFIELD`` with a few word abbreviations (``NL_RATE_RP_KP``, ``BL_HOR_KD``);
  a name over 16 characters or a duplicate is a :class:`ParamError` at assembly time;
* values are floats (sent as MAV_PARAM_TYPE_REAL32; integer fields are kept integral and refused
  otherwise), in the field's own units (SI, radians);
* fields without range metadata (the controller gains) get the range of a ``fallback`` rule, which for gains
  is 0 .. 10x the tuned value (a sanity bound against typos, not a stability bound);
* booleans, infinite values (unlimited PID outputs), strings, dicts are not parameters.

:class:`ParamStore` holds the current values, range-checks every change (and lets the dataclass's own
``__post_init__`` validation veto it), tells listeners (:meth:`ParamStore.on_change`), rebuilds the
component's dataclass with the current values (:meth:`ParamStore.instance`), and saves/loads the MAVProxy /
ArduPilot ``NAME,VALUE`` file format.  :func:`vehicle_param_store` is the vehicle's table: navigator
(``autopilot.navigation.params.NavParams``), estimator (``EkfParams``), controller gains and the GCS
endpoint's own settings; components whose modules do not exist yet are skipped with a logged note.
"""

from __future__ import annotations

import dataclasses
import importlib
import logging
import math
import os
import struct
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

log = logging.getLogger(__name__)

NAME_MAX = 16
FILE_HEADER = "# mars vehicle parameters, format 2: NAME,VALUE (units and ranges: mars-gcs params list)"
FILE_END = "# end: "              # "# end: N parameters" (ParamStore.save)

# word abbreviations for derived names (keep them readable and <= 16 characters)
_ABBREV = {
    "horizontal": "HOR", "vertical": "VER", "speed": "SPD", "tau_d": "TD", "out_min": "OMIN",
    "out_max": "OMAX", "i_min": "IMIN", "i_max": "IMAX", "heave": "HEAVE", "maximum": "MAX",
    "minimum": "MIN", "acceleration": "ACC", "velocity": "VEL", "position": "POS", "altitude": "ALT",
}

# units of a PIDGains block's fields, relative to the loop's own input/output units
_PID_UNITS = {"kp": "out/in", "ki": "out/(in s)", "kd": "out s/in", "tau_d": "s", "kaw": "1/s",
              "out_min": "out", "out_max": "out", "i_min": "out", "i_max": "out"}


class ParamError(ValueError):
    """A bad parameter table (name too long, duplicate, no range) or a refused value."""


class ParamFileError(ParamError):
    """A parameter file that cannot be used (unparsable line, unknown name, value out of range)."""


@dataclass(frozen=True)
class ParamSpec:
    """One parameter: MAVLink ``name``; ``default``, ``lo``, ``hi`` in ``units``; where it lives
    (``component`` key and the field ``path`` inside that component's dataclass)."""

    name: str
    default: float
    lo: float
    hi: float
    units: str
    description: str
    component: str
    path: tuple[str, ...]
    integer: bool = False


@dataclass(frozen=True)
class Change:
    """Outcome of :meth:`ParamStore.set`: ``ok``, the value now in force, and why when refused."""

    ok: bool
    value: float
    reason: str = ""


def gain_range(value: float) -> tuple[float, float]:
    """Fallback range for an unannotated gain: 0 .. 10x the value (at least 1), mirrored for negatives."""
    if value >= 0.0:
        return 0.0, max(10.0 * value, 1.0)
    return min(10.0 * value, -1.0), 0.0


def _f32(x: float) -> float:
    """``x`` rounded to float32 (what goes over the wire), saturating at the float32 range."""
    if math.isinf(x) or abs(x) > 3.4e38:
        return math.copysign(3.4028234663852886e38, x)
    return struct.unpack("<f", struct.pack("<f", x))[0]


def _derive(prefix: str, path: tuple[str, ...]) -> str:
    parts = [prefix] if prefix else []
    for p in path:
        if p in _ABBREV:
            parts.append(_ABBREV[p])
        else:
            parts.append("_".join(_ABBREV.get(w, w.upper()) for w in p.split("_")))
    return "_".join(parts)


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def specs_of(obj: Any, component: str, prefix: str = "",
             fallback: Callable[[float], tuple[float, float]] | None = None,
             _path: tuple[str, ...] = (), _owner: str = "", prefix_mav_names: bool = False) -> list[ParamSpec]:
    """The parameters of a frozen dataclass instance ``obj`` (recursing into nested dataclasses).
    ``prefix_mav_names``: a field's ``mav_name`` is served as ``PREFIX_`` + mav_name (the estimator's short
    names), otherwise as it is (the navigator's ArduPilot names)."""
    if not dataclasses.is_dataclass(obj):
        raise ParamError(f"component {component!r}: {type(obj).__name__} is not a dataclass")
    out: list[ParamSpec] = []
    owner = _owner or type(obj).__name__
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        path = _path + (f.name,)
        md = f.metadata
        if dataclasses.is_dataclass(value):
            out.extend(specs_of(value, component, prefix, fallback, path, owner, prefix_mav_names))
            continue
        if not _is_number(value) or not math.isfinite(value):
            continue
        mav_name = md.get("mav_name")
        if mav_name and prefix_mav_names and prefix:
            mav_name = f"{prefix}_{mav_name}"
        name = mav_name or (_derive(prefix, path) if prefix else "")
        if not name:
            log.info("parameter %s.%s has no mav_name and its component no prefix: not on MAVLink",
                     owner, ".".join(path))
            continue
        if "min" in md and "max" in md:
            lo, hi = float(md["min"]), float(md["max"])
        elif fallback is not None:
            lo, hi = fallback(float(value))
        else:
            raise ParamError(f"parameter {name} ({owner}.{'.'.join(path)}) has no min/max metadata")
        units = md.get("units") or (_PID_UNITS.get(f.name, "") if _path else "")
        desc = md.get("description") or md.get("source") or f"{owner}.{'.'.join(path)}"
        out.append(ParamSpec(name, float(value), lo, hi, units, desc, component, path,
                             integer=isinstance(value, int)))
    return out


class ParamStore:
    """Current values of the vehicle's parameters, by name and by index (MAVLink order = insertion order)."""

    def __init__(self) -> None:
        self._specs: list[ParamSpec] = []
        self._index: dict[str, int] = {}
        self._values: list[float] = []
        self._components: dict[str, Any] = {}
        self._listeners: list[Callable[[ParamSpec, float], None]] = []
        self.path: Path | None = None     # where changes are saved (set by load)
        self.disk_good = False            # the file at ``path`` is known good: a save may keep it as .bak

    # ---- assembly ------------------------------------------------------------------------------------
    def add_component(self, key: str, obj: Any, prefix: str = "",
                      fallback: Callable[[float], tuple[float, float]] | None = None,
                      prefix_mav_names: bool = False) -> list[ParamSpec]:
        """Add every parameter of the frozen dataclass ``obj`` under the component ``key``."""
        if key in self._components:
            raise ParamError(f"component {key!r} added twice")
        specs = specs_of(obj, key, prefix, fallback, prefix_mav_names=prefix_mav_names)
        seen: set[str] = set()
        for s in specs:
            if len(s.name) > NAME_MAX:
                raise ParamError(f"parameter name {s.name!r} is longer than {NAME_MAX} characters")
            if s.name in self._index or s.name in seen:
                raise ParamError(f"duplicate parameter name {s.name!r} ({key}.{'.'.join(s.path)})")
            seen.add(s.name)
            if not s.lo <= s.default <= s.hi:
                raise ParamError(f"parameter {s.name}: default {s.default:g} outside [{s.lo:g}, {s.hi:g}]")
        self._components[key] = obj
        for s in specs:
            self._index[s.name] = len(self._specs)
            self._specs.append(s)
            self._values.append(s.default)
        return specs

    # ---- lookup --------------------------------------------------------------------------------------
    def __len__(self) -> int:
        return len(self._specs)

    def __contains__(self, name: str) -> bool:
        return name in self._index

    def names(self) -> list[str]:
        return [s.name for s in self._specs]

    def index(self, name: str) -> int:
        try:
            return self._index[name]
        except KeyError:
            raise ParamError(f"unknown parameter {name!r}") from None

    def spec(self, key: str | int) -> ParamSpec:
        return self._specs[key if isinstance(key, int) else self.index(key)]

    def get(self, key: str | int) -> float:
        return self._values[key if isinstance(key, int) else self.index(key)]

    def components(self) -> list[str]:
        return list(self._components)

    def instance(self, key: str) -> Any:
        """The component's dataclass with the current values (validated by its own ``__post_init__``)."""
        return self._build(key, {})

    def _build(self, key: str, override: dict[int, float]) -> Any:
        obj = self._components[key]
        changes: dict[tuple[str, ...], float] = {}
        for i, s in enumerate(self._specs):
            if s.component == key:
                v = override.get(i, self._values[i])
                changes[s.path] = int(round(v)) if s.integer else v
        return _replace_paths(obj, changes)

    # ---- changes -------------------------------------------------------------------------------------
    def on_change(self, callback: Callable[[ParamSpec, float], None]) -> None:
        """Call ``callback(spec, new_value)`` after every accepted change.  A callback may veto a change by
        raising ``ValueError`` (the value is then restored and the earlier callbacks told so)."""
        self._listeners.append(callback)

    def bind(self, key: str, apply: Callable[[Any], None]) -> None:
        """Call ``apply(instance)`` with the component's rebuilt dataclass whenever one of its parameters
        changes (e.g. ``store.bind("nav", navigator.set_params)``); ``apply`` raising ``ValueError`` or
        ``TypeError`` refuses the change."""
        if key not in self._components:
            raise ParamError(f"unknown component {key!r} (known: {', '.join(self._components)})")

        def listener(spec: ParamSpec, value: float) -> None:
            if spec.component == key:
                try:
                    apply(self.instance(key))
                except TypeError as exc:
                    raise ValueError(str(exc)) from None
        self.on_change(listener)

    def _snap(self, name: str, value: float) -> float:
        """A value that is a range bound as float32 (what a PARAM_SET or a MAVProxy file carries: the wire
        has no other way to say "the bound") is the bound itself, so the component's exact check accepts it."""
        i = self._index.get(name)
        if i is None or not isinstance(value, (int, float)) or not math.isfinite(value):
            return value
        s = self._specs[i]
        for b in (s.lo, s.hi):
            if value != b and _f32(value) == _f32(b):
                return float(b)
        return value

    def check(self, name: str, value: float) -> str:
        """Why ``value`` is refused for ``name`` ("" when acceptable), the component's own validation of the
        value with the other current values included."""
        reason = self._check_range(name, value)
        if reason:
            return reason
        value = self._snap(name, value)
        i = self._index[name]
        try:
            self._build(self._specs[i].component, {i: float(value)})
        except (ValueError, TypeError) as exc:
            return f"{name}={value:g} refused: {exc}"
        return ""

    def _check_range(self, name: str, value: float) -> str:
        try:
            i = self.index(name)
        except ParamError as exc:
            return str(exc)
        s = self._specs[i]
        if not isinstance(value, (int, float)) or not math.isfinite(value):
            return f"{name}: value must be a finite number"
        in_range = (value >= s.lo or _f32(value) == _f32(s.lo)) and (value <= s.hi or _f32(value) == _f32(s.hi))
        if not in_range:
            return f"{name}={value:g} outside [{s.lo:g}, {s.hi:g}] {s.units}".rstrip()
        if s.integer and value != round(value):
            return f"{name}={value:g}: must be an integer"
        return ""

    def set(self, name: str, value: float, save: bool = True) -> Change:
        """Range-check and apply one value; saved to :attr:`path` when set.  Never raises for a bad value."""
        value = self._snap(name, value)
        reason = self.check(name, value)
        if reason:
            return Change(False, self._values[self._index[name]] if name in self._index else math.nan, reason)
        i = self._index[name]
        old = self._values[i]
        value = float(round(value)) if self._specs[i].integer else float(value)
        if value == old:
            return Change(True, old)
        self._values[i] = value
        told = []
        try:
            for cb in self._listeners:
                cb(self._specs[i], value)
                told.append(cb)
        except ValueError as exc:
            self._values[i] = old
            for cb in told:
                cb(self._specs[i], old)
            return Change(False, old, f"{name}={value:g} refused: {exc}")
        if save and self.path is not None:
            self.save(self.path)
        return Change(True, value)

    # ---- files ---------------------------------------------------------------------------------------
    def save(self, path: str | os.PathLike) -> None:
        """Write every parameter as ``NAME,VALUE`` (MAVProxy/ArduPilot .parm) between a header line and an end
        line ``# end: N parameters`` (MAVProxy reads both as comments; a file that starts with the header and
        lacks the end line is truncated and refused by :meth:`load`), atomically and durably, the previous
        good file kept as ``FILE.bak`` (``autopilot.persist.write_atomic``)."""
        from .persist import write_atomic

        path = Path(path)
        lines = [FILE_HEADER]
        lines += [f"{s.name},{self._values[i]:.9g}" for i, s in enumerate(self._specs)]
        lines.append(f"{FILE_END}{len(self._specs)} parameters")
        data = ("\n".join(lines) + "\n").encode()
        same = self.path is not None and Path(path) == Path(self.path)
        write_atomic(path, data, backup=same and self.disk_good)
        if same:
            self.disk_good = True

    def load(self, path: str | os.PathLike, missing_ok: bool = True) -> int:
        """Load ``NAME,VALUE`` (or ``NAME VALUE``) lines; ``#`` starts a comment.  All or nothing: on any bad
        line a :class:`ParamFileError` naming the file and line is raised and no value is changed; so it is for
        an empty file and for a file :meth:`save` wrote (its header line) without its end line (truncated).
        (``autopilot.persist.load_params`` falls back to ``FILE.bak``.)  Remembers
        ``path`` so later changes are saved there.  Returns how many values were applied."""
        path = Path(path)
        if not path.exists():
            if not missing_ok:
                raise ParamFileError(f"{path}: no such parameter file")
            self.path = path
            return 0
        try:
            text = path.read_text()
        except (OSError, UnicodeDecodeError) as exc:
            raise ParamFileError(f"{path}: cannot read parameter file ({exc})") from None
        _check_end_line(path, text)
        pending: dict[str, float] = {}
        for lineno, raw in enumerate(text.splitlines(), 1):
            line = raw.split("#", 1)[0].strip()
            if not line:
                continue
            parts = [p for p in line.replace(",", " ").split() if p]
            if len(parts) != 2:
                raise ParamFileError(f"{path}:{lineno}: expected NAME,VALUE, got {raw.strip()!r}")
            name, text_value = parts
            try:
                value = float(text_value)
            except ValueError:
                raise ParamFileError(f"{path}:{lineno}: {name}: {text_value!r} is not a number") from None
            if name not in self._index:
                raise ParamFileError(f"{path}:{lineno}: unknown parameter {name!r}")
            reason = self._check_range(name, value)
            if reason:
                raise ParamFileError(f"{path}:{lineno}: {reason}")
            pending[name] = self._snap(name, value)
        # component-level validation of the combined values before anything is applied
        by_component: dict[str, dict[int, float]] = {}
        for name, value in pending.items():
            i = self._index[name]
            by_component.setdefault(self._specs[i].component, {})[i] = value
        for key, override in by_component.items():
            try:
                self._build(key, override)
            except (ValueError, TypeError) as exc:
                raise ParamFileError(f"{path}: values refused by {key}: {exc}") from None
        # apply together (one at a time could pass through a combination a component refuses), then tell
        old = list(self._values)
        changed = []
        for name, value in pending.items():
            i = self._index[name]
            v = float(round(value)) if self._specs[i].integer else float(value)
            if v != self._values[i]:
                self._values[i] = v
                changed.append(i)
        try:
            for i in changed:
                for cb in self._listeners:
                    cb(self._specs[i], self._values[i])
        except ValueError as exc:
            self._values = old
            for i in changed:
                for cb in self._listeners:
                    cb(self._specs[i], old[i])
            raise ParamFileError(f"{path}: {self._specs[i].name} refused: {exc}") from None
        self.path = path
        self.disk_good = True
        return len(pending)


def _check_end_line(path: Path, text: str) -> None:
    """A file this store wrote (it starts with the header line) must end with the end line counting its
    ``NAME,VALUE`` lines: else it is truncated.  Values edited by hand keep it valid; files written by others
    (MAVProxy, by hand: no header line) are taken as they are.  An empty file is refused."""
    if not text.strip() or (FILE_HEADER.startswith(text.strip()) and len(text) <= len(FILE_HEADER)):
        raise ParamFileError(f"{path}: empty or truncated parameter file")
    if not text.startswith(FILE_HEADER):
        return
    lines = [ln.strip() for ln in text.splitlines()]
    last = next((ln for ln in reversed(lines) if ln), "")
    if not text.endswith("\n") or not last.startswith(FILE_END):
        raise ParamFileError(f"{path}: truncated parameter file (no '{FILE_END.strip()}' line)")
    n = sum(1 for ln in lines if ln.split("#", 1)[0].strip())
    if last != f"{FILE_END}{n} parameters":
        raise ParamFileError(f"{path}: truncated or corrupt parameter file ({n} values, the end line says "
                             f"{last[len(FILE_END):]!r}; a file edited by hand loads once its first line is removed)")


def _replace_paths(obj: Any, changes: dict[tuple[str, ...], float]) -> Any:
    direct: dict[str, Any] = {}
    nested: dict[str, dict[tuple[str, ...], float]] = {}
    for path, v in changes.items():
        if len(path) == 1:
            direct[path[0]] = v
        else:
            nested.setdefault(path[0], {})[path[1:]] = v
    for head, sub in nested.items():
        direct[head] = _replace_paths(getattr(obj, head), sub)
    return dataclasses.replace(obj, **direct) if direct else obj


# ---- the vehicle's table --------------------------------------------------------------------------------

def _optional(module: str, attr: str) -> Any:
    """``module.attr`` if that module exists yet, else None (logged)."""
    try:
        mod = importlib.import_module(module)
    except ImportError as exc:
        log.info("parameter table: %s not available (%s); its parameters are not listed", module, exc)
        return None
    cls = getattr(mod, attr, None)
    if cls is None:
        log.info("parameter table: %s has no %s; its parameters are not listed", module, attr)
    return cls


def vehicle_param_store(gains: Any = None, controller: str = "nonlinear", vehicle: str = "ingenuity",
                        nav: Any = None, ekf: Any = None, gcs: Any = None,
                        extra: Iterable[tuple[str, Any, str]] = ()) -> ParamStore:
    """The vehicle's parameter table.  Components (key, dataclass, name prefix):

    * ``"gcs"``: :class:`autopilot.gcs.settings.GcsParams` (SYSID_THISMAV, GCS_TIMEOUT, SR_*_HZ ...);
    * ``"nav"``: ``autopilot.navigation.params.NavParams`` (fields carry ``mav_name``);
    * ``"ekf"``: ``autopilot.estimation`` ``EkfParams`` (served as ``EKF_`` + its short ``mav_name``);
    * ``"gains"``: the controller's gains (``gains``, or the tuned defaults of ``controller``), prefixed
      ``NL`` (nonlinear) or ``BL`` (baseline), ranges from :func:`gain_range`;
    * ``extra``: more (key, dataclass instance, prefix) triples.

    Missing modules (being written) are skipped with a logged note; pass instances to use other values.
    """
    store = ParamStore()
    if gcs is None:
        from .gcs.settings import GcsParams
        gcs = GcsParams()
    store.add_component("gcs", gcs)
    if nav is None:
        cls = _optional("autopilot.navigation.params", "NavParams")
        nav = cls() if cls is not None else None
    if nav is not None:
        store.add_component("nav", nav, prefix="NAV")
    if ekf is None:
        cls = _optional("autopilot.estimation.params", "EkfParams") or _optional("autopilot.estimation",
                                                                                  "EkfParams")
        ekf = cls() if cls is not None else None
    if ekf is not None:
        store.add_component("ekf", ekf, prefix="EKF", prefix_mav_names=True)     # EKF_GYR_NOISE ...
    if gains is None:
        from .control.tuning_defaults import default_gains
        gains = default_gains(controller, vehicle)
    from .control.gains import BaselineGains
    store.add_component("gains", gains, prefix="BL" if isinstance(gains, BaselineGains) else "NL",
                        fallback=gain_range)
    for key, obj, prefix in extra:
        store.add_component(key, obj, prefix=prefix)
    return store
