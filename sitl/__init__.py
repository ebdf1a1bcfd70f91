# Importing autopilot first installs what both packages' programs share (autopilot/__init__.py): the one-line
# Ctrl-C hook for python -m / mars-sitl / mars-gcs, the unblocking of SIGINT/SIGTERM in a child of mars-sitl,
# and the refresh of numba's kernel cache before any kernel loads.
import autopilot as _autopilot  # noqa: F401
