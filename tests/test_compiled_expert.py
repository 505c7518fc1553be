"""The compiled backend of the NTSMC controllers against the numpy reference.

The compiled backend leaves ``power`` and ``tanh`` to numpy and does every other operation in
the numpy backend's order, so the two must agree bit for bit (``assert_array_equal``, NaN in
the same places) -- on random inputs that drive every branch of every schedule (adaptive,
barrier, reverted with excursions, sgn and tanh, normalised and literal surface, both
``revert_gain`` rules, the thrust-floor guard, zeros of both signs, NaN and inf), on the
fused expert step of the residual env, and over closed-loop residual episodes in the single
and the vector env.
"""

from __future__ import annotations

import copy
import functools
import pickle

import gymnasium as gym
import numpy as np
import pytest

import quadsmc_gym  # noqa: F401  (registers the envs)
from baselines import (
    AdaptiveNTSMC,
    BarrierAdaptiveNTSMC,
    ControllerPolicy,
    EquivalentControl,
    FixedGainNTSMC,
    FixedGainNTSMCGains,
    NTSMCGains,
    run_closed_loop,
)
from baselines._compiled import KIND_BARRIER, CompiledNTSMC
from baselines.base import MODE_ADAPTIVE, MODE_BARRIER, MODE_REVERTED, NominalModel
from baselines.ntsmc import BACKENDS
from quadsmc_gym.wrappers import expert_step, residual_observation_space

# the numpy reference warns on the NaN/inf inputs these tests feed both backends on purpose
pytestmark = pytest.mark.filterwarnings("ignore::RuntimeWarning")

STATE = ("s", "sigma", "Qhat", "u_eq", "u_N", "mode", "excursions", "t_bar", "_integral",
         "_qa", "_steps")
"""Every per-row array of an NTSMC controller (its signals and internal states)."""

TANH = {"switching": "tanh", "h": 0.01}
GAINS = {
    "sgn": {},
    "tanh": TANH,
    "literal-sgn": {"surface": "literal", "c2": 0.7},
    "literal-tanh": {"surface": "literal", "c1": (0.5, 0.6, 0.7, 0.8, 0.9, 1.0), "c2": 0.4,
                     **TANH},
    "revert-barrier": {"revert_gain": "barrier"},
    "revert-barrier-tanh": {"revert_gain": "barrier", "switch_fraction": 1.0, **TANH},
    "exponent-3/5": {"p": 3, "q": 5, "alpha": (0.1, 0.2, 0.3, 0.1, 0.2, 0.3)},
}
CLASSES = (BarrierAdaptiveNTSMC, AdaptiveNTSMC, FixedGainNTSMC, EquivalentControl)
N = 9
GUARD_ROWS = 3  # rows 0..2: zero error and velocity, q_d'' of z near -g: |u_z| below the floor


def _pair(cls, gains: dict, params="paper", num: int = N, dt: float = 0.01):
    gtype = FixedGainNTSMCGains if cls is FixedGainNTSMC else NTSMCGains
    g = gtype(**gains)
    return (cls(params, g, dt=dt, num=num, backend="numpy"),
            cls(params, g, dt=dt, num=num, backend="compiled"))


def _inputs(rng: np.random.Generator, k: int, gravity: float, num: int = N):
    """Inputs of call ``k``: errors over four decades (so ``|sigma|`` crosses ``eps`` and
    ``eps / 2`` both ways), the guard rows, signed zeros, and NaN / inf in some calls."""
    scale = 10.0 ** rng.uniform(-3.5, -0.5, (num, 1))
    err = rng.normal(size=(num, 6)) * scale
    derr = rng.normal(size=(num, 6)) * scale
    vel = rng.normal(size=(num, 6))
    phi = rng.normal(size=num) * 0.3
    theta = rng.normal(size=num) * 0.3
    acc = rng.normal(size=(num, 6))
    err[:GUARD_ROWS] = 0.0
    derr[:GUARD_ROWS] = 0.0
    vel[:GUARD_ROWS] = 0.0
    err[0, ::2] = -0.0
    derr[1, 1::2] = -0.0
    acc[:GUARD_ROWS, 2] = -gravity + np.array([0.0, 1e-5, -1e-5])
    if k % 7 == 3:
        err[GUARD_ROWS, k % 6] = np.nan
    if k % 11 == 5:
        derr[GUARD_ROWS + 1, (k + 1) % 6] = np.inf
        vel[GUARD_ROWS + 2, (k + 2) % 6] = -np.inf
        phi[GUARD_ROWS + 2] = np.nan
    return err, derr, vel, phi, theta, acc


