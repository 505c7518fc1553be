"""Plant and nominal model apart, sensor noise on the measured state, and the two model
options for the printed terms that are not physical (odd friction, consistent rotor spin)."""

from __future__ import annotations

import dataclasses
import math

import gymnasium as gym
import numpy as np
import pytest

import quadsmc_gym  # noqa: F401  (registers QuadSMC-v0)
from quadsmc_gym import disturbances as dist
from quadsmc_gym.diagnostics import plant_rhs
from quadsmc_gym.layout import N_STATE, OBS
from quadsmc_gym.params import PAPER, REFERENCE, QuadParams
from quadsmc_gym.scenarios import (
    Scenario,
    SensorNoise,
    get_scenario,
    is_random,
    mismatch,
    scenario_names,
)
from quadsmc_gym.simulator import Simulator

MISMATCH = ("paper-abrupt-mass+15", "paper-abrupt-mass-15", "paper-abrupt-inertia+25",
            "paper-abrupt-inertia-25", "paper-abrupt-drag-x3")


# ---------------------------------------------------------------------------------------------
# Plant and model apart
# ---------------------------------------------------------------------------------------------
def test_mismatch_scenarios_are_named_and_change_only_the_plant():
    for name in MISMATCH:
        assert name in scenario_names()
        sc = get_scenario(name)
        assert sc.mismatched and sc.model == PAPER and sc.params != PAPER
    sc = get_scenario("paper-abrupt-mass+15")
    assert sc.params.mass == pytest.approx(1.15 * PAPER.mass, rel=1e-15)
    assert sc.params.inertia == PAPER.inertia
    sc = get_scenario("paper-abrupt-inertia-25")
    assert sc.params.inertia == pytest.approx(tuple(0.75 * np.array(PAPER.inertia)))
    sc = get_scenario("paper-abrupt-drag-x3")
    assert sc.params.k_fa == pytest.approx(tuple(3 * np.array(PAPER.k_fa)))
    base = get_scenario("paper-abrupt")
    assert not base.mismatched and base.model is base.params and base.model_params is None
    # everything but the plant is paper-abrupt's
    assert sc.replace(params=base.params, model_params=None, name=base.name) == base


def test_model_equal_to_plant_is_stored_as_none_so_replace_moves_both():
    sc = Scenario(name="x", params="paper", model_params=PAPER, reference=get_scenario(
        "paper-abrupt").reference, disturbance=dist.zero(), initial_state=(0.0,) * 12)
    assert sc.model_params is None and not sc.mismatched
    moved = sc.replace(params="reference")
    assert moved.model == REFERENCE and not moved.mismatched
    mm = get_scenario("paper-abrupt-mass+15")
    assert mm.replace(duration=5.0).model == PAPER  # a mismatch survives other changes


def test_simulator_integrates_the_plant_and_maps_with_the_model():
    calm = {"disturbance": dist.zero(), "initial_state": (0.0,) * 12}
    mm = get_scenario("paper-abrupt-mass+15").replace(**calm)
    nom = get_scenario("paper-abrupt").replace(**calm)
    s_mm, s_nom = Simulator(mm), Simulator(nom)
    np.testing.assert_array_equal(s_mm.u_lo, s_nom.u_lo)  # bounds of the model
    np.testing.assert_array_equal(s_mm.u_hi, s_nom.u_hi)
    assert s_mm.plant_params[0] == mm.params
    for s in (s_mm, s_nom):
        s.reset([np.random.default_rng(0)])
    # the model's hover thrust, level and calm: the nominal plant hovers, the heavier sinks
    # with z'' = M g / M_p - g (drag K_fd z' / M_p is below 1e-3 of it here)
    u = np.array([[0.0, 0.0, PAPER.hover_thrust, 0.0, 0.0, 0.0]])
    for _ in range(50):
        s_mm.step(u, normalized=False)
        s_nom.step(u, normalized=False)
    assert abs(s_nom.z[0, 5]) < 1e-12
    expected = 0.5 * (PAPER.hover_thrust / mm.params.mass - PAPER.gravity)
    assert s_mm.z[0, 5] == pytest.approx(expected, rel=2e-3)


def test_env_and_runner_take_the_model_for_controllers():
    from baselines import BarrierAdaptiveNTSMC, run_closed_loop

    env = gym.make("QuadSMC-v0", scenario="paper-abrupt-mass+15").unwrapped
    env.reset(seed=0)
    assert env.plant_params.mass == pytest.approx(0.5589)
    assert env.physical_to_action(np.array([0, 0, PAPER.hover_thrust, 0, 0, 0]))[2] == 0.0
    seen = []

    def factory(params, dt):
        seen.append(params)
        return BarrierAdaptiveNTSMC(params, dt=dt)

    ts = run_closed_loop(factory, "paper-abrupt-mass+15", duration=1.0)
    assert seen == [PAPER]
    ts_nom = run_closed_loop(factory, "paper-abrupt", duration=1.0)
    assert not np.allclose(ts["z"].to_numpy(), ts_nom["z"].to_numpy())


