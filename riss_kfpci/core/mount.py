"""
The IMU mount: which axis of the IMU is the vehicle's up, and the yaw rate about it.

The yaw rate the mechanization needs is the angular velocity about the vehicle's vertical
axis, w_up = u . w, with u the vehicle's up direction in the IMU frame (a unit vector) and w
the IMU's angular velocity. u comes from, in this order of precedence:

- a known mount: the IMU's roll and pitch in the vehicle frame (a static transform
  base_link <- imu, R = Rz(yaw) Ry(pitch) Rx(roll) as in ROS), u = R^T e_z, the third row of
  R; yaw about the vertical does not change it;
- gravity: at rest the specific force is f = -g, i.e. +9.8 m/s^2 along up (REP-145), so
  u = mean(f) / |mean(f)| over samples at rest (once at rest for a second), or over all
  samples while the vehicle has not stopped yet (its accelerations average out against gravity);
- else the IMU's z axis (REP-145: the IMU is mounted z up).

A detected u within ``AXIS_SNAP_RAD`` of an IMU axis is taken as that axis: the at-rest mean
holds the sensor's noise and the slope the vehicle stands on, not the mount.
"""

import enum
import math
from typing import NamedTuple

from riss_kfpci.core.samples import GyroSample

AXIS_SNAP_RAD = math.radians(2.0)
MIN_GRAVITY_MPS2 = 5.0       # a mean specific force below this says nothing about gravity
MAX_GRAVITY_MPS2 = 15.0
REST_DETECTION_S = 2.0       # this much IMU time at rest fixes the up direction
MIN_REST_S = 1.0             # the at-rest mean is used from this much time at rest on
MOVING_DETECTION_S = 60.0    # as does this much time in motion when the vehicle never stops
REESTIMATE_EVERY = 16        # samples between estimates while detecting
GIVE_UP_SAMPLES = 100        # samples without a specific force: the IMU publishes none
AXIS_NAMES = ('x', 'y', 'z')


class MountSource(enum.Enum):
    """Where the up direction in use comes from."""

    ASSUMED = 'assumed'       # nothing known: the IMU's z axis
    PARAMETER = 'parameter'   # the mount parameters (or a TF lookup)
    DETECTING = 'detecting'   # from gravity, not settled yet
    GRAVITY = 'gravity'       # from gravity, settled


class UpAxis(NamedTuple):
    """The vehicle's up direction in the IMU frame (a unit vector)."""

    x: float
    y: float
    z: float

    def describe(self) -> str:
        """'+z', '-y' for an IMU axis; the components otherwise."""
        for index, component in enumerate(self):
            if abs(component) == 1.0:
                return f'{"+" if component > 0 else "-"}{AXIS_NAMES[index]}'
        return f'({self.x:.3f}, {self.y:.3f}, {self.z:.3f})'


Z_UP = UpAxis(0.0, 0.0, 1.0)


def up_from_rpy(roll_rad: float, pitch_rad: float) -> UpAxis:
    """The up of the mount R = Rz(yaw) Ry(pitch) Rx(roll): u = R^T e_z, the third row of R."""
    cos_pitch = math.cos(pitch_rad)
    return snap(UpAxis(-math.sin(pitch_rad), math.sin(roll_rad) * cos_pitch,
                       math.cos(roll_rad) * cos_pitch), 1e-12)


def up_from_quaternion(x: float, y: float, z: float, w: float) -> UpAxis:
    """The up of a mount base_link <- imu given as a quaternion: u = R^T e_z, R's third row."""
    norm = math.sqrt(x * x + y * y + z * z + w * w)
    if not (math.isfinite(norm) and norm > 0.0):
        raise ValueError('the mount quaternion is not a rotation')
    x, y, z, w = x / norm, y / norm, z / norm, w / norm
    return snap(UpAxis(2.0 * (x * z - w * y), 2.0 * (y * z + w * x),
                       1.0 - 2.0 * (x * x + y * y)), 1e-12)


def snap(up: UpAxis, tolerance_rad: float = AXIS_SNAP_RAD) -> UpAxis:
    """The nearest IMU axis when ``up`` is within ``tolerance_rad`` of it, else ``up``."""
    index = max(range(3), key=lambda i: abs(up[i]))
    if abs(up[index]) >= math.cos(tolerance_rad):
        axis = [0.0, 0.0, 0.0]
        axis[index] = math.copysign(1.0, up[index])
        return UpAxis(*axis)
    return up


