"""Scenarios as plain data and files: round trips, the file format, errors naming the file and
the field, and files through ``gym.make`` and ``run_closed_loop``."""

from __future__ import annotations

import json
import math
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import yaml

import quadsmc_gym  # noqa: F401  (registers QuadSMC-v0)
from quadsmc_gym import disturbances as dist
from quadsmc_gym import references as refs
from quadsmc_gym.params import PAPER
from quadsmc_gym.scenarios import (
    Scenario,
    ScenarioFileError,
    get_scenario,
    load_scenario,
    mismatch,
    register_scenario,
    save_scenario,
    scenario_names,
)
from quadsmc_gym.simulator import Simulator


def _trajectory(sc: Scenario, steps: int = 120, seed: int = 3) -> np.ndarray:
    sim = Simulator(sc, 1)
    outs = [sim.reset([np.random.default_rng(seed)])]
    rng = np.random.default_rng(0)
    for _ in range(steps):
        outs.append(sim.step(0.05 * rng.normal(size=(1, 6))))
    return np.array(outs)[:, 0]


@pytest.mark.parametrize("name", scenario_names())
@pytest.mark.parametrize("fmt", ["yaml", "json"])
def test_every_named_scenario_round_trips(name, fmt, tmp_path):
    sc = get_scenario(name)
    path = save_scenario(sc, tmp_path / f"{name}.{fmt}")
    back = load_scenario(path)
    assert back == sc
    assert back.name == sc.name and back.description == sc.description
    np.testing.assert_array_equal(back.reference.pack(), sc.reference.pack())
    np.testing.assert_array_equal(_trajectory(back), _trajectory(sc))
    # the plain data is plain: it survives the format untouched
    data = sc.to_dict()
    text = json.dumps(data) if fmt == "json" else yaml.safe_dump(data)
    assert (json.loads(text) if fmt == "json" else yaml.safe_load(text)) == data


BURST = dist.paper_nominal() + dist.square([0, 0, 0, 3.0, 0, 0], period=0.5).during(8.0, 10.0)
CASES = {
    "square-burst": BURST,
    "ramp-hold": dist.ramp([0.5, 0, 0.3, 0, 0, 0], t_start=2.0, t_hold=6.0),
    "two-windows": (dist.Constant([1.0, 0, 0, 0.5, 0, 0]).during(2.0, 3.0)
                    + dist.Constant([-1.0, 0, 0, -0.5, 0, 0]).during(6.0, 7.5)),
    "recorded-table": dist.table([0.0, 1.0, 2.5, 4.0], [0.0, 1.5, -0.5, 0.0],
                                 amplitude=[1, 1, 0.5, 0, 0, 0]),
    "dryden": dist.noise([0.5, 0.5, 0.2, 0, 0, 0], tau=0.8, form="dryden"),
}


@pytest.mark.parametrize("case", sorted(CASES) + ["mass+15"])
def test_issue_cases_from_yaml_through_make_and_runner(case, tmp_path):
    from baselines import BarrierAdaptiveNTSMC, run_closed_loop

    base = get_scenario("paper-abrupt").replace(duration=4.0, name=case)
    sc = (mismatch(base, mass=0.15, name=case) if case == "mass+15"
          else base.replace(disturbance=CASES[case]))
    path = save_scenario(sc, tmp_path / f"{case}.yaml")
    from_file = load_scenario(path)
    assert from_file == sc or case == "dryden"  # noise terms compare by identity
    env = gym.make("QuadSMC-v0", scenario=str(path))
    env_code = gym.make("QuadSMC-v0", scenario=sc)
    oa, ia = env.reset(seed=11)
    ob, ib = env_code.reset(seed=11)
    np.testing.assert_array_equal(oa, ob)
    for _ in range(100):
        ra = env.step(np.full(6, 0.02, dtype=np.float32))
        rb = env_code.step(np.full(6, 0.02, dtype=np.float32))
        np.testing.assert_array_equal(ra[0], rb[0])
        np.testing.assert_array_equal(ra[4]["disturbance"], rb[4]["disturbance"])
    ts_file = run_closed_loop(BarrierAdaptiveNTSMC, path, duration=1.0, n=2, seeds=[0, 1])
    ts_code = run_closed_loop(BarrierAdaptiveNTSMC, sc, duration=1.0, n=2, seeds=[0, 1])
    cols = ["x", "phi", "u_z", "disturbance_x", "disturbance_phi"]
    np.testing.assert_array_equal(ts_file[cols].to_numpy(), ts_code[cols].to_numpy())
    if case == "mass+15":
        assert env.unwrapped.plant_params.mass == pytest.approx(1.15 * PAPER.mass)
        assert from_file.model == PAPER


