"""The linear hover model the autopilot was tuned on, shipped as data (``autopilot/data/*.json``).

The autopilot never imports the simulator: it reads the model file ``python -m sitl.analysis linearize``
writes (M xdot = F x + G u, states [u v w phi theta psi p q r], inputs [theta_s0 theta_lc theta_ls
theta_a0], SI and radians, body FRD).  ``tests/test_shipped_model.py`` regenerates the file from the
plant and fails when the two drift apart.

Two files per vehicle: ``<vehicle>_hover.json`` (9 states, quasi-steady rotor) is the controllers' model:
its control derivatives are the steady moment per cyclic that the allocation inverts.
``<vehicle>_hover_flapping.json`` (13 states: the four tip-path-plane tilts kept, ``linearize --flapping``)
is the design model the loops are shaped on: between 3 and 24 rad/s the quasi-steady model overstates the
roll/pitch rate response to cyclic ~1.6x (its roll subsidence is at -3.42 1/s, the flapping model's and
the plant's at -2.39 1/s), while the 13-state model matches the nonlinear plant (see
``tests/test_shipped_model.py`` and ``design/tuning.py``).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

DATA_DIR = Path(__file__).resolve().parent / "data"
VEHICLES = ("ingenuity", "demonstrator")


class HoverModelError(ValueError):
    pass


@dataclass(frozen=True)
class HoverModel:
    vehicle: str
    states: tuple
    inputs: tuple
    A: np.ndarray          # M^-1 F
    B: np.ndarray          # M^-1 G
    mass: float            # kg
    inertia: np.ndarray    # (Ixx, Iyy, Izz) kg m^2
    gravity: float         # m/s^2
    u_trim: np.ndarray     # [theta_s0, theta_lc, theta_ls, theta_a0] at hover (rad)
    collective_limits: tuple  # (min, max) rad, per rotor
    cyclic_limit: float    # rad
    cyclic_on_upper: bool
    servo_bandwidth: float  # rad/s, first-order servo lag assumed in design

    def idx(self, name: str) -> int:
        return self.states.index(name)

    def force_moment_derivatives(self) -> np.ndarray:
        """4 x 4 matrix D with [dT_up, dL, dM, dN] = D du: thrust (upward, N) and body moments (N m).

        T is the upward force -Fz = -m wdot; moments are I pdot, I qdot, I rdot."""
        B = self.B
        iw, ip, iq, ir = self.idx("w"), self.idx("p"), self.idx("q"), self.idx("r")
        return np.vstack([
            -self.mass * B[iw],
            self.inertia[0] * B[ip],
            self.inertia[1] * B[iq],
            self.inertia[2] * B[ir],
        ])

    @classmethod
    def from_dict(cls, d: dict, vehicle: str = "?") -> HoverModel:
        where = f"hover model for {vehicle}"
        try:
            M = np.array(d["M"], dtype=float)
            F = np.array(d["F"], dtype=float)
            G = np.array(d["G"], dtype=float)
            states, inputs = tuple(d["states"]), tuple(d["inputs"])
            meta = d["autopilot"]
            fields = dict(
                mass=float(meta["mass"]), inertia=np.array(meta["inertia"], dtype=float),
                gravity=float(meta["gravity"]), u_trim=np.array(meta["u_trim"], dtype=float),
                collective_limits=(float(meta["collective_min"]), float(meta["collective_max"])),
                cyclic_limit=float(meta["cyclic_max"]), cyclic_on_upper=bool(meta["cyclic_on_upper"]),
                servo_bandwidth=float(meta["servo_bandwidth"]),
            )
        except KeyError as exc:
            raise HoverModelError(f"{where}: missing field {exc}") from None
        except (TypeError, ValueError, IndexError) as exc:
            raise HoverModelError(f"{where}: malformed field ({exc})") from None
        n = len(states)
        if M.shape != (n, n) or F.shape != (n, n) or G.shape != (n, len(inputs)) or len(inputs) != 4:
            raise HoverModelError(f"{where}: matrix shapes do not match the state and input lists")
        if fields["inertia"].shape != (3,) or fields["u_trim"].shape != (4,):
            raise HoverModelError(f"{where}: autopilot.inertia needs 3 values and autopilot.u_trim 4")
        scalars = [fields["mass"], fields["gravity"], *fields["collective_limits"], fields["cyclic_limit"],
                   fields["servo_bandwidth"]]
        if not all(np.all(np.isfinite(a)) for a in (M, F, G, fields["inertia"], fields["u_trim"], scalars)):
            raise HoverModelError(f"{where}: non-finite values")
        if min(fields["mass"], fields["gravity"], fields["servo_bandwidth"], *fields["inertia"]) <= 0:
            raise HoverModelError(f"{where}: mass, gravity, inertia and servo bandwidth must be positive")
        for name in ("u", "v", "w", "phi", "theta", "psi", "p", "q", "r"):
            if name not in states:
                raise HoverModelError(f"{where}: state {name!r} missing")
        if not np.linalg.cond(M) < 1e12:
            raise HoverModelError(f"{where}: M is singular")
        A = np.linalg.solve(M, F)
        B = np.linalg.solve(M, G)
        if not (np.all(np.isfinite(A)) and np.all(np.isfinite(B))):
            raise HoverModelError(f"{where}: M^-1 F or M^-1 G overflows")
        return cls(vehicle=vehicle, states=states, inputs=inputs, A=A, B=B, **fields)

    @classmethod
    def load(cls, vehicle: str = "ingenuity", path: str | Path | None = None, flapping: bool = False) -> HoverModel:
        """The shipped model of ``vehicle`` (``flapping``: the 13-state design model), or the file ``path``."""
        if path is None:
            path = shipped_path(vehicle, flapping)
        try:
            data = json.loads(Path(path).read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise HoverModelError(f"cannot read hover model {path}: {exc}") from None
        return cls.from_dict(data, vehicle)


def shipped_path(vehicle: str, flapping: bool = False) -> Path:
    """Path of a shipped model file: ``<vehicle>_hover.json`` or ``<vehicle>_hover_flapping.json``."""
    if vehicle not in VEHICLES:
        raise HoverModelError(f"no shipped hover model for vehicle {vehicle!r} (have: {', '.join(VEHICLES)})")
    return DATA_DIR / f"{vehicle}_hover{'_flapping' if flapping else ''}.json"
