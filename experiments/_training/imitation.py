"""Imitation of the expert by a pure policy: the actor of an untrained PPO or SAC model
regressed onto the tanh barrier NTSMC's actions, before reinforcement learning.

The data is DART's (Laskey et al. 2017, "DART: Noise injection for robust imitation
learning"): the expert flies the training scenario, its applied action perturbed by Gaussian
noise, and every visited state is labelled with the expert's own (clean) action.  The
perturbations put the states a slightly wrong policy reaches into the data, while the expert
stays in control, so its adaptive gains stay those of its own closed loop.  DAgger (Ross et
al. 2011), which lets the learner fly and asks the expert along the learner's states, does not
suit a stateful expert: along a trajectory it does not control, the barrier-adaptive gain
``Qhat`` stays small where its own loop would have raised it, and the labels there do not
correct the error (docs/training.md, section 2).

The collection runs on the native residual vector env (:class:`quadsmc_gym.residual_vector.
QuadSMCResidualVectorEnv` with ``residual_scale = 1``: the applied action is ``clip(a_E +
n)``, ``n`` the noise) with the expert's batched compiled law; the regression is a plain
mean-squared error on the deterministic action (PPO: the Gaussian mean; SAC: ``tanh`` of the
mean), over the base observation's 33 entries.  Everything is seeded: the same seed gives the
same data and the same weights, bit for bit.
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from quadsmc_gym._validate import integer, real
from quadsmc_gym.layout import N_OBS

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
    epochs: int = 10
    """Passes of the regression over the whole data."""
    batch_size: int = 1024
    learning_rate: float = 1e-3
    """Adam's initial step size, annealed to 0 by a cosine over the epochs."""
    expert: str = "expert-tanh"
    """The registered controller imitated (:mod:`baselines.registry`)."""
    noise_levels: tuple[float, ...] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        integer("ExpertImitation.rounds", self.rounds, low=1)
        integer("ExpertImitation.envs", self.envs, low=1)
        integer("ExpertImitation.steps", self.steps, low=0)
        integer("ExpertImitation.epochs", self.epochs, low=1)
        integer("ExpertImitation.batch_size", self.batch_size, low=1)
        real("ExpertImitation.learning_rate", self.learning_rate, low=0.0, low_open=True)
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
                "noise": list(self.noise_levels), "epochs": self.epochs,
                "batch_size": self.batch_size, "learning_rate": self.learning_rate,
                "expert": self.expert}


def settings_from(kwargs: Mapping[str, Any] | None) -> ImitationSettings:
    """:class:`ImitationSettings` of a callback's keyword arguments (unknown names refused)."""
    kw = dict(kwargs or {})
    known = {"rounds", "envs", "steps", "noise", "epochs", "batch_size", "learning_rate",
             "expert"}
    unknown = sorted(set(kw) - known)
    if unknown:
        raise ValueError(f"ExpertImitation: unknown setting(s) {unknown}; the settings are "
                         f"{sorted(known)}")
    if "noise" in kw and isinstance(kw["noise"], (int, float)):
        kw["noise"] = (kw["noise"],)
    return ImitationSettings(**kw)


def collect(settings: ImitationSettings, env_kwargs: Mapping[str, Any], seed: int
            ) -> tuple[np.ndarray, np.ndarray]:
    """The imitation data: base observations ``(n, 33)`` and the expert's actions ``(n, 6)``
    (float32), ``n = rounds * envs * steps``, from the expert flying ``env_kwargs``' scenario
    with its applied action perturbed (:class:`ImitationSettings`)."""
    from quadsmc_gym.residual_vector import QuadSMCResidualVectorEnv

    kw = dict(env_kwargs)
    scenario = kw.pop("scenario", "paper-abrupt")
    venv = QuadSMCResidualVectorEnv(settings.envs, scenario, expert=settings.expert,
                                    residual_scale=1.0, info_keys=(), **kw)
    steps = settings.steps or venv.max_episode_steps
    n_rows, n_total = settings.envs, settings.rounds * settings.envs * steps
    obs_x = np.empty((n_total, N_OBS), dtype=np.float32)
    act_y = np.empty((n_total, 6), dtype=np.float32)
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), SEED_OFFSET]))
    levels = np.asarray(settings.noise_levels, dtype=np.float32)
    k = 0
    try:
        for r in range(settings.rounds):
            obs, _ = venv.reset(seed=int(seed) + SEED_OFFSET + r * n_rows)
            sigma = levels[rng.integers(0, len(levels), size=n_rows)][:, None]
            for _ in range(steps):
                obs_x[k:k + n_rows] = obs[:, :N_OBS]
                act_y[k:k + n_rows] = obs[:, N_OBS:N_OBS + 6]  # a_E, the augmented entries
                k += n_rows
                noise = (sigma * rng.standard_normal((n_rows, 6))).astype(np.float32)
                obs, *_ = venv.step(np.clip(noise, -1.0, 1.0))
    finally:
        venv.close()
    return obs_x, act_y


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
    model's own optimiser is untouched; SAC's target networks get the trained actor's
    weights (they hold none of the actor).  Returns the mean loss of each epoch."""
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


def imitate(model, settings: ImitationSettings, env_kwargs: Mapping[str, Any], seed: int
            ) -> dict[str, Any]:
    """Collect (:func:`collect`) and fit (:func:`fit`) an untrained pure model; returns the
    record ``progress.json`` keeps: the settings, the number of samples, each epoch's loss and
    the wall time."""
    import gymnasium as gym

    space = model.observation_space
    if not isinstance(space, gym.spaces.Box) or tuple(space.shape) != (N_OBS,):
        raise ValueError(f"ExpertImitation needs a pure policy of the {N_OBS}-entry "
                         f"observation (QuadSMC-v0), got observation space {space}")
    t0 = time.perf_counter()
    obs_x, act_y = collect(settings, env_kwargs, seed)
    t1 = time.perf_counter()
    losses = fit(model, obs_x, act_y, settings, seed)
    t2 = time.perf_counter()
    return {**settings.record(), "samples": int(len(obs_x)), "epoch_loss": losses,
            "collect_s": t1 - t0, "fit_s": t2 - t1, "wall_time_s": t2 - t0}
