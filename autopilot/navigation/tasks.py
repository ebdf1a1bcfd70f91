"""What the vehicle flies: a queue of ``Task`` s, each started once (``start``) and stepped every control
period (``step``) against the navigator's reference (``nav.ref_p``/``ref_v``/``ref_yaw``).

Kinds: takeoff (spin-up, boost with the horizontal loop released, climb), goto (jerk-limited leg, reached in
the acceptance radius), hold (stop, then hold; optionally for a duration), land (descent, final phase,
touchdown), velocity (a GUIDED velocity, acceleration-limited), seek (a GUIDED position that may move),
track (a GUIDED position with a feed-forward velocity).  The profiles are in ``profile``; the touchdown
detector in ``touchdown``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from ..control.base import Setpoint
from .profile import ZERO, Chain, Hold, Leg, Seek, Stop, VelocityTrack, YawMove
from .touchdown import TOUCHDOWN_NEAR

SEV_NOTICE, SEV_INFO = 5, 6
LAND_CLAMP = 0.3           # m: the landing reference stops this far below the resting height
TRACK_CAPTURE = 0.5        # m: a track target farther than this from the reference is first sought (speed-limited)
GUIDED_JERK = 3.0          # m/s^3: a GUIDED velocity's acceleration slews at this (GUID_ACCEL in 0.5 s)
CLIMB_VZ = 0.05            # m/s: a velocity target climbing faster than this "climbs" (takes off, takes over)


@dataclass
class Task:
    kind: str                       # takeoff | goto | hold | land | velocity | seek | track
    target: tuple | None = None     # NED
    yaw: float | None = None        # rad, None keeps the heading
    radius: float = 0.0             # m acceptance (goto)
    duration: float = math.inf      # s (hold)
    seq: int = -1                   # mission item to report reached on completion (goto/land/takeoff)
    accel: float = 0.0              # m/s^2 (hold: stop deceleration; 0 = WPNAV_ACCEL)
    started: bool = False
    t_start: float = 0.0
    phase: str = ""
    ref: object = None
    reached_at: float | None = None
    t_msg: float = -math.inf        # s: the latest streamed target (velocity, track): GUID_TIMEOUT counts from it
    tag: str = ""                   # why it was queued: "velocity" (a takeoff for a climbing velocity target),
    #                                 "ground" (the landing a position target at or below the ground clamps to)


def start(nav, task: Task, t: float) -> None:
    P = nav.params
    k = task.kind
    if task.yaw is not None:
        nav._yaw_move = YawMove(t, nav.ref_yaw, task.yaw, P.yaw_rate)
    if k == "goto":
        a = nav.ref_p
        if task.yaw is None and P.wp_yaw_behavior == 1 and task.target is not None:
            dn, de = task.target[0] - a[0], task.target[1] - a[1]
            if math.hypot(dn, de) > 1.0:
                nav._yaw_move = YawMove(t, nav.ref_yaw, math.atan2(de, dn), P.yaw_rate)
        if math.sqrt(sum(x * x for x in nav.ref_v)) > 1e-3:
            stop = Stop(t, a, nav.ref_v, P.wp_accel)
            leg = Leg(stop.t_end, stop.end, task.target, nav.speed, P.wp_speed_up, P.wp_speed_dn, P.wp_accel)
            task.ref = Chain(stop, leg)
        else:
            task.ref = Leg(t, a, task.target, nav.speed, P.wp_speed_up, P.wp_speed_dn, P.wp_accel)
    elif k == "hold":
        acc = task.accel or P.wp_accel
        task.ref = Stop(t, nav.ref_p, nav.ref_v, acc) if any(abs(x) > 1e-3 for x in nav.ref_v) \
            else Hold(nav.ref_p)
    elif k == "takeoff":
        task.phase = "spinup"
        nav._set_camera(True)
    elif k == "land":
        task.phase = "descent"
        task.ref = VelocityTrack(t, nav.ref_p, nav.ref_v, P.wp_accel_z)
        nav.touchdown.reset()
    elif k == "velocity":
        task.ref = VelocityTrack(t, nav.ref_p, nav.ref_v, P.guided_accel, GUIDED_JERK)
        task.ref.target = list(task.target)
    elif k == "seek":
        task.ref = Seek(t, nav.ref_p, nav.ref_v, task.target, nav.speed, P.wp_speed_up, P.wp_speed_dn,
                        P.wp_accel)
    elif k == "track":
        task.ref = None


def step(nav, task: Task, t: float, tf: float | None) -> tuple[Setpoint | None, bool]:
    P = nav.params
    k = task.kind
    if k == "takeoff":
        return _step_takeoff(nav, task, t, tf)
    if k == "land":
        return _step_land(nav, task, t, tf)
    if k in ("track", "velocity") and t - max(task.t_start, task.t_msg) > P.guided_timeout:
        # the stream stopped: stop (BRAKE_ACCEL) and hold where it is
        nav._say(f"GUIDED: no {k} target for {P.guided_timeout:g} s (GUID_TIMEOUT): holding", SEV_NOTICE)
        if k == "track":       # the reference sits on the last position (its velocity is a feed-forward)
            nav.ref_v = ZERO
        task.kind, task.accel, task.duration, task.seq, task.yaw = "hold", P.brake_accel, math.inf, -1, None
        start(nav, task, t)
        k = "hold"
    if k == "track":
        sp = _step_track(nav, task, t)
    else:
        if k == "velocity":
            _limit_velocity(nav, task)
        p, v, a = task.ref.at(t)
        sp = nav._emit(p, v, a, t)
    if _on_ground(nav, t, tf):
        nav._touchdown(f"{nav.mode.name} ({k})")
        return None, True
    if k == "goto":
        return sp, _goto_reached(nav, task, t)
    if k == "hold":
        done = t - task.t_start >= task.duration
        if done and task.seq >= 0:
            nav._reached(task.seq)
        return sp, done
    return sp, False


def _on_ground(nav, t: float, tf: float | None) -> bool:
    """Touchdown outside the landing: near the resting height, with a thrust reading (the thrust demand is what
    tells resting on the ground from hovering low)."""
    return tf is not None and nav.touchdown.update(t, nav._est_p[2], nav._est_v[2], tf, nav.params,
                                                   nav._height() < TOUCHDOWN_NEAR)


def _limit_velocity(nav, task: Task) -> None:
    """The commanded velocity, with a climb stopped at NAV_ALT_MAX, and a descent below LAND_FINAL_H flown as a
    landing: at most LAND_SPEED, the horizontal velocity brought to zero so it touches down level, without
    sliding (each announced once per task)."""
    P = nav.params
    ref: VelocityTrack = task.ref
    vel = list(task.target)
    h_ref = nav.ground_z - ref.p[2]
    if vel[2] > 0.0 and h_ref < P.land_final_height:
        vel = [0.0, 0.0, min(vel[2], P.land_speed)]
        if "slow" not in task.phase:
            task.phase += "slow"
            nav._say(f"GUIDED: descending below {P.land_final_height:g} m as a landing (at most LAND_SPEED "
                     f"{P.land_speed:g} m/s, no horizontal speed)", SEV_NOTICE)
    if vel[2] < 0.0 and -ref.p[2] + 0.5 * ref.v[2] ** 2 / P.wp_accel >= P.alt_max:
        vel[2] = 0.0
        if "ceiling" not in task.phase:
            task.phase += "ceiling"
            nav._say(f"GUIDED: climb stopped at NAV_ALT_MAX {P.alt_max:g} m", SEV_NOTICE)
    ref.target = vel


def _step_track(nav, task: Task, t: float) -> Setpoint:
    """A position with a feed-forward velocity; a position farther than TRACK_CAPTURE from the reference is
    sought first (at the speed limits), so a far target is never a step."""
    pos, vel = task.target
    if task.phase != "captured":
        if task.ref is None:
            d = math.dist(nav.ref_p, pos)
            if d <= TRACK_CAPTURE:
                task.phase = "captured"
            else:
                P = nav.params
                task.ref = Seek(t, nav.ref_p, nav.ref_v, pos, nav.speed, P.wp_speed_up, P.wp_speed_dn,
                                P.wp_accel)
        if task.ref is not None:
            p, v, a = task.ref.at(t)
            if math.dist(p, pos) > TRACK_CAPTURE:
                return nav._emit(p, v, a, t)
            task.phase = "captured"
    return nav._emit(pos, vel, ZERO, t)


def _goto_reached(nav, task: Task, t: float) -> bool:
    if t < task.ref.t_end:
        return False
    e = nav._est_p
    tg = task.target
    dh = math.hypot(e[0] - tg[0], e[1] - tg[1])
    dv = abs(e[2] - tg[2])
    if dh <= task.radius and dv <= nav.params.wp_alt_tol:
        if task.seq >= 0:
            nav._reached(task.seq, dh, dv)
        return True
    return False


def _step_takeoff(nav, task: Task, t: float, tf: float | None) -> tuple[Setpoint | None, bool]:
    P = nav.params
    if task.phase == "spinup":
        if t < nav.t_armed + P.takeoff_spinup:
            return None, False
        task.phase = "boost"
        nav.flying = True
        e = nav._est_p
        nav.ref_p = (e[0], e[1], nav.ground_z)
        nav.ref_yaw = nav._est_yaw
        task.ref = Leg(t, nav.ref_p, (e[0], e[1], task.target[2]), 1.0, P.takeoff_speed, P.wp_speed_dn,
                       P.takeoff_accel)
        nav._say(f"Takeoff to {-task.target[2]:.1f} m", SEV_INFO)
    p, v, a = task.ref.at(t)
    e = nav._est_p
    if task.phase == "boost":
        if nav._height() >= P.boost_height or t >= task.ref.t_end:    # (a takeoff lower than the boost height)
            task.phase = "climb"
            task.target = (e[0], e[1], task.target[2])
        else:    # horizontal position loop released: the setpoint follows the estimate
            return nav._emit((e[0], e[1], p[2]), (0.0, 0.0, v[2]), (0.0, 0.0, a[2]), t), False
    tg = task.target
    sp = nav._emit((tg[0], tg[1], p[2]), (0.0, 0.0, v[2]), (0.0, 0.0, a[2]), t)
    if _on_ground(nav, t, tf):
        nav._touchdown(f"{nav.mode.name} (takeoff)")
        return None, True
    if task.tag == "velocity" and _climbing_velocity_next(nav, task):
        return sp, True        # off the ground: the velocity target's own climb rate takes over, no stop
    if t >= task.ref.t_end and abs(e[2] - tg[2]) <= P.wp_alt_tol:
        if task.seq >= 0:
            nav._reached(task.seq, math.hypot(e[0] - tg[0], e[1] - tg[1]), abs(e[2] - tg[2]))
        return sp, True
    return sp, False


def _climbing_velocity_next(nav, task: Task) -> bool:
    """The task after this takeoff is a velocity target that climbs."""
    q = nav.tasks
    if len(q) < 2 or q[0] is not task or q[1].kind != "velocity" or q[1].target is None:
        return False
    return q[1].target[2] < -CLIMB_VZ


def raise_takeoff(nav, task: Task, z: float) -> None:
    """Take off to NED ``z`` instead (higher than planned).  Before lift-off the target changes.  Off the ground,
    still accelerating or cruising up: the climb goes on (the same jerk-limited leg, only longer, so the reference
    is unchanged up to where it would have slowed down); already slowing down: it stops at the planned height and
    climbs on from there."""
    task.target = (task.target[0], task.target[1], float(z))
    old = task.ref
    if not task.started or task.phase == "spinup" or old is None:
        return
    P = nav.params
    t = nav.t
    if isinstance(old, Leg):
        new = Leg(old.t0, old.a, (old.a[0], old.a[1], float(z)), 1.0, P.takeoff_speed, P.wp_speed_dn,
                  P.takeoff_accel)
        (p0, v0, _), (p1, v1, _) = old.at(t), new.at(t)
        if abs(p0[2] - p1[2]) < 1e-6 and abs(v0[2] - v1[2]) < 1e-6 and t < old.t_end - old.prof.ta:
            task.ref = new
            return
    e = old.end
    task.ref = Chain(old, Leg(old.t_end, e, (e[0], e[1], float(z)), 1.0, P.takeoff_speed, P.wp_speed_dn,
                              P.takeoff_accel))


def _step_land(nav, task: Task, t: float, tf: float | None) -> tuple[Setpoint | None, bool]:
    P = nav.params
    ref: VelocityTrack = task.ref
    h_ref = nav.ground_z - ref.p[2]
    if h_ref > P.land_final_height:
        vz = min(P.land_speed_high,
                 math.sqrt(P.land_speed ** 2 + 2.0 * P.wp_accel_z * 0.8 * (h_ref - P.land_final_height)))
    else:
        vz = P.land_speed
        task.phase = "final"
    ref.target = [0.0, 0.0, vz]
    p, v, a = ref.at(t)
    if p[2] > nav.ground_z + LAND_CLAMP:
        ref.p[2] = nav.ground_z + LAND_CLAMP
        p = (p[0], p[1], ref.p[2])
    if not nav._camera_off and nav._height() < P.land_cam_off_height:
        nav._set_camera(False)
    sp = nav._emit(p, v, a, t)
    # touchdown detection on the estimate
    if not nav.touchdown.update(t, nav._est_p[2], nav._est_v[2], tf, P, task.phase == "final"):
        return sp, False
    seq = task.seq
    nav._touchdown()
    if seq >= 0:
        nav._reached(seq, 0.0, 0.0)
    return None, True
