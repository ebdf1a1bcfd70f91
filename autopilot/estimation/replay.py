"""Offline replay of a flight's navigation-filter record (``record.py``) through the filter.

    python -m autopilot.estimation.replay RECORD [--set EKF_NAME=VALUE ...] [--plot DIR] [--json]

``RECORD`` is the filter record (``NAME.nav.npz``) or the flight log ``sitl.scenarios run --log`` wrote
(``NAME.npz``, the JSON's ``log``; its record is the ``NAME.nav.npz`` beside it).  Every input goes to a new
``NavFilter`` in the order the flight's filter received it (samples, reset, on-ground / at-rest / camera
flags), and ``output()`` is called where the flight core called it.  With the flight's own parameters the
replayed estimate is the flight's bit for bit (``"identical": true``, ``max_abs_diff`` 0 over every output
and every recorded filter state); with ``--set`` (MAVLink name ``EKF_RNG_NOISE`` or field name
``rng_noise``) it gives the new estimate's figures: against the truth when the record carries it (records
from ``sitl.scenarios run`` do), and the fusion counts, NIS and resets.  ``--plot DIR``: one PNG per aiding
source, innovations with their 3-sigma bounds (sqrt of the innovation variance), accepted and rejected.
Bad input: one line ``error: ...``, exit status 2.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np

from ..inputs import FlowSample, ImuSample, RangeSample, TiltSample
from .health import SOURCES
from .params import MAV_PREFIX, EkfParamError, by_mav_name
from .record import (
    EV_CAMERA,
    EV_FLOW,
    EV_GROUND,
    EV_IMU,
    EV_OUTPUT,
    EV_RANGE,
    EV_RESET,
    EV_REST,
    EV_TCHK,
    EV_TILT,
    FilterRecord,
    RecordError,
    load_record,
    params_of,
)


def find_record(path) -> Path:
    """The filter record for ``path`` (a record itself, or a flight log with its ``.nav.npz`` beside it)."""
    p = Path(path)
    if p.name.endswith(".nav.npz"):
        return p
    stem = p.name[:-4] if p.name.endswith(".npz") else p.name
    nav = p.with_name(stem + ".nav.npz")
    if nav.exists():
        return nav
    if not p.exists():
        raise RecordError(f"{p}: no such file")
    return p


def replay(rec: dict, params=None):
    """Run the record's inputs through a new filter (``params``: the flight's own when None).  Returns
    (outputs (n, 10), the replay's ``FilterRecord`` arrays, the filter)."""
    from .filter import NavFilter

    params = params_of(rec) if params is None else params
    est = NavFilter(params, float(rec["gravity"]), time_checks=bool(rec["time_checks"]))
    new = FilterRecord(int(rec["state_every"]))
    est.attach_record(new)
    new.events = _Discard()            # the inputs are the record's own: keep fusions and states only
    rows = {EV_IMU: rec["imu"].tolist(), EV_RANGE: rec["range"].tolist(), EV_FLOW: rec["flow"].tolist(),
            EV_TILT: rec["tilt"].tolist(), EV_RESET: rec["reset"].tolist(), EV_GROUND: rec["flags"].tolist()}
    idx = dict.fromkeys(rows, 0)
    outs = []
    handle = est.handle
    for k in rec["ev_kind"].tolist():
        if k == EV_OUTPUT:
            o = est.output()
            outs.append(np.concatenate((o.position, o.velocity, o.quaternion)))
            continue
        src = EV_GROUND if k in (EV_GROUND, EV_REST, EV_CAMERA, EV_TCHK) else k
        r = rows[src][idx[src]]
        idx[src] += 1
        if k == EV_IMU:
            handle(ImuSample(int(r[0]), (r[1], r[2], r[3]), (r[4], r[5], r[6])))
        elif k == EV_RANGE:
            handle(RangeSample(int(r[0]), r[1], r[2], r[3]))
        elif k == EV_FLOW:
            handle(FlowSample(int(r[0]), int(r[1]), r[2], r[3], r[4], r[5], r[6], int(r[7]), r[8]))
        elif k == EV_TILT:
            handle(TiltSample(int(r[0]), r[1], r[2], bool(r[3])))
        elif k == EV_RESET:
            q = None if r[5] < 0.5 else (r[6], r[7], r[8], r[9])
            est.reset(int(r[0]), position_ned=(r[1], r[2], r[3]), yaw=r[4], quaternion=q)
        elif k == EV_GROUND:
            est.set_on_ground(bool(r[1]))
        elif k == EV_REST:
            est.set_at_rest(bool(r[1]))
        elif k == EV_CAMERA:
            est.set_camera_enabled(bool(r[1]))
        else:
            est.time_checks = bool(r[1])
    return np.array(outs).reshape(-1, 10), new.arrays(inputs=False), est


class _Discard(list):
    def append(self, _):
        pass


def _diff(a: np.ndarray, b: np.ndarray) -> float:
    if a.shape != b.shape:
        return math.inf
    if a.size == 0:
        return 0.0
    d = np.abs(a - b)
    both_nan = np.isnan(a) & np.isnan(b)
    return float(np.max(np.where(both_nan, 0.0, d)))


def fusion_summary(arr: dict) -> dict:
    out = {}
    src, res, nis = arr["fu_src"], arr["fu_result"], arr["fu_nis"]
    for i, name in enumerate(SOURCES):
        sel = src == i
        if not sel.any():
            continue
        ok = sel & (res == 1)
        out[name] = {"fused": int(ok.sum()), "rejected": int((sel & (res == 0)).sum()),
                     "time_check_refused": int((sel & (res == -1)).sum()),
                     "nis_mean": float(np.mean(nis[ok])) if ok.any() else None}
    return out


def parse_sets(items) -> dict:
    out = {}
    for it in items:
        name, sep, val = it.partition("=")
        name = name.strip()
        if not sep or not name:
            raise EkfParamError(f"--set {it!r}: expected EKF_NAME=VALUE")
        field = by_mav_name(name) if name.startswith(MAV_PREFIX) else name
        try:
            out[field] = float(val)
        except ValueError:
            raise EkfParamError(f"--set {it!r}: {val!r} is not a number") from None
    return out


def run(path, sets=(), plot_dir=None) -> dict:
    rpath = find_record(path)
    rec = load_record(rpath)
    flight = params_of(rec)
    changes = parse_sets(sets)
    params = flight.replace(**changes)
    outs, arr, est = replay(rec, params)
    d_out = _diff(outs, rec["output"])
    d_st = _diff(arr["st_x"], rec["st_x"])
    d_p = _diff(arr["st_P"], rec["st_P"])
    mad = max(d_out, d_st, d_p)
    res = {"record": str(rpath), "ekf_overrides": changes, "identical": mad == 0.0, "max_abs_diff": mad,
           "max_abs_diff_by": {"output": d_out, "state": d_st, "covariance": d_p},
           "outputs": int(len(outs)), "states": int(len(arr["st_t_us"])),
           "fusions": fusion_summary(arr), "resets": int(len(arr["rs_t_us"])),
           "flight": {"fusions": fusion_summary(rec), "resets": int(len(rec["rs_t_us"]))}}
    if "truth_t" in rec and len(outs) == len(rec["truth_t"]):
        from .consistency import figures

        r_imu = (params.imu_pos_x, params.imu_pos_y, params.imu_pos_z)
        t, x = rec["truth_t"], rec["truth_state"]
        est10 = np.where(np.isnan(rec["output"]), np.nan, outs)
        res["figures"] = _est_figures(t, x, est10, arr, r_imu, figures)
        res["flight"]["figures"] = _est_figures(t, x, rec["output"], rec, r_imu, figures)
    if plot_dir:
        res["plots"] = plot_innovations(arr, Path(plot_dir))
    return res


def _est_figures(t, x, est, arr, r_imu, figures) -> dict:
    f = figures(t, x, est, arr, r_imu)
    ok = np.all(np.isfinite(est), axis=1)
    if ok.any():
        from .consistency import _dcm

        R = _dcm(x[ok, 3:7])
        v = np.einsum("nij,nj->ni", R, x[ok, 7:10])
        f["est_vel_rms_mps"] = float(np.sqrt(np.mean(np.sum((est[ok, 3:6] - v) ** 2, axis=1))))
        f["est_height_rms_m"] = float(np.sqrt(np.mean((est[ok, 2] - x[ok, 2]) ** 2)))
    return f


def plot_innovations(arr: dict, out: Path) -> list[str]:
    """One PNG per aiding source: each innovation component against time with +-3 sigma (sqrt S)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    t = arr["fu_t_us"] * 1e-6
    files = []
    for i, name in enumerate(SOURCES):
        sel = arr["fu_src"] == i
        if not sel.any():
            continue
        dim = int(arr["fu_dim"][sel].max())
        fig, axes = plt.subplots(dim, 1, figsize=(9, 1.8 * dim + 0.6), sharex=True, squeeze=False)
        res = arr["fu_result"][sel]
        for c in range(dim):
            ax = axes[c, 0]
            y, sd = arr["fu_innov"][sel, c], arr["fu_sd"][sel, c]
            ax.fill_between(t[sel], -3 * sd, 3 * sd, color="0.85", label="3 sigma")
            ax.plot(t[sel][res == 1], y[res == 1], ".", ms=2, label="fused")
            if (res != 1).any():
                ax.plot(t[sel][res != 1], y[res != 1], "rx", ms=4, label="rejected")
            ax.set_ylabel(f"{name}[{c}]")
        axes[0, 0].legend(loc="upper right", fontsize=7)
        axes[-1, 0].set_xlabel("t (s)")
        fig.suptitle(f"{name}: innovation and 3-sigma bound (sqrt of H P H^T + R)")
        f = out / f"innovations_{name}.png"
        fig.savefig(f, dpi=90)
        plt.close(fig)
        files.append(str(f))
    return files


def _finite(v):
    """JSON-safe: non-finite floats as null."""
    if isinstance(v, dict):
        return {k: _finite(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_finite(x) for x in v]
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def main(argv=None) -> int:
    import argparse
    import json

    class _Parser(argparse.ArgumentParser):
        def error(self, message: str):      # one line, exit 2 (no usage dump)
            print(f"error: {self.prog}: {message} (see --help)", file=sys.stderr)
            sys.exit(2)

    ap = _Parser(prog="python -m autopilot.estimation.replay", description=__doc__,
                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("record")
    ap.add_argument("--set", action="append", default=[], metavar="EKF_NAME=VALUE")
    ap.add_argument("--plot", default=None, metavar="DIR")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    try:
        res = run(a.record, a.set, a.plot)
    except (RecordError, EkfParamError, OSError, KeyError) as exc:
        msg = str(exc) if not isinstance(exc, KeyError) else f"{a.record}: record lacks {exc}"
        print(f"error: {msg}", file=sys.stderr)
        return 2
    if a.json:
        print(json.dumps(_finite(res)))
    else:
        print(f"{res['record']}: {res['outputs']} outputs, {res['states']} states replayed; "
              f"identical {res['identical']} (max |diff| {res['max_abs_diff']:.3g})")
        for k, v in res.get("figures", {}).items():
            print(f"  {k}: {v}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
