"""Named scenarios (paper Section 5, docs/design.md): contents, overrides, validation."""

from __future__ import annotations

import math

import numpy as np
import pytest

from quadsmc_gym import PAPER, REFERENCE, Scenario, get_scenario, scenario_names
from quadsmc_gym import disturbances as dist
from quadsmc_gym import references as refs
from quadsmc_gym.scenarios import check_rates

T = np.linspace(0.0, 20.0, 2001)


def test_registered_names():
    names = scenario_names()
    assert names == sorted(names)
    for required in ("paper-nominal", "paper-abrupt", "paper-abrupt-reference"):
        assert required in names


def test_paper_nominal_is_section_5_1():
    sc = get_scenario("paper-nominal")
    assert sc.params == PAPER
    assert sc.initial_state == (0.1,) * 12  # Table 3: z_i(0) = 0.1
    assert sc.initial_noise == 0.0
    assert sc.duration == 20.0 and sc.sim_dt == 1e-3 and sc.control_dt == 1e-2
    assert sc.max_steps == 2000 and sc.n_substeps == 10
    np.testing.assert_allclose(sc.disturbance.evaluate(T), dist.paper_nominal().evaluate(T))
    q = sc.reference.evaluate(T)[0]
    np.testing.assert_array_equal(q, refs.paper().evaluate(T)[0])


def test_paper_abrupt_is_section_5_2():
    sc = get_scenario("paper-abrupt")
    assert sc.params == PAPER
    assert sc.initial_state == (0.5, 0.1) * 6
    d = sc.disturbance.evaluate(T)
    inside = (T >= 10.0) & (T < 15.0)
    np.testing.assert_allclose(d[inside, 0], 2.5 * np.sin(2 * T[inside]), atol=1e-15)
    np.testing.assert_allclose(d[~inside, 0], 1 - 0.1 * np.sin(2 * T[~inside]), atol=1e-15)
    assert get_scenario("paper-abrupt-reference").params == REFERENCE


@pytest.mark.parametrize("name", scenario_names())
def test_every_scenario_is_consistent(name):
    sc = get_scenario(name)
    assert sc.name == name
    assert len(sc.initial_state) == 12 and all(math.isfinite(v) for v in sc.initial_state)
    d = sc.disturbance.sample(np.random.default_rng(0))
    assert np.all(np.isfinite(d.evaluate(T)))
    assert all(np.all(np.isfinite(a)) for a in sc.reference.evaluate(T))
    assert sc.max_steps == round(sc.duration / sc.control_dt)


def test_get_scenario_returns_fresh_equal_objects_and_passes_scenarios_through():
    a, b = get_scenario("paper-abrupt"), get_scenario("paper-abrupt")
    assert a == b
    assert get_scenario(a) is a


def test_unknown_scenario_lists_valid_names():
    with pytest.raises(ValueError) as exc:
        get_scenario("paper-abrubt")
    msg = str(exc.value)
    assert "paper-abrubt" in msg
    for name in scenario_names():
        assert name in msg


def test_overrides():
    sc = get_scenario("paper-abrupt", params="reference", duration=3.0, control_dt=2e-2,
                      sim_dt=5e-4)
    assert sc.params == REFERENCE
    assert sc.max_steps == 150 and sc.n_substeps == 40
    with pytest.raises(TypeError):
        get_scenario("paper-abrupt", no_such_field=1.0)


@pytest.mark.parametrize("duration, control_dt, steps", [
    (20.0, 1e-2, 2000), (20.0, 2e-2, 1000), (1.0, 1e-3, 1000), (0.11, 1e-2, 11), (0.12, 3e-2, 4),
    (20.0, 5e-3, 4000), (0.3, 1e-1, 3),  # 0.3 / 0.1 = 2.9999999999999996 in binary
])
def test_max_steps_is_duration_over_control_dt(duration, control_dt, steps):
    sc = get_scenario("paper-nominal", duration=duration, control_dt=control_dt, sim_dt=1e-3)
    assert sc.max_steps == steps


@pytest.mark.parametrize("duration, control_dt", [(0.105, 1e-2), (0.1, 3e-2), (20.005, 1e-2)])
def test_duration_not_a_whole_number_of_control_steps_raises(duration, control_dt):
    with pytest.raises(ValueError, match=r"duration.*whole number.*control_dt"):
        get_scenario("paper-nominal", duration=duration, control_dt=control_dt, sim_dt=1e-3)


@pytest.mark.parametrize("sim_dt, control_dt, field", [
    (0.0, 1e-2, "sim_dt"), (-1e-3, 1e-2, "sim_dt"), (math.nan, 1e-2, "sim_dt"),
    (math.inf, 1e-2, "sim_dt"), (1e-3, 0.0, "control_dt"), (1e-3, -1e-2, "control_dt"),
    (1e-3, 1.5e-3, "control_dt"), (1e-2, 1e-3, "control_dt"), (1e-3, "0.01", "control_dt"),
])
def test_invalid_rates_raise_naming_the_field(sim_dt, control_dt, field):
    with pytest.raises(ValueError, match=field):
        check_rates(sim_dt, control_dt)
    with pytest.raises(ValueError, match=field):
        get_scenario("paper-nominal", sim_dt=sim_dt, control_dt=control_dt)


def test_check_rates_accepts_float_multiples():
    assert check_rates(1e-3, 1e-2) == 10
    assert check_rates(1e-3, 3e-3) == 3  # 3e-3 / 1e-3 is not exactly 3 in binary
    assert check_rates(2e-3, 2e-3) == 1


@pytest.mark.parametrize("field, value", [
    ("duration", 0.0), ("duration", -1.0), ("duration", math.nan),
    ("initial_noise", -0.1), ("initial_state", (0.0,) * 11),
    ("initial_state", (math.nan,) + (0.0,) * 11),
])
def test_invalid_scenario_fields(field, value):
    with pytest.raises(ValueError, match=field):
        get_scenario("paper-nominal", **{field: value})


def test_disturbance_must_be_sampleable():
    with pytest.raises(ValueError, match="disturbance"):
        get_scenario("paper-nominal", disturbance=lambda t: 0.0)


def test_initial_state_sampling():
    det = get_scenario("paper-abrupt")
    z = det.sample_initial_state(np.random.default_rng(0))
    np.testing.assert_array_equal(z, (0.5, 0.1) * 6)
    noisy = get_scenario("hover-nominal")
    assert noisy.initial_noise > 0
    a = noisy.sample_initial_state(np.random.default_rng(5))
    b = noisy.sample_initial_state(np.random.default_rng(5))
    c = noisy.sample_initial_state(np.random.default_rng(6))
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    dev = np.stack([noisy.sample_initial_state(np.random.default_rng(s)) for s in range(400)])
    dev -= np.array(noisy.initial_state)
    assert np.std(dev) == pytest.approx(noisy.initial_noise, rel=0.1)


def test_scenario_is_frozen_and_hashable_fields():
    sc = get_scenario("paper-nominal")
    with pytest.raises(AttributeError):
        sc.duration = 3.0  # type: ignore[misc]
    assert isinstance(sc, Scenario)
    assert sc.replace(duration=3.0).duration == 3.0 and sc.duration == 20.0