def test_dict_and_base_key_in_make():
    data = {"base": "paper-abrupt", "duration": 5.0,
            "params": {"preset": "paper", "mass": 0.6}, "model_params": "paper",
            "sensor_noise": {"attitude": 0.001}}
    env = gym.make("QuadSMC-v0", scenario=data).unwrapped
    assert env.scenario.duration == 5.0 and env.max_episode_steps == 500
    assert env.scenario.params.mass == 0.6 and env.scenario.model == PAPER
    assert env.scenario.sensor_noise.attitude == (0.001,) * 3
    sc = Scenario.from_dict({"reference": "paper", "disturbance": "paper-abrupt",
                             "initial_state": [0.5, 0.1] * 6})
    assert sc == get_scenario("paper-abrupt").replace(name="custom")
    assert Scenario.from_dict({"reference": [{"type": "constant", "value": 1.0}],
                               "disturbance": [], "initial_state": [0.0] * 12}).reference \
        == refs.Reference(terms=(refs.Constant(1.0),))


def test_register_scenario_example_runs():
    import gymnasium as gym

    register_scenario("roll-burst-test", Scenario(
        name="roll-burst-test", params="paper", reference=refs.paper(),
        disturbance=BURST, initial_state=(0.5, 0.1) * 6, duration=12.0))
    env = gym.make("QuadSMC-v0", scenario="roll-burst-test")
    env.reset(seed=0)
    assert env.unwrapped.max_episode_steps == 1200
    assert get_scenario("roll-burst-test").disturbance == BURST
    with pytest.raises(ValueError, match="register_scenario"):
        register_scenario("bad", 3)


def _write(tmp_path: Path, text: str, name: str = "s.yaml") -> Path:
    p = tmp_path / name
    p.write_text(text, encoding="utf-8")
    return p


@pytest.mark.parametrize("text, fragment", [
    ("reference: paper\ninitial_state: [0.0]\n", "lacks the key(s) ['disturbance']"),
    ("base: paper-abrupt\nmass: 0.5\n", "unknown key(s) ['mass']"),
    ("base: paper-abrupt\nparams: {preset: paper, mas: 0.5}\n", "field 'params'"),
    ("base: paper-abrupt\nparams: {preset: paper, mass: -1}\n", "QuadParams.mass"),
    ("base: paper-abrupt\nparams: {friction: even}\n", "QuadParams.friction"),
    ("base: paper-abrupt\ndisturbance: [{type: harmonic, omega: .nan}]\n", "field 'disturbance'"),
    ("base: paper-abrupt\ndisturbance: [{type: wobble}]\n", "unknown type 'wobble'"),
    ("base: paper-abrupt\ndisturbance: [{type: constant, amplitude: 1, t_on: 3, t_off: 2}]\n",
     "t_on <= t_off"),
    ("base: paper-abrupt\ndisturbance: {family: random-walk}\n", "family"),
    ("base: paper-abrupt\nreference: [{type: sinusoid, omega: x}]\n", "reference term 0"),
    ("base: paper-abrupt\ninitial_state: [1, 2]\n", "initial_state"),
    ("base: paper-abrupt\nduration: 0.005\n", "duration"),
    ("base: paper-abrupt\nsensor_noise: {gps: 1}\n", "sensor_noise"),
    ("base: no-such-scenario\n", "'base' must be one of"),
    ("- 1\n- 2\n", "must be a mapping"),
    ("base: [unclosed\n", "not valid YAML"),
])
def test_bad_files_name_the_file_and_the_field(tmp_path, text, fragment):
    p = _write(tmp_path, text)
    with pytest.raises(ScenarioFileError) as err:
        load_scenario(p)
    assert str(p) in str(err.value) and fragment in str(err.value)
    assert isinstance(err.value, ValueError)
    with pytest.raises(ValueError, match="s.yaml"):  # the same through gym.make
        gym.make("QuadSMC-v0", scenario=str(p))


