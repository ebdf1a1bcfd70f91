"""Linear models M xdot = F x + G u (thesis eq. 10) and their file format.

File (JSON): {"states": [n names], "inputs": [m names], "M": n x n, "F": n x n, "G": n x m,
              "eigenvalues": [[re, im], ...], ...optional metadata}
Units: SI and radians; states x = [u v w (m/s, body FRD), phi theta psi (rad, ZYX Euler), p q r (rad/s)]
(plus a_up b_up a_low b_low, rad, for the model with flapping states); inputs
u = [theta_s0 theta_lc theta_ls theta_a0] (rad).  The outputs of the model are all its states (C = I, D = 0).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

STATES9 = ("u", "v", "w", "phi", "theta", "psi", "p", "q", "r")
FLAP_STATES = ("a_up", "b_up", "a_low", "b_low")
INPUTS = ("theta_s0", "theta_lc", "theta_ls", "theta_a0")


class ModelFileError(ValueError):
    """A model file that is missing, unreadable, malformed or wrongly shaped."""


@dataclass
class LinearModel:
    states: list[str]
    inputs: list[str]
    M: np.ndarray
    F: np.ndarray
    G: np.ndarray
    meta: dict = field(default_factory=dict)

    @property
    def A(self) -> np.ndarray:
        return np.linalg.solve(self.M, self.F)

    @property
    def B(self) -> np.ndarray:
        return np.linalg.solve(self.M, self.G)

    def ss(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        n, m = self.G.shape
        return self.A, self.B, np.eye(n), np.zeros((n, m))

    def eigenvalues(self) -> np.ndarray:
        ev = np.linalg.eigvals(self.A)
        return ev[np.lexsort((ev.imag, ev.real))]

    def index(self, name: str) -> int:
        return self.states.index(name)

    def to_dict(self) -> dict:
        ev = self.eigenvalues()
        return {
            "states": list(self.states),
            "inputs": list(self.inputs),
            "M": self.M.tolist(),
            "F": self.F.tolist(),
            "G": self.G.tolist(),
            "eigenvalues": [[float(e.real), float(e.imag)] for e in ev],
            **self.meta,
        }

    def save(self, path: str | Path) -> None:
        Path(path).write_text(json.dumps(self.to_dict(), indent=1) + "\n")

    @classmethod
    def from_dict(cls, data, where: str = "model") -> LinearModel:
        if not isinstance(data, dict):
            raise ModelFileError(f"{where}: expected a JSON object with states, inputs, M, F, G")
        for key in ("states", "inputs", "M", "F", "G"):
            if key not in data:
                raise ModelFileError(f"{where}: missing key {key!r}")
        states, inputs = data["states"], data["inputs"]
        if not (isinstance(states, list) and all(isinstance(s, str) for s in states) and states):
            raise ModelFileError(f"{where}: 'states' must be a non-empty list of names")
        if not (isinstance(inputs, list) and all(isinstance(s, str) for s in inputs) and inputs):
            raise ModelFileError(f"{where}: 'inputs' must be a non-empty list of names")
        n, m = len(states), len(inputs)
        mats = {}
        for key, shape in (("M", (n, n)), ("F", (n, n)), ("G", (n, m))):
            try:
                a = np.array(data[key], dtype=float)
            except (TypeError, ValueError):
                raise ModelFileError(f"{where}: {key} is not a numeric matrix") from None
            if a.shape != shape:
                raise ModelFileError(f"{where}: {key} has shape {a.shape}, expected {shape} "
                                     f"for {n} states and {m} inputs")
            if not np.all(np.isfinite(a)):
                raise ModelFileError(f"{where}: {key} contains non-finite values")
            mats[key] = a
        cond = np.linalg.cond(mats["M"])
        if not math.isfinite(cond) or cond > 1e12:
            raise ModelFileError(f"{where}: M is singular (condition number {cond:.3g})")
        meta = {k: v for k, v in data.items() if k not in ("states", "inputs", "M", "F", "G", "eigenvalues")}
        return cls(list(states), list(inputs), mats["M"], mats["F"], mats["G"], meta)

    @classmethod
    def load(cls, path: str | Path) -> LinearModel:
        try:
            text = Path(path).read_text(encoding="utf-8")
        except OSError as exc:
            raise ModelFileError(f"cannot read model file {path}: {exc.strerror or exc}") from None
        except UnicodeDecodeError as exc:
            raise ModelFileError(f"model file {path} is not UTF-8 text (byte {exc.start}): not a model file") from None
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise ModelFileError(f"model file {path} is not valid JSON: {exc}") from None
        return cls.from_dict(data, where=f"model file {path}")
