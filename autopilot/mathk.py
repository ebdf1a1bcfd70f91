"""Small compiled (numba) math helpers that the flight software's kernels share: quaternions, rotation
matrices, 3-vectors and the small dense matrix products of the filter.

One copy of each formula.  The kernels in ``estimation/``, ``estimation/aiding/`` and ``control/`` call these
(numba compiles them into the caller); ``sitl`` may import them too (the dependency runs sitl -> autopilot).
Every helper keeps the operation order of the hand-written copies it replaced, so that factoring the math
out changed no result bit (floating-point addition is not associative: ``a*b + c*d + e*f`` is evaluated
left to right, here as there).

Conventions: quaternions (w, x, y, z), scalar first, Hamilton product; ``quat_to_dcm(q)`` is the body ->
NED (world) rotation matrix R of a body -> NED quaternion, ``rotate(q, v) = R v``.  Scalars in, tuples out
for the 3- and 4-vector helpers (no allocation); matrices are written into caller-provided arrays.
"""

from __future__ import annotations

import math

from numba import njit


# ---------------------------------------------------------------- quaternions
@njit(cache=True)
def quat_mul(a0, a1, a2, a3, b0, b1, b2, b3):
    """Hamilton product a (x) b."""
    return (a0 * b0 - a1 * b1 - a2 * b2 - a3 * b3,
            a0 * b1 + a1 * b0 + a2 * b3 - a3 * b2,
            a0 * b2 - a1 * b3 + a2 * b0 + a3 * b1,
            a0 * b3 + a1 * b2 - a2 * b1 + a3 * b0)


@njit(cache=True)
def quat_normalize(w, x, y, z):
    """q / |q| (each component divided by the norm)."""
    n = math.sqrt(w * w + x * x + y * y + z * z)
    return w / n, x / n, y / n, z / n


@njit(cache=True)
def quat_exp(rx, ry, rz):
    """Unit quaternion of the rotation vector (rx, ry, rz) (rad)."""
    a = math.sqrt(rx * rx + ry * ry + rz * rz)
    if a < 1e-9:
        return 1.0, 0.5 * rx, 0.5 * ry, 0.5 * rz
    s = math.sin(0.5 * a) / a
    return math.cos(0.5 * a), rx * s, ry * s, rz * s


@njit(cache=True)
def quat_log(w, x, y, z):
    """Rotation vector (rad) of a unit quaternion (shortest rotation)."""
    if w < 0.0:
        w, x, y, z = -w, -x, -y, -z
    n = math.sqrt(x * x + y * y + z * z)
    if n < 1e-12:
        return 2.0 * x, 2.0 * y, 2.0 * z
    a = 2.0 * math.atan2(n, w)
    return a * x / n, a * y / n, a * z / n


@njit(cache=True)
def quat_rotvec_step(q, rx, ry, rz):
    """q[0:4] <- normalise(q (x) Exp(r)) in place: one attitude step by the rotation vector r (rad)."""
    e0, e1, e2, e3 = quat_exp(rx, ry, rz)
    w, x, y, z = quat_mul(q[0], q[1], q[2], q[3], e0, e1, e2, e3)
    q[0], q[1], q[2], q[3] = quat_normalize(w, x, y, z)


@njit(cache=True)
def quat_to_dcm(q, R):
    """Body -> NED rotation matrix of q (w, x, y, z) into R (3x3)."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    R[0, 0] = 1.0 - 2.0 * (y * y + z * z)
    R[0, 1] = 2.0 * (x * y - w * z)
    R[0, 2] = 2.0 * (x * z + w * y)
    R[1, 0] = 2.0 * (x * y + w * z)
    R[1, 1] = 1.0 - 2.0 * (x * x + z * z)
    R[1, 2] = 2.0 * (y * z - w * x)
    R[2, 0] = 2.0 * (x * z - w * y)
    R[2, 1] = 2.0 * (y * z + w * x)
    R[2, 2] = 1.0 - 2.0 * (x * x + y * y)


@njit(cache=True)
def dcm_row2(w, x, y, z):
    """The third row of quat_to_dcm (R31, R32, R33): the NED "down" component of the body axes."""
    return 2.0 * (x * z - w * y), 2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y)


@njit(cache=True)
def dcm_col2(w, x, y, z):
    """The third column of quat_to_dcm (R13, R23, R33): body z (down) in NED."""
    return 2.0 * (x * z + w * y), 2.0 * (y * z - w * x), 1.0 - 2.0 * (x * x + y * y)


@njit(cache=True)
def rotate(q, v0, v1, v2):
    """R(q) v without forming R."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    return ((1.0 - 2.0 * (y * y + z * z)) * v0 + 2.0 * (x * y - w * z) * v1 + 2.0 * (x * z + w * y) * v2,
            2.0 * (x * y + w * z) * v0 + (1.0 - 2.0 * (x * x + z * z)) * v1 + 2.0 * (y * z - w * x) * v2,
            2.0 * (x * z - w * y) * v0 + 2.0 * (y * z + w * x) * v1 + (1.0 - 2.0 * (x * x + y * y)) * v2)


