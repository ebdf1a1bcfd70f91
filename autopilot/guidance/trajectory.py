"""Reference trajectories for the flight software: steps and minimum-jerk segments between holds.

Flight-software guidance (the simulator's scenarios build them; the autopilot process can load them from a
JSON file).  A trajectory is a function of simulation time t (s) returning a ``Setpoint``: NED position (m)
of the centre of mass, yaw (rad), and NED velocity / acceleration feed-forward.  Minimum-jerk segments have
position, velocity and acceleration continuous, zero at each end.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass

import numpy as np

from ..control.base import Setpoint

AXES = ("n", "e", "d", "yaw")


class TrajectoryError(ValueError):
    pass


@dataclass
class Segment:
    t0: float
    t1: float
    start: np.ndarray   # [n, e, d, yaw]
    end: np.ndarray
    kind: str = "minjerk"  # "step" | "minjerk"


@dataclass
class Move:
    """One change of the reference on one axis, for the overshoot/settling metrics."""

    axis: str
    t0: float          # reference starts to change
    t1: float          # reference arrives
    window_end: float  # next move on any axis (or end of run)
    start: float
    end: float


class Trajectory:
    def __init__(self, start, segments: list[Segment]):
        self.start = np.asarray(start, dtype=float)
        self.segments = sorted(segments, key=lambda s: s.t0)

    def __call__(self, t: float) -> Setpoint:
        pos = self.start.copy()
        vel = np.zeros(4)
        acc = np.zeros(4)
        for s in self.segments:
            if t < s.t0:
                break
            if s.kind == "step" or t >= s.t1:
                pos = s.end.copy()
                vel[:] = 0.0
                acc[:] = 0.0
                continue
            T = s.t1 - s.t0
            tau = (t - s.t0) / T
            d = s.end - s.start
            pos = s.start + d * (10 * tau**3 - 15 * tau**4 + 6 * tau**5)
            vel = d * (30 * tau**2 - 60 * tau**3 + 30 * tau**4) / T
            acc = d * (60 * tau - 180 * tau**2 + 120 * tau**3) / T**2
        return Setpoint(position=pos[:3], yaw=float(pos[3]), velocity=vel[:3], acceleration=acc[:3])

    def moves(self, t_end: float) -> list[Move]:
        out = []
        segs = self.segments
        for i, s in enumerate(segs):
            nxt = segs[i + 1].t0 if i + 1 < len(segs) else t_end
            for k, ax in enumerate(AXES):
                if abs(s.end[k] - s.start[k]) > 1e-9:
                    out.append(Move(ax, s.t0, s.t1 if s.kind != "step" else s.t0, nxt, s.start[k], s.end[k]))
        return out

    # ---- as data (the autopilot process reads what the simulator's scenarios write)
    def to_dict(self, land_at: float | None = None) -> dict:
        return {"start": [float(v) for v in self.start], "land_at": land_at,
                "segments": [{"t0": s.t0, "t1": s.t1, "start": [float(v) for v in s.start],
                              "end": [float(v) for v in s.end], "kind": s.kind} for s in self.segments]}

    @classmethod
    def from_dict(cls, d: dict) -> tuple[Trajectory, float | None]:
        """(trajectory, land_at) from ``to_dict``'s form; raises TrajectoryError naming what is wrong."""
        try:
            start = np.asarray(d["start"], dtype=float)
            segs = [Segment(float(s["t0"]), float(s["t1"]), np.asarray(s["start"], dtype=float),
                            np.asarray(s["end"], dtype=float), str(s.get("kind", "minjerk")))
                    for s in d["segments"]]
            land_at = None if d.get("land_at") is None else float(d["land_at"])
        except (KeyError, TypeError, ValueError) as exc:
            raise TrajectoryError(f"not a trajectory: {exc!r}") from None
        if start.shape != (4,) or not np.all(np.isfinite(start)):
            raise TrajectoryError("trajectory start must be 4 finite numbers [n, e, d, yaw]")
        for i, s in enumerate(segs):
            if s.start.shape != (4,) or s.end.shape != (4,) or not (
                    np.all(np.isfinite(s.start)) and np.all(np.isfinite(s.end))):
                raise TrajectoryError(f"segment {i}: start and end must be 4 finite numbers")
            if s.kind not in ("step", "minjerk"):
                raise TrajectoryError(f"segment {i}: kind must be 'step' or 'minjerk', not {s.kind!r}")
            if not (math.isfinite(s.t0) and math.isfinite(s.t1)) or s.t1 < s.t0 or (
                    s.kind == "minjerk" and s.t1 <= s.t0):
                raise TrajectoryError(f"segment {i}: needs finite t0 <= t1 (t0 < t1 for minjerk)")
        return cls(start, segs), land_at

    @classmethod
    def load(cls, path: str) -> tuple[Trajectory, float | None]:
        try:
            with open(path, encoding="utf-8") as f:
                d = json.load(f)
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise TrajectoryError(f"cannot read trajectory file {path}: {exc}") from None
        if not isinstance(d, dict):
            raise TrajectoryError(f"{path}: not a trajectory (expected a JSON object)")
        return cls.from_dict(d)
