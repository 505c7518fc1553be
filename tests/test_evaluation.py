"""The evaluation layer: the controller registry, ``load_policy`` and ``evaluate``."""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

import baselines
from baselines import (
    PID,
    BarrierAdaptiveNTSMC,
    NTSMCGains,
    PIDGains,
    controller_names,
    evaluate,
    get_controller,
    make_controller,
    metrics,
    register_controller,
    run_closed_loop,
    unregister_controller,
)
from baselines.registry import build_controller, is_controller

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "results" / "models" / "ppo-resid-s0"
METRICS_CSV = ROOT / "results" / "eval" / "metrics.csv"
TABLE_NAMES = ("expert-sgn", "expert-tanh", "fixed-gain-tanh", "adaptive-tanh",
               "equivalent-control", "pid", "cascade")


# ---- registry ---------------------------------------------------------------------------------
def test_registry_holds_the_table_controllers_with_their_gains():
    assert controller_names()[: len(TABLE_NAMES)] == TABLE_NAMES
    assert controller_names("rotor") == ("cascade",)
    tanh = make_controller("expert-tanh", "paper", 0.01)
    assert isinstance(tanh, BarrierAdaptiveNTSMC) and tanh.dt == 0.01
    assert tanh.gains.switching == "tanh" and np.all(np.asarray(tanh.gains.h) == 0.01)
    assert make_controller("expert-sgn", "paper", 0.01).gains.switching == "sgn"
    fixed = make_controller("fixed-gain-tanh", "paper", 0.01)
    assert type(fixed).__name__ == "FixedGainNTSMC" and fixed.gains.switching == "tanh"
    assert type(make_controller("adaptive-tanh", "paper", 0.01)).__name__ == "AdaptiveNTSMC"
    assert type(make_controller("equivalent-control", "paper", 0.01)).__name__ == "EquivalentControl"
    assert type(make_controller("cascade", "reference", 0.01)).__name__ == "CascadeNTSMC"
    assert get_controller("cascade").action_mode == "rotor"
    with pytest.raises(ValueError, match="controller must be one of"):
        get_controller("lqr")


def test_the_residual_envs_default_expert_is_the_registered_one():
    import gymnasium as gym

    from quadsmc_gym.wrappers import DEFAULT_EXPERT

    assert DEFAULT_EXPERT == "expert-tanh"
    env = gym.make("QuadSMC-Residual-v0")
    expert = env.unwrapped.expert
    ref = make_controller("expert-tanh", env.unwrapped.scenario.params, 0.01)
    assert type(expert) is type(ref) and expert.gains == ref.gains
    env.close()


def test_one_instance_or_factory_rule():
    inst = BarrierAdaptiveNTSMC("paper", NTSMCGains(switching="tanh"), dt=0.01)
    assert is_controller(inst)
    assert not is_controller(BarrierAdaptiveNTSMC)  # a class is a factory
    assert not is_controller(functools.partial(BarrierAdaptiveNTSMC, gains=NTSMCGains()))
    assert build_controller(inst, "paper", 0.01) is inst
    built = build_controller(BarrierAdaptiveNTSMC, "paper", 0.01, kwargs={"gains": {"switching": "tanh"}})
    assert built.gains.switching == "tanh"
    for where in (lambda: build_controller(inst, "paper", 0.001),
                  lambda: run_closed_loop(inst, "paper-abrupt", control_dt=0.001),
                  lambda: baselines.ControllerPolicy(inst, _env(control_dt=0.001))):
        with pytest.raises(ValueError, match="control_dt=0.001"):
            where()
    with pytest.raises(ValueError, match="kwargs must be empty"):
        build_controller(inst, "paper", 0.01, kwargs={"gains": {}})
    with pytest.raises(ValueError, match="factory"):
        build_controller(42, "paper", 0.01)


def _env(**kw):
    import gymnasium as gym

    return gym.make("QuadSMC-v0", **kw)


def test_register_controller_validates():
    with pytest.raises(ValueError, match="already registered"):
        register_controller("pid", PID)
    with pytest.raises(ValueError, match="action_mode"):
        register_controller("toy-x", PID, action_mode="thrust")
    with pytest.raises(ValueError, match="name"):
        register_controller("has space", PID)
    with pytest.raises(ValueError, match="factory"):
        register_controller("toy-x", PID("paper", dt=0.01))
    assert "toy-x" not in controller_names()


@pytest.fixture
def toy():
    """A toy PID (stiffer position gains than the registered ``pid``), registered for one test."""
    gains = PIDGains(kp=(64.0, 64.0, 64.0, 200.0, 200.0, 200.0),
                     kd=(16.0, 16.0, 16.0, 100.0, 100.0, 100.0))
    register_controller("toy-pid", lambda params, dt: PID(params, gains, dt=dt),
                        description="a toy PID")
    yield "toy-pid"
    unregister_controller("toy-pid")


