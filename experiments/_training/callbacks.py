"""Stable-baselines3 callbacks of the project's training recipes, usable from rl-zoo3.

A hyperparameter file names them in its ``callback:`` list (rl-zoo3's format)::

    callback:
      - experiments._training.callbacks.ResidualInit: {log_std: -1.5}
      - experiments._training.callbacks.ExpertWarmStart: {steps: 10000, noise: 0.3}
      - experiments._training.callbacks.ActorDelay: {steps: 5000}
      - experiments._training.callbacks.ActorAverage: {start: 300000, decay: null}

and a pure recipe may start from a teacher (``ExpertImitation: {expert: pid, learner: 1.0}``).

``python -m rl_zoo3.train`` instantiates them and passes them to ``model.learn``.
``experiments.train`` reads their settings (:func:`experiments._training.hyperparams.resolve`)
and applies ``ResidualInit``, ``ExpertWarmStart`` and ``ExpertImitation`` before ``learn`` (so
a resumed run or a ``--trained-agent`` continuation is never re-initialised), and uses
``ActorDelay`` and ``ActorAverage`` as callbacks, the average saved with every checkpoint.
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from stable_baselines3.common.callbacks import BaseCallback, EvalCallback
from torch.optim.swa_utils import AveragedModel, get_ema_multi_avg_fn


def _is_untrained(model) -> bool:
    """A model no gradient step has touched (a fresh model, not a resumed or loaded one)."""
    return int(getattr(model, "_n_updates", 0)) == 0 and int(model.num_timesteps) == 0


# ---- residual initialisation --------------------------------------------------------------------
def residual_init(model, algo: str, log_std: float | None = None) -> None:
    """Make the policy's mean output exactly 0 (the residual starts at the expert).

    PPO: zero weight and bias of ``policy.action_net`` (the log-std is ``log_std_init``).
    SAC: zero ``actor.mu``; zero the weight of ``actor.log_std`` and set its bias to
    ``log_std`` (a constant, state-independent initial noise).
    """
    with torch.no_grad():
        if algo == "ppo":
            layer = model.policy.action_net
            layer.weight.zero_()
            layer.bias.zero_()
        else:
            model.actor.mu.weight.zero_()
            model.actor.mu.bias.zero_()
            if log_std is not None:
                model.actor.log_std.weight.zero_()
                model.actor.log_std.bias.fill_(float(log_std))


def algo_of(model) -> str:
    """``"sac"`` for a model with an ``actor`` (SAC), else ``"ppo"``."""
    return "sac" if hasattr(model, "actor") else "ppo"


class ResidualInit(BaseCallback):
    """At the start of training an untrained model, make its policy output a zero residual
    (:func:`residual_init`; SAC's initial log-std becomes the constant ``log_std``)."""

    def __init__(self, log_std: float | None = None, verbose: int = 0) -> None:
        super().__init__(verbose)
        if log_std is not None and not np.isfinite(float(log_std)):
            raise ValueError(f"ResidualInit.log_std must be a finite number or null, got {log_std!r}")
        self.log_std = None if log_std is None else float(log_std)

    def _on_training_start(self) -> None:
        if _is_untrained(self.model):
            residual_init(self.model, algo_of(self.model), self.log_std)

    def _on_step(self) -> bool:
        return True


# ---- expert warm start of SAC's replay buffer ----------------------------------------------------
def warmstart_replay(model, venv, steps: int, noise: float = 0.0, seed: int = 0,
                     obs: np.ndarray | None = None) -> tuple[int, np.ndarray, np.ndarray]:
    """Fill SAC's replay buffer with ``steps`` expert transitions.

    The residual action is 0 (the expert alone) and, if ``noise > 0``, on every other step
    ``clip(N(0, noise^2))`` instead, so that the critics see how the return depends on the
    residual around 0 (with only zero actions in the buffer the action-gradient of Q is pure
    extrapolation, which the actor then follows).  Starts from ``obs`` (default: a reset of
    ``venv``).  Returns the number of env steps taken, the last observation and done flags.
    Terminal observations of ended episodes are stored as ``next_obs`` and time-limit
    truncations are flagged (SB3's own ``_store_transition`` rules, without VecNormalize).
    """
    n = venv.num_envs
    if obs is None:
        obs = venv.reset()
    taken = 0
    rng = np.random.default_rng(seed)
    shape = (n,) + venv.action_space.shape
    dones = np.zeros(n, dtype=bool)
    k = 0
    while taken < steps:
        zero = np.zeros(shape, dtype=np.float32)
        if noise > 0 and k % 2 == 1:
            zero = np.clip(rng.normal(0.0, noise, shape), -1, 1).astype(np.float32)
        k += 1
        new_obs, rewards, dones, infos = venv.step(zero)
        next_obs = new_obs.copy()
        for i, done in enumerate(dones):
            if done and infos[i].get("terminal_observation") is not None:
                next_obs[i] = infos[i]["terminal_observation"]
        model.replay_buffer.add(obs, next_obs, zero, rewards, dones, infos)
        obs = new_obs
        taken += n
    return taken, obs, dones


class ExpertWarmStart(BaseCallback):
    """At the start of training an untrained off-policy model with an empty replay buffer, put
    ``steps`` expert (zero-residual) transitions in it (:func:`warmstart_replay`, seeded with
    ``seed``, default: the model's seed); training then continues from where the warm start left the envs.  The steps are
    not counted in ``num_timesteps``."""

    def __init__(self, steps: int = 0, noise: float = 0.0, seed: int | None = None,
                 verbose: int = 0) -> None:
        super().__init__(verbose)
        if isinstance(steps, bool) or not float(steps).is_integer() or int(steps) < 0:
            raise ValueError(f"ExpertWarmStart.steps must be an integer >= 0, got {steps!r}")
        if not (np.isfinite(float(noise)) and float(noise) >= 0):
            raise ValueError(f"ExpertWarmStart.noise must be a finite number >= 0, got {noise!r}")
        self.steps, self.noise = int(steps), float(noise)
        self.seed = None if seed is None else int(seed)
        self.taken = 0

    def _on_training_start(self) -> None:
        buf = getattr(self.model, "replay_buffer", None)
        if self.steps <= 0 or buf is None or buf.size() > 0 or not _is_untrained(self.model):
            return
        if self.model.get_vec_normalize_env() is not None:
            raise ValueError("ExpertWarmStart: the env is normalised (VecNormalize); the warm "
                             "start stores raw transitions, set normalize: false")
        seed = self.seed if self.seed is not None else int(self.model.seed or 0)
        self.taken, last, dones = warmstart_replay(self.model, self.model.get_env(), self.steps,
                                                   self.noise, seed, obs=self.model._last_obs)
        self.model._last_obs = last
        self.model._last_episode_starts = np.asarray(dones, dtype=bool)

    def _on_step(self) -> bool:
        return True


# ---- imitation of the expert (pure policies) ------------------------------------------------------
class ExpertImitation(BaseCallback):
    """At the start of training an untrained pure model, regress its actor onto the expert's
    actions on DART data (:func:`experiments._training.imitation.imitate`; the keyword
    arguments are :class:`~experiments._training.imitation.ImitationSettings`'), so that
    reinforcement learning starts from the expert's behaviour.  The collection env flies the
    training env's scenario (``gym.make`` keyword arguments of the first training env's spec)
    and is seeded from the model's seed.  ``record`` holds what was done (None until then)."""

    def __init__(self, verbose: int = 0, **settings: Any) -> None:
        super().__init__(verbose)
        from experiments._training.imitation import settings_from

        self.settings = settings_from(settings)
        self.record: dict[str, Any] | None = None

    def _on_training_start(self) -> None:
        if not _is_untrained(self.model):
            return
        from experiments._training.imitation import imitate

        vn = self.model.get_vec_normalize_env()
        if vn is not None and vn.norm_obs:
            raise ValueError("ExpertImitation: the observations are normalised (VecNormalize "
                             "norm_obs); the actor is fitted on raw observations, set "
                             "normalize: \"{'norm_obs': False, ...}\"")
        spec = self.model.get_env().get_attr("spec", [0])[0]
        kwargs = dict(getattr(spec, "kwargs", None) or {})
        self.record = imitate(self.model, self.settings, kwargs, int(self.model.seed or 0))

    def _on_step(self) -> bool:
        return True


# ---- critic burn-in ----------------------------------------------------------------------------------
class ActorDelay(BaseCallback):
    """Freeze SAC's actor for its first ``steps`` env steps (critic burn-in).

    With the actor's parameters not requiring gradients, SB3's actor update is a no-op, so the
    residual policy stays at its zero initialisation while the critics learn the value of the
    expert from the warm-start buffer and the first transitions.
    """

    def __init__(self, steps: int = 0, verbose: int = 0) -> None:
        super().__init__(verbose)
        if isinstance(steps, bool) or not float(steps).is_integer() or int(steps) < 0:
            raise ValueError(f"ActorDelay.steps must be an integer >= 0, got {steps!r}")
        self.steps = int(steps)

    def _set(self, flag: bool) -> None:
        if not hasattr(self.model, "actor"):
            raise ValueError(f"ActorDelay needs an off-policy model with an actor (SAC), got "
                             f"{type(self.model).__name__}")
        for p in self.model.actor.parameters():
            p.requires_grad_(flag)

    def _on_training_start(self) -> None:
        self._set(self.model.num_timesteps >= self.steps)

    def _on_step(self) -> bool:
        if self.model.num_timesteps == self.steps:
            self._set(True)
        return True


# ---- weight averaging ----------------------------------------------------------------------------------
def averaged_module(model):
    """What ``ActorAverage`` averages: SAC's actor (all ``predict`` uses), PPO's policy."""
    return model.actor if hasattr(model, "actor") else model.policy


class ActorAverage(BaseCallback):
    """Average the policy's weights with :class:`torch.optim.swa_utils.AveragedModel`.

    At every vector step once ``num_timesteps >= start`` the policy's parameters (SAC's actor,
    PPO's policy) are added to the average: with ``decay=None`` the arithmetic mean of every
    snapshot (stochastic weight averaging, Izmailov et al. 2018; Nikishin et al. 2018 for RL),
    else an EMA ``avg <- decay * avg + (1 - decay) * p`` starting at the first snapshot
    (``get_ema_multi_avg_fn``).  SB3's off-policy loop trains between steps, so with
    ``train_freq`` 1 that is once per update.  At the end of training the average is written
    into the policy (``apply_at_end``; ``experiments.train`` does it itself after saving the raw
    policy).  With :meth:`save_with` it is saved beside every checkpoint of a
    ``CheckpointCallback`` as ``rl_model_actor_average_<steps>_steps.pt``.
    """

    def __init__(self, start: int | float | str = 0, decay: float | str | None = None,
                 apply_at_end: bool = True, verbose: int = 0) -> None:
        super().__init__(verbose)
        try:
            first = float(start)  # YAML reads 3e5 as a string
        except (TypeError, ValueError):
            first = float("nan")
        if isinstance(start, bool) or not first.is_integer() or first < 0:
            raise ValueError(f"ActorAverage.start must be an integer number of env steps >= 0, "
                             f"got {start!r}")
        if decay is not None:
            try:
                rate = float(decay)
            except (TypeError, ValueError):
                rate = float("nan")
            if isinstance(decay, bool) or not 0.0 < rate < 1.0:
                raise ValueError(f"ActorAverage.decay must be in (0, 1) or null (uniform SWA), "
                                 f"got {decay!r}")
            decay = rate
        self.start, self.decay, self.apply_at_end = int(first), decay, bool(apply_at_end)
        self.average: AveragedModel | None = None
        self._checkpoint: tuple[Any, Path] | None = None

    @property
    def n(self) -> int:
        """Snapshots averaged so far."""
        return 0 if self.average is None else int(self.average.n_averaged)

    def bind(self, module: torch.nn.Module) -> AveragedModel:
        """Start an (empty) average of ``module``'s parameters."""
        fn = None if self.decay is None else get_ema_multi_avg_fn(self.decay)
        self.average = AveragedModel(module, device=torch.device("cpu"), multi_avg_fn=fn)
        return self.average

    def update(self, module: torch.nn.Module) -> None:
        """Add ``module``'s current parameters to the average."""
        if self.average is None:
            self.bind(module)
        self.average.update_parameters(module)

    def copy_to(self, module: torch.nn.Module) -> None:
        """Write the average into ``module``'s parameters."""
        if self.n == 0:
            raise RuntimeError("ActorAverage.copy_to: no snapshot was averaged")
        with torch.no_grad():
            for p, avg in zip(module.parameters(), self.average.module.parameters(), strict=True):
                p.copy_(avg)

    def state_dict(self) -> dict[str, Any]:
        """What a checkpoint needs to continue the average exactly."""
        return {"decay": self.decay, "start": self.start,
                "average": None if self.average is None else self.average.state_dict()}

    def load_state_dict(self, state: dict[str, Any], module: torch.nn.Module) -> None:
        """Continue the average saved by :meth:`state_dict` (``module``: what it averages)."""
        saved = state["average"]
        self.bind(module)
        if saved is not None:
            self.average.load_state_dict(saved)

    def save_with(self, checkpoint_callback, folder: Path) -> None:
        """Save the average whenever ``checkpoint_callback`` saves a checkpoint in ``folder``."""
        self._checkpoint = (checkpoint_callback, Path(folder))

    def _on_training_start(self) -> None:
        if self.average is None:
            self.bind(averaged_module(self.model))

    def _on_step(self) -> bool:
        if self.model.num_timesteps >= self.start:
            self.update(averaged_module(self.model))
        if self._checkpoint is not None:
            ckpt, folder = self._checkpoint
            if ckpt.n_calls % ckpt.save_freq == 0:
                path = folder / f"rl_model_actor_average_{int(self.model.num_timesteps)}_steps.pt"
                tmp = path.with_name(f".{path.name}.tmp")
                torch.save(self.state_dict(), tmp)
                os.replace(tmp, path)
        return True

    def _on_training_end(self) -> None:
        if self.apply_at_end and self.n > 0:
            self.copy_to(averaged_module(self.model))


# ---- evaluation and progress ------------------------------------------------------------------------
class TrackingEvalCallback(EvalCallback):
    """``EvalCallback`` that also records the eval episode's tracking RMSE (all six axes, from
    ``info["error"]``) and calls ``on_curve(self)`` after each evaluation."""

    def __init__(self, *a, on_curve=None, **kw) -> None:
        super().__init__(*a, **kw)
        self._sq: list[np.ndarray] = []
        self.rmse_history: list[list[float]] = []
        self.on_curve = on_curve

    def _log_success_callback(self, locals_, globals_):
        super()._log_success_callback(locals_, globals_)
        info = locals_["info"]
        if "error" in info:
            with np.errstate(over="ignore"):  # a diverged episode's error squares to inf
                self._sq.append(np.square(np.asarray(info["error"], dtype=float)))

    def _on_step(self) -> bool:
        before = len(self.evaluations_timesteps)
        self._sq = []
        cont = super()._on_step()
        if len(self.evaluations_timesteps) > before:
            sq = np.asarray(self._sq) if self._sq else np.full((1, 6), np.nan)
            self.rmse_history.append(list(np.sqrt(sq.mean(axis=0))))
            if self.on_curve is not None:
                self.on_curve(self)
        return cont

    def curve(self):
        """The learning curve as a DataFrame: one row per evaluation."""
        import pandas as pd

        rows = []
        for k, ts in enumerate(self.evaluations_timesteps):
            r = np.asarray(self.evaluations_results[k], dtype=float)
            ln = np.asarray(self.evaluations_length[k], dtype=float)
            rm = self.rmse_history[k] if k < len(self.rmse_history) else [np.nan] * 6
            row = {"timesteps": int(ts), "mean_reward": r.mean(), "std_reward": r.std(),
                   "mean_length": ln.mean()}
            row.update({f"rmse_{a}": v for a, v in zip(
                ("x", "y", "z", "phi", "theta", "psi"), rm, strict=True)})
            rows.append(row)
        df = pd.DataFrame(rows)
        df["rmse_position"] = np.sqrt((df[["rmse_x", "rmse_y", "rmse_z"]] ** 2).mean(axis=1))
        df["rmse_attitude"] = np.sqrt((df[["rmse_phi", "rmse_theta", "rmse_psi"]] ** 2).mean(axis=1))
        return df


def hms(seconds: float) -> str:
    """``1h02m03s`` / ``2m03s`` / ``3.4s``."""
    seconds = max(float(seconds), 0.0)
    if seconds < 60:
        return f"{seconds:.1f}s"
    m, sec = divmod(int(round(seconds)), 60)
    h, m = divmod(m, 60)
    return f"{h}h{m:02d}m{sec:02d}s" if h else f"{m}m{sec:02d}s"


class Say:
    """Print a progress line on stderr (flushed) unless ``quiet``."""

    def __init__(self, quiet: bool) -> None:
        self.quiet = quiet

    def __call__(self, text: str) -> None:
        if not self.quiet:
            print(text, file=sys.stderr, flush=True)

    @staticmethod
    def path(p: Path) -> str:
        try:
            return str(p.resolve().relative_to(Path.cwd().resolve()))
        except ValueError:
            return str(p)


def progress_line(name: str, done: int, total: int, start: int, elapsed: float,
                  last_eval: dict[str, float] | None = None, event: str = "") -> str:
    """One progress line: steps done of the total, elapsed time (this process) and the ETA
    from this process' step rate, the event (``eval``/``checkpoint``) and the last evaluation."""
    pct = 100.0 * done / total if total else 100.0
    rate = (done - start) / elapsed if elapsed > 0 and done > start else 0.0
    eta = hms((total - done) / rate) if rate > 0 else "?"
    text = (f"{name}: {done}/{total} steps ({pct:.0f}%), {hms(elapsed)} elapsed, ETA {eta}"
            + (f", {rate:.0f} steps/s" if rate > 0 else ""))
    if event:
        text += f" [{event}]"
    if last_eval:
        text += (f"; eval reward {last_eval['reward']:.4g}, rmse position "
                 f"{last_eval['rmse_position']:.4g} attitude {last_eval['rmse_attitude']:.4g}")
    return text


class ProgressLines(BaseCallback):
    """Print :func:`progress_line` after every evaluation and checkpoint, and at least every
    ``interval`` seconds."""

    def __init__(self, say: Say, name: str, total: int, eval_cb, ckpt_cb, interval: float) -> None:
        super().__init__(0)
        self.say, self.name, self.total = say, name, total
        self.eval_cb, self.ckpt_cb, self.interval = eval_cb, ckpt_cb, interval

    def _on_training_start(self) -> None:
        self.t0 = self.last = time.perf_counter()
        self.start = int(self.model.num_timesteps)
        self.n_evals = len(self.eval_cb.evaluations_timesteps)

    def _last_eval(self) -> dict[str, float] | None:
        ev = self.eval_cb
        if not ev.evaluations_results or not ev.rmse_history:
            return None
        rm = np.asarray(ev.rmse_history[-1], dtype=float)
        return {"reward": float(np.mean(ev.evaluations_results[-1])),
                "rmse_position": float(np.sqrt(np.mean(rm[:3] ** 2))),
                "rmse_attitude": float(np.sqrt(np.mean(rm[3:] ** 2)))}

    def _on_step(self) -> bool:
        now = time.perf_counter()
        events = []
        if len(self.eval_cb.evaluations_timesteps) > self.n_evals:
            self.n_evals = len(self.eval_cb.evaluations_timesteps)
            events.append("eval")
        if self.ckpt_cb.n_calls % self.ckpt_cb.save_freq == 0:
            events.append("checkpoint")
        if events or now - self.last >= self.interval:
            self.last = now
            self.say(progress_line(self.name, int(self.model.num_timesteps), self.total,
                                   self.start, now - self.t0,
                                   self._last_eval() if "eval" in events else None,
                                   "+".join(events)))
        return True