def test_mismatch_helper_validates_and_names():
    sc = mismatch("paper-abrupt-reference", mass=-0.1, drag=2.0)
    assert sc.name == "paper-abrupt-reference-mass-10-drag-x2"
    assert sc.model == REFERENCE
    with pytest.raises(ValueError, match="mass"):
        mismatch("paper-abrupt", mass=-1.0)
    with pytest.raises(ValueError, match="drag"):
        mismatch("paper-abrupt", drag=math.nan)


# ---------------------------------------------------------------------------------------------
# Sensor noise
# ---------------------------------------------------------------------------------------------
NOISE = {"position": 0.01, "velocity": 0.02, "attitude": 0.005, "rate": (0.01, 0.02, 0.03)}


def test_sensor_noise_observation_is_one_consistent_measurement():
    sc = get_scenario("paper-abrupt").replace(sensor_noise=NOISE)
    env = gym.make("QuadSMC-v0", scenario=sc).unwrapped
    obs, info = env.reset(seed=3)
    integ = np.zeros(6)
    rng = np.random.default_rng(99)
    for _ in range(30):
        zm = info["measured_state"]
        assert not np.array_equal(zm, info["state"])
        np.testing.assert_allclose(obs[OBS["error"]], zm[0::2] - info["reference"], atol=1e-6)
        np.testing.assert_allclose(obs[OBS["error_rate"]],
                                   zm[1::2] - info["reference_velocity"], atol=1e-6)
        np.testing.assert_allclose(obs[OBS["attitude"]], zm[6::2], atol=1e-6)
        np.testing.assert_allclose(obs[OBS["error_integral"]], integ, atol=1e-6)
        obs, _, term, trunc, info = env.step(rng.uniform(-0.05, 0.05, 6).astype(np.float32))
        integ = np.clip(integ + (info["measured_state"][0::2] - info["reference"]) * 0.01,
                        -5, 5)
    # the spread of the measurement is the configured one (per sensor)
    sn = SensorNoise(**NOISE)
    draws = np.array([sn.measure(np.zeros(N_STATE), rng) for _ in range(4000)])
    np.testing.assert_allclose(draws.std(axis=0), sn.std(), rtol=0.06)
    np.testing.assert_array_equal(sn.std()[[7, 9, 11]], [0.01, 0.02, 0.03])


def test_sensor_noise_same_seed_same_measurements_and_no_noise_unchanged():
    sc = get_scenario("paper-abrupt").replace(sensor_noise=NOISE)
    a = gym.make("QuadSMC-v0", scenario=sc)
    b = gym.make("QuadSMC-v0", scenario=sc)
    oa, _ = a.reset(seed=5)
    ob, _ = b.reset(seed=5)
    np.testing.assert_array_equal(oa, ob)
    clean = gym.make("QuadSMC-v0", scenario="paper-abrupt")
    oc, _ = clean.reset(seed=5)
    assert not np.array_equal(oa, oc)
    act = np.full(6, 0.01, dtype=np.float32)
    for _ in range(5):
        ra, rb = a.step(act), b.step(act)
        np.testing.assert_array_equal(ra[0], rb[0])
        rc = clean.step(act)
        np.testing.assert_array_equal(ra[4]["state"], rc[4]["state"])  # the plant is untouched


def test_runner_gives_controllers_the_noisy_measurement():
    from baselines import BarrierAdaptiveNTSMC, run_closed_loop

    sc = get_scenario("paper-abrupt").replace(sensor_noise={"position": 0.002}, duration=1.0)
    seen = []

    class Spy(BarrierAdaptiveNTSMC):
        def __call__(self, t, state, reference):
            seen.append(np.array(state, copy=True))
            return super().__call__(t, state, reference)

    ts = run_closed_loop(Spy, sc, n=2, seeds=[4, 5])
    z = ts[ts.episode == 0][["x", "y", "z"]].to_numpy()
    zm = np.array([s[0, 0:6:2] for s in seen])
    diff = zm[: len(z)] - z
    assert 0.001 < diff.std() < 0.003
    seen.clear()
    ts_true = run_closed_loop(Spy, sc, n=2, seeds=[4, 5], measured=False)
    np.testing.assert_array_equal(np.array([s[0, 0:6:2] for s in seen])[: len(z)],
                                  ts_true[ts_true.episode == 0][["x", "y", "z"]].to_numpy())


