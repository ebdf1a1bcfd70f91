"""The vehicle's MAVLink ground-station endpoint (issue 8 items 1-4).

``GcsEndpoint`` (:mod:`.endpoint`) serves MAVLink 2 over UDP on 127.0.0.1 for the navigator behind
``autopilot.vehicle_api.VehicleCommands``; :mod:`.mavio` is the only module that imports pymavlink.
"""

from .endpoint import GcsEndpoint
from .mavio import AddressError, parse_address

__all__ = ["GcsEndpoint", "AddressError", "parse_address"]
