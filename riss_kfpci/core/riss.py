"""
2D RISS mechanization (paper section 2): one vertical gyro plus odometer speed.

Azimuth A (clockwise from north) from the gyro, compensated for the vertical Earth rate and the
transport rate; E/N velocity from the speed and azimuth; latitude/longitude integrated on the
WGS-84 ellipsoid. The step is pure: ``step(state, rate, speed, dt) -> state``.
"""

import math
from typing import NamedTuple

from riss_kfpci.core.earth import EARTH_RATE_RADPS, meridian_radius_m, normal_radius_m
from riss_kfpci.core.frames import wrap_two_pi


class RissState(NamedTuple):
    """Navigation state of one RISS mechanization (immutable; a new one per step)."""

    lat_rad: float
    lon_rad: float
    alt_m: float
    azimuth_rad: float
    v_east_mps: float = 0.0
    v_north_mps: float = 0.0


def azimuth_rate_radps(rate_z_radps: float, lat_rad: float, alt_m: float,
                       v_east_mps: float) -> float:
    """
    dA/dt from a z-up gyro rate (counter-clockwise positive).

    A_dot = -(w_z - w_ie sin(phi) - V_e tan(phi) / (R_N + h)): the gyro senses the Earth's
    rotation and the turn of the local-level frame, neither of which changes the azimuth.
    """
    earth_rate = EARTH_RATE_RADPS * math.sin(lat_rad)
    transport_rate = v_east_mps * math.tan(lat_rad) / (normal_radius_m(lat_rad) + alt_m)
    return -(rate_z_radps - earth_rate - transport_rate)


def step(state: RissState, rate_z_radps: float, speed_mps: float, dt_s: float,
         hold_heading: bool = False) -> RissState:
    """
    Advance the mechanization by ``dt_s``.

    :param rate_z_radps: gyro rate with the estimated bias removed (rad/s, z up).
    :param speed_mps: forward speed with the estimated scale factor applied (m/s).
    :param hold_heading: keep the azimuth (the vehicle is known to be stationary).
    """
    if hold_heading:
        azimuth_dot = 0.0
    else:
        azimuth_dot = azimuth_rate_radps(rate_z_radps, state.lat_rad, state.alt_m,
                                         state.v_east_mps)
    azimuth_mid = state.azimuth_rad + 0.5 * azimuth_dot * dt_s
    v_east = speed_mps * math.sin(azimuth_mid)
    v_north = speed_mps * math.cos(azimuth_mid)
    lat_dot = v_north / (meridian_radius_m(state.lat_rad) + state.alt_m)
    lat_mid = state.lat_rad + 0.5 * lat_dot * dt_s
    lon_dot = v_east / ((normal_radius_m(lat_mid) + state.alt_m) * math.cos(lat_mid))
    return RissState(state.lat_rad + lat_dot * dt_s,  # positional: the per-sample path
                     state.lon_rad + lon_dot * dt_s,
                     state.alt_m,
                     wrap_two_pi(state.azimuth_rad + azimuth_dot * dt_s),
                     v_east,
                     v_north)


def corrected(state: RissState, north_m: float, east_m: float, azimuth_rad: float) -> RissState:
    """
    Remove estimated errors (mechanization minus truth) from a state: the KF feedback.

    Pass plain floats (``ndarray.item``): the per-sample scalar maths that follows is several
    times slower on numpy scalars.
    """
    north_scale = meridian_radius_m(state.lat_rad) + state.alt_m
    east_scale = (normal_radius_m(state.lat_rad) + state.alt_m) * math.cos(state.lat_rad)
    azimuth = wrap_two_pi(state.azimuth_rad - azimuth_rad)
    speed = math.hypot(state.v_east_mps, state.v_north_mps)
    if state.v_east_mps * math.sin(state.azimuth_rad) + state.v_north_mps * math.cos(
            state.azimuth_rad) < 0.0:
        speed = -speed  # reversing: the velocity points against the heading
    return RissState(state.lat_rad - north_m / north_scale, state.lon_rad - east_m / east_scale,
                     state.alt_m, azimuth, speed * math.sin(azimuth), speed * math.cos(azimuth))
