"""Local NED <-> geodetic on a spherical body (Mars by default), for home-relative navigation.

Ground stations exchange latitude/longitude (deg, MAVLink degE7) and altitude (m); the flight software flies
local NED metres from home.  The body is a sphere of radius ``radius_m`` (IAU Mars reference sphere,
3396.19 km): equirectangular about home, exact enough over a helicopter's few hundred metres (the error grows
as (d/R)^2, ~1e-8 relative at 300 m).  Earth-built ground stations that measure distances on Earth's radius
will show Mars distances scaled by 6371/3396 (the README says so; mars-gcs can author missions as offsets).
Altitude is metres above the reference (home altitude + height), NED z = -(alt - home_alt).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

MARS_RADIUS_M = 3_396_190.0          # IAU sphere
JEZERO_HOME = (18.4447, 77.4508, -2569.0)   # deg, deg, m: Ingenuity's operating area (Wright Brothers Field)


@dataclass(frozen=True)
class Home:
    lat_deg: float
    lon_deg: float
    alt_m: float
    radius_m: float = MARS_RADIUS_M

    def to_ned(self, lat_deg: float, lon_deg: float, alt_m: float) -> tuple[float, float, float]:
        dlat = math.radians(lat_deg - self.lat_deg)
        dlon = math.radians((lon_deg - self.lon_deg + 180.0) % 360.0 - 180.0)
        return (dlat * self.radius_m, dlon * self.radius_m * math.cos(math.radians(self.lat_deg)),
                -(alt_m - self.alt_m))

    def to_geodetic(self, n: float, e: float, d: float) -> tuple[float, float, float]:
        lat = self.lat_deg + math.degrees(n / self.radius_m)
        lon = self.lon_deg + math.degrees(e / (self.radius_m * math.cos(math.radians(self.lat_deg))))
        lon = (lon + 180.0) % 360.0 - 180.0
        return lat, lon, self.alt_m - d
