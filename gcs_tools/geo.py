"""Ground-side geodesy on the Mars sphere (gcs_tools imports neither the autopilot nor the simulator).

North/east offsets (m) from a home (lat, lon deg) on a sphere of radius ``radius_m`` (IAU Mars, 3396.19 km),
equirectangular about home: the same convention as the vehicle's navigation (``autopilot/geodesy.py``).
"""

from __future__ import annotations

import math

MARS_RADIUS_M = 3_396_190.0


def offset_to_latlon(home, north: float, east: float, radius_m: float = MARS_RADIUS_M) -> tuple[float, float]:
    lat0, lon0 = home[0], home[1]
    lat = lat0 + math.degrees(north / radius_m)
    lon = lon0 + math.degrees(east / (radius_m * math.cos(math.radians(lat0))))
    return lat, (lon + 180.0) % 360.0 - 180.0


def latlon_to_offset(home, lat: float, lon: float, radius_m: float = MARS_RADIUS_M) -> tuple[float, float]:
    lat0, lon0 = home[0], home[1]
    dlon = (lon - lon0 + 180.0) % 360.0 - 180.0
    return (math.radians(lat - lat0) * radius_m,
            math.radians(dlon) * radius_m * math.cos(math.radians(lat0)))