class ImuMount:
    """
    The up direction in use and the yaw rate of an IMU sample about it.

    :param known: the up direction from the mount parameters or TF; None to detect it from
        gravity (samples with a specific force), or to assume z up.
    """

    def __init__(self, known: UpAxis | None = None):
        self.up = known or Z_UP
        self.source = MountSource.PARAMETER if known is not None else MountSource.ASSUMED
        self._set_rate(self.up)
        self._sum_moving = [0.0, 0.0, 0.0]
        self._sum_rest = [0.0, 0.0, 0.0]
        self._time_moving_s = 0.0
        self._time_rest_s = 0.0
        self._since_estimate = 0
        self._without_force = 0
        # Whether ``observe`` still has something to learn (a plain attribute: read per sample).
        self.detecting = known is None

    def set_known(self, up: UpAxis) -> None:
        """Use a mount found later (a TF lookup); detection stops."""
        self.up = up
        self.source = MountSource.PARAMETER
        self.detecting = False
        self._set_rate(up)

    def describe(self) -> str:
        """The up axis in use and where it comes from, for logs and diagnostics."""
        return f'up = {self.up.describe()} in the IMU frame ({self.source.value})'

    def observe(self, sample: GyroSample, dt_s: float, at_rest: bool) -> bool:
        """
        Learn the up direction from the specific force of a sample (while ``detecting``).

        :return: True when the up direction in use changed.
        """
        ax, ay, az = sample.accel_x_mps2, sample.accel_y_mps2, sample.accel_z_mps2
        if not (math.isfinite(ax) and math.isfinite(ay) and math.isfinite(az)):
            self._without_force += 1
            if self._without_force >= GIVE_UP_SAMPLES and self.source is MountSource.ASSUMED:
                self.detecting = False  # no linear_acceleration published: z up assumed
            return False
        sums = self._sum_rest if at_rest else self._sum_moving
        sums[0] += ax * dt_s
        sums[1] += ay * dt_s
        sums[2] += az * dt_s
        if at_rest:
            self._time_rest_s += dt_s
        else:
            self._time_moving_s += dt_s
        self._since_estimate += 1
        settled = (self._time_rest_s >= REST_DETECTION_S
                   or self._time_moving_s >= MOVING_DETECTION_S)
        if self._since_estimate < REESTIMATE_EVERY and not settled:
            return False
        self._since_estimate = 0
        return self._estimate(settled)

    def _estimate(self, settled: bool) -> bool:
        if self._time_rest_s >= MIN_REST_S:
            total, time_s = self._sum_rest, self._time_rest_s
        else:  # a moment at rest (an odometer reading zero as the car sets off) is not rest
            total = [a + b for a, b in zip(self._sum_moving, self._sum_rest)]
            time_s = self._time_moving_s + self._time_rest_s
        mean = [component / time_s for component in total]
        norm = math.sqrt(mean[0] ** 2 + mean[1] ** 2 + mean[2] ** 2)
        if not MIN_GRAVITY_MPS2 <= norm <= MAX_GRAVITY_MPS2:
            # Not a specific force at rest (a zero-filled field): keep what is in use.
            self.detecting = not settled
            return False
        up = snap(UpAxis(mean[0] / norm, mean[1] / norm, mean[2] / norm))
        self.source = MountSource.GRAVITY if settled else MountSource.DETECTING
        self.detecting = not settled
        changed = up != self.up
        self.up = up
        self._set_rate(up)
        return changed

    def _set_rate(self, up: UpAxis) -> None:
        """Pick the yaw rate's form: one component for an IMU axis, the projection otherwise."""
        self._axis: tuple[str, float] | None = None
        for index, component in enumerate(up):
            if abs(component) == 1.0:
                self._axis = (f'rate_{AXIS_NAMES[index]}_radps', component)
        self._ux, self._uy, self._uz = up

    def yaw_rate(self, sample: GyroSample) -> float:
        """The yaw rate w_up = u . w (rad/s, counter-clockwise about up positive)."""
        axis = self._axis
        if axis is not None:
            name, sign = axis
            if name == 'rate_z_radps':
                return sample.rate_z_radps * sign
            return getattr(sample, name) * sign
        return (self._ux * sample.rate_x_radps + self._uy * sample.rate_y_radps
                + self._uz * sample.rate_z_radps)