def test_is_random_counts_every_source():
    sc = get_scenario("paper-abrupt")
    assert not is_random(sc)
    assert is_random(sc.replace(sensor_noise={"rate": 0.01}))
    assert is_random(sc.replace(initial_noise=0.01))
    assert is_random(sc, randomize={"mass": 0.1})
    assert not is_random(sc, randomize={"mass": 0.0})
    assert is_random(sc, obs_noise_std=0.001)
    assert is_random(get_scenario("heldout-random-step"))
    assert is_random(sc.replace(disturbance=dist.noise(0.5, tau=0.5)))
    assert not is_random(get_scenario("paper-abrupt-mass+15"))


def test_sensor_noise_bad_input():
    with pytest.raises(ValueError, match="sensor_noise"):
        get_scenario("paper-abrupt").replace(sensor_noise={"gps": 1.0})
    with pytest.raises(ValueError, match="SensorNoise.rate"):
        SensorNoise(rate=-0.1)
    with pytest.raises(ValueError, match="SensorNoise.position"):
        SensorNoise(position=(0.1, math.nan, 0.0))


# ---------------------------------------------------------------------------------------------
# Odd friction
# ---------------------------------------------------------------------------------------------
def _rates_derivative(params: QuadParams, rate: float) -> np.ndarray:
    """The kernel's phi'', theta'', psi'' at rates ``rate`` (all else zero, no input, no
    disturbance)."""
    sc = Scenario(name="rhs", params=params, reference=get_scenario("paper-abrupt").reference,
                  disturbance=dist.zero(), initial_state=(0.0,) * 12)
    sim = Simulator(sc, 1)
    sim.reset([np.random.default_rng(0)])
    z = np.zeros(N_STATE)
    z[7] = z[9] = z[11] = rate
    return plant_rhs(sim)(0.0, z, np.zeros(6))[7::2]


@pytest.mark.parametrize("w", [0.3, 1.0, 2.5, 17.0])
def test_odd_friction_is_odd_and_printed_is_even(w):
    odd = dataclasses.replace(REFERENCE, inertia=(1e-3, 1e-3, 1e-3), friction="odd")
    printed = dataclasses.replace(odd, friction="printed")
    # equal inertias: no coupling terms, only friction remains
    np.testing.assert_array_equal(_rates_derivative(odd, -w), -_rates_derivative(odd, w))
    np.testing.assert_array_equal(_rates_derivative(printed, -w), _rates_derivative(printed, w))
    np.testing.assert_array_equal(_rates_derivative(odd, w), _rates_derivative(printed, w))
    expected = -np.array(odd.k_fa) * w * w / 1e-3
    np.testing.assert_allclose(_rates_derivative(odd, w), expected, rtol=1e-14)
    assert not np.array_equal(odd.to_array(), printed.to_array())


def test_model_option_fields_validated():
    with pytest.raises(ValueError, match="QuadParams.friction"):
        QuadParams(friction="even")
    with pytest.raises(ValueError, match="QuadParams.rotor_spin"):
        QuadParams(rotor_spin="cw")
    assert PAPER.friction == "printed" and PAPER.rotor_spin == "printed"
    for name in scenario_names():
        sc = get_scenario(name)
        assert sc.params.friction == "printed" and sc.params.rotor_spin == "printed", name


def _final_rate(params: QuadParams, rates: np.ndarray, seconds: float = 3.0) -> np.ndarray:
    """Roll rate after ``seconds`` at full positive roll authority (50 rad/s^2), no
    disturbance, from phi' = rates (all other states zero)."""
    sc = Scenario(name="runaway", params=params, reference=get_scenario("paper-abrupt").reference,
                  disturbance=dist.zero(), initial_state=(0.0,) * 12, duration=seconds)
    sim = Simulator(sc, len(rates), saturate=False)
    for i, w in enumerate(rates):
        z0 = np.zeros(N_STATE)
        z0[7] = w
        sim.reset_env(i, np.random.default_rng(0), state=z0)
    u = np.zeros((len(rates), 6))
    u[:, 2] = params.hover_thrust
    u[:, 3] = 50.0 * params.inertia[0] / params.arm_length
    with np.errstate(all="ignore"):
        for _ in range(sc.max_steps):
            sim.step(u, normalized=False)
    return sim.z[:, 7].copy()


