"""
NavINST Kingston 2008-06-23 .mat files -> an input bag for the engine, with the reference track.

Topics written (``bags.TopicNames`` defaults):

- /imu/data, sensor_msgs/Imu at 10 Hz from ``f_w_IMSseconds_dt.mat``: body axes converted from
  the dataset's (x right, y forward, z up) to REP-103 (x forward, y left, z up):
  (x, y, z)_ros = (y, -x, z); so angular_velocity.z = w.z, the vertical gyro (optionally with
  seeded ``gyro_errors`` added); no orientation (orientation_covariance[0] = -1);
- /vehicle/speed, geometry_msgs/TwistStamped at 1 Hz: the measured OBD-II CarChip_Speed_1HZ (not
  the 10/20 Hz interpolations);
- /gps/fix, sensor_msgs/NavSatFix at 1 Hz from BESTGPSPOS: STATUS_FIX, covariance
  DIAGONAL_KNOWN from the reported Long/Lat/Alt stds (ENU order);
- /gps/vel, geometry_msgs/TwistWithCovarianceStamped at 1 Hz: ENU (BGV_ve, BGV_vn), covariance
  unknown (all zeros); BGV_az is not used (a few values above 360 are artefacts);
- /reference/fix (NavSatFix) and /reference/odometry (nav_msgs/Odometry: ENU position around
  the first reference fix, the INS azimuth as orientation, velocity in the body frame) at 1 Hz
  from INSPVA (SPAN, tactical-grade IMU + GPS): ground truth for evaluation only.

Stamps: GPS seconds of week 1485 -> UTC: 1980-01-06 epoch + week + seconds - 14 leap seconds
(GPS - UTC in 2008), rounded to the microsecond. Rows with a non-finite value are skipped and
counted per file.
"""

from dataclasses import dataclass
import heapq
import logging
import math
from pathlib import Path
from typing import Any, Iterator

import numpy as np
from numpy.typing import ArrayLike
import scipy.io

from riss_kfpci.core.earth import LocalTangentPlane
from riss_kfpci.core.samples import GnssVelocity, ReferencePose, SpeedSample, TemperatureSample
from riss_kfpci.io import bags
from riss_kfpci.io.gyro_errors import (
    check_profile,
    ERROR_TERMS,
    gyro_error_components,
    imu_temperature_c,
)
from riss_kfpci.io.messages import (
    gnss_velocity_spec,
    imu_spec,
    navsatfix_spec,
    speed_spec,
    temperature_spec,
)
from riss_kfpci.io.msgtypes import STATUS_FIX

_LOG = logging.getLogger(__name__)

GPS_EPOCH_UNIX_S = 315_964_800  # 1980-01-06 00:00:00 UTC
SECONDS_PER_WEEK = 604_800
KINGSTON_GPS_WEEK = 1485
GPS_UTC_LEAP_S_2008 = 14

FILES = {
    'imu': 'f_w_IMSseconds_dt.mat',
    'speed': 'OBDII_Speed/CarChip_Speed_interpolated.mat',
    'gps_fix': 'rover/Mat/BESTGPSPOS.mat',
    'gps_vel': 'rover/Mat/BESTGPSVEL.mat',
    'reference': 'rover/Mat/INSPVA.mat',
}


class NavinstError(Exception):
    """The dataset directory lacks a file or a variable, or holds no usable rows."""


@dataclass(frozen=True)
class NavinstData:
    """The finite rows of the five files; times in GPS seconds of week, angles in degrees."""

    imu_sow: np.ndarray
    gyro_radps: np.ndarray      # (N, 3) REP-103 body axes
    accel_mps2: np.ndarray      # (N, 3) REP-103 body axes
    speed_sow: np.ndarray
    speed_mps: np.ndarray
    gps_sow: np.ndarray
    gps_lat_deg: np.ndarray
    gps_lon_deg: np.ndarray
    gps_alt_m: np.ndarray
    gps_std_enu_m: np.ndarray   # (N, 3) east (Long), north (Lat), up (Alt)
    vel_sow: np.ndarray
    vel_enu_mps: np.ndarray     # (N, 2)
    ref_sow: np.ndarray
    ref_lat_deg: np.ndarray
    ref_lon_deg: np.ndarray
    ref_alt_m: np.ndarray
    ref_vel_enu_mps: np.ndarray  # (N, 2)
    ref_azimuth_deg: np.ndarray
    skipped_rows: dict[str, int]


@dataclass(frozen=True)
class ImportSummary:
    """What ``import_navinst`` wrote."""

    out_path: Path
    messages: dict[str, int]
    skipped_rows: dict[str, int]
    gyro_errors: str
    seed: int
    gyro_error_terms: tuple[str, ...]
    start_ns: int
    end_ns: int


def gps_to_unix_ns(seconds_of_week: ArrayLike, week: int = KINGSTON_GPS_WEEK,
                   leap_s: int = GPS_UTC_LEAP_S_2008) -> np.ndarray:
    """GPS seconds of week -> UTC Unix time (int64 ns), rounded to the microsecond."""
    us = np.round(np.asarray(seconds_of_week, dtype=np.float64) * 1e6).astype(np.int64)
    offset_s = GPS_EPOCH_UNIX_S + week * SECONDS_PER_WEEK - leap_s
    return (us + offset_s * 1_000_000) * 1000


