"""A campaign's results directory: one file per finished run (written atomically as it arrives, so an
interrupted campaign loses nothing and a second call skips what is done), the table and the summary.

Layout of ``DIR``::

    campaign.json        the campaign as data, its fingerprint and the code fingerprint (a DIR holds one campaign)
    runs/NNNN.json       one record per finished run: index, seed, values, metrics, stable, error, ...,
                         campaign (its fingerprint) and code (the code fingerprint, fingerprint.py)
    runs/NNNN.npz        its trajectory (t, NED position, reference; 10 Hz) for the overlay plot
    results.csv          one row per run: index, seed, drawn values, scalar metrics, stable, error, ...
    summary.json         p50/p95/max per metric over the successful runs, failures, targets
    *.png                plots (see plots.py)

JSON has no inf: metrics that are infinite (a step that never settles) are stored as "inf" and read back as
floats; in the CSV they are ``inf``, which pandas reads as a float.

Files are created with the mode the umask gives (0644 under the usual 022), so the group can read them.
Resuming accepts only records made by the same code (their ``code`` field): records of other code are a
one-line error unless ``accept_other_code`` keeps them as they are.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import tempfile
from pathlib import Path

import numpy as np

from ..jsonsafe import json_safe
from .fingerprint import code_fingerprint
from .spec import Campaign, CampaignError
from .targets import headline


def _file_mode() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return 0o666 & ~mask


_MODE = _file_mode()  # what open() would give a new file (mkstemp's is 0600)


def atomic_write(path: Path, data: bytes) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        os.fchmod(fd, _MODE)
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise


def _unsafe(v):
    """Inverse of json_safe for metric values."""
    if v == "inf":
        return math.inf
    if v == "-inf":
        return -math.inf
    return v


def is_failure(rec: dict) -> bool:
    return (not rec.get("stable")) or rec.get("error") is not None


class ResultsDir:
    def __init__(self, root: str | Path, campaign: Campaign, code: str | None = None,
                 accept_other_code: bool = False):
        self.root = Path(root)
        self.runs_dir = self.root / "runs"
        self.campaign = campaign
        self.fp = campaign.fingerprint()
        self.code = code or code_fingerprint()
        self.accept_other_code = accept_other_code

    def prepare(self, check_runs: bool = False) -> dict[int, dict] | None:
        """Create the directory, or check that it holds this campaign (CampaignError if another one), then
        record the campaign and this code in campaign.json.  ``check_runs``: first read the finished runs
        (:meth:`finished`, which refuses runs of other code) and return them, so a refused directory's
        campaign.json still names the code its runs were made with."""
        done = None
        meta = self.root / "campaign.json"
        try:
            self.runs_dir.mkdir(parents=True, exist_ok=True)
            if meta.exists():
                try:
                    old = json.loads(meta.read_text())
                except (json.JSONDecodeError, UnicodeDecodeError) as exc:
                    raise CampaignError(f"{meta}: unreadable ({exc}); use another --out") from None
                if old.get("fingerprint") != self.fp:
                    raise CampaignError(f"{self.root} holds the results of a different campaign "
                                        f"({old.get('source', '?')}); use another --out")
            if check_runs:
                done = self.finished()
            body = {"fingerprint": self.fp, "code": self.code, "source": self.campaign.source,
                    **self.campaign.canonical()}
            atomic_write(meta, (json.dumps(body, indent=2) + "\n").encode())
        except OSError as exc:
            raise CampaignError(f"cannot use the results directory {self.root}: {exc}") from None
        return done

    def _path(self, index: int, ext: str) -> Path:
        return self.runs_dir / f"{index:04d}.{ext}"

    def finished(self) -> dict[int, dict]:
        """Records already on disk for this campaign (engine failures are not finished: they run again).

        CampaignError if some were made by other code (another code fingerprint, or none), unless
        ``accept_other_code``."""
        out: dict[int, dict] = {}
        other: dict[str, int] = {}
        for p in sorted(self.runs_dir.glob("*.json")):
            try:
                rec = json.loads(p.read_text())
                idx = int(rec["index"])
            except (OSError, ValueError, KeyError, TypeError):
                continue  # a damaged record is flown again
            if rec.get("campaign") != self.fp or rec.get("engine_failure") or not 0 <= idx < self.campaign.runs:
                continue
            if rec.get("seed") != self.campaign.run_seed(idx) or rec.get("values") != self.campaign.values(idx):
                continue  # drawn differently (older code): fly it again
            if rec.get("code") != self.code:
                key = str(rec.get("code") or "none")
                other[key] = other.get(key, 0) + 1
                if not self.accept_other_code:
                    continue
            rec["metrics"] = {k: _unsafe(v) for k, v in rec.get("metrics", {}).items()}
            out[idx] = rec
        if other and not self.accept_other_code:
            n = sum(other.values())
            fps = ", ".join(sorted(other))
            raise CampaignError(f"{self.root}: {n} finished run(s) were made by other code (code fingerprint "
                                f"{fps}; this code {self.code}); use another --out, or --accept-other-code "
                                f"to keep them")
        return out

    def write(self, rec: dict) -> dict:
        """Store one finished run; returns the record without its trajectory arrays."""
        rec = dict(rec)
        traj = rec.pop("traj", None)
        rec["campaign"] = self.fp
        rec["code"] = self.code
        idx = int(rec["index"])
        if traj is not None:
            buf = io.BytesIO()
            np.savez(buf, **traj)
            atomic_write(self._path(idx, "npz"), buf.getvalue())
        atomic_write(self._path(idx, "json"), (json.dumps(json_safe(rec)) + "\n").encode())
        return rec

    def trajectory(self, index: int) -> dict | None:
        p = self._path(index, "npz")
        try:
            with np.load(p) as z:
                return {k: z[k] for k in z.files}
        except (OSError, ValueError):
            return None

    # ------------------------------------------------------------------ the table and the summary

    def write_csv(self, records: list[dict]) -> Path:
        names = self.campaign.names
        metrics: list[str] = []
        for r in records:
            for k in r.get("metrics", {}):
                if k not in metrics:
                    metrics.append(k)
        buf = io.StringIO()
        wr = csv.writer(buf, lineterminator="\n")
        wr.writerow(["index", "seed", *names, *metrics, "stable", "error", "wall_time_s", "warnings"])
        for r in records:
            m = r.get("metrics", {})
            wr.writerow([r["index"], r["seed"], *(_cell(r["values"].get(n)) for n in names),
                         *(_cell(m.get(k)) for k in metrics), r.get("stable"), r.get("error") or "",
                         _cell(r.get("wall_time_s")), "; ".join(r.get("warnings") or [])])
        path = self.root / "results.csv"
        atomic_write(path, buf.getvalue().encode())
        return path

    def write_summary(self, body: dict) -> Path:
        path = self.root / "summary.json"
        atomic_write(path, (json.dumps(json_safe(body), indent=2) + "\n").encode())
        return path


def _cell(v):
    if v is None:
        return ""
    if isinstance(v, bool):
        return v
    if isinstance(v, float):
        return repr(v)  # exact; inf -> 'inf', nan -> 'nan' (pandas reads both as floats)
    return v


def is_number(v) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


def numeric_series(records: list[dict], metric: str) -> np.ndarray:
    vals = [r["metrics"].get(metric) for r in records]
    return np.array([float(v) for v in vals if is_number(v)], dtype=float)


def percentiles(x: np.ndarray) -> dict:
    """p50, p95 (linear interpolation) and max; an interpolation between two infinite values is inf."""
    def q(p):
        with np.errstate(invalid="ignore"):  # inf - inf inside the interpolation
            v = float(np.percentile(x, p))
        return math.inf if math.isnan(v) else v
    return {"p50": q(50), "p95": q(95), "max": float(np.max(x))}


def summarize(records: list[dict]) -> dict:
    """{metric: {p50, p95, max}} over the successful runs (stable, no error); failures are counted apart."""
    ok = [r for r in records if not is_failure(r)]
    metrics: list[str] = []
    for r in ok:
        for k, v in r["metrics"].items():
            if k not in metrics and is_number(v):
                metrics.append(k)
    out = {}
    for k in metrics:
        x = numeric_series(ok, k)
        x = x[~np.isnan(x)]
        if x.size:
            out[k] = percentiles(x)
    return out


def target_report(campaign: Campaign, records: list[dict]) -> dict:
    """Per headline metric: the limit, and the fraction of all runs meeting it (a failure does not)."""
    out = {}
    n = len(records)
    for t in headline(campaign.scenario):
        met = sum(1 for r in records if not is_failure(r) and is_number(r["metrics"].get(t.metric))
                  and r["metrics"][t.metric] <= t.limit)
        out[t.metric] = {"limit": t.limit, "units": t.units, "source": t.source,
                         "met_fraction": met / n if n else None}
    return out
