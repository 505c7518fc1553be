"""The native residual vector env (``QuadSMCResidualVectorEnv``) and its SB3 adapter.

The reference is what Gymnasium / SB3 build from N single residual envs:
``gym.make_vec("QuadSMC-Residual-v0", ..., vectorization_mode="sync")`` and ``DummyVecEnv``.
The native env must equal them bit for bit (observations, rewards, flags, every info array
and mask), through autoresets (terminations and truncations), for a noisy-start and a
random-disturbance scenario, int and list seeds, every autoreset mode and masked resets.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode
from test_vector import assert_same

import quadsmc_gym  # noqa: F401  (registers QuadSMC-Residual-v0)
from quadsmc_gym.residual_vector import RESIDUAL_INFO_KEYS, QuadSMCResidualVectorEnv
from quadsmc_gym.wrappers import expert_step, sum_squares

ENV = "QuadSMC-Residual-v0"
N = 4
DURATION = 0.3  # 30 control steps: several autoresets in N_STEPS
N_STEPS = 90
# full residual authority and tight limits: rows 0 and 1 (random residuals) terminate, the
# others (small residuals) fly the expert into the time limit
KW = dict(duration=DURATION, residual_scale=1.0, limits={"position_error": 1.0})
SCENARIOS = ["hover-nominal", "heldout-random-sinusoid"]


def make_native(n=N, **kw):
    return gym.make_vec(ENV, n, vectorization_mode="vector_entry_point", **kw)


def make_sync(n=N, autoreset_mode=AutoresetMode.NEXT_STEP, **kw):
    return gym.make_vec(ENV, n, vectorization_mode="sync",
                        vector_kwargs={"autoreset_mode": autoreset_mode}, **kw)


def residuals(rng: np.random.Generator, n: int = N) -> np.ndarray:
    a = rng.uniform(-1.0, 1.0, (n, 6)).astype(np.float32)
    a[2:] *= np.float32(0.02)
    a[0, 2] = 1.0
    return a


def test_make_vec_builds_the_native_env():
    env = make_native()
    single = gym.make(ENV)
    assert isinstance(env, QuadSMCResidualVectorEnv)
    assert env.single_observation_space == single.observation_space
    assert env.single_action_space == single.action_space
    assert env.observation_space.shape == (N, 57)
    assert env.spec is not None and env.spec.id == ENV
    assert env.metadata["autoreset_mode"] is AutoresetMode.NEXT_STEP


@pytest.mark.parametrize("scenario", SCENARIOS)
@pytest.mark.parametrize("seed", [7, [3, 11, 0, 42]], ids=["int", "list"])
@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP])
@pytest.mark.parametrize("gate", [None, (0.05, 0.2)], ids=["no-gate", "gate"])
def test_equals_sync_vector_env(scenario, seed, mode, gate):
    native = make_native(scenario=scenario, autoreset_mode=mode, residual_gate=gate, **KW)
    sync = make_sync(scenario=scenario, autoreset_mode=mode, residual_gate=gate, **KW)
    assert_same(native.reset(seed=seed), sync.reset(seed=seed))
    rng = np.random.default_rng(0)
    ended = np.zeros(N, dtype=int)
    kinds = set()
    partial = 0
    for _ in range(N_STEPS):
        a = residuals(rng)
        out_native, out_sync = native.step(a), sync.step(a)
        assert_same(out_native, out_sync)
        _, _, terminated, truncated, _ = out_native
        done = terminated | truncated
        ended += done
        partial += bool(done.any() and not done.all())
        kinds |= {"terminated"} if terminated.any() else set()
        kinds |= {"truncated"} if truncated.any() else set()
    assert kinds == {"terminated", "truncated"}
    assert np.all(ended >= 2) and partial > 0
    for g_native, g_sync in zip(native.np_random, sync.np_random, strict=True):
        assert g_native.bit_generator.state == g_sync.bit_generator.state


def test_disabled_autoreset_with_reset_mask_equals_sync():
    kw = dict(scenario="hover-nominal", **KW)
    native = make_native(autoreset_mode="disabled", **kw)
    sync = make_sync(autoreset_mode=AutoresetMode.DISABLED, **kw)
    assert_same(native.reset(seed=5), sync.reset(seed=5))
    rng = np.random.default_rng(1)
    n_masked = 0
    for _ in range(60):
        out_native, out_sync = native.step(a := residuals(rng)), sync.step(a)
        assert_same(out_native, out_sync)
        mask = out_native[2] | out_native[3]
        n_masked += bool(mask.any() and not mask.all())
        if mask.any():
            opts = {"reset_mask": mask}
            assert_same(native.reset(options=dict(opts)), sync.reset(options=dict(opts)))
    assert n_masked > 0


@pytest.mark.parametrize("mode", ["next_step", "same_step", "disabled"])
def test_returned_arrays_are_never_written_later(mode):
    """What a step or reset returns is the caller's: later steps, autoresets and masked
    resets never write it (the observation is not copied on return)."""
    import pickle

    env = make_native(scenario="hover-nominal", autoreset_mode=mode, **KW)
    rng = np.random.default_rng(9)
    kept = [env.reset(seed=1)]
    copies = [pickle.loads(pickle.dumps(kept[0]))]
    for t in range(40):
        if mode == "disabled" and env.base_env._ended.any():
            res = env.reset(options={"reset_mask": env.base_env._ended.copy()})
        else:
            res = env.step(residuals(rng))
        assert not np.shares_memory(res[0], kept[-1][0])
        kept.append(res)
        copies.append(pickle.loads(pickle.dumps(res)))
        if t == 5:
            env.reset(options={"reset_mask": np.array([True, False, True, False])})
    for res, copy in zip(kept, copies, strict=True):
        assert_same(res, copy)


def test_zero_residual_is_the_expert_and_reset_rows_are_fresh():
    """At a_R = 0 every row flies the expert; a row reset alone (mask) starts its expert
    afresh while the other rows' experts go on untouched (equal to a never-reset env)."""
    kw = dict(scenario="paper-abrupt", duration=0.5)
    env, ref = QuadSMCResidualVectorEnv(N, **kw), QuadSMCResidualVectorEnv(N, **kw)
    env.reset(seed=0)
    ref.reset(seed=0)
    zero = np.zeros((N, 6), dtype=np.float32)
    for _ in range(10):
        o1, r1, *_ = env.step(zero)
        o2, r2, *_ = ref.step(zero)
    mask = np.array([False, True, False, False])
    obs, _ = env.reset(options={"reset_mask": mask})
    fresh = QuadSMCResidualVectorEnv(N, **kw)
    obs_fresh, _ = fresh.reset(seed=0)
    assert obs[1].tobytes() == obs_fresh[1].tobytes()
    assert obs[0].tobytes() == o2[0].tobytes()
    for _ in range(5):
        o1, *_ = env.step(zero)
        o2, *_ = ref.step(zero)
        o3, *_ = fresh.step(zero)
    keep = ~mask
    assert o1[keep].tobytes() == o2[keep].tobytes()
    assert o1[1].tobytes() == o3[1].tobytes()
    assert not np.array_equal(o1[1], o2[1])  # the reset row did restart


