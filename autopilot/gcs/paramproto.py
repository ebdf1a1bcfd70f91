"""The parameter protocol over a :class:`autopilot.params.ParamStore` (all values MAV_PARAM_TYPE_REAL32).

* PARAM_REQUEST_LIST: every PARAM_VALUE (index, count), paced ``pace`` per ``service`` call (a control step),
  never all in one step; a new list request restarts the stream.
* PARAM_REQUEST_READ: by name, or by index when ``param_index`` >= 0.  An unknown name/index gets a
  STATUSTEXT (there is no PARAM_VALUE to send for it).
* PARAM_SET: always answered with PARAM_VALUE -- the new value when accepted (applied to the component
  through the store's ``on_change`` listeners and saved to the store's file), the value still in force when
  refused (out of range, not finite, not an integer, vetoed by the component), plus a STATUSTEXT saying why.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from ..params import ParamStore
from .mavio import mavlink

REAL32 = mavlink.MAV_PARAM_TYPE_REAL32


def _name(raw: Any) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", "replace")
    return str(raw).split("\x00", 1)[0].strip()


class ParamProtocol:
    def __init__(self, store: ParamStore, mav: Any, send: Callable[[Any], None],
                 announce: Callable[[int, str], None], pace: Callable[[], int] = lambda: 4):
        self.store = store
        self.mav = mav
        self.send = send
        self.announce = announce
        self.pace = pace
        self._next: int | None = None        # next index of a list being streamed

    @property
    def streaming(self) -> bool:
        return self._next is not None

    def value_msg(self, i: int) -> Any:
        s = self.store.spec(i)
        return self.mav.param_value_encode(s.name.encode("ascii"), self.store.get(i), REAL32, len(self.store), i)

    def handle(self, name: str, m: Any) -> None:
        if name == "PARAM_REQUEST_LIST":
            self._next = 0
        elif name == "PARAM_REQUEST_READ":
            self._read(m)
        elif name == "PARAM_SET":
            self._set(m)

    def service(self) -> None:
        if self._next is None:
            return
        n = len(self.store)
        end = min(n, self._next + max(1, int(self.pace())))
        for i in range(self._next, end):
            self.send(self.value_msg(i))
        self._next = None if end >= n else end

    def _read(self, m: Any) -> None:
        if m.param_index >= 0:
            if m.param_index >= len(self.store):
                self.announce(mavlink.MAV_SEVERITY_WARNING,
                              f"parameter index {m.param_index} out of range (0..{len(self.store) - 1})")
                return
            self.send(self.value_msg(m.param_index))
            return
        name = _name(m.param_id)
        if name not in self.store:
            self.announce(mavlink.MAV_SEVERITY_WARNING, f"unknown parameter {name!r}")
            return
        self.send(self.value_msg(self.store.index(name)))

    def _set(self, m: Any) -> None:
        name = _name(m.param_id)
        if name not in self.store:
            self.announce(mavlink.MAV_SEVERITY_WARNING, f"PARAM_SET: unknown parameter {name!r}")
            return
        try:
            change = self.store.set(name, float(m.param_value))
        except OSError as exc:          # the value is applied but the file could not be written
            self.announce(mavlink.MAV_SEVERITY_ERROR, f"{name} set but not saved: {exc.strerror or exc}")
            change = None
        if change is not None and not change.ok:
            self.announce(mavlink.MAV_SEVERITY_WARNING, change.reason)
        self.send(self.value_msg(self.store.index(name)))
