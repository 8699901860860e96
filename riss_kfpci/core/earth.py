"""WGS-84 earth model: radii of curvature, Earth rate, geodetic <-> local ENU."""

from dataclasses import dataclass
from functools import cached_property
import math

import numpy as np
from numpy.typing import ArrayLike

SEMI_MAJOR_AXIS_M = 6378137.0
FLATTENING = 1.0 / 298.257223563
ECCENTRICITY_SQ = FLATTENING * (2.0 - FLATTENING)
EARTH_RATE_RADPS = 7.2921151467e-5


def meridian_radius_m(lat_rad: float) -> float:
    """R_M: meridian radius of curvature (paper eq. 2)."""
    s = math.sin(lat_rad)
    return SEMI_MAJOR_AXIS_M * (1.0 - ECCENTRICITY_SQ) / (1.0 - ECCENTRICITY_SQ * s * s) ** 1.5


def normal_radius_m(lat_rad: float) -> float:
    """R_N: normal (prime vertical) radius of curvature (paper eq. 2)."""
    s = math.sin(lat_rad)
    return SEMI_MAJOR_AXIS_M / math.sqrt(1.0 - ECCENTRICITY_SQ * s * s)


@dataclass(frozen=True)
class LocalTangentPlane:
    """
    A local ENU frame around a geodetic datum.

    Uses the curvilinear approximation east = (lon - lon0)(R_N + h) cos(lat0),
    north = (lat - lat0)(R_M + h): exact to millimetres within tens of kilometres, which
    covers a city drive, and the same metric the error-state filter uses.
    """

    lat0_rad: float
    lon0_rad: float
    alt0_m: float = 0.0

    @cached_property
    def _scales(self) -> tuple[float, float]:
        north_m_per_rad = meridian_radius_m(self.lat0_rad) + self.alt0_m
        east_m_per_rad = (normal_radius_m(self.lat0_rad) + self.alt0_m) * math.cos(self.lat0_rad)
        return east_m_per_rad, north_m_per_rad

    def point_to_enu(self, lat_rad: float, lon_rad: float,
                     alt_m: float) -> tuple[float, float, float]:
        """``to_enu`` of one point in plain floats (a solution per IMU sample: no numpy)."""
        east_scale, north_scale = self._scales
        return ((lon_rad - self.lon0_rad) * east_scale, (lat_rad - self.lat0_rad) * north_scale,
                alt_m - self.alt0_m)

    def to_enu(self, lat_rad: ArrayLike, lon_rad: ArrayLike,
               alt_m: ArrayLike | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Geodetic (rad, rad, m) -> (east_m, north_m, up_m); scalars or arrays."""
        east_scale, north_scale = self._scales
        east = (np.asarray(lon_rad) - self.lon0_rad) * east_scale
        north = (np.asarray(lat_rad) - self.lat0_rad) * north_scale
        up = (np.asarray(alt_m) - self.alt0_m) if alt_m is not None else np.zeros_like(east)
        return east, north, up

    def to_geodetic(self, east_m: ArrayLike, north_m: ArrayLike, up_m: ArrayLike | None = None
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(east_m, north_m, up_m) -> geodetic (lat_rad, lon_rad, alt_m); scalars or arrays."""
        east_scale, north_scale = self._scales
        lat = self.lat0_rad + np.asarray(north_m) / north_scale
        lon = self.lon0_rad + np.asarray(east_m) / east_scale
        alt = self.alt0_m + (np.asarray(up_m) if up_m is not None else np.zeros_like(lat))
        return lat, lon, alt


def horizontal_distance_m(lat_a_rad: ArrayLike, lon_a_rad: ArrayLike, lat_b_rad: ArrayLike,
                          lon_b_rad: ArrayLike) -> np.ndarray:
    """Horizontal distance between geodetic points (local curvilinear metric); arrays ok."""
    lat_a = np.asarray(lat_a_rad)
    north = (np.asarray(lat_b_rad) - lat_a) * (SEMI_MAJOR_AXIS_M * (1 - ECCENTRICITY_SQ)
                                               / (1 - ECCENTRICITY_SQ * np.sin(lat_a) ** 2) ** 1.5)
    east = ((np.asarray(lon_b_rad) - np.asarray(lon_a_rad)) * np.cos(lat_a)
            * SEMI_MAJOR_AXIS_M / np.sqrt(1 - ECCENTRICITY_SQ * np.sin(lat_a) ** 2))
    return np.hypot(east, north)
