"""
Make a drive look like another vehicle's: an IMU mounted otherwise, no GPS velocity.

For tests and benchmarks of what the package takes as it comes (issue 13): the same drive with
the IMU turned (z down, y up, tilted), its specific force included, or without GPS velocity,
written with driver-style names by ``bags.write_samples_bag(topics=...)``.
"""

import math
from typing import Iterable, Iterator, Sequence

import numpy as np

from riss_kfpci.core.constants import NS_PER_S
from riss_kfpci.core.constants import STANDARD_GRAVITY_MPS2 as GRAVITY_MPS2
from riss_kfpci.core.samples import GnssVelocity, GyroSample, Sample, SpeedSample
from riss_kfpci.io.bags import TopicNames

DRIVER_TOPICS = TopicNames(imu='/imu/data_raw', speed='/odom', gps_fix='/fix',
                           gps_vel='/fix_velocity')  # an IMU driver, wheel odometry, nmea/ublox


def mount_rotation(roll_rad: float, pitch_rad: float, yaw_rad: float) -> np.ndarray:
    """R = Rz(yaw) Ry(pitch) Rx(roll), IMU frame -> vehicle frame; exact zeros kept exact."""
    cr, sr, cp, sp, cy, sy = (math.cos(roll_rad), math.sin(roll_rad), math.cos(pitch_rad),
                              math.sin(pitch_rad), math.cos(yaw_rad), math.sin(yaw_rad))
    rx = np.array([[1.0, 0.0, 0.0], [0.0, cr, -sr], [0.0, sr, cr]])
    ry = np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])
    rz = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
    rotation = rz @ ry @ rx
    rotation[np.abs(rotation) < 1e-12] = 0.0  # sin(pi) is 1.2e-16: an axis swap stays a swap
    return rotation


def specific_force(samples: Sequence[Sample]) -> dict[int, tuple[float, float, float]]:
    """
    The vehicle-frame specific force at each gyro stamp, for samples that have none.

    f = (dv/dt, v w_z, g) (forward, left, up; REP-103): the odometer's acceleration, the
    centripetal acceleration of the turn, and gravity's reaction. At rest it is (0, 0, g).
    """
    speeds = sorted((s.stamp_ns, s.speed_mps) for s in samples if isinstance(s, SpeedSample))
    if not speeds:
        raise ValueError('no odometer speed: the specific force needs it')
    speed_ns = np.array([ns for ns, _ in speeds], dtype=float)
    speed_mps = np.array([v for _, v in speeds])
    accel_mps2 = np.gradient(speed_mps, speed_ns / NS_PER_S) if len(speeds) > 1 else [0.0]
    out = {}
    for sample in samples:
        if isinstance(sample, GyroSample):
            speed = float(np.interp(sample.stamp_ns, speed_ns, speed_mps))
            accel = float(np.interp(sample.stamp_ns, speed_ns, accel_mps2))
            out[sample.stamp_ns] = (accel, speed * sample.rate_z_radps, GRAVITY_MPS2)
    return out


def remount_imu(samples: Sequence[Sample], roll_rad: float, pitch_rad: float,
                yaw_rad: float = 0.0) -> list[Sample]:
    """
    The samples of the same drive with the IMU mounted by (roll, pitch, yaw) in the vehicle.

    Rates and specific force in the IMU frame: w_imu = R^T w, f_imu = R^T f. A sample without a
    specific force gets the vehicle's (``specific_force``).
    """
    rotation_t = mount_rotation(roll_rad, pitch_rad, yaw_rad).T
    synthetic = None
    out: list[Sample] = []
    for sample in samples:
        if not isinstance(sample, GyroSample):
            out.append(sample)
            continue
        force = (sample.accel_x_mps2, sample.accel_y_mps2, sample.accel_z_mps2)
        if not all(math.isfinite(f) for f in force):
            synthetic = synthetic if synthetic is not None else specific_force(samples)
            force = synthetic[sample.stamp_ns]
        rate = rotation_t @ np.array((sample.rate_x_radps, sample.rate_y_radps,
                                      sample.rate_z_radps))
        accel = rotation_t @ np.array(force)
        out.append(GyroSample(sample.stamp_ns, float(rate[2]), float(rate[0]), float(rate[1]),
                              float(accel[0]), float(accel[1]), float(accel[2])))
    return out


def without_gnss_velocity(samples: Iterable[Sample]) -> Iterator[Sample]:
    """The samples without GPS velocity (a receiver or driver that publishes none)."""
    return (s for s in samples if not isinstance(s, GnssVelocity))
