"""GUIDED: fly what the ground station commands: takeoff, reposition (DO_REPOSITION / goto), streamed
position targets (seek), velocity targets, position + velocity targets (track).  Entered in flight it stops
and holds; a reposition from another mode switches to GUIDED, a target from another mode is refused.

Every target is checked before it is flown (``check_position``, ``clamp_velocity``):

- a component that is NaN (or None) is "not given": a position takes it from the goto being flown or the
  reference, a yaw keeps the heading; ``inf`` anywhere is refused;
- a reposition or takeoff height at or below the ground -- lower than NAV_MIN_CLEAR above the resting height --
  is refused; a streamed position (seek, track) there is clamped to a landing at its horizontal position while
  flying (fly there at the current height, land, disarm; announced once, the same target again keeps that
  landing going; during the spin-up the takeoff is given up), and on the ground it stays there.  A position
  outside the fence (FENCE_ALT_MAX, FENCE_RADIUS, the uploaded fence zones) or above NAV_ALT_MAX (the vehicle's
  limit, fence or not) is refused;
- a velocity beyond NAV_VEL_MAX_XY (horizontal), NAV_VEL_MAX_UP / _DN is clamped (direction kept
  horizontally), announced once per stream, and followed at GUID_ACCEL (jerk-limited); a streamed yaw turns at
  WP_YAW_RATE (repeating it does not restart the turn); in flight the velocity task stops a climb at NAV_ALT_MAX and flies
  a descent below LAND_FINAL_H as a landing (LAND_SPEED at most, horizontal speed brought to zero), then the
  touchdown detector disarms on the ground.  The fence
  holds velocities through its failsafe (FENCE_ACTION), as it does for every mode;
- velocity and track targets are a stream: GUID_TIMEOUT s after the last one the vehicle stops (at
  BRAKE_ACCEL) and holds where it is.  A position target is a place to be, flown to the end (no timeout).

Armed on the ground in GUIDED, a position target above the ground, or a velocity that climbs, takes off first
(spin-up and boost as a takeoff, to the target's height, at least CLIMB_H up) and then flies it, as
PX4 offboard does; a velocity that still climbs takes over right after the boost (the commanded climb rate, no
stop at CLIMB_H).  A zero velocity or a target on the ground leaves it on the ground.  Targets streamed
during a takeoff replace what follows the takeoff.  A reposition (DO_REPOSITION, goto, guided mission item)
during a takeoff, or armed on the ground in GUIDED, is flown after the takeoff, which climbs to the target's
height if that is higher (announced).
"""

from __future__ import annotations

import math

from ...vehicle_api import Mode, Result
from ..profile import YawMove
from ..tasks import CLIMB_VZ, Task, raise_takeoff
from .base import ModeRules

ACCEPTED, TEMP_REJECTED, DENIED = 0, 1, 2
SEV_WARNING, SEV_NOTICE = 4, 5
CLIMB_H = 1.0              # m above the resting height: the takeoff before a climbing velocity (or a low target)
SAME_GROUND = 0.5          # m: a ground target this close (horizontally) to the landing in progress is the same one
YAW_SAME = 1e-4            # rad: a streamed yaw this close to the one being turned to is the same target


class GuidedMode(ModeRules):
    mode = Mode.GUIDED


def _has_inf(*groups) -> bool:
    return any(c is not None and math.isinf(c) for g in groups if g is not None for c in g)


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


def lowest_height(nav) -> float:
    """The lowest target height above home (m): NAV_MIN_CLEAR above the resting height."""
    return -(nav.ground_z - nav.params.min_clearance)


def check_position(nav, tgt) -> str:
    """'' if the full NED target may be flown, else why not (ground, NAV_ALT_MAX, fence)."""
    P = nav.params
    h = -tgt[2]
    if h < lowest_height(nav):
        return (f"{h:.2f} m high is at or below the ground (lowest {lowest_height(nav):.2f} m, "
                f"NAV_MIN_CLEAR {P.min_clearance:g} m above the resting height)")
    bad = fence_check_target(nav, tgt)
    if bad:
        return bad
    if h > P.alt_max:
        return f"{h:.1f} m above NAV_ALT_MAX {P.alt_max:g} m"
    return ""


