"""Filter consistency: figures of one flight against the truth, and the many-seed acceptance harness.

``figures(t, truth, est, record)`` (numpy only, no simulator import) gives, for a flight's truth log, the
core's estimate each control step and the filter's ``FilterRecord`` arrays:

- ``est_tilt_rms_deg`` / ``est_heading_rms_deg``: the attitude error of the estimate split into tilt and
  heading.  The error rotation ``q_true (x) q_est^-1`` as a rotation vector in NED: its horizontal part is
  the tilt error (observable), its down part the heading error (unobservable, no magnetometer);
- ``est_heading_sigma_deg``: the filter's own heading 1 sigma at the end (the attitude covariance rotated
  to NED, down component); ``est_heading_max_sigmas``: the largest |heading error| / sigma over the flight;
- ``est_nees``: time-averaged NEES of tilt (dim 2), heading (1), velocity (3) and position (3) of the
  delayed filter state (the IMU point) against the truth at the same instant, with the matching block of
  the covariance; ``est_nis``: time-averaged NIS per aiding source over its fused samples (the gate's
  rejections are counted in ``innovation_rejects``, not averaged: they are what the gate is for) (each against
  its own dimension: range 1, flow 2, tilt 2, ground 3 (zero velocity), ground_rate 6 (with zero rate at
  rest), level 3).  Each entry
  ``{"value": v, "dim": d}``; a consistent filter has value ~ dim.

The many-seed harness that flies the scenarios is ``bench/consistency.py`` (it drives ``sitl.scenarios``;
the estimation package never imports the simulator, tests/test_estimation_filter.py): it uses ``judge``,
``pooled`` and ``table`` from here.
"""

from __future__ import annotations

import numpy as np

from .health import SOURCES

TARGETS = {"est_tilt_rms_deg": 0.3, "est_vel_rms_mps": 0.03, "est_height_rms_m": 0.05,
           "est_pos_drift_pct": 1.0, "est_heading_max_sigmas": 3.0}
NEES_BAND = (0.3, 3.0)          # x dimension
# Not judged per seed (reported; the heading NEES is judged pooled):
# - heading NEES: the heading error of one flight is dominated by a single random draw, the yaw-rate bias
#   error the alignment leaves, so its time average is close to chi-square with ONE degree of freedom: a
#   perfectly consistent filter has P(< 0.3) = 0.42 per flight.  Per flight the heading is judged by the 3-sigma
#   bound over the whole flight (est_heading_max_sigmas); the NEES band applies to the mean over seeds.
# - ground / ground_rate NIS: zero velocity is a pseudo-measurement, exact in truth (the feet do not slide),
#   so its expected NIS is tr(H P H^T S^-1) < dim and falls toward 0 as repeated updates shrink P below R.
UNJUDGED_PER_SEED = {"est_nees": ("heading",), "est_nis": ("ground", "ground_rate")}
NEES_GROUPS = (("tilt", 2), ("heading", 1), ("velocity", 3), ("position", 3))


# --------------------------------------------------------------------------- quaternion batches
def _qmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    aw, ax, ay, az = a.T
    bw, bx, by, bz = b.T
    return np.stack([aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw], axis=1)


def _qconj(q: np.ndarray) -> np.ndarray:
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def _qlog(q: np.ndarray) -> np.ndarray:
    """Rotation vectors (n, 3) of unit quaternions (n, 4) (shortest rotation)."""
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    q = np.where(q[:, :1] < 0.0, -q, q)
    v = q[:, 1:4]
    s = np.linalg.norm(v, axis=1)
    ang = 2.0 * np.arctan2(s, q[:, 0])
    k = np.where(s > 1e-12, ang / np.maximum(s, 1e-300), 2.0)
    return v * k[:, None]


def _dcm(q: np.ndarray) -> np.ndarray:
    w, x, y, z = q.T
    R = np.empty((len(q), 3, 3))
    R[:, 0, 0] = 1 - 2 * (y * y + z * z)
    R[:, 0, 1] = 2 * (x * y - w * z)
    R[:, 0, 2] = 2 * (x * z + w * y)
    R[:, 1, 0] = 2 * (x * y + w * z)
    R[:, 1, 1] = 1 - 2 * (x * x + z * z)
    R[:, 1, 2] = 2 * (y * z - w * x)
    R[:, 2, 0] = 2 * (x * z - w * y)
    R[:, 2, 1] = 2 * (y * z + w * x)
    R[:, 2, 2] = 1 - 2 * (x * x + y * y)
    return R