def test_runaway_threshold_measured_equals_derived():
    """Printed friction on the paper preset: phi'' = 50 - (K_fa/I_xx) phi'^2 at full
    authority, so a rate below -sqrt(50 I_xx / K_fa) = -1.854 rad/s runs away; odd friction
    recovers from any rate."""
    derived = -math.sqrt(50.0 * PAPER.inertia[0] / PAPER.k_fa[0])
    assert derived == pytest.approx(-1.854, abs=5e-4)
    lo, hi = -3.0, -1.0  # runaway at lo, recovery at hi
    for _ in range(4):  # bracket the boundary, 17 rates per round
        rates = np.linspace(lo, hi, 17)
        w_end = _final_rate(PAPER, rates)
        recovers = np.isfinite(w_end) & (w_end > 0)
        assert not recovers[0] and recovers[-1]
        j = int(np.argmax(recovers))
        lo, hi = rates[j - 1], rates[j]
    assert hi - lo < 1e-4
    assert lo <= derived + 1e-4 and derived - 1e-4 <= hi
    odd = dataclasses.replace(PAPER, friction="odd")
    w_end = _final_rate(odd, np.array([-3.0, -1.9, -1.86, -10.0]))
    assert np.all(w_end > 0)
    # with odd friction the rate settles at +sqrt(50 I / K_fa), the same balance
    np.testing.assert_allclose(w_end, -derived, rtol=1e-3)


# ---------------------------------------------------------------------------------------------
# Rotor spin directions
# ---------------------------------------------------------------------------------------------
def _rotor_step(spin: str, w: np.ndarray, z0: np.ndarray, sim_dt: float = 1e-3) -> np.ndarray:
    p = dataclasses.replace(REFERENCE, rotor_spin=spin)
    sc = get_scenario("paper-abrupt-reference").replace(params=p, disturbance=dist.zero(),
                                                        sim_dt=sim_dt, control_dt=1e-2)
    sim = Simulator(sc, 1, action_mode="rotor", saturate=False)
    sim.reset_env(0, np.random.default_rng(0), state=z0)
    sim.step(np.asarray(w, dtype=float)[None], normalized=False)
    return sim.z[0].copy()


def test_consistent_spin_flips_only_the_gyroscopic_terms():
    assert not np.array_equal(dataclasses.replace(REFERENCE, rotor_spin="consistent").to_array(),
                              REFERENCE.to_array())
    z0 = np.zeros(N_STATE)
    z0[7], z0[9] = 0.3, -0.2  # phi', theta'
    # equal rotor speeds: Omega_bar = 0, the two conventions agree bit for bit
    w_eq = np.full(4, 200.0)
    np.testing.assert_array_equal(_rotor_step("printed", w_eq, z0),
                                  _rotor_step("consistent", w_eq, z0))
    # Omega_bar = 2 (w1 - w2): the roll / pitch rates after one control step differ by
    # 2 J_r Omega_bar theta' dt / I_xx and -2 J_r Omega_bar phi' dt / I_yy to first order
    w = np.array([230.0, 170.0, 230.0, 170.0])
    ob = w[0] - w[1] + w[2] - w[3]
    a, b = _rotor_step("printed", w, z0), _rotor_step("consistent", w, z0)
    jr, (ixx, iyy, _) = REFERENCE.rotor_inertia, REFERENCE.inertia
    dt = 1e-2
    assert a[7] - b[7] == pytest.approx(-2 * jr * ob * z0[9] * dt / ixx, rel=0.05)
    assert a[9] - b[9] == pytest.approx(2 * jr * ob * z0[7] * dt / iyy, rel=0.05)
    assert a[11] == pytest.approx(b[11], abs=1e-9)  # yaw has no gyroscopic term


def test_printed_spin_shift_over_half_a_second():
    """The documented effect: constant rotor speeds a = (-0.5, 0.5, -1, 0.5) from
    paper-abrupt-reference's z(0) on the reference vehicle move the attitude by about 1.1 rad
    within 0.5 s (docs/derivation.md)."""
    out = {}
    for spin in ("printed", "consistent"):
        p = dataclasses.replace(REFERENCE, rotor_spin=spin)
        sim = Simulator(get_scenario("paper-abrupt-reference", params=p), 1, action_mode="rotor")
        sim.reset([np.random.default_rng(0)])
        zs = [sim.z[0].copy()]
        for _ in range(50):
            sim.step(np.array([[-0.5, 0.5, -1.0, 0.5]]))
            zs.append(sim.z[0].copy())
        out[spin] = np.array(zs)
    shift = np.abs(out["printed"] - out["consistent"])[:, 6::2].max(axis=0)
    assert 1.0 < shift[1] < 1.25 and 0.2 < shift[0] < 0.5 and shift[2] == 0.0
    assert np.abs(out["printed"][:, [6, 8]]).max() < 1.4  # no tumbling: within the tilt limit


def test_vector_env_refuses_sensor_noise_instead_of_ignoring_it():
    from quadsmc_gym.vector import QuadSMCVectorEnv

    sc = get_scenario("paper-abrupt").replace(sensor_noise={"position": 0.01})
    with pytest.raises(ValueError, match="sensor_noise"):
        QuadSMCVectorEnv(2, sc)
    QuadSMCVectorEnv(2, "paper-abrupt-mass+15").close()  # a mismatch scenario is fine