def test_expert_step_is_row_independent():
    """A batch gives each row the bits a batch of one gives it (the contract both envs
    rely on), here on observations that exercise the barrier, saturation and NaN paths."""
    env = QuadSMCResidualVectorEnv(64, "paper-abrupt")
    obs, _ = env.reset(seed=0)
    rng = np.random.default_rng(3)
    base = obs[:, :33] + rng.normal(0.0, 0.3, (64, 33)).astype(np.float32)
    base[5, 0] = np.nan
    from baselines.registry import make_controller

    big = make_controller("expert-tanh", "paper", 0.01)
    big.reset(64)
    aug, a_e, sig = expert_step(big, base, env.physical_to_action,
                                env.single_observation_space, True)
    for i in (0, 5, 17, 63):
        one = make_controller("expert-tanh", "paper", 0.01)
        one.reset(1)
        aug1, a1, sig1 = expert_step(one, base[i : i + 1], env.physical_to_action,
                                     env.single_observation_space, True)
        assert aug1[0].tobytes() == aug[i].tobytes()
        assert a1[0].tobytes() == a_e[i].tobytes()
    q = rng.normal(size=(5, 6))
    assert np.array_equal(sum_squares(q), [sum_squares(r) for r in q])
    assert np.allclose(sum_squares(q), (q * q).sum(axis=1), rtol=1e-15)


