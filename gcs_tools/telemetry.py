"""Plots of a MAVLink telemetry log (.tlog): what the vehicle told the ground station, and, when the log is
of the HIL link, what the simulator sent and the autopilot commanded.

Reads (whatever is present): LOCAL_POSITION_NED (estimate, m NED from home), POSITION_TARGET_LOCAL_NED
(setpoint), ATTITUDE (rad), BATTERY_STATUS / SYS_STATUS (remaining %, voltage), NAV_CONTROLLER_OUTPUT
(distance to the waypoint), HIL_ACTUATOR_CONTROLS (controls[0..3], normalised swashplate channels) and
ODOMETRY (truth on the HIL link, m NED).  Time is the vehicle's: ``time_boot_ms`` / ``time_usec`` (simulation
seconds).
"""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path

import numpy as np

from .mav import GcsError, read_tlog


class Telemetry:
    def __init__(self, series: dict[str, np.ndarray], title: str):
        self.s = series
        self.title = title

    def has(self, name: str) -> bool:
        return name in self.s and len(self.s[name]) > 0


def _t(m) -> float | None:
    if hasattr(m, "time_boot_ms"):
        return m.time_boot_ms * 1e-3
    if hasattr(m, "time_usec"):
        return m.time_usec * 1e-6
    return None


def load_tlog(path: str | Path) -> Telemetry:
    rows: dict[str, list] = defaultdict(list)
    t_last = None
    try:
        for m in read_tlog(str(path)):
            t = _t(m)
            if t is None:       # messages without a time field take the last vehicle time seen
                t = t_last
                if t is None:
                    continue
            t_last = t
            k = m.get_type()
            if k == "LOCAL_POSITION_NED":
                rows["pos"].append((t, m.x, m.y, m.z))
            elif k == "POSITION_TARGET_LOCAL_NED":
                rows["target"].append((t, m.x, m.y, m.z))
            elif k == "ATTITUDE":
                rows["att"].append((t, m.roll, m.pitch, m.yaw))
            elif k == "BATTERY_STATUS":
                rows["batt"].append((t, m.battery_remaining, m.voltages[0] * 1e-3 if m.voltages[0] != 65535
                                     else np.nan))
            elif k == "NAV_CONTROLLER_OUTPUT":
                rows["wpdist"].append((t, m.wp_dist))
            elif k == "HIL_ACTUATOR_CONTROLS":
                rows["controls"].append((t, *m.controls[:4]))
            elif k == "ODOMETRY":
                rows["truth"].append((t, m.x, m.y, m.z))
    except GcsError:
        raise
    except Exception as exc:   # pymavlink raises assorted errors on corrupt logs
        raise GcsError(f"{path}: unreadable telemetry log ({exc})") from None
    series = {k: np.array(v, dtype=float) for k, v in rows.items()}
    if not series:
        raise GcsError(f"{path}: no position, attitude, battery or control messages to plot")
    return Telemetry(series, Path(path).stem)


def plot_telemetry(tel: Telemetry, out_dir: str | Path, stem: str) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    s = tel.s

    def save(fig, name):
        p = out / f"{stem}_{name}.png"
        fig.tight_layout()
        fig.savefig(p, dpi=110)
        plt.close(fig)
        paths.append(str(p))

    if tel.has("pos") or tel.has("truth"):
        fig, ax = plt.subplots(1, 2, figsize=(11, 4.5))
        for key, lab, sty in (("target", "setpoint", "k--"), ("pos", "estimate", "C0-"), ("truth", "truth", "C1-")):
            if tel.has(key):
                ax[0].plot(s[key][:, 2], s[key][:, 1], sty, label=lab, lw=1.2)
                ax[1].plot(s[key][:, 0], -s[key][:, 3], sty, label=lab, lw=1.2)
        ax[0].set(xlabel="east (m)", ylabel="north (m)", title="trajectory (from home)", aspect="equal")
        ax[1].set(xlabel="t (s)", ylabel="height above home (m)", title="height")
        for a in ax:
            a.grid(alpha=0.3)
            a.legend()
        save(fig, "trajectory")
    if tel.has("pos") and tel.has("target"):
        p, tg = s["pos"], s["target"]
        tx = np.interp(p[:, 0], tg[:, 0], tg[:, 1])
        ty = np.interp(p[:, 0], tg[:, 0], tg[:, 2])
        tz = np.interp(p[:, 0], tg[:, 0], tg[:, 3])
        fig, ax = plt.subplots(figsize=(9, 3.5))
        ax.plot(p[:, 0], np.hypot(p[:, 1] - tx, p[:, 2] - ty), label="horizontal")
        ax.plot(p[:, 0], np.abs(p[:, 3] - tz), label="vertical")
        ax.set(xlabel="t (s)", ylabel="m", title="tracking error (estimate vs setpoint)")
        ax.grid(alpha=0.3)
        ax.legend()
        save(fig, "tracking")
    elif tel.has("wpdist"):
        w = s["wpdist"]
        fig, ax = plt.subplots(figsize=(9, 3.5))
        ax.plot(w[:, 0], w[:, 1])
        ax.set(xlabel="t (s)", ylabel="m", title="distance to the active waypoint (NAV_CONTROLLER_OUTPUT)")
        ax.grid(alpha=0.3)
        save(fig, "waypoint_distance")
    if tel.has("att"):
        a = s["att"]
        fig, ax = plt.subplots(figsize=(9, 3.5))
        for i, lab in enumerate(("roll", "pitch", "yaw"), start=1):
            ax.plot(a[:, 0], np.degrees(a[:, i]), label=lab)
        ax.set(xlabel="t (s)", ylabel="deg", title="attitude")
        ax.grid(alpha=0.3)
        ax.legend()
        save(fig, "attitude")
    if tel.has("controls"):
        c = s["controls"]
        fig, ax = plt.subplots(figsize=(9, 3.5))
        for i, lab in enumerate(("collective", "lateral cyclic", "longitudinal cyclic", "differential"), start=1):
            ax.plot(c[:, 0], c[:, i], label=lab, lw=0.8)
        ax.set(xlabel="t (s)", ylabel="normalised [-1, 1]", title="swashplate commands (HIL channels 0-3)")
        ax.grid(alpha=0.3)
        ax.legend()
        save(fig, "controls")
    if tel.has("batt"):
        b = s["batt"]
        fig, ax = plt.subplots(figsize=(9, 3.5))
        ax.plot(b[:, 0], b[:, 1], label="remaining (%)")
        ax.set(xlabel="t (s)", ylabel="%", title="battery")
        ax2 = ax.twinx()
        ax2.plot(b[:, 0], b[:, 2], "C1", label="voltage (V)")
        ax2.set_ylabel("V")
        ax.grid(alpha=0.3)
        save(fig, "battery")
    return paths
