"""Imitation of a registered controller (the teacher) by a pure policy: the actor of an
untrained PPO or SAC model regressed onto the teacher's actions, before reinforcement learning
or instead of it.

Two ways to collect the data, both labelling every visited state with the teacher's own action:

* DART (Laskey et al. 2017, "DART: Noise injection for robust imitation learning"): the teacher
  flies the training scenario, its applied action perturbed by Gaussian noise, so the states a
  slightly wrong policy reaches are in the data while the teacher stays in control.
* DAgger (Ross et al. 2011): after a first round flown by the teacher, the policy fitted so far
  flies (``learner``: the share of rows), the teacher labels the states it reaches, and the
  actor is fitted again on all the data after every round.

A label is the teacher's action given its own state, so DAgger suits a teacher whose state the
policy observes: the PID, whose only state is the error integral of the observation.  The
barrier-adaptive NTSMC's gain ``Qhat`` and its sliding integral are not observed; along a
flight it does not control, its labels do not correct the policy (docs/training.md, section 2).

The collection runs on the native residual vector env (:class:`quadsmc_gym.residual_vector.
QuadSMCResidualVectorEnv` with the teacher as its expert and ``residual_scale = 1``: the
applied action is ``clip(a_E + r)``, ``r`` the noise plus, on a learner's row, the policy's
action minus the teacher's); the regression is a plain mean-squared error on the deterministic
action (PPO: the Gaussian mean; SAC: ``tanh`` of the mean) over the base observation's 33
entries.  Everything is seeded: the same seed gives the same data and the same weights, bit for
bit.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from quadsmc_gym.layout import N_OBS


def integer(name: str, value: Any, *, low: int) -> int:
    """``value`` as an ``int >= low`` (not a bool or a float), else ``ValueError`` naming it."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)) \
            or int(value) < low:
        raise ValueError(f"{name} must be an integer in [{low}, inf], got {value!r}")
    return int(value)


def real(name: str, value: Any, *, low: float, high: float = float("inf"),
         low_open: bool = False) -> float:
    """``value`` as a finite float in ``[low, high]`` (``(low, high]`` if ``low_open``), else
    ``ValueError`` naming it."""
    ok = isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(
        value, (bool, np.bool_))
    v = float(value) if ok else float("nan")
    if not (np.isfinite(v) and (v > low if low_open else v >= low) and v <= high):
        rng = f"{'(' if low_open else '['}{low:g}, {high:g}]"
        raise ValueError(f"{name} must be a finite number in {rng}, got {value!r}")
    return v

SEED_OFFSET = 20_000
"""The collection env of a run seeded ``s`` is seeded ``s + SEED_OFFSET`` (row ``i`` of round
``r``: ``s + SEED_OFFSET + r * envs + i``), apart from the training envs (``s + i``), the
evaluation env (``s + 10_000``) and the suite's evaluation seeds (from 1 000 000)."""


@dataclass(frozen=True)
class ImitationSettings:
    """What :func:`imitate` does (the ``ExpertImitation`` callback's keyword arguments)."""

    rounds: int = 12
    """Collection rounds; each resets every env of the collection env once."""
    envs: int = 128
    """Rows of the collection env (episodes flown side by side)."""
    steps: int = 0
    """Control steps per round; 0: the scenario's episode length (autoreset episodes that end
    earlier)."""
    noise: Sequence[float] = (0.0, 0.02, 0.05, 0.1)
    """Standard deviations of the action noise, in action units; each row of each round draws
    one of them (uniformly), so the data holds clean and perturbed flights."""
    learner: float = 0.0
    """DAgger: the probability that a row of a round after the first is flown by the policy
    fitted so far instead of the teacher (0: DART only, the teacher flies every row)."""
    epochs: int = 10
    """Passes of each fit over the data (the data so far: DAgger fits after every round)."""
    batch_size: int = 1024
    learning_rate: float = 1e-3
    """Adam's initial step size, annealed to 0 by a cosine over the epochs."""
    expert: str = "expert-tanh"
    """The teacher: the registered controller imitated (:mod:`baselines.registry`)."""
    noise_levels: tuple[float, ...] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        integer("ExpertImitation.rounds", self.rounds, low=1)
        integer("ExpertImitation.envs", self.envs, low=1)
        integer("ExpertImitation.steps", self.steps, low=0)
        integer("ExpertImitation.epochs", self.epochs, low=1)
        integer("ExpertImitation.batch_size", self.batch_size, low=1)
        real("ExpertImitation.learning_rate", self.learning_rate, low=0.0, low_open=True)
        real("ExpertImitation.learner", self.learner, low=0.0, high=1.0)
        if isinstance(self.noise, (str, bytes)) or not isinstance(self.noise, Sequence) \
                or len(self.noise) == 0:
            raise ValueError(f"ExpertImitation.noise must be a non-empty list of numbers in "
                             f"[0, 1], got {self.noise!r}")
        levels = tuple(real(f"ExpertImitation.noise[{i}]", v, low=0.0, high=1.0)
                       for i, v in enumerate(self.noise))
        if not isinstance(self.expert, str) or not self.expert:
            raise ValueError(f"ExpertImitation.expert must be a registered controller name, "
                             f"got {self.expert!r}")
        object.__setattr__(self, "noise_levels", levels)

    def record(self) -> dict[str, Any]:
        """The settings as a JSON-able dict (``progress.json``, ``config.json``)."""
        return {"rounds": self.rounds, "envs": self.envs, "steps": self.steps,
                "noise": list(self.noise_levels), "learner": self.learner, "epochs": self.epochs,
                "batch_size": self.batch_size, "learning_rate": self.learning_rate,
                "expert": self.expert}