def _bits(x) -> bytes:
    """The bytes of ``x`` with every NaN made the same NaN: equal bits means equal values,
    the same signs of zeros and NaN in the same places (a NaN's sign and payload carry no
    value: they differ between numpy's SIMD loops and scalar code)."""
    x = np.asarray(x)
    if x.dtype.kind == "f":
        x = np.where(np.isnan(x), np.nan, x)
    return x.dtype.str.encode() + str(x.shape).encode() + x.tobytes()


def _assert_same_state(a, b, where=""):
    for name in STATE:
        x, y = getattr(a, name), getattr(b, name)
        np.testing.assert_array_equal(x, y, err_msg=f"{where}: {name}")
        # assert_array_equal has 0.0 == -0.0: compare the bits too
        assert _bits(x) == _bits(y), f"{where}: {name} differs in its bits"


@pytest.mark.parametrize("cls", CLASSES, ids=lambda c: c.__name__)
@pytest.mark.parametrize("gains", list(GAINS), ids=list(GAINS))
def test_compiled_equals_numpy_on_random_inputs(cls, gains, rng):
    ref, cmp = _pair(cls, GAINS[gains])
    g = ref.params.gravity
    modes, guarded = set(), 0
    for k in range(250):
        args = _inputs(rng, k, g)
        t = None if k % 2 else np.full(N, 0.01 * k + 0.005)  # t given or counted
        u_ref = ref.compute(*args, t=t)
        u_cmp = cmp.compute(*args, t=t)
        assert _bits(u_ref) == _bits(u_cmp), f"call {k}: u"
        _assert_same_state(ref, cmp, f"call {k}")
        modes |= set(np.unique(ref.mode[np.isfinite(ref.sigma)]).tolist())
        guarded += int(np.sum(np.abs(u_ref[:GUARD_ROWS, 2]) < ref._uz_min))
    assert guarded > 0  # the thrust-floor guard was used
    assert np.isnan(ref._integral).any() and np.isnan(cmp._integral).any()
    if cls is BarrierAdaptiveNTSMC:
        assert {MODE_ADAPTIVE, MODE_BARRIER, MODE_REVERTED} <= modes | {MODE_ADAPTIVE}
        assert MODE_BARRIER in modes and MODE_REVERTED in modes
        assert ref.excursions.max() > 0
        assert np.isfinite(ref.t_bar).any()


def test_compiled_drift_with_every_coupling_term(distinct_params, rng):
    """A model where every drift coefficient differs, with the gyroscopic term switched on
    (``Omega_bar != 0``): the compiled drift uses the same products as NominalModel.drift."""
    ref, cmp = _pair(BarrierAdaptiveNTSMC, TANH, params=distinct_params)
    for ctrl in (ref, cmp):
        ctrl.model = NominalModel(distinct_params, omega_bar=37.0)
    cmp._core = CompiledNTSMC(cmp, KIND_BARRIER)
    assert cmp._core.has_gyro and np.all(ref.model.cross[3:] != 0)
    for k in range(50):
        args = _inputs(rng, k, distinct_params.gravity)
        assert _bits(ref.compute(*args)) == _bits(cmp.compute(*args))
        _assert_same_state(ref, cmp, f"call {k}")


def test_rows_do_not_depend_on_the_batch(rng):
    """Each row of a batch gets the bits a batch of one gets (elementwise per row)."""
    _, batch = _pair(BarrierAdaptiveNTSMC, TANH)
    singles = [BarrierAdaptiveNTSMC("paper", NTSMCGains(**TANH), dt=0.01, backend="compiled")
               for _ in range(N)]
    for k in range(120):
        args = _inputs(rng, k, 9.81)
        u = batch.compute(*args)
        for i, one in enumerate(singles):
            row = [a[i:i + 1] for a in args]
            assert _bits(one.compute(*row)) == _bits(u[i:i + 1]), (k, i)
            for name in STATE:
                assert _bits(getattr(one, name)) == _bits(getattr(batch, name)[i:i + 1])