def test_info_keys():
    kw = dict(scenario="hover-nominal", **KW)
    full = QuadSMCResidualVectorEnv(N, **kw)
    lean = QuadSMCResidualVectorEnv(N, info_keys=("error", "expert_action"), **kw)
    empty = QuadSMCResidualVectorEnv(N, info_keys=(), **kw)
    for e in (full, lean, empty):
        e.reset(seed=2)
    rng = np.random.default_rng(4)
    for _ in range(40):
        a = residuals(rng)
        of, rf, tf, uf, inf = full.step(a)
        ol, rl, tl, ul, inl = lean.step(a)
        oe, re_, te, ue, ine = empty.step(a)
        assert of.tobytes() == ol.tobytes() == oe.tobytes()
        assert rf.tobytes() == rl.tobytes() == re_.tobytes()
        assert ine == {}
        assert set(inl) == {"error", "_error", "expert_action", "_expert_action"}
        for k in inl:
            assert inl[k].tobytes() == inf[k].tobytes()
    assert set(RESIDUAL_INFO_KEYS) <= set(inf)
    with pytest.raises(ValueError, match="unknown info_keys"):
        QuadSMCResidualVectorEnv(N, info_keys=("expert_acton",))
    with pytest.raises(ValueError, match="info_keys"):
        QuadSMCResidualVectorEnv(N, info_keys="error")


def test_bad_input():
    env = QuadSMCResidualVectorEnv(N, "paper-abrupt")
    env.reset(seed=0)
    obs = env.step(np.zeros((N, 6), np.float32))[0]
    bad = np.zeros((N, 6))
    bad[3, 1] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        env.step(bad)
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros((N - 1, 6)))
    assert env.step(np.zeros((N, 6), np.float32))[0].shape == obs.shape
    for kw, match in ((dict(residual_scale=0.0), "residual_scale"),
                      (dict(residual_weight=-1.0), "residual_weight"),
                      (dict(action_mode="rotor", params="reference"), "virtual"),
                      (dict(autoreset_mode="sometimes"), "autoreset_mode")):
        with pytest.raises(ValueError, match=match):
            QuadSMCResidualVectorEnv(N, **kw)


def test_time_limit_and_observation_noise_equal_sync():
    """gym.make_vec's max_episode_steps (TimeLimit per env) and noisy observations (the
    expert sees the noisy base observation) as the sync env."""
    kw = dict(scenario="paper-abrupt", max_episode_steps=12, obs_noise_std=0.01)
    native, sync = make_native(**kw), make_sync(**kw)
    assert native.spec.max_episode_steps == 12
    assert_same(native.reset(seed=1), sync.reset(seed=1))
    rng = np.random.default_rng(5)
    truncations = 0
    for _ in range(40):
        out_native, out_sync = native.step(a := residuals(rng)), sync.step(a)
        assert_same(out_native, out_sync)
        truncations += int(out_native[3].sum())
    assert truncations >= N


