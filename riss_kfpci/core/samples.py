"""
Sensor samples and navigation outputs exchanged between the core and its shells.

All times are integer nanoseconds from the message header stamp; angles in radians; SI units.
Unknown standard deviations are ``math.nan``.
"""

from dataclasses import dataclass
import enum
import math
from typing import NamedTuple


@dataclass(frozen=True)
class GyroSample:
    """
    IMU reading: angular velocity (rad/s) and specific force (m/s^2) in the IMU frame.

    The yaw rate is the angular velocity about the vehicle's up axis (``core.mount``): the z
    rate for an IMU mounted z up (REP-145). The specific force (``linear_acceleration``) is NaN
    when the IMU does not publish one; then the mount cannot be learnt from gravity.
    """

    stamp_ns: int
    rate_z_radps: float
    rate_x_radps: float = 0.0
    rate_y_radps: float = 0.0
    accel_x_mps2: float = math.nan
    accel_y_mps2: float = math.nan
    accel_z_mps2: float = math.nan


@dataclass(frozen=True)
class SpeedSample:
    """Forward vehicle speed from the odometer (OBD-II, wheel odometry); negative reversing."""

    stamp_ns: int
    speed_mps: float


@dataclass(frozen=True)
class GnssFix:
    """
    GPS position.

    ``status`` is the NavSatFix status (< 0: no fix). Standard deviations come from the
    receiver's covariance; ``math.nan`` when the receiver did not report one.
    """

    stamp_ns: int
    lat_rad: float
    lon_rad: float
    alt_m: float
    status: int = 0
    std_east_m: float = math.nan
    std_north_m: float = math.nan


@dataclass(frozen=True)
class GnssVelocity:
    """GPS velocity in the local ENU frame."""

    stamp_ns: int
    v_east_mps: float
    v_north_mps: float
    std_mps: float = math.nan


@dataclass(frozen=True)
class TemperatureSample:
    """The IMU's temperature (sensor_msgs/Temperature), deg C."""

    stamp_ns: int
    temperature_c: float


@dataclass(frozen=True)
class ReferencePose:
    """Ground-truth position (and azimuth, clockwise from north, where known) for evaluation."""

    stamp_ns: int
    lat_rad: float
    lon_rad: float
    alt_m: float = 0.0
    azimuth_rad: float = math.nan


Sample = GyroSample | SpeedSample | GnssFix | GnssVelocity | TemperatureSample

# The order of samples with equal stamps (that of core.constants.INPUT_ROLES): temperature,
# gyro, odometer, fix, velocity; the offline replay and the node release samples in (stamp,
# rank) order (a temperature first, so the gyro sample at its stamp is compensated with it).
TIE_RANK: dict[type, int] = {TemperatureSample: -1, GyroSample: 0, SpeedSample: 1, GnssFix: 2,
                             GnssVelocity: 3}


class NavMode(enum.Enum):
    """What drives the published solution."""

    INITIALIZING = 'initializing'
    GNSS = 'gnss'
    OUTAGE = 'outage'


class NavSolution(NamedTuple):
    """
    The fused navigation solution at one gyro sample.

    Position is geodetic; velocity ENU; azimuth clockwise from north. The covariance entries are
    1-sigma values in metres, metres per second and radians. (A NamedTuple: one is built per gyro
    sample, and a tuple is built in a fifth of the time of a frozen dataclass.)
    """

    stamp_ns: int
    lat_rad: float
    lon_rad: float
    alt_m: float
    v_east_mps: float
    v_north_mps: float
    azimuth_rad: float
    yaw_rate_radps: float
    std_east_m: float
    std_north_m: float
    std_velocity_mps: float
    std_azimuth_rad: float
    mode: NavMode
    stationary: bool = False
    pci_correction_rad: float = 0.0