def clamp_velocity(nav, velocity) -> tuple[list, tuple]:
    """(velocity clamped to the vehicle's limits, names of the limits applied)."""
    P = nav.params
    vel = [float(c) for c in velocity]
    hit = []
    vh = math.hypot(vel[0], vel[1])
    if vh > P.vel_max_xy:
        vel[0], vel[1] = vel[0] * P.vel_max_xy / vh, vel[1] * P.vel_max_xy / vh
        hit.append(f"horizontal {vh:.1f} m/s to NAV_VEL_MAX_XY {P.vel_max_xy:g} m/s")
    if vel[2] < -P.vel_max_up:
        hit.append(f"climb {-vel[2]:.1f} m/s to NAV_VEL_MAX_UP {P.vel_max_up:g} m/s")
    elif vel[2] > P.vel_max_dn:
        hit.append(f"descent {vel[2]:.1f} m/s to NAV_VEL_MAX_DN {P.vel_max_dn:g} m/s")
    vel[2] = min(max(vel[2], -P.vel_max_up), P.vel_max_dn)
    return vel, tuple(hit)


def _announce_clamp(nav, hit: tuple) -> None:
    """Once per stream: again only after a velocity within the limits, or another limit."""
    keys = tuple(h.split(" ", 1)[0] for h in hit)
    if hit and keys != nav._clamp_said:
        nav._say("GUIDED: velocity clamped: " + ", ".join(hit), SEV_NOTICE)
    nav._clamp_said = keys


def target_from(nav, ned) -> tuple:
    """A full NED target from a partial one: NaN / None components from the goto (or takeoff) being flown,
    else the reference."""
    base = nav.tasks[0].target if nav.tasks and nav.tasks[0].kind in ("goto", "takeoff") else nav.ref_p
    return tuple(float(ned[i]) if ned[i] is not None and math.isfinite(ned[i]) else float(base[i])
                 for i in range(3))


def enter_guided_task(nav, task: Task) -> None:
    if nav.mode != Mode.GUIDED:
        nav._enter(Mode.GUIDED)
    nav.tasks.clear()
    nav.tasks.append(task)


def lowest_takeoff(nav) -> float:
    """The lowest takeoff height above home (m): the lowest target height."""
    return lowest_height(nav)


def takeoff(nav, altitude_m: float) -> Result:
    P = nav.params
    if altitude_m is not None and math.isinf(altitude_m):
        return Result(DENIED, f"Takeoff: height {altitude_m} m is not a number")
    h = altitude_m if (altitude_m is not None and math.isfinite(altitude_m)) else P.takeoff_alt
    if not nav.armed:
        return Result(DENIED, "Takeoff: arm first")
    if nav.flying:
        return Result(DENIED, "Takeoff: already flying")
    if nav.mode in (Mode.RTL, Mode.LAND):
        return Result(DENIED, f"Takeoff: not in mode {nav.mode.name} (use GUIDED)")
    if h < lowest_takeoff(nav):
        return Result(DENIED, f"Takeoff: {h:g} m below the lowest takeoff height {lowest_takeoff(nav):.2f} m "
                              f"(NAV_MIN_CLEAR above the resting height)")
    if P.fence_enable and h > P.fence_alt_max:
        return Result(DENIED, f"Takeoff: {h:g} m above FENCE_ALT_MAX {P.fence_alt_max:g} m")
    if h > P.alt_max:
        return Result(DENIED, f"Takeoff: {h:g} m above NAV_ALT_MAX {P.alt_max:g} m")
    if nav.mode != Mode.GUIDED:
        nav._enter(Mode.GUIDED)
    nav.tasks.clear()
    nav.tasks.append(Task("takeoff", (nav.ref_p[0], nav.ref_p[1], -h)))
    return Result(ACCEPTED)


def _takeoff_head(nav) -> Task | None:
    return nav.tasks[0] if nav.tasks and nav.tasks[0].kind == "takeoff" else None