def test_signals_are_fresh_arrays_each_call(rng):
    """As with numpy, an array read from a signal attribute keeps that call's values."""
    _, ctrl = _pair(BarrierAdaptiveNTSMC, TANH)
    ctrl.compute(*_inputs(rng, 0, 9.81))
    kept = {name: getattr(ctrl, name) for name in ("s", "sigma", "Qhat", "u_eq", "u_N", "mode")}
    copies = {name: v.copy() for name, v in kept.items()}
    ctrl.compute(*_inputs(rng, 1, 9.81))
    for name, v in kept.items():
        assert _bits(v) == _bits(copies[name]), name
        assert not np.array_equal(getattr(ctrl, name), v) or name == "mode"


def test_reset_rows_copy_and_pickle(rng):
    ref, cmp = _pair(BarrierAdaptiveNTSMC, {})
    mask = np.zeros(N, dtype=bool)
    mask[[2, 5]] = True
    for k in range(60):
        args = _inputs(rng, k, 9.81)
        ref.compute(*args)
        cmp.compute(*args)
        if k == 30:
            ref.reset_rows(mask)
            cmp.reset_rows(mask)
    _assert_same_state(ref, cmp)
    twin = copy.deepcopy(cmp)
    thawed = pickle.loads(pickle.dumps(cmp))
    args = _inputs(rng, 61, 9.81)
    u = cmp.compute(*args)
    assert _bits(twin.compute(*args)) == _bits(u)
    assert _bits(thawed.compute(*args)) == _bits(u)


def test_closed_loop_runner_is_the_same_with_either_backend():
    gains = NTSMCGains(**TANH)
    frames = [run_closed_loop(functools.partial(BarrierAdaptiveNTSMC, gains=gains, backend=b),
                              "heldout-random-step", duration=3.0, n=3, seeds=[1, 2, 3])
              for b in BACKENDS]
    assert frames[0].equals(frames[1])


def test_backend_is_validated():
    with pytest.raises(ValueError, match=r"backend must be one of \('numpy', 'compiled'\)"):
        BarrierAdaptiveNTSMC("paper", dt=0.01, backend="numba")
    assert BarrierAdaptiveNTSMC("paper", dt=0.01).backend == "numpy"  # the reference

    class Capped(BarrierAdaptiveNTSMC):
        def _gain(self, abs_sigma, t):
            return np.minimum(super()._gain(abs_sigma, t), 5.0)

    assert not Capped.supports_compiled() and BarrierAdaptiveNTSMC.supports_compiled()
    with pytest.raises(ValueError, match="backend='compiled' needs the gain schedule"):
        Capped("paper", dt=0.01, backend="compiled")
    Capped("paper", dt=0.01, num=N).compute(*_inputs(np.random.default_rng(0), 0, 9.81))
    numpy_ctrl = BarrierAdaptiveNTSMC("paper", dt=0.01)
    with pytest.raises(ValueError, match="needs backend='compiled'"):
        numpy_ctrl.compiled_expert_step(np.zeros((1, 33), np.float32), np.zeros(6), np.ones(6),
                                        np.zeros(57), np.ones(57), True)
    ctrl = BarrierAdaptiveNTSMC("paper", dt=0.01, num=2, backend="compiled")
    with pytest.raises(ValueError, match=r"obs must have shape \(2, 33\)"):
        ctrl.compiled_expert_step(np.zeros((1, 33), np.float32), np.zeros(6), np.ones(6),
                                  np.zeros(57), np.ones(57), True)
    with pytest.raises(ValueError, match=r"low and high must have shape \(51,\)"):
        ctrl.compiled_expert_step(np.zeros((2, 33), np.float32), np.zeros(6), np.ones(6),
                                  np.zeros(57), np.ones(57), False)
    with pytest.raises(ValueError, match=r"error must have shape \(2, 6\)"):
        ctrl.compute(np.zeros((3, 6)), np.zeros((2, 6)), np.zeros((2, 6)), np.zeros(2),
                     np.zeros(2), np.zeros((2, 6)))


# ---- the residual env's expert step ----------------------------------------------------------------
def _observations(rng: np.random.Generator, space, n: int) -> np.ndarray:
    """Base observations inside and outside the bounds, with NaN, inf and signed zeros."""
    lo, hi = space.low.astype(float), space.high.astype(float)
    span = np.minimum(hi - lo, 10.0)
    obs = (lo + rng.uniform(0.0, 1.0, (n, lo.size)) * span) * 0.01
    obs[:, 30:32] = rng.normal(size=(n, 2)) * 0.3
    obs[0] = 0.0
    obs[1] = -0.0
    obs[2, 0] = np.nan
    obs[3, 7] = np.inf
    obs[4, 5] = -np.inf
    obs[5, :6] = 50.0  # a large error: s and sigma beyond a small signal bound
    return obs


