"""Flight logs as plain data (NumPy ``.npz``), the form the ground tools plot.

Arrays (SI, radians, NED): ``t`` (n,) s; ``position`` (n, 3) NED m; ``reference`` (n, 3) NED m;
``yaw`` and ``yaw_ref`` (n,) rad; ``u`` (n, 4) [theta_s0, theta_lc, theta_ls, theta_a0] rad;
``saturated`` (n,) bool; ``limits`` [collective_min, collective_max, cyclic_max] rad;
``gust`` [start, end] s (empty when none); ``title`` str.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np


class FlightLogError(ValueError):
    pass


@dataclass
class FlightRecord:
    t: np.ndarray
    position: np.ndarray
    reference: np.ndarray
    yaw: np.ndarray
    yaw_ref: np.ndarray
    u: np.ndarray
    saturated: np.ndarray
    limits: np.ndarray
    gust: np.ndarray
    title: str = ""

    def save(self, path: str | Path) -> None:
        np.savez_compressed(path, **{k: getattr(self, k) for k in self.__dataclass_fields__ if k != "title"},
                            title=np.array(self.title))

    @classmethod
    def load(cls, path: str | Path) -> FlightRecord:
        try:
            with np.load(path, allow_pickle=False) as z:
                data = {k: z[k] for k in z.files}
        except (OSError, ValueError, EOFError) as exc:
            raise FlightLogError(f"cannot read flight log {path}: {exc}") from None
        except Exception as exc:  # noqa: BLE001 - zipfile/zlib errors of a corrupted .npz (BadZipFile, ...)
            raise FlightLogError(f"cannot read flight log {path}: corrupted ({type(exc).__name__}: {exc})") from None
        names = [k for k in cls.__dataclass_fields__ if k != "title"]
        missing = [k for k in names if k not in data]
        if missing:
            raise FlightLogError(f"flight log {path} lacks {', '.join(missing)}")
        title = data.get("title", np.array(""))
        rec = cls(**{k: data[k] for k in names}, title=str(title) if title.ndim == 0 else "")
        rec.check(str(path))
        return rec

    def check(self, where: str = "flight log") -> None:
        """Shapes, types and values the plots rely on (one-line ``FlightLogError`` otherwise)."""
        t = self.t
        if t.ndim != 1 or t.size < 2:
            raise FlightLogError(f"{where}: t must be a 1-D array of at least 2 samples, got shape {t.shape}")
        n = t.size
        shapes = {"position": (n, 3), "reference": (n, 3), "yaw": (n,), "yaw_ref": (n,), "u": (n, 4),
                  "saturated": (n,), "limits": (3,)}
        for k, shape in shapes.items():
            a = getattr(self, k)
            if a.shape != shape:
                raise FlightLogError(f"{where}: {k} has shape {a.shape}, expected {shape} (t has {n} samples)")
        if self.gust.shape not in ((0,), (2,)):
            raise FlightLogError(f"{where}: gust has shape {self.gust.shape}, expected (2,) or (0,)")
        for k in ("t", "position", "reference", "yaw", "yaw_ref", "u", "limits", "gust"):
            a = getattr(self, k)
            if a.dtype.kind not in "iuf":
                raise FlightLogError(f"{where}: {k} is not numeric (dtype {a.dtype})")
            if not np.all(np.isfinite(a)):
                raise FlightLogError(f"{where}: {k} holds non-finite values")
        if self.saturated.dtype.kind not in "biu":
            raise FlightLogError(f"{where}: saturated must be boolean (dtype {self.saturated.dtype})")
        if not np.all(np.diff(t) > 0):
            raise FlightLogError(f"{where}: t must increase strictly")