def reposition(nav, ned: tuple, yaw: float | None) -> Result:
    """DO_REPOSITION, a goto, a guided mission item: fly to ``ned`` (NaN components: not given).  Flying, it is
    flown now (from another mode: switched to GUIDED).  During a takeoff (any mode), or armed on the ground in
    GUIDED, it is accepted too: the takeoff completes first -- to its own height, or to the target's if that is
    higher -- then the vehicle flies to the target (announced)."""
    if not nav.armed:
        return Result(TEMP_REJECTED, "Reposition: not armed")
    climb = _takeoff_head(nav)
    on_ground = not nav.flying and climb is None
    if on_ground and nav.mode != Mode.GUIDED:
        return Result(TEMP_REJECTED, f"Reposition: on the ground in {nav.mode.name} (take off first, or select "
                                     "GUIDED)")
    if _has_inf(ned, (yaw,)):
        return Result(DENIED, "Reposition: a coordinate is infinite (NaN means 'not given')")
    tgt = target_from(nav, ned)
    if on_ground and not (ned[2] is not None and math.isfinite(ned[2])):
        tgt = (tgt[0], tgt[1], -nav.params.takeoff_alt)       # no altitude given on the ground: TKOFF_ALT
    bad = check_position(nav, tgt)
    if bad:
        return Result(DENIED, f"Reposition: {bad}")
    yaw = yaw if yaw is not None and math.isfinite(yaw) else None
    goto = Task("goto", tgt, yaw=yaw, radius=nav.params.wp_radius)
    if climb is None and not on_ground:
        enter_guided_task(nav, goto)
        return Result(ACCEPTED)
    if on_ground:
        _take_off_for(nav, -tgt[2], say=False)
        climb = nav.tasks[0]
    elif nav.mode != Mode.GUIDED:            # e.g. AUTO's takeoff: GUIDED takes it over, it still completes
        nav._enter(Mode.GUIDED)
        nav.tasks.clear()
        nav.tasks.append(climb)
        climb.seq = -1
    if tgt[2] < climb.target[2]:
        raise_takeoff(nav, climb, tgt[2])
    while len(nav.tasks) > 1:
        nav.tasks.pop()
    nav.tasks.append(goto)
    nav._say(f"GUIDED: reposition after the takeoff (to {-climb.target[2]:.1f} m), then to "
             f"N {tgt[0]:.1f} E {tgt[1]:.1f} m at {-tgt[2]:.1f} m", SEV_NOTICE)
    return Result(ACCEPTED)


def _set_yaw(nav, yaw: float | None) -> None:
    """Turn to ``yaw`` (a streamed target repeats it: the turn in progress goes on, it is not started again)."""
    if yaw is None:
        return
    aim = nav._yaw_move.end if nav._yaw_move is not None else nav.ref_yaw
    if abs((yaw - aim + math.pi) % (2.0 * math.pi) - math.pi) < YAW_SAME:
        return
    nav._yaw_move = YawMove(nav.t, nav.ref_yaw, yaw, nav.params.yaw_rate)


def _stream_yaw(nav, head: Task, yaw: float | None) -> None:
    """A streamed target's yaw: turned to now if its task flies, else when it starts (after a takeoff)."""
    if head.started:
        _set_yaw(nav, yaw)
    elif yaw is not None:
        head.yaw = yaw


def _queue(nav, task: Task) -> None:
    """Fly ``task`` now, or after the takeoff in progress (which stays)."""
    if nav.tasks and nav.tasks[0].kind == "takeoff":
        while len(nav.tasks) > 1:
            nav.tasks.pop()
    else:
        nav.tasks.clear()
    nav.tasks.append(task)


def _follow(nav) -> Task | None:
    """The GUIDED task a streamed target updates: the head, or the one queued after a takeoff."""
    if not nav.tasks:
        return None
    if nav.tasks[0].kind == "takeoff":
        return nav.tasks[1] if len(nav.tasks) > 1 else None
    return nav.tasks[0]


def _take_off_for(nav, height: float, tag: str = "", say: bool = True) -> None:
    """Armed on the ground: a takeoff to ``height`` (at least CLIMB_H above the resting height) first."""
    h = max(height, -nav.ground_z + CLIMB_H)
    nav.tasks.clear()
    nav.tasks.append(Task("takeoff", (nav.ref_p[0], nav.ref_p[1], -h), tag=tag))
    if say:
        nav._say(f"GUIDED: taking off to {h:.1f} m for the target" if tag != "velocity" else
                 f"GUIDED: taking off for the climbing velocity (at least {h:.1f} m, then the commanded climb)",
                 SEV_NOTICE)


