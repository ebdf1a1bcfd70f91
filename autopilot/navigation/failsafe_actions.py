"""Failsafe dispatch: what the navigator does when the monitor (``failsafe.FailsafeMonitor``) fires.

Announce with a STATUSTEXT naming the cause, then act on the parameter's ``FsAction``: on the ground an
armed vehicle disarms (any action but NONE); in flight NONE announces only, CONTINUE carries on in AUTO,
LAND lands, RTL (or CONTINUE outside AUTO) returns.  An estimator failsafe whose action is RTL lands instead
(returning needs a good position estimate)."""

from __future__ import annotations

from ..vehicle_api import Mode
from .failsafe import Trigger
from .params import FsAction

SEV_CRITICAL, SEV_WARNING, SEV_NOTICE = 2, 4, 5


def check_failsafes(nav) -> None:
    for ev in nav.fs.check(nav.t, nav.params, nav.battery.remaining_pct(), nav._ekf_healthy,
                           nav._ekf_reasons, nav.flying, nav._est_p, nav.ex.fence):
        if isinstance(ev, Trigger):
            act(nav, ev.key, ev.cause, ev.action)
        elif ev.text:
            nav._say(ev.text, SEV_NOTICE)


def act(nav, key: str, cause: str, action: FsAction) -> None:
    if not nav.flying:
        if nav.armed and action != FsAction.NONE:
            nav._say(f"Failsafe: {cause}: disarming on the ground", SEV_CRITICAL)
            nav._do_disarm(None)
        else:
            nav._say(f"Failsafe: {cause}", SEV_WARNING)
        return
    if action == FsAction.NONE:
        nav._say(f"Failsafe: {cause}: no action (disabled)", SEV_WARNING)
    elif action == FsAction.CONTINUE and nav.mode == Mode.AUTO:
        nav._say(f"Failsafe: {cause}: continuing mission", SEV_WARNING)
    elif action == FsAction.LAND or (key == "ekf" and action != FsAction.CONTINUE):
        if nav.mode != Mode.LAND:
            nav._enter(Mode.LAND)
        nav._say(f"Failsafe: {cause}: landing", SEV_CRITICAL)
    else:     # RTL, or CONTINUE outside AUTO
        if nav.mode not in (Mode.RTL, Mode.LAND):
            nav._enter(Mode.RTL)
        nav._say(f"Failsafe: {cause}: returning to launch", SEV_CRITICAL)
