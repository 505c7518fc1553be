"""The kernel's branch-free sin/cos (:mod:`quadsmc_gym._trig`) against the C library."""

from __future__ import annotations

import math

import numpy as np
import pytest
from numba import njit

from quadsmc_gym._trig import fcos, fcos_scalar, fsin, fsincos


@njit(cache=False)
def _loop(x):
    s = np.empty_like(x)
    c = np.empty_like(x)
    for i in range(x.size):
        s[i], c[i] = fsincos(x[i])
    return s, c


def _ulp(got, ref):
    return np.abs(got - ref) / np.spacing(np.abs(ref))


@pytest.mark.parametrize("scale", [0.8, 1.6, 10.0, 1e3, 1e5])
def test_within_two_ulp_of_libm(scale):
    x = np.random.default_rng(int(scale * 10)).uniform(-scale, scale, 50_000)
    s, c = _loop(x)
    rs = np.array([math.sin(v) for v in x])
    rc = np.array([math.cos(v) for v in x])
    assert _ulp(s, rs).max() <= 2.0
    assert _ulp(c, rc).max() <= 2.0


def test_quadrants_and_multiples_of_half_pi():
    k = np.arange(-40, 41)
    x = k * (math.pi / 2)
    s, c = _loop(x)
    # near the zeros the absolute error is what matters: a wrong reduction would miss by ~1e-16
    assert np.allclose(s, [math.sin(v) for v in x], rtol=1e-15, atol=1e-30)
    assert np.allclose(c, [math.cos(v) for v in x], rtol=1e-15, atol=1e-30)
    assert math.sin(math.pi) == pytest.approx(float(fsin(math.pi)), rel=1e-15)
    for v in (0.3, 1.9, 3.5, 5.0):  # one point in each quadrant, both signs
        for sgn in (1.0, -1.0):
            assert fsin(sgn * v) == pytest.approx(math.sin(sgn * v), rel=2e-16)
            assert fcos(sgn * v) == pytest.approx(math.cos(sgn * v), rel=2e-16)


def test_special_values():
    s, c = _loop(np.array([0.0, -0.0, 1e-300, 5e-324, math.nan, math.inf, -math.inf]))
    assert s[0] == 0.0 and c[0] == 1.0
    assert math.copysign(1.0, s[1]) == -1.0 and c[1] == 1.0
    assert s[2] == 1e-300 and s[3] == 5e-324 and c[2] == 1.0
    assert np.isnan(s[4:]).all() and np.isnan(c[4:]).all()


def test_scalar_and_loop_agree_bit_for_bit():
    x = np.random.default_rng(1).uniform(-4.0, 4.0, 257)
    s, c = _loop(x)
    assert all(fsin(v) == a and fcos(v) == b for v, a, b in zip(x, s, c, strict=True))


def test_scalar_cosine_is_the_branch_free_one_bit_for_bit():
    """``fcos_scalar`` (a branch on the quadrant) gives :func:`fcos`'s bits: random angles in
    every quadrant, the multiples of pi/4 (the quadrant boundaries), zeros and specials."""
    rng = np.random.default_rng(7)
    x = np.concatenate([rng.uniform(-50.0, 50.0, 20_000), np.arange(-64, 65) * (math.pi / 4),
                        np.nextafter(np.arange(-8, 9) * (math.pi / 4), math.inf),
                        [0.0, -0.0, 5e-324, 1e5, -1e5]])
    _, c = _loop(x)
    got = np.array([fcos_scalar(v) for v in x])
    assert got.tobytes() == c.tobytes()
    assert all(math.isnan(fcos_scalar(v)) for v in (math.nan, math.inf, -math.inf))