# ---- SB3 adapter -----------------------------------------------------------------------------
@pytest.mark.parametrize("scenario", SCENARIOS)
def test_sb3_adapter_equals_dummy_vec_env(scenario):
    pytest.importorskip("stable_baselines3")
    from stable_baselines3.common.vec_env import DummyVecEnv
    from test_vector import _assert_same_infos

    from quadsmc_gym.sb3 import QuadSMCSB3VecEnv

    kw = dict(scenario=scenario, **KW)
    adapter = QuadSMCSB3VecEnv(num_envs=N, residual=True, **kw)
    dummy = DummyVecEnv([lambda: gym.make(ENV, **kw) for _ in range(N)])
    assert adapter.observation_space == dummy.observation_space
    assert adapter.seed(21) == dummy.seed(21)
    assert adapter.reset().tobytes() == dummy.reset().tobytes()
    _assert_same_infos(adapter.reset_infos, dummy.reset_infos)
    rng = np.random.default_rng(9)
    n_done = n_time_limit = 0
    for _ in range(N_STEPS):
        a = residuals(rng)
        obs_a, rew_a, done_a, infos_a = adapter.step(a)
        obs_d, rew_d, done_d, infos_d = dummy.step(a)
        for x, y in ((obs_a, obs_d), (rew_a, rew_d), (done_a, done_d)):
            assert x.dtype == y.dtype and x.tobytes() == y.tobytes()
        _assert_same_infos(infos_a, infos_d)
        n_done += int(done_a.sum())
        n_time_limit += sum(i["TimeLimit.truncated"] for i in infos_a)
    assert n_done >= 2 * N and 0 < n_time_limit < n_done
    z0 = np.full(12, 0.05)
    for venv in (adapter, dummy):
        venv.seed(4)
        venv.set_options([{"state": z0}] + [{}] * (N - 1))
    assert adapter.reset().tobytes() == dummy.reset().tobytes()
    _assert_same_infos(adapter.reset_infos, dummy.reset_infos)
    lean = QuadSMCSB3VecEnv(num_envs=2, residual=True, info_keys=(), scenario=scenario)
    lean.reset()
    _, _, _, infos = lean.step(np.zeros((2, 6), np.float32))
    assert [set(i) for i in infos] == [{"TimeLimit.truncated"}] * 2
    with pytest.raises(ValueError, match="either env"):
        QuadSMCSB3VecEnv(lean.env, residual=True)


def test_training_venv_native_trains_the_dummy_vec_env_model(tmp_path):
    """experiments.train's native residual venv (the default) and its DummyVecEnv give the
    same transitions, hence the same PPO model, parameter for parameter."""
    pytest.importorskip("stable_baselines3")
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecMonitor

    from experiments._training import make_venv

    kw = {"scenario": "paper-abrupt", "duration": 0.4, "residual_scale": 1.0}
    params = []
    for vec_env in ("native", "dummy"):
        venv = make_venv(ENV, kw, None, 4, 3, tmp_path / vec_env, vec_env=vec_env)
        assert isinstance(venv, VecMonitor) == (vec_env == "native")
        torch.manual_seed(0)
        model = PPO("MlpPolicy", venv, n_steps=32, batch_size=64, n_epochs=2, seed=0,
                    device="cpu")
        model.learn(256)
        params.append([p.detach().clone() for p in model.policy.parameters()])
        assert len(model.ep_info_buffer) >= 4  # the monitors saw the 40-step episodes
        venv.close()
    for a, b in zip(*params, strict=True):
        assert torch.equal(a, b)
    assert (tmp_path / "native" / "vec.monitor.csv").is_file()
    with pytest.raises(ValueError, match="vec_env"):
        make_venv(ENV, kw, None, 1, 0, None, vec_env="subproc")


def test_training_venv_staggered_starts():
    """stagger_starts: env i starts on the reference at step i * max_steps // n; the next
    episodes start at t = 0 again."""
    pytest.importorskip("stable_baselines3")
    from experiments._training import make_venv

    kw = {"scenario": "paper-abrupt", "duration": 0.4}
    venv = make_venv(ENV, kw, None, 4, 0, None, stagger=True)
    venv.reset()
    env = venv.venv.env if hasattr(venv, "venv") else venv.env
    sc = env.scenario
    k = np.arange(4) * sc.max_steps // 4
    assert np.array_equal(env.sim.k, k)
    q, dq, _ = sc.reference.evaluate(k[1:] * sc.control_dt)
    assert np.array_equal(env.state[1:, 0::2], q) and np.array_equal(env.state[1:, 1::2], dq)
    assert np.array_equal(env.state[0], sc.initial_state)
    zero = np.zeros((4, 6), np.float32)
    dones = np.zeros(4, dtype=int)
    for _ in range(sc.max_steps - k[-1]):
        dones += venv.step(zero)[2]
    assert dones.tolist() == [0, 0, 0, 1]  # the last env ended first, and was reset to t = 0
    assert env.sim.k[3] == 0 and np.array_equal(env.state[3], sc.initial_state)
    venv.close()