def attitude_split(q_true: np.ndarray, q_est: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(tilt error (n,) rad, heading error (n,) rad, signed): the NED rotation vector of q_true (x) q_est^-1."""
    phi = _qlog(_qmul(q_true, _qconj(q_est)))
    return np.hypot(phi[:, 0], phi[:, 1]), phi[:, 2]


def _entry(v: float, d: int) -> dict:
    return {"value": float(v), "dim": int(d)}


def figures(t: np.ndarray, truth: np.ndarray, est: np.ndarray, rec: dict, r_imu) -> dict:
    """Consistency figures of one flight (module docstring).  ``t`` (n,) s and ``truth`` (n, >= 13: position,
    quaternion, body velocity, body rates) the plant log; ``est`` (n, 10) the core's estimate (NaN before
    the filter gave one); ``rec`` a ``FilterRecord.arrays()`` dict; ``r_imu`` the IMU lever arm (body, m)."""
    out: dict = {}
    ok = np.all(np.isfinite(est), axis=1)
    if ok.any():
        tilt, head = attitude_split(truth[ok, 3:7], est[ok, 6:10])
        out["est_tilt_rms_deg"] = float(np.degrees(np.sqrt(np.mean(tilt ** 2))))
        out["est_heading_rms_deg"] = float(np.degrees(np.sqrt(np.mean(head ** 2))))
    st_t = rec["st_t_us"] * 1e-6
    if len(st_t) == 0:
        return out
    # the truth at the delayed filter instants (control ticks coincide with IMU stamps), at the IMU point
    k = np.clip(np.searchsorted(t, st_t - 1e-7), 0, len(t) - 1)
    xt = truth[k]
    Rt = _dcm(xt[:, 3:7])
    r = np.asarray(r_imu, dtype=float)
    p_true = xt[:, 0:3] + Rt @ r
    v_true = np.einsum("nij,nj->ni", Rt, xt[:, 7:10] + np.cross(xt[:, 10:13], r))
    x, P = rec["st_x"], rec["st_P"]
    dp = p_true - x[:, 0:3]
    dv = v_true - x[:, 3:6]
    Re = _dcm(x[:, 6:10])
    dth_b = _qlog(_qmul(_qconj(x[:, 6:10]), xt[:, 3:7]))        # q_true = q_est (x) Exp(dtheta_body)
    dth = np.einsum("nij,nj->ni", Re, dth_b)                    # NED
    Pa = np.einsum("nij,njk,nlk->nil", Re, P[:, 6:9, 6:9], Re)    # NED attitude covariance

    def nees(e, S):
        return float(np.mean(np.einsum("ni,ni->n", e, np.linalg.solve(S, e[..., None])[..., 0])))

    sig_h = np.sqrt(Pa[:, 2, 2])
    out["est_heading_sigma_deg"] = float(np.degrees(sig_h[-1]))
    out["est_heading_max_sigmas"] = float(np.max(np.abs(dth[:, 2]) / sig_h))
    out["est_nees"] = {
        "tilt": _entry(nees(dth[:, 0:2], Pa[:, 0:2, 0:2]), 2),
        "heading": _entry(np.mean(dth[:, 2] ** 2 / Pa[:, 2, 2]), 1),
        "velocity": _entry(nees(dv, P[:, 3:6, 3:6]), 3),
        "position": _entry(nees(dp, P[:, 0:3, 0:3]), 3),
    }
    nis: dict = {}
    src, dim, res, val = rec["fu_src"], rec["fu_dim"], rec["fu_result"], rec["fu_nis"]
    for i, name in enumerate(SOURCES):
        for d in np.unique(dim[src == i]):
            sel = (src == i) & (dim == d) & (res == 1) & np.isfinite(val)   # fused samples
            if sel.any():
                # ground aiding: zero velocity (3) and, at rest, with zero rate (6): apart
                key = "ground_rate" if (name == "ground" and d == 6) else name
                nis[key] = _entry(np.mean(val[sel]), int(d))
    out["est_nis"] = nis
    out["est_resets"] = int(len(rec["rs_t_us"]))
    return out


def judge(fig: dict, pooled: bool = False) -> list[str]:
    """The targets one flight (``pooled``: the pooled figures) misses (empty: all met).  Per seed, heading
    NEES and the ground pseudo-measurements' NIS are reported, not judged (``UNJUDGED_PER_SEED``)."""
    bad = []
    for k, lim in TARGETS.items():
        v = fig.get(k)
        if v is None or not (v <= lim):
            bad.append(f"{k} {v if v is None else round(v, 4)} > {lim}")
    lo, hi = NEES_BAND
    for kind in ("est_nees", "est_nis"):
        for name, e in (fig.get(kind) or {}).items():
            if not pooled and name in UNJUDGED_PER_SEED.get(kind, ()):
                continue
            r = e["value"] / e["dim"]
            if not (lo <= r <= hi):
                bad.append(f"{kind}.{name} {e['value']:.3g} outside [{lo * e['dim']:.3g}, {hi * e['dim']:.3g}]")
    return bad