def test_a_registered_toy_controller_appears_everywhere(toy, tmp_path):
    from experiments import bench, robustness, tabulate
    from experiments import evaluate as ev

    # evaluate: a valid --controllers value, part of "all", and evaluated
    args = ev.EvalArgs(controllers=("all",), models_dir=str(tmp_path / "no-models"))
    assert toy in [e.name for e in ev.entries(args)]
    out = ev.main(ev.EvalArgs(controllers=(toy, "pid"), scenarios=("paper-abrupt",),
                              out_dir=str(tmp_path / "eval"), quiet=True))
    assert list(out.controller) == ["pid", toy]  # registry order
    toy_row, pid_row = out.set_index("controller").loc[toy], out.set_index("controller").loc["pid"]
    assert toy_row.kind == "classical" and not toy_row.failed
    assert toy_row.rmse_z != pid_row.rmse_z  # its own gains, not the registered pid's
    on_disk = pd.read_csv(tmp_path / "eval" / "metrics.csv", comment="#")
    assert toy in set(on_disk.controller)
    assert toy in tabulate.order()
    # robustness: part of the default set, and run
    assert toy in robustness.RobustnessArgs().names()
    res = robustness.main(["--out", str(tmp_path / "rob"), "--episodes", "1", "--noise-episodes",
                           "1", "--duration", "0.2", "--mass-levels", "0.1", "--noise-levels",
                           "0.001", "--controllers", toy, "pid", "--quiet"])
    assert set(res["table"].controller) == {toy, "pid"}
    assert "*toy-pid* = a toy PID" in (tmp_path / "rob" / "robustness.md").read_text()
    # bench: in its controller list and timed by its expert section's runner
    assert toy in bench.bench_controllers()
    assert bench.BenchArgs(expert_controller=toy).expert_controller == toy
    _, frame = bench.run_expert(bench.expert_factory(toy), "paper-abrupt", 2, duration=0.05)
    assert len(frame) == 2 * 5
    with pytest.raises(ValueError, match="expert_controller"):
        bench.BenchArgs(expert_controller="cascade")  # rotor speeds: not the runner's inputs


# ---- run_closed_loop and evaluate --------------------------------------------------------------
@pytest.mark.parametrize("name", ["expert-tanh", "adaptive-tanh", "equivalent-control", "pid"])
@pytest.mark.parametrize("scenario, seed", [("paper-abrupt", 0), ("heldout-random-step", 3)])
def test_run_closed_loop_and_evaluate_give_the_same_metrics(name, scenario, seed):
    """The batched runner (true float64 state) and the env rollout (the float32 observation)
    score the same episode alike: relative differences <= 1e-5, the float32 rounding of the
    observation carried through the closed loop.  (With sgn switching or a fixed gain, the
    discontinuous robust term turns that rounding into different chattering: those two are
    not compared sample for sample.)"""
    m = metrics(run_closed_loop(name, scenario, seeds=[seed], saturate=True, record=False)).iloc[0]
    e = evaluate(name, scenario, seed).iloc[0]
    assert e.seed == seed and e.scenario == scenario and e.controller == name
    cols = [c for c in m.index if c.startswith(("rmse_", "maxabs_", "iae_", "itae_", "effort_",
                                                "chattering_", "qhat_max_", "recovery_"))
            or c in ("saturation", "excursions", "duration", "thrust_peak")]
    assert len(cols) > 60
    a, b = m[cols].to_numpy(float), e[cols].to_numpy(float)
    np.testing.assert_allclose(b, a, rtol=1e-5, atol=1e-12)
    assert bool(e.failed) == bool(m.failed) and e.termination_reason == m.termination_reason


def test_evaluate_table_layout_and_seeds():
    t = evaluate("pid", ["paper-abrupt", "heldout-random-step"],
                 {"paper-abrupt": [5], "heldout-random-step": [1, 2]})
    assert list(t.columns[:7]) == ["scenario", "run", "train_seed", "algo", "kind", "controller",
                                   "episode"]
    assert list(t.scenario) == ["paper-abrupt", "heldout-random-step", "heldout-random-step"]
    assert list(t.seed) == [5, 1, 2] and list(t.episode) == [0, 0, 1]
    assert np.allclose(t.duration, 20.0)
    assert t.iloc[1].rmse_x != t.iloc[2].rmse_x  # random disturbance drawn from the seed
    again = evaluate("pid", "heldout-random-step", [2])
    pd.testing.assert_series_equal(again.iloc[0].drop(["episode"]), t.iloc[2].drop(["episode"]),
                                   check_names=False)
    # a factory, an instance and a registered name run the same controller
    f = evaluate(functools.partial(PID), "paper-abrupt", 5, name="pid")
    pd.testing.assert_frame_equal(f, t.iloc[:1].reset_index(drop=True))
    assert baselines.evaluation.episode_seeds("paper-abrupt", 5, 100) == [100]
    assert baselines.evaluation.episode_seeds("heldout-random-step", 3, 100) == [100, 101, 102]
    with pytest.raises(ValueError, match="seeds has no entry"):
        evaluate("pid", "paper-abrupt", {"paper-nominal": [0]})
    with pytest.raises(ValueError, match="policy_or_name"):
        evaluate(object(), "paper-abrupt", 0)