@pytest.mark.parametrize("expert", ["expert-tanh", "expert-sgn", "fixed-gain-tanh",
                                    "adaptive-tanh", "equivalent-control"])
@pytest.mark.parametrize("include_qhat", [True, False])
@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_fused_expert_step_equals_the_generic_path(expert, include_qhat, dtype, rng):
    from baselines import make_controller

    env = gym.make("QuadSMC-v0", scenario="paper-abrupt").unwrapped
    space = residual_observation_space(env.observation_space, include_qhat, 0.5)
    n = 12
    ref = make_controller(expert, env.scenario.model, env.scenario.control_dt)
    ref.reset(n)
    cmp = copy.deepcopy(ref)
    cmp.backend = "compiled"
    cmp._core = CompiledNTSMC(cmp, type(cmp)._compiled_kind())
    trim, half = env.sim.action_trim, env.sim.action_half
    clipped = 0
    for k in range(80):
        obs = _observations(rng, env.observation_space, n).astype(dtype)
        aug_r, a_r, sig_r = expert_step(ref, obs, env.physical_to_action, space, include_qhat)
        aug_c, a_c, sig_c = expert_step(cmp, obs, env.physical_to_action, space, include_qhat,
                                        action_map=(trim, half))
        assert aug_c.dtype == np.float32 and a_c.dtype == np.float32
        assert aug_r.tobytes() == aug_c.tobytes(), f"call {k}: observation"
        assert a_r.tobytes() == a_c.tobytes(), f"call {k}: expert action"
        for name in ("s", "sigma", "Qhat"):
            assert _bits(sig_r[name]) == _bits(sig_c[name]), (k, name)
        _assert_same_state(ref, cmp, f"call {k}")
        clipped += int(np.sum(np.abs(aug_r[:, 39:51]) == np.float32(0.5)))
    assert clipped > 0 and np.all(np.isfinite(aug_r))


# ---- closed-loop residual episodes ------------------------------------------------------------------
def test_default_residual_expert_is_compiled_and_a_user_may_choose():
    env = gym.make("QuadSMC-Residual-v0")
    assert env.unwrapped.expert.backend == "compiled"
    vec = gym.make_vec("QuadSMC-Residual-v0", 2, vectorization_mode="vector_entry_point")
    assert vec.unwrapped.expert.backend == "compiled"
    assert gym.make("QuadSMC-Residual-v0", expert="expert-sgn").unwrapped.expert.backend \
        == "compiled"
    chosen = gym.make("QuadSMC-Residual-v0", expert_kwargs={"backend": "numpy"})
    assert chosen.unwrapped.expert.backend == "numpy"
    partial = functools.partial(BarrierAdaptiveNTSMC, gains=NTSMCGains(**TANH), backend="numpy")
    assert gym.make("QuadSMC-Residual-v0", expert=partial).unwrapped.expert.backend == "numpy"
    inst = BarrierAdaptiveNTSMC("paper", NTSMCGains(**TANH), dt=0.01)
    assert gym.make("QuadSMC-Residual-v0", expert=inst).unwrapped.expert is inst  # kept as is
    assert not hasattr(gym.make("QuadSMC-Residual-v0", expert="pid").unwrapped.expert,
                       "backend")


def _episode(env, actions):
    obs, _ = env.reset(seed=3)
    out = [obs]
    for a in actions:
        obs, r, term, trunc, info = env.step(a)
        out += [obs, np.float64(r), info["expert_action"], info["expert_Qhat"],
                info["expert_excursions"]]
        if term or trunc:
            break
    return out


@pytest.mark.parametrize("expert", ["expert-tanh", "expert-sgn"])
def test_closed_loop_residual_episode_is_the_same_with_either_backend(expert):
    """A whole ``paper-abrupt`` episode (past the abrupt disturbance at 10 s) with random
    residuals: the compiled expert's trajectory is the numpy expert's, bit for bit."""
    rng = np.random.default_rng(5)
    actions = rng.uniform(-1, 1, (2000, 6)).astype(np.float32)
    runs = [_episode(gym.make("QuadSMC-Residual-v0", expert=expert, residual_scale=0.3,
                              expert_kwargs={"backend": b}), actions) for b in BACKENDS]
    assert len(runs[0]) == len(runs[1]) > 5 * 1100
    for x, y in zip(*runs, strict=True):
        assert _bits(x) == _bits(y)


