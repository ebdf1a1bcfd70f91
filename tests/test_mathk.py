"""The shared compiled math helpers (``autopilot.mathk``): the formulas are the right ones, the variants the
kernels use agree with each other bit for bit, and no kernel module of the autopilot keeps its own copy."""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np

from autopilot import mathk as mk
from autopilot.control.base import VehicleState
from autopilot.control.reference import dcm_to_quat as ref_dcm_to_quat
from autopilot.control.reference import quat_mul as ref_quat_mul

REPO = Path(__file__).resolve().parent.parent
rng = np.random.default_rng(15)


def _unit(q):
    return q / np.linalg.norm(q)


def _quats(n=200):
    qs = [_unit(rng.normal(size=4)) for _ in range(n)]
    # near each Shepperd branch: trace > 0, and 180 deg turns about x, y, z (R00, R11, R22 largest)
    qs += [np.array([1.0, 0.0, 0.0, 0.0]), _unit(np.array([0.01, 1.0, 0.02, 0.0])),
           _unit(np.array([0.01, 0.0, 1.0, 0.02])), _unit(np.array([0.01, 0.02, 0.0, 1.0]))]
    return qs


def test_quaternion_product_rotation_matrix_and_back():
    for q in _quats():
        p = _unit(rng.normal(size=4))
        assert np.array_equal(np.array(mk.quat_mul(*q, *p)), ref_quat_mul(q, p))     # the Python spec, exactly
        R = np.empty((3, 3))
        mk.quat_to_dcm(q, R)
        assert np.array_equal(R, VehicleState(np.zeros(3), np.zeros(3), q, np.zeros(3)).dcm())
        assert np.allclose(R @ R.T, np.eye(3), atol=1e-12) and abs(np.linalg.det(R) - 1.0) < 1e-12
        # the rotation of a product is the product of the rotations
        Rp, Rqp = np.empty((3, 3)), np.empty((3, 3))
        mk.quat_to_dcm(p, Rp)
        mk.quat_to_dcm(np.array(mk.quat_mul(*q, *p)), Rqp)
        assert np.allclose(Rqp, R @ Rp, atol=1e-12)
        # rows, columns and R v as the kernels use them: the same bits as the full matrix
        assert mk.dcm_row2(*q) == tuple(R[2]) and mk.dcm_col2(*q) == tuple(R[:, 2])
        v = rng.normal(size=3)
        assert np.allclose(mk.rotate(q, *v), R @ v, atol=1e-12)
        # back to the quaternion (w >= 0): Shepperd's method, as the plain-Python reference computes it
        back = np.array(mk.dcm_to_quat(*R.ravel()))
        assert np.allclose(back, ref_dcm_to_quat(R), atol=1e-15)
        assert np.allclose(back, q if q[0] >= 0 else -q, atol=1e-9)


def test_rotation_vector_exp_log_euler_and_cross():
    for _ in range(200):
        r = rng.normal(size=3)
        r *= rng.choice([1e-12, 1e-3, 3.0]) / np.linalg.norm(r)       # up to 3 rad (< pi: log is the shortest)
        q = np.array(mk.quat_exp(*r))
        assert abs(np.linalg.norm(q) - 1.0) < 1e-12
        assert np.allclose(mk.quat_log(*q), r, atol=1e-12 * max(1.0, np.linalg.norm(r)))
        qq = _unit(rng.normal(size=4))
        s = qq.copy()
        mk.quat_rotvec_step(s, *r)
        assert np.array_equal(s, np.array(mk.quat_normalize(*mk.quat_mul(*qq, *q))))
        a, b = rng.normal(size=3), rng.normal(size=3)
        assert np.allclose(mk.cross3(*a, *b), np.cross(a, b), atol=1e-15)
    roll, pitch, yaw = 0.3, -0.2, 2.5
    cr, sr, cp, sp, cy, sy = (math.cos(roll / 2), math.sin(roll / 2), math.cos(pitch / 2), math.sin(pitch / 2),
                              math.cos(yaw / 2), math.sin(yaw / 2))
    q = (cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy,
         cr * cp * sy - sr * sp * cy)
    assert np.allclose(mk.quat_to_euler(*q), (roll, pitch, yaw), atol=1e-12)


def test_small_matrix_products():
    for m in range(1, 7):
        A = rng.normal(size=(15, 15)) * (rng.random((15, 15)) < 0.3)
        B = rng.normal(size=(15, m))
        H = rng.normal(size=(m, 15)) * (rng.random((m, 15)) < 0.3)
        out, dense = np.empty((15, m)), np.empty((15, m))
        mk.matmul_sparse_a(A, B, out)
        mk.matmul(A, B, dense)
        assert np.allclose(out, A @ B, atol=1e-12) and np.allclose(dense, A @ B, atol=1e-12)
        out2 = np.empty((15, m))
        mk.matmul_bt_sparse_b(A, H, out2)
        assert np.allclose(out2, A @ H.T, atol=1e-12)
        x = rng.normal(size=15)
        x0 = x.copy()
        v = rng.normal(size=m)
        mk.matvec_add(B, v, x)
        assert np.allclose(x, x0 + B @ v, atol=1e-12)


# the hand-written forms that live in mathk only (quaternion product, DCM entries, Shepperd's trace branch)
COPIES = (r"\w0 \* \w0 - \w1 \* \w1 - \w2 \* \w2 - \w3 \* \w3", r"1\.0 - 2\.0 \* \(\w+ \* \w+ \+ \w+ \* \w+\)",
          r"2\.0 \* math\.sqrt\(tr \+ 1\.0\)")


def test_no_kernel_module_of_the_autopilot_keeps_its_own_copy():
    seen = []
    for path in sorted((REPO / "autopilot").rglob("*.py")):
        text = path.read_text()
        if "njit" not in text or path.name == "mathk.py":
            continue
        for pat in COPIES:
            if re.search(pat, text):
                seen.append((str(path.relative_to(REPO)), pat))
    assert seen == [], f"hand-written copies of autopilot.mathk's formulas: {seen}"
    assert re.search(COPIES[0], (REPO / "autopilot" / "mathk.py").read_text())    # the patterns do match
