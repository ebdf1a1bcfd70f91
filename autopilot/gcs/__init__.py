"""The vehicle's MAVLink ground-station endpoint (issue 8 items 1-4).

``GcsEndpoint`` (:mod:`.endpoint`) serves MAVLink 2 over UDP on 127.0.0.1 for the navigator behind
``autopilot.vehicle_api.VehicleCommands``; :mod:`.mavio` is the only module that imports pymavlink.
Wiring, in the autopilot process::

    from autopilot.params import ParamFileError, vehicle_param_store
    from autopilot.gcs import AddressError, GcsEndpoint

    store = vehicle_param_store(gains=core_gains)      # gcs + nav + ekf + controller gains
    store.load("params.parm")                          # ParamFileError: one-line error (defaults kept)
    store.bind("nav", navigator.set_params)            # changes reach the components
    ep = GcsEndpoint(navigator, store, out=args.out)   # AddressError: one-line error, exit 2
    ...every control step (500 Hz of simulation time): ep.service(t_us)
    ep.close()
"""

from .endpoint import GcsEndpoint
from .mavio import AddressError, parse_address

__all__ = ["GcsEndpoint", "AddressError", "parse_address"]