def test_residual_vector_env_is_the_same_with_either_backend():
    """The native vector env through autoresets (terminations and truncations) with the
    numpy and the compiled expert."""
    kw = dict(scenario="heldout-random-sinusoid", duration=0.3, residual_scale=1.0,
              limits={"position_error": 1.0})
    envs = [gym.make_vec("QuadSMC-Residual-v0", 4, vectorization_mode="vector_entry_point",
                         expert_kwargs={"backend": b}, **kw) for b in BACKENDS]
    assert [e.unwrapped.expert.backend for e in envs] == list(BACKENDS)
    outs = [e.reset(seed=[4, 5, 6, 7]) for e in envs]
    assert outs[0][0].tobytes() == outs[1][0].tobytes()
    rng = np.random.default_rng(2)
    ended = 0
    for _ in range(90):
        a = rng.uniform(-1, 1, (4, 6)).astype(np.float32)
        a[2:] *= np.float32(0.02)
        (o1, r1, te1, tr1, i1), (o2, r2, te2, tr2, i2) = (e.step(a) for e in envs)
        assert o1.tobytes() == o2.tobytes() and r1.tobytes() == r2.tobytes()
        assert np.array_equal(te1, te2) and np.array_equal(tr1, tr2)
        for key in ("expert_action", "expert_s", "expert_sigma", "expert_Qhat"):
            assert _bits(i1[key]) == _bits(i2[key]), key
        ended += int(np.sum(te1 | tr1))
    assert ended >= 8


def test_residual_env_at_zero_residual_is_the_numpy_expert_policy():
    """The residual env's (compiled) expert at ``a_R = 0`` flies the trajectory that
    ControllerPolicy with the numpy expert flies on QuadSMC-v0."""
    base = gym.make("QuadSMC-v0", scenario="paper-abrupt")
    policy = ControllerPolicy(BarrierAdaptiveNTSMC("paper", NTSMCGains(**TANH), dt=0.01), base)
    assert policy.controller.backend == "numpy"
    obs, info = base.reset(seed=1)
    states = [info["state"]]
    for _ in range(300):
        a, _ = policy.predict(obs)
        obs, *_, info = base.step(a)
        states.append(info["state"])
    env = gym.make("QuadSMC-Residual-v0", scenario="paper-abrupt")
    assert env.unwrapped.expert.backend == "compiled"
    _, info = env.reset(seed=1)
    got = [info["state"]]
    for _ in range(300):
        *_, info = env.step(np.zeros(6, np.float32))
        got.append(info["state"])
    assert np.asarray(got).tobytes() == np.asarray(states).tobytes()


def test_fused_clip_is_numpys_at_zero_bounds(rng):
    """np.clip with array bounds returns the bound when the value equals it (a -0.0 value at
    a +0.0 bound becomes +0.0): the fused step clips the same way."""
    from gymnasium import spaces

    env = gym.make("QuadSMC-v0", scenario="paper-abrupt").unwrapped
    full = residual_observation_space(env.observation_space, True, 100.0)
    low, high = full.low.copy(), full.high.copy()
    low[0:33:3] = 0.0
    high[1:33:3] = -0.0
    low[1:33:3] = -1.0
    space = spaces.Box(low, high, dtype=np.float32)
    n = 4
    ref = BarrierAdaptiveNTSMC(env.scenario.model, NTSMCGains(**TANH), dt=0.01, num=n)
    cmp = BarrierAdaptiveNTSMC(env.scenario.model, NTSMCGains(**TANH), dt=0.01, num=n,
                               backend="compiled")
    obs = np.zeros((n, 33), np.float32)
    obs[1] = -0.0
    obs[2] = rng.normal(size=33)
    obs[3] = -np.abs(rng.normal(size=33))
    aug_r, *_ = expert_step(ref, obs, env.physical_to_action, space, True)
    aug_c, *_ = expert_step(cmp, obs, env.physical_to_action, space, True,
                            action_map=(env.sim.action_trim, env.sim.action_half))
    assert not np.signbit(aug_r[1, 0]) and np.signbit(aug_r[0, 1])  # the bounds' signs
    assert aug_r.tobytes() == aug_c.tobytes()
