"""The 1-cosine gust (:func:`quadsmc_gym.disturbances.gust`) and the ``heldout-gust`` scenario,
checked against the formula ``Delta_i = base_i + A_i/2 (1 - cos(2 pi (t - t0)/T))`` on
``[t0, t0 + T)`` (eq. (6): matched, added to each acceleration)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from quadsmc_gym import disturbances as dist
from quadsmc_gym import get_scenario
from quadsmc_gym.disturbances import Harmonic

T = np.linspace(0.0, 20.0, 4001)


def formula(t, amplitude, t0, dur, base_value):
    window = (t >= t0) & (t < t0 + dur)
    g = np.where(window, 0.5 * (1.0 - np.cos(2.0 * math.pi * (t - t0) / dur)), 0.0)
    return base_value + g[:, None] * np.broadcast_to(np.asarray(amplitude, dtype=float), (6,))


def test_gust_on_zero_base_any_length():
    amp = np.array([1.0, -2.0, 0.5, 3.0, 0.0, 4.0])
    d = dist.gust(amp, t_on=2.3, duration=0.7)
    np.testing.assert_allclose(d.evaluate(T), formula(T, amp, 2.3, 0.7, 0.0), rtol=0, atol=1e-12)
    # peak A at the middle, zero outside the window
    np.testing.assert_allclose(d.evaluate(2.3 + 0.35), amp, atol=1e-12)
    assert np.all(d.evaluate(np.array([0.0, 2.29, 3.0, 19.0])) == 0.0)


def test_gust_on_paper_nominal_is_exact_when_frequencies_match():
    d = dist.gust(2.5, t_on=10.0, duration=math.pi, base=dist._PAPER_BASE)
    base = (1.0 - 0.1 * np.sin(2.0 * T))[:, None]
    np.testing.assert_allclose(d.evaluate(T), formula(T, 2.5, 10.0, math.pi, base),
                               rtol=0, atol=1e-12)
    # continuous at both ends of the window
    for edge in (10.0, 10.0 + math.pi):
        np.testing.assert_allclose(d.evaluate(edge - 1e-9), d.evaluate(edge + 1e-9), atol=1e-7)


def test_gust_base_with_other_frequency_raises():
    with pytest.raises(ValueError, match="base.omega"):
        dist.gust(1.0, t_on=1.0, duration=0.5, base=dist._PAPER_BASE)
    # a base without a sine (offset only) is fine at any frequency
    d = dist.gust(1.0, t_on=1.0, duration=0.5, base=Harmonic(offset=0.3))
    np.testing.assert_allclose(d.evaluate(T), formula(T, 1.0, 1.0, 0.5, 0.3), atol=1e-12)


@pytest.mark.parametrize("kw, field", [({"duration": 0.0}, "duration"),
                                       ({"duration": math.inf}, "duration"),
                                       ({"t_on": math.nan}, "t_on"),
                                       ({"amplitude": [1.0, 2.0]}, "amplitude")])
def test_bad_gust_arguments_raise_naming_the_field(kw, field):
    with pytest.raises(ValueError, match=field):
        dist.gust(**kw)


def test_heldout_gust_scenario():
    sc = get_scenario("heldout-gust")
    assert sc.initial_state == (0.5, 0.1) * 6
    assert sc.disturbance.sample(np.random.default_rng(0)) is sc.disturbance  # deterministic
    base = (1.0 - 0.1 * np.sin(2.0 * T))[:, None]
    np.testing.assert_allclose(sc.disturbance.evaluate(T), formula(T, 2.5, 10.0, math.pi, base),
                               rtol=0, atol=1e-12)