@njit(cache=True)
def quat_to_euler(w, x, y, z):
    """ZYX Euler angles (roll, pitch, yaw) of q (rad); the pitch argument clipped to [-1, 1]."""
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return roll, pitch, yaw


@njit(cache=True)
def dcm_to_quat(r00, r01, r02, r10, r11, r12, r20, r21, r22):
    """Rotation matrix -> unit quaternion (w, x, y, z) with w >= 0 (Shepperd's method, normalised)."""
    tr = r00 + r11 + r22
    if tr > 0:
        s = 2.0 * math.sqrt(tr + 1.0)
        w, x, y, z = 0.25 * s, (r21 - r12) / s, (r02 - r20) / s, (r10 - r01) / s
    elif r00 > r11 and r00 > r22:
        s = 2.0 * math.sqrt(1.0 + r00 - r11 - r22)
        w, x, y, z = (r21 - r12) / s, 0.25 * s, (r01 + r10) / s, (r02 + r20) / s
    elif r11 > r22:
        s = 2.0 * math.sqrt(1.0 + r11 - r00 - r22)
        w, x, y, z = (r02 - r20) / s, (r01 + r10) / s, 0.25 * s, (r12 + r21) / s
    else:
        s = 2.0 * math.sqrt(1.0 + r22 - r00 - r11)
        w, x, y, z = (r10 - r01) / s, (r02 + r20) / s, (r12 + r21) / s, 0.25 * s
    w, x, y, z = quat_normalize(w, x, y, z)
    if w < 0:
        w, x, y, z = -w, -x, -y, -z
    return w, x, y, z


# ---------------------------------------------------------------- 3-vectors
@njit(cache=True)
def cross3(a0, a1, a2, b0, b1, b2):
    """a x b."""
    return a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0


# ---------------------------------------------------------------- small dense products (into out)
@njit(cache=True)
def matmul(A, B, out):
    """out = A B (sum over k in ascending order)."""
    n, m = A.shape
    p = B.shape[1]
    for i in range(n):
        for j in range(p):
            acc = 0.0
            for k in range(m):
                acc += A[i, k] * B[k, j]
            out[i, j] = acc


@njit(cache=True)
def matmul_sparse_a(A, B, out):
    """out = A B, skipping the zeros of A (Jacobians and transition matrices are mostly zero)."""
    n, m = A.shape
    p = B.shape[1]
    for i in range(n):
        for j in range(p):
            acc = 0.0
            for k in range(m):
                f = A[i, k]
                if f != 0.0:
                    acc += f * B[k, j]
            out[i, j] = acc


@njit(cache=True)
def matmul_bt_sparse_b(A, B, out):
    """out = A B^T, skipping the zeros of B (P H^T with a sparse H)."""
    n, m = A.shape
    p = B.shape[0]
    for i in range(n):
        for j in range(p):
            acc = 0.0
            for k in range(m):
                h = B[j, k]
                if h != 0.0:
                    acc += A[i, k] * h
            out[i, j] = acc


@njit(cache=True)
def matvec_add(A, v, x):
    """x <- x + A v (each row's sum formed first, then added)."""
    n, m = A.shape
    for i in range(n):
        acc = 0.0
        for k in range(m):
            acc += A[i, k] * v[k]
        x[i] = x[i] + acc


__all__ = ["cross3", "dcm_col2", "dcm_row2", "dcm_to_quat", "matmul", "matmul_bt_sparse_b", "matmul_sparse_a",
           "matvec_add", "quat_exp", "quat_log", "quat_mul", "quat_normalize", "quat_rotvec_step", "quat_to_dcm",
           "quat_to_euler", "rotate"]
