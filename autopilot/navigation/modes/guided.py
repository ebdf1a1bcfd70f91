"""GUIDED: fly what the ground station commands: takeoff, reposition (DO_REPOSITION / goto), streamed
position targets (seek), velocity targets, position + velocity targets (track).  Entered in flight it stops
and holds; a reposition or a target from another mode switches to GUIDED (reposition) or is refused."""

from __future__ import annotations

import math

from ...vehicle_api import Mode, Result
from ..profile import YawMove
from ..tasks import Task
from .base import ModeRules

ACCEPTED, TEMP_REJECTED, DENIED = 0, 1, 2


class GuidedMode(ModeRules):
    mode = Mode.GUIDED


def fence_check_target(nav, ned) -> str:
    P = nav.params
    if not P.fence_enable:
        return ""
    if -ned[2] > P.fence_alt_max:
        return f"{-ned[2]:.1f} m above FENCE_ALT_MAX {P.fence_alt_max:g} m"
    r = math.hypot(ned[0], ned[1])
    if r > P.fence_radius:
        return f"{r:.0f} m from home, beyond FENCE_RADIUS {P.fence_radius:g} m"
    return nav.ex.fence.breach(ned[0], ned[1])


def target_from(nav, ned) -> tuple:
    """A full NED target from a partial one: NaN / None components from the goto being flown, else the
    reference."""
    base = nav.tasks[0].target if nav.tasks and nav.tasks[0].kind == "goto" else nav.ref_p
    return tuple(float(ned[i]) if ned[i] is not None and math.isfinite(ned[i]) else float(base[i])
                 for i in range(3))


def enter_guided_task(nav, task: Task) -> None:
    if nav.mode != Mode.GUIDED:
        nav._enter(Mode.GUIDED)
    nav.tasks.clear()
    nav.tasks.append(task)


def takeoff(nav, altitude_m: float) -> Result:
    P = nav.params
    h = altitude_m if (altitude_m is not None and math.isfinite(altitude_m) and altitude_m > 0) \
        else P.takeoff_alt
    if not nav.armed:
        return Result(DENIED, "Takeoff: arm first")
    if nav.flying:
        return Result(DENIED, "Takeoff: already flying")
    if nav.mode in (Mode.RTL, Mode.LAND):
        return Result(DENIED, f"Takeoff: not in mode {nav.mode.name} (use GUIDED)")
    if P.fence_enable and h > P.fence_alt_max:
        return Result(DENIED, f"Takeoff: {h:g} m above FENCE_ALT_MAX {P.fence_alt_max:g} m")
    if nav.mode != Mode.GUIDED:
        nav._enter(Mode.GUIDED)
    nav.tasks.clear()
    nav.tasks.append(Task("takeoff", (nav.ref_p[0], nav.ref_p[1], -h)))
    return Result(ACCEPTED)


def reposition(nav, ned: tuple, yaw: float | None) -> Result:
    if not nav.flying or not nav.armed:
        return Result(TEMP_REJECTED, "Reposition: not flying (take off first)")
    tgt = target_from(nav, ned)
    bad = fence_check_target(nav, tgt)
    if bad:
        return Result(DENIED, f"Reposition: {bad}")
    if tgt[2] > nav.ground_z - 0.2:
        return Result(DENIED, "Reposition: target at or below the ground")
    yaw = yaw if yaw is not None and math.isfinite(yaw) else None
    enter_guided_task(nav, Task("goto", tgt, yaw=yaw, radius=nav.params.wp_radius))
    return Result(ACCEPTED)


def set_position_target(nav, ned: tuple | None, velocity: tuple | None, yaw: float | None) -> Result:
    if nav.mode != Mode.GUIDED:
        return Result(DENIED, "Position target: only in GUIDED")
    if not nav.flying or not nav.armed:
        return Result(TEMP_REJECTED, "Position target: not flying (take off first)")
    yaw = yaw if yaw is not None and math.isfinite(yaw) else None
    has_p = ned is not None and any(c is not None and math.isfinite(c) for c in ned)
    has_v = velocity is not None and all(c is not None and math.isfinite(c) for c in velocity)
    head = nav.tasks[0] if nav.tasks else None
    if has_p and not has_v:
        tgt = target_from(nav, ned)
        bad = fence_check_target(nav, tgt)
        if bad:
            return Result(DENIED, f"Position target: {bad}")
        if head is not None and head.kind == "seek" and head.started:
            head.target = tgt              # streamed targets: retarget smoothly, whatever the velocity
            head.ref.set_target(tgt)
            if yaw is not None:
                nav._yaw_move = YawMove(nav.t, nav.ref_yaw, yaw, nav.params.yaw_rate)
            return Result(ACCEPTED)
        nav.tasks.clear()
        nav.tasks.append(Task("seek", tgt, yaw=yaw))
        return Result(ACCEPTED)
    if not has_v:
        return Result(DENIED, "Position target: neither a position nor a velocity")
    P = nav.params
    vel = [float(c) for c in velocity]
    vh = math.hypot(vel[0], vel[1])
    if vh > nav.speed:
        vel[0], vel[1] = vel[0] * nav.speed / vh, vel[1] * nav.speed / vh
    vel[2] = min(max(vel[2], -P.wp_speed_up), P.wp_speed_dn)
    if has_p:
        tgt = target_from(nav, ned)
        bad = fence_check_target(nav, tgt)
        if bad:
            return Result(DENIED, f"Position target: {bad}")
        task = Task("track", (tgt, tuple(vel)), yaw=yaw)
    else:
        if head is not None and head.kind == "velocity":
            head.target, head.t_start = tuple(vel), nav.t
            head.ref.target = list(vel)
            if yaw is not None:
                nav._yaw_move = YawMove(nav.t, nav.ref_yaw, yaw, P.yaw_rate)
            return Result(ACCEPTED)
        task = Task("velocity", tuple(vel), yaw=yaw)
    nav.tasks.clear()
    nav.tasks.append(task)
    return Result(ACCEPTED)