def settings_from(kwargs: Mapping[str, Any] | None) -> ImitationSettings:
    """:class:`ImitationSettings` of a callback's keyword arguments (unknown names refused)."""
    kw = dict(kwargs or {})
    known = {"rounds", "envs", "steps", "noise", "learner", "epochs", "batch_size",
             "learning_rate", "expert"}
    unknown = sorted(set(kw) - known)
    if unknown:
        raise ValueError(f"ExpertImitation: unknown setting(s) {unknown}; the settings are "
                         f"{sorted(known)}")
    if "noise" in kw and isinstance(kw["noise"], (int, float)):
        kw["noise"] = (kw["noise"],)
    return ImitationSettings(**kw)


def collection_env(settings: ImitationSettings, env_kwargs: Mapping[str, Any]):
    """The env the teacher flies: the residual vector env of ``env_kwargs``' scenario with
    ``residual_scale = 1`` and the teacher as its expert (its observation's entries
    ``33:39`` are the teacher's action)."""
    from quadsmc_gym.residual_vector import QuadSMCResidualVectorEnv

    kw = dict(env_kwargs)
    scenario = kw.pop("scenario", "paper-abrupt")
    return QuadSMCResidualVectorEnv(settings.envs, scenario, expert=settings.expert,
                                    residual_scale=1.0, info_keys=(), **kw)


