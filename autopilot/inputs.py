"""The flight software's sensor inputs: the one interface the simulator's sensors and links produce.

These are the autopilot's public input messages (as uORB topics are PX4's): the simulator's sensor models
(``sitl.sensors``) return them, the HIL link carries them as MAVLink and decodes back into them, and the
flight core (``autopilot.core``) consumes them.  Nothing else of the autopilot is visible to the simulator.

Conventions at this boundary (the same as everywhere in the project):

- time: ``t_us`` is simulation time in integer microseconds since the run started (the HIL link's
  ``time_usec``).  For the camera it is the *capture* time (mid-exposure) as stamped by the camera pipeline,
  which may be wrong (Ingenuity's sixth flight); the sample reaches the flight software later.
- body frame FRD at the IMU / sensor; world frame NED; SI units; radians.
- values are float32-representable (every float here has been rounded through float32 by the sensor
  model), because the MAVLink HIL messages carry float32: an in-process run and a two-process run then see
  bit-identical inputs.
- tuples, not arrays: these are created hundreds of times per simulated second.
"""

from __future__ import annotations

from typing import NamedTuple


class ImuSample(NamedTuple):
    """One IMU sample (500 Hz).  ``gyro`` body rates (rad/s, FRD); ``accel`` specific force (m/s^2, FRD:
    about (0, 0, -g) resting level).  Both as measured (bias, noise, scale factor, saturation included)."""

    t_us: int
    gyro: tuple[float, float, float]
    accel: tuple[float, float, float]


class RangeSample(NamedTuple):
    """Laser rangefinder along the body's down axis (m).  ``distance_m`` is NaN when there is no return
    (dropout, or ground beyond ``max_m``)."""

    t_us: int
    distance_m: float
    min_m: float
    max_m: float


class FlowSample(NamedTuple):
    """Navigation-camera optical flow, integrated over one frame interval (PX4/MAVLink HIL_OPTICAL_FLOW).

    ``flow_x``/``flow_y`` (rad): image flow integrated over ``integration_us``, in the MAVLink convention: a
    right-handed rotation of the camera about body x (resp. y) gives positive flow about that axis, and
    linear motion along +body y gives negative ``flow_x`` (motion along +body x gives positive ``flow_y``).
    ``gyro_x/y/z`` (rad): the camera pipeline's integrated body rates over the same interval (derotation).
    ``quality`` 0..255 (0 = no usable features: the flow values are then meaningless); ``distance_m`` -1 if
    unknown.  ``t_us`` is the capture time at the end of the interval as stamped by the pipeline."""

    t_us: int
    integration_us: int
    flow_x: float
    flow_y: float
    gyro_x: float
    gyro_y: float
    gyro_z: float
    quality: int
    distance_m: float


class TiltSample(NamedTuple):
    """Two-axis inclinometer (rad): roll and pitch of the body relative to the local level.  ``valid`` only
    on the ground (the instrument is a static tilt sensor: any acceleration corrupts it)."""

    t_us: int
    roll: float
    pitch: float
    valid: bool


class TruthSample(NamedTuple):
    """Ground truth (for ``--feedback truth`` and the flight record only; the estimator never sees it).

    ``position`` NED (m) of the centre of mass from home; ``velocity`` NED (m/s); ``quaternion`` (w, x, y, z)
    body FRD -> NED; ``rates`` body FRD (rad/s).  float32-rounded like the other inputs."""

    t_us: int
    position: tuple[float, float, float]
    velocity: tuple[float, float, float]
    quaternion: tuple[float, float, float, float]
    rates: tuple[float, float, float]


Sample = ImuSample | RangeSample | FlowSample | TiltSample
