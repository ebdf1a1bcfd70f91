"""One controller interface; implementations chosen by name in ``registry.py`` (``make_controller``).

Frames and units at this boundary: positions and velocities NED (m, m/s), quaternion scalar-first
body(FRD)->NED, body rates FRD (rad/s), yaw in rad (0 = north, positive toward east).  The output is the
thesis's input vector u = [theta_s0, theta_lc, theta_ls, theta_a0] in radians (see sitl/model.py for the
sign of each channel).  Controllers are stepped at the control rate with dt in simulation seconds; they
own no clock, thread or socket.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..hover_model import HoverModel


class ControllerError(ValueError):
    pass


@dataclass
class VehicleState:
    position: np.ndarray                 # NED, m
    velocity: np.ndarray                 # NED, m/s
    quaternion: np.ndarray               # (w, x, y, z) body->NED
    rates: np.ndarray                    # body FRD, rad/s

    def euler(self) -> tuple[float, float, float]:
        w, x, y, z = self.quaternion
        roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
        pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
        yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
        return roll, pitch, yaw

    def dcm(self) -> np.ndarray:
        w, x, y, z = self.quaternion
        return np.array([
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ])


@dataclass
class Setpoint:
    position: np.ndarray                                   # NED, m
    yaw: float = 0.0                                       # rad
    velocity: np.ndarray = field(default_factory=lambda: np.zeros(3))      # NED feed-forward, m/s
    acceleration: np.ndarray = field(default_factory=lambda: np.zeros(3))  # NED feed-forward, m/s^2


@dataclass
class Command:
    u: np.ndarray              # [theta_s0, theta_lc, theta_ls, theta_a0], rad
    saturated: np.ndarray      # bool per allocation channel (thrust, roll, pitch, yaw)
    info: dict = field(default_factory=dict)


def wrap_pi(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


class Controller:
    """Interface: ``reset()``, ``step(state, setpoint, dt) -> Command``."""

    name = "base"

    def __init__(self, model: HoverModel):
        self.model = model

    def reset(self) -> None:  # pragma: no cover - interface
        raise NotImplementedError

    def step(self, state: VehicleState, sp: Setpoint, dt: float) -> Command:  # pragma: no cover
        raise NotImplementedError

    def last_info(self) -> dict:  # pragma: no cover - interface
        """Intermediate signals of the last step (references, demands), built on request: ``step`` does
        not build them, so ``Command.info`` is empty unless a controller says otherwise."""
        raise NotImplementedError
