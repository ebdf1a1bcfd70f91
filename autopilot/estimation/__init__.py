"""Navigation filter: an error-state (multiplicative) EKF on the IMU, rangefinder, navigation camera and
inclinometer, after Ingenuity's MAVeN and PX4's EKF2.

State.  Nominal: position NED (m) and velocity NED (m/s) of the IMU point, attitude quaternion (w, x, y, z)
body FRD -> NED, gyro bias (rad/s), accelerometer bias (m/s^2).  Error state (15): dp, dv, dtheta (body
frame, ``q_true = q (x) Exp(dtheta)``), dbg, dba.  Quaternions are never subtracted: each update's dtheta
is injected multiplicatively and the covariance reset (``kernels.inject``).  Gravity is a constructor
argument (Mars 3.71 m/s^2); the ground is flat at z = 0 (the NED origin is home on the ground).  Outputs
are for the centre of mass (``EkfParams.imu_pos_*`` is the IMU's lever arm).

Timing (``filter.py``): IMU at 500 Hz accumulated into delta angles / velocities; the filter predicts at
100 Hz ``delay_horizon`` behind the newest IMU sample and fuses each measurement at its own time
(camera: middle of its claimed capture interval); a 500 Hz output predictor replays the stored IMU from
the filter state to now, giving the controllers position, velocity, attitude and rates (gyro - bias).

Aiding (``aiding/``, one module each, innovation / Jacobian / noise): rangefinder range along body down
to flat ground; optical flow (integrated, derotated with the filter's own gyro); inclinometer roll/pitch
and accelerometer leveling and zero velocity / zero rate while the flight software says "on the ground".
Each source is gated (per-axis sigma test) with reject counters and health flags; camera stamps are
checked for sequence, latency and consistency with the IMU (``timecheck.py``, Flight 6).

What is observable, and what is not:

- Roll and pitch: observable.  On the ground from the inclinometer and the accelerometer (which together
  also separate the horizontal accelerometer bias from tilt); in flight through the velocity aiding (a
  tilt error integrates into a velocity error that flow sees).
- Height above ground: observable from the rangefinder (flat-ground assumption); vertical accel bias too.
- Horizontal velocity: observable from flow x height (and zero-velocity on the ground).  Its noise grows
  with height, its scale error is the height error.
- Heading: NOT observable (no magnetometer, no landmarks; ``EstimatorStatus.heading_aided`` is False): it
  starts from the ``reset`` yaw and drifts with the residual yaw-rate bias.  That bias is observed only at rest
  on the ground (zero-rate aiding, and the alignment's mean gyro, whose own variance is its prior); in the air
  it is unobservable and moves only through correlations, which that prior keeps small.
- Horizontal position: NOT observable: it is integrated velocity and drifts (random walk of the velocity
  error plus heading error x distance flown), as Ingenuity's did.  Its variance grows without bound.
- Gyro bias x/y: observable in flight through attitude; z only on the ground.

API (the flight core's view): ``NavFilter(params, gravity)``, ``reset(t_us, position_ned, yaw)``,
``handle(sample)``, ``output() -> NavOutput``, ``status -> EstimatorStatus``, ``set_on_ground(bool)``,
``set_at_rest(bool)`` (disarmed on the ground: zero-rate aiding), ``set_camera_enabled(bool)``, ``time_checks`` (bool, default on).
``attach_record(record.FilterRecord())``: every input, fusion and state on record; ``replay.py`` runs a record
through the filter again (bit for bit); ``consistency.py``: NEES / NIS and the tilt / heading split against
the truth (the many-seed harness is bench/consistency.py; docs/estimation.md).
"""

from .filter import EstimatorError, NavFilter, NavOutput, quat_from_euler
from .health import EstimatorStatus, SourceStatus
from .params import EkfParamError, EkfParams
from .timecheck import TimeCheckStatus

__all__ = ["EkfParams", "EkfParamError", "EstimatorError", "EstimatorStatus", "NavFilter", "NavOutput",
           "SourceStatus", "TimeCheckStatus", "quat_from_euler"]
