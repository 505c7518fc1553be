"""``predict`` adapter: any controller of :mod:`baselines` as an SB3-style policy.

Stable-Baselines3's ``evaluate_policy`` accepts any object with
``predict(obs, state, episode_start, deterministic) -> (actions, state)``, so a classical
controller is scored by the same code as a learned policy::

    import gymnasium as gym, quadsmc_gym
    from stable_baselines3.common.evaluation import evaluate_policy
    from stable_baselines3.common.monitor import Monitor
    env = Monitor(gym.make("QuadSMC-v0", scenario="paper-abrupt"))
    expert = BarrierAdaptiveNTSMC("paper", NTSMCGains(switching="tanh"), dt=0.01)
    evaluate_policy(ControllerPolicy(expert, env), env, n_eval_episodes=1)

The controller works from the observation alone (``quadsmc_gym.env.QuadSMCEnv``, table
"Observation Space"): ``E = obs[0:6]``, ``E' = obs[6:12]``, ``q_d' = obs[18:24]``,
``q_d'' = obs[24:30]``, ``(phi, theta, psi) = obs[30:33]``, and the velocities are
``q' = E' + q_d'``.  The observation is float32 and clipped to its bounds, so the actions
differ from those computed on the true float64 state by float32 rounding only (inside the
bounds).
"""

from __future__ import annotations

import numpy as np

from quadsmc_gym.layout import N_OBS, OBS

from .registry import check_dt

__all__ = ["ControllerPolicy"]


def _is_vec_env(env) -> bool:
    return hasattr(env, "num_envs") and hasattr(env, "env_method")


class ControllerPolicy:
    """Wrap ``controller`` so that ``predict`` maps observations of ``env`` to actions.

    Parameters
    ----------
    controller : baselines.base.Controller
        Its ``dt`` must equal the env's ``control_dt`` (it integrates its internal states once
        per call).  Its batch size follows the observation batch (``reset(n_envs)`` when it
        changes).
    env : gymnasium.Env (possibly wrapped) or an SB3 ``VecEnv`` of ``QuadSMC-v0``
        Supplies the action map ``env.unwrapped.physical_to_action`` (``env_method`` per row
        for a ``VecEnv``).
    """

    def __init__(self, controller, env) -> None:
        self.controller = controller
        self.env = env
        self._vec = _is_vec_env(env)
        if self._vec:
            scenario = env.get_attr("scenario", indices=[0])[0]
        else:
            scenario = env.unwrapped.scenario
        check_dt(controller, scenario.control_dt)
        self._started = False

    def _to_action(self, u: np.ndarray) -> np.ndarray:
        if self._vec:
            return np.stack([np.asarray(self.env.env_method("physical_to_action", u[i],
                                                            indices=[i])[0])
                             for i in range(u.shape[0])])
        return np.asarray(self.env.unwrapped.physical_to_action(u))

    def reset(self) -> None:
        """Forget the batch: the next ``predict`` resets every controller row."""
        self._started = False

    def predict(self, observation, state=None, episode_start=None, deterministic: bool = True):
        """Actions in ``[-1, 1]`` (float32) for ``observation`` ``(n_envs, 33)`` or ``(33,)``.

        Rows with ``episode_start`` True have their controller states reset first.
        ``state`` and ``deterministic`` are accepted for the SB3 interface (the controllers
        are deterministic and keep their own state).  Returns ``(actions, None)``.
        """
        obs = np.asarray(observation, dtype=np.float64)
        single = obs.ndim == 1
        obs = obs.reshape(-1, N_OBS)
        n = obs.shape[0]
        ctrl = self.controller
        if not self._started or ctrl.num != n:
            ctrl.reset(n)
            self._started = True
        elif episode_start is not None:
            ctrl.reset_rows(np.asarray(episode_start, dtype=bool).reshape(n))
        err = obs[:, OBS["error"]]
        derr = obs[:, OBS["error_rate"]]
        att = obs[:, OBS["attitude"]]
        u = ctrl.compute(err, derr, derr + obs[:, OBS["ref_velocity"]], att[:, 0], att[:, 1],
                         obs[:, OBS["ref_acceleration"]])
        a = np.clip(self._to_action(u), -1.0, 1.0).astype(np.float32)
        return (a[0] if single else a), None