def _load(directory: Path, key: str) -> dict[str, Any]:
    path = directory / FILES[key]
    try:
        return scipy.io.loadmat(path, squeeze_me=True, struct_as_record=False)
    except OSError as err:
        if err.errno is not None:  # the file system's; scipy's own OSErrors have none
            raise NavinstError(f'cannot read {path}: {err.strerror}') from None
        raise NavinstError(f'{path}: not a readable .mat file (damaged?): {err}') from None
    except Exception as err:  # scipy raises many unrelated types for a damaged .mat file
        raise NavinstError(f'{path}: not a readable .mat file (damaged?): '
                           f'{type(err).__name__}: {err}') from None


def _columns(mat: dict[str, Any], names: list[str], file: str) -> list[np.ndarray]:
    out = []
    for name in names:
        obj: Any = mat  # the loadmat dict, then its nested structs
        for part in name.split('.'):
            try:
                obj = obj[part] if isinstance(obj, dict) else getattr(obj, part)
            except (KeyError, AttributeError):
                raise NavinstError(f'{file}: no variable {name!r}') from None
        out.append(np.asarray(obj, dtype=np.float64).ravel())
    if len({c.size for c in out}) != 1:
        raise NavinstError(f'{file}: {", ".join(names)} differ in length')
    return out


def _finite_rows(columns: list[np.ndarray], key: str,
                 skipped: dict[str, int]) -> list[np.ndarray]:
    keep = np.all(np.isfinite(np.vstack(columns)), axis=0)
    skipped[key] = int(np.count_nonzero(~keep))
    if not keep.any():
        raise NavinstError(f'{FILES[key]}: no finite rows')
    return [c[keep] for c in columns]


def load_navinst(directory: Path | str) -> NavinstData:
    """Load the five .mat files (see the module docstring); NavinstError names what is missing."""
    root = Path(directory)
    if not root.is_dir():
        raise NavinstError(f'{root}: not a directory')
    missing = [name for name in FILES.values() if not (root / name).is_file()]
    if missing:
        raise NavinstError(f'{root}: missing {", ".join(missing)}')
    mats = {key: _load(root, key) for key in FILES}
    skipped: dict[str, int] = {}
    t, wx, wy, wz, fx, fy, fz = _finite_rows(_columns(
        mats['imu'], ['IMU_second', 'w.x', 'w.y', 'w.z', 'f.x', 'f.y', 'f.z'], FILES['imu']),
        'imu', skipped)
    st, sv = _finite_rows(_columns(
        mats['speed'], ['CarChip_second_1HZ', 'CarChip_Speed_1HZ'], FILES['speed']),
        'speed', skipped)
    gt, glat, glon, galt, slat, slon, salt = _finite_rows(_columns(
        mats['gps_fix'], ['BGP_second', 'BGP_Lat', 'BGP_Long', 'BGP_Alt', 'BGP_Lat_std',
                          'BGP_Long_std', 'BGP_Alt_std'], FILES['gps_fix']), 'gps_fix', skipped)
    vt, ve, vn = _finite_rows(_columns(
        mats['gps_vel'], ['BGV_second', 'BGV_ve', 'BGV_vn'], FILES['gps_vel']), 'gps_vel',
        skipped)
    rt, rlat, rlon, ralt, rve, rvn, raz = _finite_rows(_columns(
        mats['reference'], ['INS_second', 'INS_Lat', 'INS_Long', 'INS_Alt', 'INS_ve', 'INS_vn',
                            'INS_Azi'], FILES['reference']), 'reference', skipped)
    return NavinstData(
        imu_sow=t, gyro_radps=np.column_stack((wy, -wx, wz)),
        accel_mps2=np.column_stack((fy, -fx, fz)),
        speed_sow=st, speed_mps=sv,
        gps_sow=gt, gps_lat_deg=glat, gps_lon_deg=glon, gps_alt_m=galt,
        gps_std_enu_m=np.column_stack((slon, slat, salt)),
        vel_sow=vt, vel_enu_mps=np.column_stack((ve, vn)),
        ref_sow=rt, ref_lat_deg=rlat, ref_lon_deg=rlon, ref_alt_m=ralt,
        ref_vel_enu_mps=np.column_stack((rve, rvn)), ref_azimuth_deg=raz,
        skipped_rows=skipped)


def reference_poses(data: NavinstData) -> list[ReferencePose]:
    """Return the INSPVA reference as ReferencePose (azimuth clockwise from north)."""
    stamps = gps_to_unix_ns(data.ref_sow)
    return [ReferencePose(int(s), math.radians(lat), math.radians(lon), float(alt),
                          math.radians(az) % (2.0 * math.pi))
            for s, lat, lon, alt, az in zip(stamps, data.ref_lat_deg, data.ref_lon_deg,
                                            data.ref_alt_m, data.ref_azimuth_deg)]