KEYS = ("est_tilt_rms_deg", "est_heading_rms_deg", "est_heading_sigma_deg", "est_heading_max_sigmas",
        "est_vel_rms_mps", "est_height_rms_m", "est_pos_drift_pct", "est_resets", "rms_error_m")


def pooled(rows: list[dict]) -> dict:
    """Pooled over seeds: rms figures as the rms over seeds, drift / sigmas ratio as the worst, NEES / NIS
    as the mean of the time averages."""
    out: dict = {}
    for k in ("est_tilt_rms_deg", "est_heading_rms_deg", "est_vel_rms_mps", "est_height_rms_m", "rms_error_m"):
        v = [r[k] for r in rows if r.get(k) is not None]
        out[k] = float(np.sqrt(np.mean(np.square(v)))) if v else None
    for k in ("est_heading_sigma_deg", "est_pos_drift_pct", "est_heading_max_sigmas"):
        v = [r[k] for r in rows if r.get(k) is not None]
        out[k + "_max"] = float(np.max(v)) if v else None
    for kind in ("est_nees", "est_nis"):
        names = sorted({n for r in rows for n in (r.get(kind) or {})})
        out[kind] = {}
        for n in names:
            es = [r[kind][n] for r in rows if n in (r.get(kind) or {})]
            out[kind][n] = _entry(np.mean([e["value"] for e in es]), es[0]["dim"])
    out["seeds_passing"] = sum(1 for r in rows if not r["misses"])
    out["seeds"] = len(rows)
    out["misses"] = [m for m in judge({"est_nees": {"heading": out["est_nees"]["heading"]}} if
                                      "heading" in out["est_nees"] else {}, pooled=True)
                     if m.startswith("est_nees")]
    return out


def _fmt(v, nd=3):
    return "-" if v is None else (f"{v:.{nd}f}" if isinstance(v, float) else str(v))


def table(rows: list[dict], pool: dict) -> str:
    groups = [g for g, _ in NEES_GROUPS]
    srcs = sorted({n for r in rows for n in (r.get("est_nis") or {})})
    head = (["seed", "tilt", "head", "h_sig", "h/sig", "vel", "hgt", "drift%"] + [f"N:{g[:4]}" for g in groups]
            + [f"S:{s[:5]}" for s in srcs] + ["miss"])
    lines = ["  ".join(f"{h:>7s}" for h in head)]

    def row(label, r, nees, nis, miss):
        cells = [label] + [_fmt(r.get(k)) for k in ("est_tilt_rms_deg", "est_heading_rms_deg",
                                                     "est_heading_sigma_deg", "est_heading_max_sigmas",
                                                     "est_vel_rms_mps", "est_height_rms_m", "est_pos_drift_pct")]
        cells += [_fmt((nees or {}).get(g, {}).get("value"), 2) for g in groups]
        cells += [_fmt((nis or {}).get(s, {}).get("value"), 2) for s in srcs]
        cells.append(miss)
        return "  ".join(f"{c:>7s}" for c in cells)

    for r in rows:
        lines.append(row(str(r["seed"]), r, r.get("est_nees"), r.get("est_nis"), str(len(r["misses"]))))
    p = {"est_tilt_rms_deg": pool["est_tilt_rms_deg"], "est_heading_rms_deg": pool["est_heading_rms_deg"],
         "est_heading_sigma_deg": pool["est_heading_sigma_deg_max"],
         "est_heading_max_sigmas": pool["est_heading_max_sigmas_max"], "est_vel_rms_mps": pool["est_vel_rms_mps"],
         "est_height_rms_m": pool["est_height_rms_m"], "est_pos_drift_pct": pool["est_pos_drift_pct_max"]}
    lines.append(row("pool", p, pool["est_nees"], pool["est_nis"],
                     f"{pool['seeds'] - pool['seeds_passing']}/{pool['seeds']}"))
    lines.append("tilt/head/h_sig deg (rms; h_sig: filter heading 1-sigma at the end; pool: max), h/sig max "
                 "|heading err|/sigma, vel m/s rms, hgt m rms, drift % of path; N: time-averaged NEES (dims "
                 + ", ".join(f"{g} {d}" for g, d in NEES_GROUPS) + "), S: NIS per source; miss: targets missed")
    return "\n".join(lines)