def test_file_errors_missing_json_suffix(tmp_path):
    with pytest.raises(ScenarioFileError, match="missing"):
        load_scenario(tmp_path / "nope.yaml")
    p = _write(tmp_path, '{"base": "paper-abrupt", ', "s.json")
    with pytest.raises(ScenarioFileError, match="not valid JSON"):
        load_scenario(p)
    p = _write(tmp_path, "base: paper-abrupt\n", "s.txt")
    with pytest.raises(ScenarioFileError, match="must end in"):
        load_scenario(p)
    with pytest.raises(ValueError, match="cannot be written"):
        get_scenario("paper-abrupt").replace(disturbance=lambda t: [0.0] * 6).to_dict()
    with pytest.raises(ValueError, match="callable"):
        get_scenario("paper-abrupt").replace(reference=lambda t: ([0.0] * 6,) * 3).to_dict()


def test_files_keep_infinities_out_and_name_from_stem(tmp_path):
    sc = get_scenario("paper-nominal")
    text = save_scenario(sc, tmp_path / "a.json").read_text()
    assert "Infinity" not in text and "NaN" not in text
    data = sc.to_dict()
    data.pop("name")
    p = tmp_path / "my-case.yaml"
    p.write_text(yaml.safe_dump(data))
    assert load_scenario(p).name == "my-case"
    assert math.isfinite(load_scenario(p).duration)


def test_evaluation_path_takes_mismatch_names_files_and_counts_randomness(tmp_path):
    from baselines import evaluate
    from baselines.evaluation import episode_seeds

    sc = get_scenario("paper-abrupt").replace(duration=1.0, name="short-burst",
                                              disturbance=BURST)
    path = save_scenario(sc, tmp_path / "short-burst.yaml")
    table = evaluate("expert-tanh", ["paper-abrupt-mass+15", str(path)], 0,
                     env_kwargs={"duration": 1.0})
    assert list(table.scenario) == ["paper-abrupt-mass+15", "short-burst"]
    nominal = evaluate("expert-tanh", "paper-abrupt", 0, env_kwargs={"duration": 1.0})
    assert table.rmse_x.iloc[0] != nominal.rmse_x.iloc[0]  # the plant really differs
    # the same as the reset-option route (plant at reset, nominal model kept)
    mm = get_scenario("paper-abrupt-mass+15")
    via_reset = evaluate("expert-tanh", "paper-abrupt", 0, env_kwargs={"duration": 1.0},
                         reset_options={"params": mm.params})
    assert table.rmse_x.iloc[0] == via_reset.rmse_x.iloc[0]
    assert episode_seeds("paper-abrupt-mass+15", 5, 100) == [100]
    noisy = sc.replace(sensor_noise={"position": 0.001})
    assert episode_seeds(noisy, 5, 100) == [100, 101, 102, 103, 104]
    assert episode_seeds(path, 3) == [0]
    assert len(episode_seeds("paper-abrupt", 4, env_kwargs={"obs_noise_std": 0.01})) == 4
    assert len(episode_seeds("paper-abrupt", 4, env_kwargs={"randomize": {"mass": 0.1}})) == 4


def test_residual_expert_uses_the_nominal_model():
    env = gym.make("QuadSMC-Residual-v0", scenario="paper-abrupt-mass+15")
    assert env.get_wrapper_attr("expert").params == PAPER
    assert env.unwrapped.plant_params.mass == pytest.approx(1.15 * PAPER.mass)


def test_evaluate_cli_takes_a_scenario_file(tmp_path, capsys):
    from experiments import evaluate as ev

    sc = get_scenario("paper-abrupt").replace(duration=0.5, name="cli-case")
    path = save_scenario(sc, tmp_path / "cli-case.yaml")
    table = ev.main(["--scenarios", str(path), "--controllers", "pid", "--out-dir",
                     str(tmp_path / "out"), "--quiet"])
    assert set(table.scenario) == {"cli-case"} and len(table) == 1
    bad = tmp_path / "bad.yaml"
    bad.write_text("base: paper-abrupt\nduration: -1\n")
    with pytest.raises(SystemExit) as exit_:
        ev.main(["--scenarios", str(bad), "--controllers", "pid", "--out-dir",
                 str(tmp_path / "out"), "--quiet"])
    assert exit_.value.code == 2
    err = capsys.readouterr().err
    assert "bad.yaml" in err and "duration" in err