def collect_round(venv, settings: ImitationSettings, seed: int, r: int,
                  rng: np.random.Generator, policy=None, learner=None
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Round ``r`` of the data: every row of ``venv`` reset (row ``i`` seeded ``seed +
    SEED_OFFSET + r * envs + i``), flown for ``steps`` control steps, each observation stored
    with the teacher's action in it.  The applied action is ``clip(a + n)``: ``a`` the
    teacher's, or for the rows of the boolean mask ``learner`` the action of ``policy`` (a
    function of the ``(rows, 33)`` observations; the nearest action the residual env reaches
    when it differs from the teacher's by more than 1), ``n`` Gaussian noise of the row's
    level (one of ``settings.noise``, drawn per row and round from ``rng``)."""
    n_rows = settings.envs
    steps = settings.steps or venv.max_episode_steps
    levels = np.asarray(settings.noise_levels, dtype=np.float32)
    obs_x = np.empty((steps * n_rows, N_OBS), dtype=np.float32)
    act_y = np.empty((steps * n_rows, 6), dtype=np.float32)
    obs, _ = venv.reset(seed=int(seed) + SEED_OFFSET + r * n_rows)
    sigma = levels[rng.integers(0, len(levels), size=n_rows)][:, None]
    fly = None if learner is None or not np.any(learner) else np.flatnonzero(learner)
    k = 0
    for _ in range(steps):
        a_teacher = obs[:, N_OBS:N_OBS + 6]  # the augmented entries: a_E
        obs_x[k:k + n_rows] = obs[:, :N_OBS]
        act_y[k:k + n_rows] = a_teacher
        k += n_rows
        delta = (sigma * rng.standard_normal((n_rows, 6))).astype(np.float32)
        if fly is not None:
            own = np.clip(np.asarray(policy(obs[fly, :N_OBS]), dtype=np.float32), -1.0, 1.0)
            delta[fly] += own - a_teacher[fly]
        obs, *_ = venv.step(np.clip(delta, -1.0, 1.0))
    return obs_x, act_y


def collect(settings: ImitationSettings, env_kwargs: Mapping[str, Any], seed: int
            ) -> tuple[np.ndarray, np.ndarray]:
    """DART data of every round (:func:`collect_round`, the teacher flying every row): base
    observations ``(n, 33)`` and the teacher's actions ``(n, 6)`` (float32), ``n = rounds *
    envs * steps``."""
    venv = collection_env(settings, env_kwargs)
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), SEED_OFFSET]))
    try:
        parts = [collect_round(venv, settings, seed, r, rng) for r in range(settings.rounds)]
    finally:
        venv.close()
    return (np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts]))


def deterministic_action(model, obs):
    """The model's deterministic action on a float32 tensor of observations, differentiable:
    PPO's Gaussian mean (SB3 clips it to the box when acting), SAC's ``tanh`` of its mean."""
    policy = model.policy
    if hasattr(model, "actor"):  # SAC
        mean, _, _ = model.actor.get_action_dist_params(obs)
        return mean.tanh()
    features = policy.extract_features(obs, policy.pi_features_extractor)
    return policy.action_net(policy.mlp_extractor.forward_actor(features))


def actor_parameters(model) -> list:
    """The parameters of the deterministic action (the actor; not the critic or log-std)."""
    if hasattr(model, "actor"):
        actor = model.actor
        return [*actor.features_extractor.parameters(), *actor.latent_pi.parameters(),
                *actor.mu.parameters()]
    policy = model.policy
    return [*policy.pi_features_extractor.parameters(),
            *policy.mlp_extractor.policy_net.parameters(), *policy.action_net.parameters()]


def fit(model, obs_x: np.ndarray, act_y: np.ndarray, settings: ImitationSettings, seed: int
        ) -> list[float]:
    """Regress the model's deterministic action onto ``act_y`` (mean-squared error, Adam,
    cosine-annealed step size, shuffled minibatches from a generator seeded ``seed``).  The
    model's own optimisers are untouched, and so are its critics (SAC's target networks hold
    no actor).  Returns the mean loss of each epoch."""
    import torch

    x = torch.as_tensor(obs_x)
    y = torch.as_tensor(act_y)
    n = len(x)
    bs = min(settings.batch_size, n)
    per_epoch = n // bs
    params = actor_parameters(model)
    opt = torch.optim.Adam(params, lr=settings.learning_rate)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, settings.epochs * per_epoch)
    gen = torch.Generator().manual_seed(int(seed))
    model.policy.set_training_mode(True)
    losses = []
    for _ in range(settings.epochs):
        perm = torch.randperm(n, generator=gen)
        total = 0.0
        for j in range(per_epoch):
            idx = perm[j * bs:(j + 1) * bs]
            loss = torch.mean((deterministic_action(model, x[idx]) - y[idx]) ** 2)
            opt.zero_grad()
            loss.backward()
            opt.step()
            sched.step()
            total += float(loss.detach())
        losses.append(total / per_epoch)
    model.policy.set_training_mode(False)
    return losses


def imitate(model, settings: ImitationSettings, env_kwargs: Mapping[str, Any], seed: int,
            report: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Fit an untrained pure model's actor to the teacher; returns the record
    ``progress.json`` keeps: the settings, the number of samples, each fit's epoch losses and
    the wall time.

    ``learner = 0``: DART, one fit on every round's data (:func:`collect`).  ``learner > 0``:
    DAgger with noise, the first round flown by the teacher, each later round's rows flown by
    the model as fitted so far with probability ``learner`` (drawn per row), and a fit on all
    the data so far after every round.  ``report`` (if given) gets one line per round."""
    import gymnasium as gym
    import torch

    space = model.observation_space
    if not isinstance(space, gym.spaces.Box) or tuple(space.shape) != (N_OBS,):
        raise ValueError(f"ExpertImitation needs a pure policy of the {N_OBS}-entry "
                         f"observation (QuadSMC-v0), got observation space {space}")
    t0 = time.perf_counter()
    fit_s = 0.0
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), SEED_OFFSET]))

    def policy(obs: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            return deterministic_action(model, torch.as_tensor(obs)).numpy()

    xs, ys, losses = [], [], []
    venv = collection_env(settings, env_kwargs)
    try:
        for r in range(settings.rounds):
            learner = None
            if settings.learner > 0 and r > 0:
                learner = rng.random(settings.envs) < settings.learner
            x, y = collect_round(venv, settings, seed, r, rng, policy, learner)
            xs.append(x)
            ys.append(y)
            if settings.learner > 0 or r == settings.rounds - 1:
                t1 = time.perf_counter()
                losses.append(fit(model, np.concatenate(xs), np.concatenate(ys), settings,
                                  int(seed) + r))
                fit_s += time.perf_counter() - t1
            if report is not None:
                loss = f", loss {losses[-1][-1]:.3g}" if len(losses) and (
                    settings.learner > 0 or r == settings.rounds - 1) else ""
                report(f"imitation round {r + 1}/{settings.rounds}: "
                       f"{sum(len(v) for v in xs)} samples{loss}, "
                       f"{time.perf_counter() - t0:.0f} s")
    finally:
        venv.close()
    wall = time.perf_counter() - t0
    return {**settings.record(), "samples": int(sum(len(x) for x in xs)),
            "epoch_loss": losses, "collect_s": wall - fit_s, "fit_s": fit_s,
            "wall_time_s": wall}
