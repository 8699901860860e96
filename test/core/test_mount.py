"""Tests of the IMU mount: the up axis from the mount angles, a quaternion and gravity."""

import math

import numpy as np
import pytest

from riss_kfpci.core.mount import (
    ImuMount,
    MountSource,
    REST_DETECTION_S,
    up_from_quaternion,
    up_from_rpy,
    UpAxis,
    Z_UP,
)
from riss_kfpci.core.samples import GyroSample
from riss_kfpci.io.foreign import mount_rotation

G = 9.80665


def imu_sample(rotation: np.ndarray, yaw_rate: float, force=(0.0, 0.0, G),
               stamp_ns: int = 0) -> GyroSample:
    """The sample of an IMU mounted by ``rotation`` on a vehicle turning at ``yaw_rate``."""
    w = rotation.T @ np.array([0.0, 0.0, yaw_rate])
    f = rotation.T @ np.array(force)
    return GyroSample(stamp_ns, float(w[2]), float(w[0]), float(w[1]), float(f[0]),
                      float(f[1]), float(f[2]))


@pytest.mark.parametrize('rpy_deg', [(0, 0, 0), (180, 0, 0), (90, 0, 0), (-90, 0, 0),
                                     (0, 90, 30), (10, 0, 0), (-5, 12, 170), (33, -47, -80)])
def test_the_mount_angles_give_the_yaw_rate_of_the_vehicle(rpy_deg):
    roll, pitch, yaw = (math.radians(a) for a in rpy_deg)
    mount = ImuMount(up_from_rpy(roll, pitch))
    rotation = mount_rotation(roll, pitch, yaw)
    assert mount.source is MountSource.PARAMETER and not mount.detecting
    assert mount.yaw_rate(imu_sample(rotation, 0.3)) == pytest.approx(0.3, abs=1e-12)
    assert np.allclose(mount.up, rotation[2])  # the third row of R


def test_axis_swaps_are_exact_and_read_one_component():
    z_down = ImuMount(up_from_rpy(math.pi, 0.0))
    assert z_down.up == UpAxis(0.0, 0.0, -1.0)
    sample = GyroSample(0, -0.123456789, math.nan, math.nan)  # x and y not read
    assert z_down.yaw_rate(sample) == 0.123456789
    y_up = ImuMount(up_from_rpy(math.pi / 2, 0.0))
    assert y_up.up == UpAxis(0.0, 1.0, 0.0)
    assert y_up.yaw_rate(GyroSample(0, math.nan, math.nan, 0.25)) == 0.25


def test_a_quaternion_gives_the_same_up_as_the_angles():
    roll, pitch, yaw = 0.3, -0.2, 1.1
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    q = (sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy,
         cr * cp * sy - sr * sp * cy, cr * cp * cy + sr * sp * sy)  # (x, y, z, w), ROS rpy
    assert np.allclose(up_from_quaternion(*q), up_from_rpy(roll, pitch))
    assert up_from_quaternion(0.0, 0.0, 0.0, 2.0) == Z_UP  # normalized
    with pytest.raises(ValueError):
        up_from_quaternion(0.0, 0.0, 0.0, 0.0)


@pytest.mark.parametrize('rpy_deg', [(180, 0, 0), (-90, 0, 0), (0, 90, 0), (10, 0, 0),
                                     (7, -8, 40)])
def test_gravity_at_rest_gives_the_up_axis(rpy_deg):
    """Two seconds at rest settle the up direction; the yaw rate is then the vehicle's."""
    rotation = mount_rotation(*(math.radians(a) for a in rpy_deg))
    mount = ImuMount()
    assert mount.detecting and mount.source is MountSource.ASSUMED
    dt_s = 0.01
    for i in range(int(REST_DETECTION_S / dt_s) + 1):
        mount.observe(imu_sample(rotation, 0.0, stamp_ns=i), dt_s, at_rest=True)
    assert mount.source is MountSource.GRAVITY and not mount.detecting
    assert np.allclose(mount.up, rotation[2], atol=1e-12)
    assert mount.yaw_rate(imu_sample(rotation, -0.4)) == pytest.approx(-0.4, abs=1e-12)
    assert 'gravity' in mount.describe()


def test_in_motion_the_mean_specific_force_gives_the_up_axis_and_snaps_to_an_axis():
    """A vehicle that never stops: its accelerations average out; 1 deg off an axis snaps."""
    rotation = mount_rotation(math.radians(90.0), math.radians(1.0), 0.0)
    mount = ImuMount()
    rng = np.random.default_rng(3)
    for i in range(2000):
        force = (rng.normal(0.0, 1.0), rng.normal(0.0, 1.0), G)
        mount.observe(imu_sample(rotation, 0.0, force, i), 0.01, at_rest=False)
    assert mount.source is MountSource.DETECTING and mount.up == UpAxis(0.0, 1.0, 0.0)


def test_an_imu_without_specific_force_stays_z_up_and_stops_looking():
    mount = ImuMount()
    for i in range(200):
        mount.observe(GyroSample(i, 0.1), 0.01, at_rest=True)
    assert not mount.detecting and mount.source is MountSource.ASSUMED and mount.up == Z_UP
    zero_filled = ImuMount()
    for i in range(300):
        zero_filled.observe(GyroSample(i, 0.1, 0.0, 0.0, 0.0, 0.0, 0.0), 0.01, at_rest=True)
    assert zero_filled.up == Z_UP and not zero_filled.detecting


def test_a_mount_found_later_replaces_the_detection():
    mount = ImuMount()
    mount.set_known(UpAxis(0.0, 0.0, -1.0))
    assert not mount.detecting and mount.source is MountSource.PARAMETER
    assert mount.yaw_rate(GyroSample(0, 0.2)) == -0.2