def _land_at(nav, tgt: tuple, yaw: float | None) -> Result:
    """A position target at or below the ground while flying: clamped to a landing at its horizontal position
    (fly there at the current height, land, disarm), announced once; the same target again (a stream) keeps the
    landing going.  During the spin-up (not yet off the ground) the takeoff is given up instead."""
    climb = _takeoff_head(nav)
    if climb is not None and not nav.flying:
        nav.tasks.clear()
        nav._say("GUIDED: target at or below the ground during the spin-up: takeoff cancelled, staying on the "
                 "ground", SEV_NOTICE)
        return Result(ACCEPTED, "takeoff cancelled: target on the ground")
    n, e = tgt[0], tgt[1]
    for task in nav.tasks:
        if task.tag == "ground" and task.kind == "land" and math.hypot(task.target[0] - n, task.target[1] - e) \
                <= SAME_GROUND:
            return Result(ACCEPTED)        # the landing already under way
    nav.tasks.clear()
    nav.tasks.append(Task("goto", (n, e, nav.ref_p[2]), yaw=yaw, radius=nav.params.wp_radius, tag="ground"))
    nav.tasks.append(Task("land", (n, e, tgt[2]), tag="ground"))
    nav._say(f"GUIDED: target {-tgt[2]:.2f} m high is at or below the ground (lowest {lowest_height(nav):.2f} m, "
             f"NAV_MIN_CLEAR): clamped to a landing at N {n:.1f} E {e:.1f} m", SEV_NOTICE)
    return Result(ACCEPTED, "clamped to a landing")


def _below_ground(nav, tgt) -> bool:
    return -tgt[2] < lowest_height(nav)


def set_position_target(nav, ned: tuple | None, velocity: tuple | None, yaw: float | None) -> Result:
    if nav.mode != Mode.GUIDED:
        return Result(DENIED, "Position target: only in GUIDED")
    if not nav.armed:
        return Result(TEMP_REJECTED, "Position target: not armed")
    if _has_inf(ned, velocity, (yaw,)):
        return Result(DENIED, "Position target: a component is infinite (NaN means 'not given')")
    yaw = yaw if yaw is not None and math.isfinite(yaw) else None
    has_p = ned is not None and any(c is not None and math.isfinite(c) for c in ned)
    has_v = velocity is not None and all(c is not None and math.isfinite(c) for c in velocity)
    on_ground = not nav.flying and _takeoff_head(nav) is None
    head = _follow(nav)
    tgt = None
    if has_p:
        tgt = target_from(nav, ned)
        if _below_ground(nav, tgt):
            if on_ground:
                return Result(ACCEPTED)    # a target on (or below) the ground, landed: stay there
            return _land_at(nav, tgt, yaw)     # flying: clamped to a landing there (the velocity is not flown)
        bad = check_position(nav, tgt)
        if bad:
            return Result(DENIED, f"Position target: {bad}")
    if has_p and not has_v:
        if on_ground:
            _take_off_for(nav, -tgt[2])
            head = None
        if head is not None and head.kind == "seek":
            head.target = tgt              # streamed targets: retarget smoothly, whatever the velocity
            if head.started:
                head.ref.set_target(tgt)
            _stream_yaw(nav, head, yaw)
            return Result(ACCEPTED)
        _queue(nav, Task("seek", tgt, yaw=yaw))
        return Result(ACCEPTED)
    if not has_v:
        return Result(DENIED, "Position target: neither a position nor a velocity")
    vel, hit = clamp_velocity(nav, velocity)
    _announce_clamp(nav, hit)
    if on_ground:
        if has_p:
            _take_off_for(nav, -tgt[2])
        elif vel[2] < -CLIMB_VZ:
            _take_off_for(nav, 0.0, tag="velocity")
        elif any(vel):
            return Result(DENIED, "Position target: on the ground a velocity must climb (vz < 0) to take off")
        else:
            return Result(ACCEPTED)        # zero velocity, landed: stay there
        head = None
    if has_p:
        task = Task("track", (tgt, tuple(vel)), yaw=yaw)
    else:
        if head is not None and head.kind == "velocity":
            head.target, head.t_msg = tuple(vel), nav.t
            if head.started:
                head.t_start = nav.t
                head.ref.target = list(vel)
            _stream_yaw(nav, head, yaw)
            return Result(ACCEPTED)
        task = Task("velocity", tuple(vel), yaw=yaw)
    task.t_msg = nav.t
    _queue(nav, task)
    return Result(ACCEPTED)