def _imu_records(data: NavinstData, rates: np.ndarray, topic: str) -> Iterator[bags.BagRecord]:
    for stamp, w, f in zip(gps_to_unix_ns(data.imu_sow), rates, data.accel_mps2):
        yield bags.BagRecord(topic, imu_spec(int(stamp), w, f), int(stamp))


def _temperature_records(data: NavinstData, thermal_drift_radps: np.ndarray, seed: int,
                         topic: str) -> Iterator[bags.BagRecord]:
    """The IMU temperature at 1 Hz that drives the profile's thermal drift (gyro_errors)."""
    t_s = np.arange(float(data.imu_sow[0]), float(data.imu_sow[-1]), 1.0)
    celsius = imu_temperature_c(t_s, data.imu_sow, thermal_drift_radps,
                                np.random.default_rng([seed, 2]))
    for stamp, value in zip(gps_to_unix_ns(t_s), celsius):
        sample = TemperatureSample(int(stamp), float(value))
        yield bags.BagRecord(topic, temperature_spec(sample), int(stamp))


def _speed_records(data: NavinstData, topic: str) -> Iterator[bags.BagRecord]:
    for stamp, v in zip(gps_to_unix_ns(data.speed_sow), data.speed_mps):
        yield bags.BagRecord(topic, speed_spec(SpeedSample(int(stamp), float(v))),
                             int(stamp))


def _fix_records(data: NavinstData, topic: str) -> Iterator[bags.BagRecord]:
    for stamp, lat, lon, alt, std in zip(gps_to_unix_ns(data.gps_sow), data.gps_lat_deg,
                                         data.gps_lon_deg, data.gps_alt_m, data.gps_std_enu_m):
        std_east, std_north, std_up = map(float, std)
        spec = navsatfix_spec(int(stamp), math.radians(lat), math.radians(lon), float(alt),
                              STATUS_FIX, std_east, std_north, std_up)
        yield bags.BagRecord(topic, spec, int(stamp))


def _velocity_records(data: NavinstData, topic: str) -> Iterator[bags.BagRecord]:
    for stamp, (ve, vn) in zip(gps_to_unix_ns(data.vel_sow), data.vel_enu_mps):
        sample = GnssVelocity(int(stamp), float(ve), float(vn))
        yield bags.BagRecord(topic, gnss_velocity_spec(sample), int(stamp))


def import_navinst(directory: Path | str, out_path: Path | str, gyro_errors: str = 'none',
                   seed: int = 0, topics: bags.TopicNames = bags.TopicNames(),
                   storage: bags.BagFormat = bags.BagFormat.MCAP,
                   gyro_error_terms: tuple[str, ...] = ERROR_TERMS,
                   temperature: bool = False) -> ImportSummary:
    """
    Convert the dataset in ``directory`` to a new bag at ``out_path`` (see module docstring).

    ``gyro_error_terms``: the terms of the profile to add (all by default; a subset for ablations).
    ``temperature``: also the IMU temperature that drives the profile's thermal drift.
    """
    try:
        check_profile(gyro_errors, gyro_error_terms)
    except ValueError as error:
        raise NavinstError(str(error)) from None
    out = Path(out_path)
    if out.exists():
        raise bags.BagError(f'{out} exists already; not overwriting')
    _LOG.info('loading %s', directory)
    data = load_navinst(directory)
    if any(data.skipped_rows.values()):
        _LOG.warning('skipped non-finite rows: %s', data.skipped_rows)
    references = reference_poses(data)
    first = references[0]
    datum = LocalTangentPlane(first.lat_rad, first.lon_rad, first.alt_m)
    # REP-103 body axes: x forward, y left (the g-sensitivity's specific forces).
    errors = gyro_error_components(data.imu_sow, data.gyro_radps[:, 2], gyro_errors, seed,
                                   data.accel_mps2[:, 0], data.accel_mps2[:, 1])
    rates = data.gyro_radps.copy()
    rates[:, 2] += errors.sum_of(tuple(gyro_error_terms))
    streams = [
        _imu_records(data, rates, topics.imu),
        _speed_records(data, topics.speed),
        _fix_records(data, topics.gps_fix),
        _velocity_records(data, topics.gps_vel),
        bags.reference_records(references, topics, data.ref_vel_enu_mps, datum),
    ]
    if temperature:
        streams.append(_temperature_records(data, errors.thermal_drift_radps, seed,
                                            topics.temperature))
    _LOG.info('writing %s (gyro errors %s: %s, seed %d)', out, gyro_errors,
              ', '.join(gyro_error_terms), seed)
    counts = bags.write_records(out, heapq.merge(*streams, key=lambda r: r.log_time_ns),
                                storage)
    stamps = np.concatenate([gps_to_unix_ns(t) for t in (data.imu_sow, data.speed_sow,
                                                         data.gps_sow, data.vel_sow)])
    _LOG.info('wrote %s', ', '.join(f'{topic}: {n}' for topic, n in counts.items()))
    return ImportSummary(out, counts, data.skipped_rows, gyro_errors, seed,
                         tuple(gyro_error_terms), int(stamps.min()), int(stamps.max()))
