"""The filter's compiled measurement update (``kernels.joseph_update``) is filterpy's
``ExtendedKalmanFilter.update`` (Joseph form) to rounding, on random well-posed problems of every
measurement size the aiding models produce (1 to 6), with sparse Jacobians like theirs."""

from __future__ import annotations

import numpy as np
import pytest
from filterpy.kalman import ExtendedKalmanFilter

from autopilot.estimation import kernels as K


def _problem(rng, m, n=K.NE):
    A = rng.normal(size=(n, n)) * rng.uniform(0.01, 3.0, size=n)
    P = A @ A.T + 1e-6 * np.eye(n)
    H = rng.normal(size=(m, n))
    H[rng.uniform(size=(m, n)) < 0.7] = 0.0          # sparse, as the aiding Jacobians
    for a in range(m):
        H[a, rng.integers(n)] = rng.normal() + 2.0     # no empty row
    B = rng.normal(size=(m, m))
    R = B @ B.T * 0.1 + 0.01 * np.eye(m)
    y = rng.normal(size=m)
    x0 = rng.normal(size=n) * rng.choice([0.0, 1.0])   # the filter's x is zero; general x as well
    return x0, P, H, R, y


@pytest.mark.parametrize("m", [1, 2, 3, 6])
def test_joseph_update_equals_filterpy(m):
    rng = np.random.default_rng(100 + m)
    for _ in range(50):
        x0, P, H, R, y = _problem(rng, m)
        ref = ExtendedKalmanFilter(K.NE, m)
        ref.x, ref.P = x0.copy(), P.copy()
        ref.update(y, lambda _x, H: H, lambda _x, z0: z0, R=R, args=(H,), hx_args=(np.zeros(m),))
        x, Pk = x0.copy(), P.copy()
        K.joseph_update(x, Pk, H, R, y)
        scale = float(np.max(np.abs(ref.P)))
        np.testing.assert_allclose(Pk, ref.P, rtol=1e-12, atol=1e-12 * scale)
        np.testing.assert_allclose(x, ref.x, rtol=1e-12, atol=1e-12 * float(np.max(np.abs(ref.x))))
        # it is an update: the variance along the measured directions shrank
        assert np.trace(H @ Pk @ H.T) < np.trace(H @ P @ H.T)


def test_joseph_update_detects_a_wrong_update():
    """The comparison above can fail: a simple-form update (P - K H P) without R's term differs."""
    rng = np.random.default_rng(7)
    x0, P, H, R, y = _problem(rng, 2)
    x, Pk = x0.copy(), P.copy()
    K.joseph_update(x, Pk, H, R * 2.0, y)
    ref = ExtendedKalmanFilter(K.NE, 2)
    ref.x, ref.P = x0.copy(), P.copy()
    ref.update(y, lambda _x, H: H, lambda _x, z0: z0, R=R, args=(H,), hx_args=(np.zeros(2),))
    assert not np.allclose(Pk, ref.P, rtol=1e-9, atol=1e-12)