def test_model_mismatch_through_reset_options():
    """``reset_options={"params": plant}`` changes the plant; the controller keeps the nominal
    model, so the tracking changes (and a nominal plant passed explicitly changes nothing)."""
    import dataclasses

    from quadsmc_gym import REFERENCE

    kw = dict(env_kwargs={"duration": 1.0})
    base = evaluate("expert-tanh", "paper-abrupt-reference", 0, **kw)
    same = evaluate("expert-tanh", "paper-abrupt-reference", 0, reset_options={"params": REFERENCE}, **kw)
    heavy = evaluate("expert-tanh", "paper-abrupt-reference", 0,
                     reset_options={"params": dataclasses.replace(REFERENCE, mass=1.2 * REFERENCE.mass)},
                     **kw)
    assert same.rmse_z.iloc[0] == base.rmse_z.iloc[0]
    assert heavy.rmse_z.iloc[0] != base.rmse_z.iloc[0]


def test_cascade_is_evaluated_in_rotor_mode():
    t = evaluate("cascade", "paper-abrupt-reference", 0, env_kwargs={"duration": 1.0})
    assert not t.failed.iloc[0] and np.isfinite(t.rmse_x.iloc[0])
    assert 0.0 <= t.saturation.iloc[0] <= 1.0


# ---- load_policy -------------------------------------------------------------------------------
shipped = pytest.mark.skipif(not (SHIPPED / "model.zip").exists(), reason="no shipped policy")


@shipped
def test_load_policy_is_sb3s_predict_on_the_normalised_observation():
    policy = baselines.load_policy(SHIPPED)
    assert (policy.name, policy.kind, policy.algo, policy.run, policy.train_seed) == (
        "ppo-resid", "residual", "ppo", "ppo-resid-s0", 0)
    env = policy.make_env("paper-abrupt")
    assert isinstance(env, baselines.evaluation.FrozenObservationNormalization)
    assert type(env.unwrapped).__name__ == "ResidualEnv"
    obs, _ = env.reset(seed=0)
    raw_obs, _ = policy.make_env("paper-abrupt").env.reset(seed=0)  # under the normalisation
    vn = policy.vecnormalize
    expected = np.clip((raw_obs - vn.obs_rms.mean) / np.sqrt(vn.obs_rms.var + vn.epsilon),
                       -vn.clip_obs, vn.clip_obs).astype(np.float32)
    np.testing.assert_allclose(obs, expected, rtol=1e-6, atol=1e-6)
    a, _ = policy.predict(obs, deterministic=True)
    b, _ = policy.model.predict(obs, deterministic=True)
    np.testing.assert_array_equal(a, b)
    env.close()


@shipped
def test_shipped_run_reproduces_its_rows_of_metrics_csv():
    """``load_policy`` + ``evaluate`` reproduce ``ppo-resid-s0``'s rows of metrics.csv to the
    CSV's 7 significant digits (rtol 1e-6).

    The table must have been written with SB3's own forward pass (its ``policy_forward``
    header line): the barrier-adaptive expert under the residual switches modes on a
    sample-to-sample basis, so even the ~3e-8 per-step action difference between a float64
    re-implementation of the MLP and torch's float32 forward changes window metrics by up to
    5 % -- a table from another forward cannot be reproduced by this one.
    """
    from experiments._provenance import read_csv_header

    if not METRICS_CSV.exists():
        pytest.skip("no results/eval/metrics.csv")
    if "policy_forward" not in read_csv_header(METRICS_CSV):
        pytest.skip("metrics.csv predates the SB3-forward evaluation; regenerate it with "
                    "python -m experiments.evaluate")
    table = pd.read_csv(METRICS_CSV, comment="#")
    rows = table[table.run == SHIPPED.name].reset_index(drop=True)
    assert len(rows) > 0
    seeds = {sc: list(g.seed) for sc, g in rows.groupby("scenario", sort=False)}
    fresh = evaluate(baselines.load_policy(SHIPPED), list(seeds), seeds)
    assert list(fresh.columns) == list(rows.columns)
    num = [c for c in rows.columns if pd.api.types.is_float_dtype(rows[c])]
    np.testing.assert_allclose(fresh[num].to_numpy(float), rows[num].to_numpy(float),
                               rtol=1e-6, atol=1e-12)
    assert (fresh.failed.to_numpy() == rows.failed.to_numpy()).all()
