"""``QuadSMC-v0`` as a native Gymnasium vector env: ``N`` quadrotors on one compiled kernel.

``gym.make_vec("QuadSMC-v0", num_envs=N, vectorization_mode="vector_entry_point")`` builds
:class:`QuadSMCVectorEnv`.  It is the same simulator as the single env (a
:class:`~quadsmc_gym.simulator.Simulator` with ``num = N``, stepped by
:func:`~quadsmc_gym._kernel.step_batch`, or its threaded twin for ``N >= 256``), and it behaves
exactly like ``gym.make_vec("QuadSMC-v0", N, vectorization_mode="sync")``: same seeding, same
autoreset, same batched ``info`` -- bit for bit (``tests/test_vector.py``) -- without a Python
loop over the envs.
"""

from __future__ import annotations

import os
import statistics
from collections.abc import Sequence
from time import perf_counter
from typing import Any

# numba's OpenMP threads spin-wait between parallel regions by default; on shared cores the
# spinning threads steal the time the other processes (and the Python part of a step) need.
# Passive waiting keeps the threaded kernel at or above its single-thread rate under load.
# Read when numba first starts its thread pool; a value set by the user wins.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import numpy as np  # noqa: E402
from gymnasium import error, logger  # noqa: E402
from gymnasium.utils import seeding  # noqa: E402
from gymnasium.vector import AutoresetMode, VectorEnv  # noqa: E402
from gymnasium.vector.utils import batch_space  # noqa: E402
from numba import get_num_threads, njit, prange, set_num_threads  # noqa: E402

from . import _kernel  # noqa: E402
from . import disturbances as _dist  # noqa: E402
from ._layout import (  # noqa: E402
    N_OBS,
    N_OUT,
    N_STATE,
    O_DDREF,
    O_DIST,
    O_DREF,
    O_ERR,
    O_NSAT,
    O_OBS,
    O_REF,
    O_REWARD,
    O_ROTOR,
    O_STATUS,
    O_U,
)
from ._validate import integer, real_array  # noqa: E402
from .env import (  # noqa: E402
    RENDER_MODES,
    RESET_OPTIONS,
    add_obs_noise,
    build_scenario,
    check_action,
    check_input_delay,
    check_modes,
    check_obs_noise,
    check_reset_options,
    hover_input,
    info_from_output,
    make_spaces,
    observation,
    render_record,
    spec_with_horizon,
    termination_reason,
)
from .params import QuadParams  # noqa: E402
from .render import render_fps  # noqa: E402
from .rotor import rotor_limits  # noqa: E402
from .scenarios import Scenario  # noqa: E402
from .simulator import (  # noqa: E402
    ActionBounds,
    Limits,
    RewardConfig,
    Simulator,
    check_start_step,
)

__all__ = ["QuadSMCVectorEnv", "INFO_KEYS"]

INFO_KEYS = ("time", "state", "reference", "reference_velocity", "reference_acceleration",
             "input", "error", "disturbance", "saturation_fraction", "termination_reason")
"""The keys of the single env's ``info`` (rotor mode adds ``"rotor_speeds"``)."""

_OUT_SLICES = {"reference": slice(O_REF, O_REF + 6), "reference_velocity": slice(O_DREF, O_DREF + 6),
               "reference_acceleration": slice(O_DDREF, O_DDREF + 6), "input": slice(O_U, O_U + 6),
               "error": slice(O_ERR, O_ERR + 6), "disturbance": slice(O_DIST, O_DIST + 6),
               "rotor_speeds": slice(O_ROTOR, O_ROTOR + 4)}
_COLS_REF, _COLS_DREF, _COLS_DDREF, _COLS_U, _COLS_ERR, _COLS_DIST = (
    (slice(None), _OUT_SLICES[key]) for key in ("reference", "reference_velocity",
                                                "reference_acceleration", "input", "error",
                                                "disturbance"))


class QuadSMCVectorEnv(VectorEnv):
    r"""``num_envs`` independent copies of :class:`~quadsmc_gym.env.QuadSMCEnv`, batched.

    Everything per env -- dynamics eq. (1)/(6), RK4 with zero-order hold, observation, reward,
    termination, truncation, ``info`` -- is the single env's (see its docstring); this class
    only batches it.  Row ``i`` of every array is sub-env ``i``.

    Spaces
        ``single_observation_space`` / ``single_action_space`` are the single env's spaces;
        ``observation_space`` ``Box((N, 33), float32)`` and ``action_space``
        ``Box(-1, 1, (N, 6), float32)`` are their :func:`~gymnasium.vector.utils.batch_space`.

    Seeding
        As :class:`~gymnasium.vector.SyncVectorEnv`: ``reset(seed=s)`` seeds sub-env ``i``
        with ``s + i``, ``reset(seed=[s_0, ..., s_{N-1}])`` with ``s_i`` (``None`` entries
        keep that env's generator).  Each sub-env has its own generator
        ``gymnasium.utils.seeding.np_random(s_i)`` -- the one the single env gets from
        ``reset(seed=s_i)`` -- and draws its initial state and random disturbance from it and
        from nothing else; :attr:`np_random` and :attr:`np_random_seed` are their tuples.

    Autoreset
        ``autoreset_mode`` (``metadata["autoreset_mode"]``) as in ``SyncVectorEnv``:

        * ``NEXT_STEP`` (default): an env that terminated or truncated at step ``t`` is reset
          at step ``t + 1``; its action there is ignored, its reward is 0 and its
          ``terminated`` / ``truncated`` are ``False``, and its observation and ``info`` are
          those of the reset.
        * ``SAME_STEP``: the env is reset in the step that ends it; the returned observation
          and ``info`` are the reset's, the last ones are in ``info["final_obs"]`` (object
          array) and ``info["final_info"]`` (a batched info dict), masked by
          ``info["_final_obs"]`` / ``info["_final_info"]``.
        * ``DISABLED``: the caller resets ended envs with
          ``reset(options={"reset_mask": mask})``; stepping an ended env raises
          ``RuntimeError``.

    Info
        The single env's keys, each an array with a leading ``N`` axis, and for each key
        ``k`` a boolean mask ``info["_" + k]`` of the envs that report it (all of them, except
        in a ``reset_mask`` reset) -- Gymnasium's vector info format.  ``info_keys`` limits
        the keys to those asked for (``()``: an empty ``info``, the leanest step); only the
        keys asked for are computed.

    Speed
        Ended envs are reset together: for scenarios whose reset draws nothing but the
        initial-state noise (a deterministic disturbance, no ``randomize``) the reset is one
        scatter of the initial states inside the step's compiled call, with each env's noise
        drawn from its own generator, so the draws are those of the single env's reset.  Other
        scenarios reset row by row.  Below 256 envs a step is one compiled call; the arrays
        it returns are fresh (views into blocks allocated for several steps, never written by
        a later step) and an action array of float32 or float64 in C order is not copied.
        ``N >= 256`` steps the kernel, the autoreset and the finish in one call on numba's
        threads (``NUMBA_NUM_THREADS``), or on one thread while the measured step times say
        that is faster (:class:`ThreadChooser`: on cores shared with other busy processes);
        this module sets ``OMP_WAIT_POLICY=PASSIVE`` unless it is set, so idle OpenMP threads
        sleep instead of spinning on shared cores (``python -m experiments.bench --sections
        load`` measures both, idle and with every core busy).

    Reset options
        ``"state"``: an initial state ``(12,)`` for all envs or ``(N, 12)`` (row ``i`` for env
        ``i``); ``"disturbance"``: a disturbance (or random family) for all envs or a sequence
        of ``N``; ``"start_step"`` as the single env's (one for all or ``N``); ``"reset_mask"``: a boolean ``(N,)`` array, reset only those envs (the others
        keep their state and return their last observation); ``"params"``: the plant
        :class:`~quadsmc_gym.params.QuadParams` for all envs or a sequence of ``N`` (this reset
        only; autoresets use the scenario's, randomised by ``randomize``).  Another key, or a
        value of the wrong kind, raises ``ValueError`` as in the single env.

    Actions
        ``(N, 6)`` (``(N, 4)`` in rotor mode) real numbers (complex or object arrays raise
        ``ValueError``), clipped to ``[-1, 1]`` as in the single env.  A NaN or inf anywhere in the
        batch (even in a row whose action would be ignored by the autoreset) raises
        ``ValueError`` and changes nothing.

    Parameters
    ----------
    num_envs : int
        Batch size ``N >= 1``.
    scenario, params, sim_dt, control_dt, duration, bounds, reward, limits, action_mode,
    randomize, render_mode
        As :class:`~quadsmc_gym.env.QuadSMCEnv`; ``randomize``, ``obs_noise_std`` and
        ``input_delay`` act per env as in the single env (each env's generator; an autoreset
        env starts again from the hover action; for a mixture scenario each env has the
        delay of its episode's component unless ``input_delay`` is given).
    autoreset_mode : AutoresetMode or str
        See *Autoreset*; also ``"next_step"``, ``"same_step"``, ``"disabled"``.
    info_keys : sequence of str, optional
        The ``info`` keys to return (a subset of :data:`INFO_KEYS`, plus ``"rotor_speeds"``
        in rotor mode); default all of them, as ``vectorization_mode="sync"``.  The
        ``final_obs`` / ``final_info`` entries of a same-step autoreset are always returned
        (``final_info`` with these keys).
    max_episode_steps : int >= 1, optional
        What ``gym.make_vec(..., max_episode_steps=N)`` passes: each sub-env is truncated
        ``N`` steps after its reset, exactly as ``gym.make``'s ``TimeLimit`` does to each env
        of ``vectorization_mode="sync"``; its scenario still truncates it after ``duration /
        control_dt`` steps, so episodes last ``min(N, duration / control_dt)`` steps
        (:attr:`max_episode_steps`, also ``spec.max_episode_steps``).
    """

    metadata = {"render_modes": list(RENDER_MODES), "render_fps": 100,
                "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(self, num_envs: int = 1, scenario: str | Scenario = "paper-abrupt", *,
                 params: str | QuadParams | None = None, sim_dt: float | None = None,
                 control_dt: float | None = None, duration: float | None = None,
                 bounds: ActionBounds | None = None, reward: RewardConfig | None = None,
                 limits: Limits | None = None, action_mode: str = "virtual",
                 randomize: dict[str, float] | None = None,
                 obs_noise_std: float | np.ndarray = 0.0, input_delay: int | None = None,
                 render_mode: str | None = None,
                 autoreset_mode: str | AutoresetMode = AutoresetMode.NEXT_STEP,
                 max_episode_steps: int | None = None,
                 info_keys: Sequence[str] | None = None) -> None:
        if isinstance(num_envs, bool) or not (isinstance(num_envs, (int, np.integer))
                                              and num_envs >= 1):
            raise ValueError(f"num_envs must be an integer >= 1, got {num_envs!r}")
        mode = _autoreset_mode(autoreset_mode)
        check_modes(action_mode, render_mode)
        self.num_envs = int(num_envs)
        self.scenario = build_scenario(scenario, params, sim_dt, control_dt, duration)
        if self.scenario.sensor_noise.active:
            raise ValueError("Scenario.sensor_noise is not supported by the vector env; use "
                             "QuadSMC-v0 (or gymnasium's SyncVectorEnv of it)")
        self.action_mode = action_mode
        self.render_mode = render_mode
        self._mode = mode
        self.metadata = {**type(self).metadata, "autoreset_mode": mode,
                         "render_fps": render_fps(self.scenario.control_dt)}
        self.sim = Simulator(self.scenario, self.num_envs, bounds=bounds, reward=reward,
                             limits=limits, action_mode=action_mode, randomize=randomize)
        self._rotor = action_mode == "rotor"
        self.single_observation_space, self.single_action_space = make_spaces(self.sim)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._max_steps = self.scenario.max_steps
        self._time_limit = None if max_episode_steps is None else integer(
            "max_episode_steps", max_episode_steps, low=1)
        self._spec = None
        n = self.num_envs
        self._elapsed = np.zeros(n, dtype=np.int64)  # steps since reset (the TimeLimit count)
        self._rngs: list[np.random.Generator | None] = [None] * n
        self._seeds: list[int | None] = [None] * n
        self._ready = np.zeros(n, dtype=np.bool_)  # reset at least once
        self._ended = np.zeros(n, dtype=np.bool_)  # terminated or truncated at the last step
        self._all_ready = False
        self._any_ended = False
        self._obs = np.zeros((n, *self.single_observation_space.shape), dtype=np.float32)
        self.obs_noise_std = check_obs_noise(obs_noise_std)
        self._noisy = bool(np.any(self.obs_noise_std > 0))
        self._obs_high = self.single_observation_space.high
        self._delay_arg = check_input_delay(input_delay)
        self.input_delay = (self.scenario.input_delay if self._delay_arg is None
                            else self._delay_arg)
        """The input delay [control steps] (for a mixture: the largest of its envs', see
        :attr:`delays`)."""
        self._delays = np.full(n, self.input_delay, dtype=np.bool_)
        self._per_row_delay = self._delay_arg is None and self.scenario.is_mixture
        self._hover_action = self.physical_to_action(hover_input(self.sim))
        self._pending = np.tile(self._hover_action, (n, 1))
        self._history: list[list[np.ndarray]] = [[] for _ in range(n)]
        self.info_keys = check_info_keys(info_keys, self._rotor)
        """The ``info`` keys returned (``None``: all of the single env's)."""
        self._static_reset = _draws_only_initial_noise(self.sim)
        self._fixed_start = (None if self.scenario.random_start else  # every reset's z(0)
                             self.scenario.sample_initial_state(None).reshape(1, N_STATE))
        self._control_dt = self.scenario.control_dt
        self._every = np.ones(n, dtype=np.bool_)  # the step info's masks (read-only)
        self._every.setflags(write=False)
        self._no_reasons = np.full(n, None, dtype=object)  # termination_reason of no ended env
        self._no_reasons.setflags(write=False)
        self._slots = iter(())
        self._a64 = np.empty((n, self.sim.n_actions))  # the compiled step's float64 actions
        self._pos = np.empty(n, dtype=np.int64)  # (scratch of the threaded step)
        self._threads = ThreadChooser(get_num_threads())
        self._act_shape = (n, self.sim.n_actions)
        self._ctl = np.array([self._max_steps, self._time_limit or 0, 0.0, self._control_dt,
                              4.0 if self._rotor else 6.0, 0.0])  # see _finish
        self.autoreset_mode = mode
        self._refresh()

    def _refresh(self) -> None:
        """After a reset: whether the step is one compiled call (no Python callable, not
        threaded), whether every env has the same ``sim.cfg`` row (autoresets of the same start
        then share one output row), whether every env has the scenario's plant and disturbance,
        and the arrays of the compiled call (a reset may widen
        ``sim.cfg``)."""
        sim = self.sim
        self._fused = sim.compiled_only and not sim.parallel
        self._threaded = sim.compiled_only and sim.parallel
        if not sim.shares_steps:  # (no shared table: every row steps on its own)
            self._memo = (sim._memo, _kernel._NO_SLOT, _kernel._NO_TABLE, _kernel._NO_SLOT)
        else:
            self._memo = (sim._memo, *sim._memo_arrays())
        bits = sim.cfg.view(np.int64)
        self._ctl[5] = float(self._static_reset and bool((bits == bits[0]).all()))
        sc, source = sim.scenario, sim._source
        self._plain_rows = self._static_reset and all(
            p is sc.params and d is source for p, d in zip(sim.plant_params, sim.disturbances,
                                                          strict=True))
        self._arrays = (sim.z, sim.k, sim.integ, sim.cfg, self._elapsed, self._ended, self._obs,
                        self._ctl)

    def _new_slots(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]:
        """Fresh blocks of the arrays a step returns -- values ``(4, N)`` (reward, time,
        saturation, status), flags ``(2, N)`` (terminated, truncated), observation ``(N, 33)`` float32
        and, for the compiled step below 256 envs, the kernel's output rows ``(N, N_OUT)`` (the
        info's arrays are views of them) -- for the next ``_SLOT_ROWS // N`` steps (at least
        one); sets :attr:`_slots` to the rest and returns the first slot."""
        n = self.num_envs
        steps = max(1, _SLOT_ROWS // n)
        outs = np.empty((steps, n, N_OUT)) if self._fused or self._threaded else [None] * steps
        self._slots = zip(np.empty((steps, 4, n)), np.empty((steps, 2, n), dtype=np.bool_),
                          np.empty((steps, n, N_OBS), dtype=np.float32), outs, strict=True)
        return next(self._slots)

    @property
    def autoreset_mode(self) -> AutoresetMode:
        """The autoreset mode (see *Autoreset*)."""
        return self._mode

    @autoreset_mode.setter
    def autoreset_mode(self, value: str | AutoresetMode) -> None:
        self._mode = _autoreset_mode(value)
        self._ctl[2] = float(self._mode is AutoresetMode.NEXT_STEP)

    @property
    def max_episode_steps(self) -> int:
        """Steps after which a sub-env is truncated: ``duration / control_dt`` of the scenario,
        or ``max_episode_steps`` if given and smaller (as ``gym.make``'s ``TimeLimit``)."""
        if self._time_limit is None:
            return self._max_steps
        return min(self._max_steps, self._time_limit)

    @property
    def spec(self):
        """The spec set by ``gym.make_vec``, with ``max_episode_steps`` filled in (when unset)
        by :attr:`max_episode_steps`, as the single env's."""
        return spec_with_horizon(self._spec, self.max_episode_steps)

    @spec.setter
    def spec(self, value) -> None:
        self._spec = value

    # ---- generators (one per sub-env) -----------------------------------------------------------
    def _rng(self, i: int) -> np.random.Generator:
        if self._rngs[i] is None:
            self._rngs[i], self._seeds[i] = seeding.np_random()
        return self._rngs[i]

    @property
    def np_random(self) -> tuple[np.random.Generator, ...]:
        """The sub-envs' generators (created unseeded on first use, as ``Env.np_random``)."""
        return tuple(self._rng(i) for i in range(self.num_envs))

    @property
    def np_random_seed(self) -> tuple[int | None, ...]:
        """The seeds of :attr:`np_random` (drawn by ``seeding.np_random()`` if unseeded)."""
        for i in range(self.num_envs):
            self._rng(i)
        return tuple(self._seeds)

    # ---- Gymnasium vector API -------------------------------------------------------------------
    def reset(self, *, seed: int | Sequence[int | None] | None = None,
              options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        n = self.num_envs
        if seed is None:
            seeds: list = [None] * n
        elif isinstance(seed, int):
            seeds = [seed + i for i in range(n)]
        else:
            seeds = list(seed)
        if len(seeds) != n:
            raise ValueError(f"If seeds are passed as a list the length must match "
                             f"num_envs={n} but got length={len(seeds)}.")
        options = check_reset_options(options, (*RESET_OPTIONS, "reset_mask"))
        mask = options.pop("reset_mask", None)
        if mask is None:
            mask = np.ones(n, dtype=np.bool_)
        else:
            _check_reset_mask(mask, n)
        state = _per_env(options.get("state"), n, "state", None)
        start = _per_env(options.get("start_step"), n, "start_step",
                         lambda v: isinstance(v, (list, tuple, np.ndarray)))
        start = [0 if k is None else check_start_step(k, self.sim.scenario.max_steps)
                 for k in start]
        dist = _per_env(options.get("disturbance"), n, "disturbance",
                        lambda v: isinstance(v, (list, tuple)))
        plant = _per_env(options.get("params"), n, "params",
                         lambda v: isinstance(v, (list, tuple)))
        for p in plant:
            if p is not None and not isinstance(p, QuadParams):
                raise ValueError(f"options['params'] must be QuadParams, got {type(p).__name__}")
            if p is not None and self._rotor:
                rotor_limits(p)
        rows = np.flatnonzero(mask)
        # everything that can raise (a bad seed or state) before anything changes
        seeded = {i: seeding.np_random(seeds[i]) for i in rows if seeds[i] is not None}
        for i, (rng, s) in seeded.items():
            self._rngs[i], self._seeds[i] = rng, s
        plain = all(v is None for v in (*state, *dist, *plant)) and not any(start)
        if plain:
            self._reset_rows(rows)
        else:
            for i in rows:
                self.sim.reset_env(i, self._rng(i), state=state[i], disturbance=dist[i],
                                   params=plant[i], start_step=start[i])
            self._refresh()
        self._update_delays(rows)
        self._ready[rows] = True
        self._all_ready = bool(self._ready.all())
        self._ended[rows] = False
        self._any_ended = bool(self._ended.any())
        self._elapsed[rows] = 0
        self._pending[rows] = self._hover_action
        out = self._observe(rows)
        self._obs[rows] = self._noisy_obs(observation(out), rows)
        info = self._info(out, rows)
        if self.render_mode is not None:
            self._record(rows, out, reset=True)
        return self._obs.copy(), _scatter(info, rows, n)

    def step(self, actions) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray,
                                     dict[str, Any]]:
        if not self._all_ready:
            raise error.ResetNeeded("Cannot call step() before calling reset() on every env")
        if self._any_ended and self._mode is AutoresetMode.DISABLED:
            raise RuntimeError(
                f"autoreset_mode=DISABLED: envs {np.flatnonzero(self._ended).tolist()} ended; "
                "reset them with reset(options={'reset_mask': mask}) before stepping")
        a = actions
        # a float32 / float64 C array of the right shape goes to the compiled step as it is
        # (read only; the step checks it is finite); anything else through check_action
        if self.input_delay or not (type(a) is np.ndarray and (a.dtype is _F32 or a.dtype is _F64)
                                    and a.shape == self._act_shape and a.flags.c_contiguous):
            a = check_action(actions, self._act_shape, "actions")
            if self.input_delay:  # apply the previous actions, keep these for the next step
                if not np.all(np.isfinite(a)):
                    raise ValueError("actions contain NaN or inf; the state was not changed")
                if self._per_row_delay:  # only the rows whose episode has the delay
                    d = self._delays
                    given = a.copy()
                    a[d] = self._pending[d]
                    self._pending[d] = given[d]
                else:
                    a, self._pending = self._pending, a
        # next-step mode: the rows that ended at the last step are reset now.  When their reset
        # is a scatter of initial states (drawn here, each from its env's generator), the
        # compiled call below does it after the kernel step; otherwise it is done afterwards
        rows, z0, late = _NO_ROWS, _NO_Z0, _NO_ROWS
        if self._any_ended and self._mode is AutoresetMode.NEXT_STEP:
            rows = np.flatnonzero(self._ended)
            z0 = self._reset_states(rows, a)
            if z0 is None:
                rows, z0, late = _NO_ROWS, _NO_Z0, rows
        # one compiled call for the kernel step, the scatter reset, reward, flags (gym.make's
        # TimeLimit per env; next-step resets report 0 / False), the steps since reset and the
        # float32 observation when the scenario has no Python callable (at small N the call
        # overhead is the step's cost); every row is stepped (ValueError on a non-finite action,
        # nothing changed), rows reset now are then overwritten by their reset
        # the step's fresh arrays: the next slots of preallocated blocks (no step writes a
        # slot another step returned), or new arrays at large N
        slot = next(self._slots, None)
        if slot is None:
            slot = self._new_slots()
        values, flags, obs, out = slot
        if self._fused:
            ok, n_ended, n_status = _step_fused(a, rows, z0, values, flags, obs, out, self._a64,
                                                *self._arrays)
            if not ok:
                raise ValueError("actions contain NaN or inf; the state was not changed")
        elif self._threaded:
            chooser = self._threads
            k = chooser.next()
            if k != chooser.all:
                set_num_threads(k)
            t0 = perf_counter()
            ok, n_ended, n_status = _step_threaded(a, rows, z0, values, flags, obs, out,
                                                   self._a64, self._pos, *self._arrays,
                                                   *self._memo)
            chooser.record(k, perf_counter() - t0)
            if k != chooser.all:
                set_num_threads(chooser.all)
            if not ok:
                raise ValueError("actions contain NaN or inf; the state was not changed")
        else:
            out = self.sim.step(a)
            n_ended, n_status = self._finish(out, rows, z0, values, flags, obs)
        time = values[1]
        sat = values[2]
        extra = None
        same = _NO_ROWS
        if n_ended and self._mode is AutoresetMode.SAME_STEP:
            late = np.flatnonzero(self._ended)
            extra = _final(self._noisy_obs(obs[late], late), self._info(out[late], late), late,
                           self.num_envs)
            if self.render_mode is None:
                z0 = self._reset_states(late, a)
                if z0 is not None:  # a scatter (compiled), as the next-step one
                    same, late = late, _NO_ROWS
        if self.render_mode is not None:
            self._record(np.arange(self.num_envs), out)  # reset rows' histories restart below
        if rows.size:
            self._pending[rows] = self._hover_action
            self._update_delays(rows)
            if self.render_mode is not None:
                self._record(rows, out[rows], reset=True)
        if same.size:
            n_status = _reset_after(out, same, z0, values, obs, *self._arrays)
            self._pending[same] = self._hover_action
        if late.size:
            n_status = self._late_reset(late, out, obs, values)
        self._any_ended = n_ended > 0
        if self._noisy:
            obs = self._noisy_obs(obs, np.arange(self.num_envs))
        if late.size or self._noisy:  # (the compiled call wrote the others to self._obs)
            self._obs[:] = obs
        info = self._step_info(out, time, sat, n_status, values[3])
        if extra is not None:
            info.update(extra)
        return obs, values[0], flags[0], flags[1], info

    def _finish(self, out: np.ndarray, rows: np.ndarray, z0: np.ndarray, values: np.ndarray,
                flags: np.ndarray, obs: np.ndarray) -> tuple[int, int]:
        """The compiled rest of a step after the kernel's (:func:`_finish`) on this env's
        arrays: the scatter reset of envs ``rows`` from ``z0``, then reward, flags,
        observation into ``values``, ``flags``, ``obs``; returns ``(number ended, number of
        nonzero statuses)``."""
        return _finish(out, rows, z0, values, flags, obs, *self._arrays)

    def _reset_states(self, rows: np.ndarray, a: np.ndarray) -> np.ndarray | None:
        """The initial states of envs ``rows`` (``(len(rows), 12)``, or ``(1, 12)`` for all
        when the scenario's start is deterministic), each drawn from its env's generator --
        what :meth:`_reset_rows` would scatter -- or ``None`` when a row needs
        ``Simulator.reset_env`` (a scenario whose reset draws more, or a row whose plant or
        disturbance a reset option changed).  Nothing is drawn if ``a`` is not finite (the
        step raises and changes nothing)."""
        if not self._static_reset:
            return None
        sim = self.sim
        sc = sim.scenario
        source = sim._source
        if not self._plain_rows:  # some row's plant or disturbance is a reset option's
            plants, dists = sim.plant_params, sim.disturbances
            for i in rows.tolist():
                if plants[i] is not sc.params or dists[i] is not source:
                    return None
        if self._fixed_start is not None:
            return self._fixed_start
        if not np.all(np.isfinite(a)):
            raise ValueError("actions contain NaN or inf; the state was not changed")
        return np.stack([sc.sample_initial_state(self._rng(i)) for i in rows.tolist()])

    def _late_reset(self, rows: np.ndarray, out: np.ndarray, obs: np.ndarray,
                    values: np.ndarray) -> int:
        """Reset envs ``rows`` after the step (:meth:`_reset_rows`) and write their reset
        output, observation, time, saturation and status into the step's arrays (``values``:
        see :func:`_finish`); returns the number of nonzero statuses left in ``out``."""
        sim = self.sim
        self._reset_rows(rows)
        self._update_delays(rows)
        out[rows] = self._observe(rows)
        obs[rows] = observation(out[rows])
        self._pending[rows] = self._hover_action
        self._elapsed[rows] = 0
        values[1, rows] = sim.k[rows] * self._control_dt
        values[2, rows] = out[rows, O_NSAT] / (4.0 if self._rotor else 6.0)
        values[3, rows] = out[rows, O_STATUS]
        if self.render_mode is not None:
            self._record(rows, out[rows], reset=True)
        return int(np.count_nonzero(out[:, O_STATUS]))

    def _step_info(self, out: np.ndarray, time: np.ndarray, sat: np.ndarray,
                   n_status: int, status: np.ndarray | None = None) -> dict[str, Any]:
        """The vector ``info`` of a step's output rows ``out`` (every env reports), given the
        envs' times, saturation fractions, the number of nonzero statuses and the statuses
        (default: those of ``out``).

        Every mask is all True: one read-only array shared by the keys, instead of fresh ones
        each step (the values ``VectorEnv._add_info`` would build, without the cost).
        """
        sim = self.sim
        if n_status == 0:
            reasons = self._no_reasons
        else:
            reasons = termination_reason(out[:, O_STATUS] if status is None else status)
        every = self._every
        if self.info_keys is None:  # every key, as one literal (the common case)
            info = {
                "time": time, "_time": every,
                "state": sim.z.copy(), "_state": every,
                "reference": out[_COLS_REF], "_reference": every,
                "reference_velocity": out[_COLS_DREF], "_reference_velocity": every,
                "reference_acceleration": out[_COLS_DDREF], "_reference_acceleration": every,
                "input": out[_COLS_U], "_input": every,
                "error": out[_COLS_ERR], "_error": every,
                "disturbance": out[_COLS_DIST], "_disturbance": every,
                "saturation_fraction": sat, "_saturation_fraction": every,
                "termination_reason": reasons, "_termination_reason": every,
            }
            if self._rotor:
                info["rotor_speeds"] = out[:, O_ROTOR : O_ROTOR + 4]
                info["_rotor_speeds"] = every
            return info
        info: dict[str, Any] = {}
        for key in self.info_keys:
            if key == "time":
                info[key] = time
            elif key == "state":
                info[key] = sim.z.copy()
            elif key == "saturation_fraction":
                info[key] = sat
            elif key == "termination_reason":
                info[key] = reasons
            else:
                info[key] = out[:, _OUT_SLICES[key]]
            info[_MASK_NAMES[key]] = every
        return info

    def _info(self, out: np.ndarray, rows: np.ndarray | None) -> dict[str, Any]:
        """The batched single-env ``info`` of output rows ``out`` of envs ``rows`` (``None``:
        all), restricted to :attr:`info_keys`."""
        sim = self.sim
        keys = self.info_keys
        if keys is None:
            z = sim.z.copy() if rows is None else sim.z[rows]
            time = sim.time if rows is None else sim.time[rows]
            return info_from_output(out, time, z, self._rotor)
        info: dict[str, Any] = {}
        for key in keys:
            if key == "time":
                info[key] = sim.time if rows is None else sim.time[rows]
            elif key == "state":
                info[key] = sim.z.copy() if rows is None else sim.z[rows]
            elif key == "saturation_fraction":
                info[key] = out[:, O_NSAT] / (4.0 if self._rotor else 6.0)
            elif key == "termination_reason":
                info[key] = termination_reason(out[:, O_STATUS])
            else:
                info[key] = out[:, _OUT_SLICES[key]]
        return info

    def _reset_rows(self, rows: np.ndarray) -> None:
        """Reset envs ``rows`` without options, each from its own generator: what
        ``sim.reset_env(i, rng_i)`` does row by row, as one scatter when the scenario's reset
        draws nothing but the initial-state noise."""
        sim = self.sim
        if not self._static_reset:
            if sim._noisy is not None:  # (only noise terms drawn: their rows together)
                sim.reset_noisy(rows, [self._rng(i) for i in rows.tolist()])
            else:
                for i in rows:
                    sim.reset_env(i, self._rng(i))
            self._refresh()
            return
        sc = sim.scenario
        source = sim._source
        # rows whose plant or disturbance a reset option changed: reset_env restores them
        changed = [i for i in rows.tolist()
                   if sim.plant_params[i] is not sc.params or sim.disturbances[i] is not source]
        if changed:
            for i in changed:
                sim.reset_env(i, self._rng(i))
            self._refresh()
            rows = np.setdiff1d(rows, changed)
            if rows.size == 0:
                return
        if sc.random_start:  # each env's draw from its own generator, in row order
            z0 = np.stack([sc.sample_initial_state(self._rng(i)) for i in rows.tolist()])
        else:
            z0 = sc.sample_initial_state(None)
        sim.z[rows] = z0
        sim.k[rows] = 0
        sim.integ[rows] = 0.0

    @property
    def delays(self) -> np.ndarray:
        """The input delay of each env's current episode [control steps], ``(N,)``."""
        return self._delays.astype(np.int64)

    def _update_delays(self, rows: np.ndarray) -> None:
        """The delays of envs ``rows`` after their reset (a mixture: their components')."""
        if self._per_row_delay:
            eps = self.sim.episode_scenarios
            self._delays[rows] = [bool(eps[i].input_delay) for i in rows]
            self.input_delay = int(self._delays.any())

    def _noisy_obs(self, obs: np.ndarray, rows: np.ndarray) -> np.ndarray:
        """``obs`` of envs ``rows`` with each env's observation noise (from its generator)."""
        if self._noisy:
            for j, i in enumerate(rows):
                obs[j] = add_obs_noise(obs[j], self.obs_noise_std, self._obs_high, self._rng(i))
        return obs

    def _observe(self, rows: np.ndarray) -> np.ndarray:
        s = self.sim
        return _kernel.observe_batch(s.z[rows], s.k[rows], s.integ[rows], s.cfg[rows])

    # ---- helpers for controllers ------------------------------------------------------------
    @property
    def time(self) -> np.ndarray:
        """Time of each env [s], ``(N,)``."""
        return self.sim.time

    @property
    def state(self) -> np.ndarray:
        """Copy of the true states ``(N, 12)`` (paper order)."""
        return self.sim.z.copy()

    def physical_to_action(self, u: np.ndarray) -> np.ndarray:
        """Inverse of the action map (unclipped), batch-first: ``a = (u - trim) / half``
        (rotor speeds in rotor mode)."""
        return (np.asarray(u, dtype=float) - self.sim.action_trim) / self.sim.action_half

    def action_to_physical(self, a: np.ndarray) -> np.ndarray:
        """The action map, batch-first: ``u = trim + half * clip(a, -1, 1)``."""
        return self.sim.action_trim + self.sim.action_half * np.clip(np.asarray(a, dtype=float), -1, 1)

    # ---- rendering ----------------------------------------------------------------------------
    def _record(self, rows: np.ndarray, out: np.ndarray, reset: bool = False) -> None:
        rec = render_record(self.sim.time[rows], self.sim.z[rows], out)
        for j, i in enumerate(rows):
            if reset:
                self._history[i] = [rec[j]]
            else:
                self._history[i].append(rec[j])

    def render(self) -> tuple[np.ndarray | None, ...]:
        """One ``rgb_array`` frame per env (the single env's picture of its episode so far)."""
        if self.render_mode is None:
            logger.warn("render() called without a render_mode; pass render_mode='rgb_array'")
            return tuple(None for _ in range(self.num_envs))
        from .render import render_rgb

        return tuple(render_rgb(np.asarray(h), scenario=self.scenario) for h in self._history)

    def close_extras(self, **kwargs: Any) -> None:
        self._history = [[] for _ in range(self.num_envs)]


_NO_ROWS = np.zeros(0, dtype=np.intp)
_MASK_NAMES = {key: f"_{key}" for key in (*INFO_KEYS, "rotor_speeds")}


_NO_Z0 = np.zeros((0, N_STATE))
_SLOT_ROWS = 512
"""Rows of the blocks :meth:`QuadSMCVectorEnv._new_slots` allocates at once (one step's
arrays at ``N >= 512``)."""
_F32 = np.dtype(np.float32)
_F64 = np.dtype(np.float64)


@njit(cache=True, nogil=True)
def _finish(out, rows, z0, values, flags, obs, z, k, integ, cfg, elapsed, ended, last, ctl):
    """The rest of a step after the kernel's, per row of its output ``out``.

    First the envs ``rows`` (next-step mode: rows that ended at the last step) are reset
    (:func:`_scatter_reset`), then every row is finished (:func:`_finish_rows`).  The results
    go into the caller's arrays: ``values`` ``(4, N)`` the reward, time, saturation fraction
    and status, ``flags`` ``(2, N)`` terminated and truncated, ``obs`` ``(N, 33)`` float32
    (arrays returned by a compiled function cost a boxing each).  Returns ``(number ended,
    number of nonzero statuses)``.
    """
    _scatter_reset(out, rows, z0, z, k, integ, cfg, ctl[5] != 0.0)
    count, n_status = _finish_rows(out, np.int64(0), out.shape[0], values, flags, obs, k,
                                   elapsed, ended, last, ctl)
    for j in range(rows.shape[0]):
        elapsed[rows[j]] = 0
    return count, n_status


@njit(cache=True, nogil=True)
def _finish_rows(out, lo, hi, values, flags, obs, k, elapsed, ended, last, ctl):
    """Rows ``lo:hi`` of :func:`_finish` after the resets: the reward, ``terminated`` (a
    status), ``truncated`` (the scenario's end, or ``elapsed >= time_limit`` when
    ``time_limit > 0``, as ``TimeLimit``), in next-step mode 0 / False / False for the rows
    that ended at the last step (they are reset now); ``elapsed += 1`` (the caller sets the
    reset rows' to 0); ``ended`` (read as the last step's, written as this one's: terminated
    or truncated); the float32 observation (also into ``last``, the env's own copy); the time
    ``k * control_dt`` and the saturation fraction (of ``n_act`` inputs) of ``info``.  ``ctl``
    holds ``(max_steps, time_limit, next_step, control_dt, n_act, same_cfg)`` (``same_cfg``:
    every row of ``cfg`` is the same, bit for bit).  Returns ``(number ended, number of
    nonzero statuses)`` of the rows."""
    max_steps = np.int64(ctl[0])
    time_limit = np.int64(ctl[1])
    next_step = ctl[2] != 0.0
    control_dt = ctl[3]
    n_act = ctl[4]
    count = 0
    n_status = 0
    for i in range(lo, hi):
        elapsed[i] += 1
        term = out[i, O_STATUS] != 0
        n_status += term
        trunc = (not term) and k[i] >= max_steps
        if time_limit > 0 and elapsed[i] >= time_limit:
            trunc = True
        r = out[i, O_REWARD]
        if next_step and ended[i]:
            r = 0.0
            term = False
            trunc = False
        values[0, i] = r
        values[1, i] = k[i] * control_dt
        values[2, i] = out[i, O_NSAT] / n_act
        values[3, i] = out[i, O_STATUS]
        flags[0, i] = term
        flags[1, i] = trunc
        ended[i] = term or trunc
        count += term or trunc
        for j in range(N_OBS):
            v = np.float32(out[i, O_OBS + j])
            obs[i, j] = v
            last[i, j] = v
    return count, n_status


@njit(cache=True, nogil=True)
def _reset_row(i, j, src, out, z0, z, k, integ, cfg, same_cfg):
    """Reset env ``i`` to ``z0[j]`` (row 0 if ``z0`` has one row), step 0, integral 0, and its
    row of ``out`` to the output at the reset (:func:`_kernel.observe_batch`'s), copied from
    row ``src`` if that one was reset to the same start (``src >= 0``, ``z0`` of one row and
    ``same_cfg``: every row of ``cfg`` is the same).  Returns the ``src`` for the next reset."""
    top = z0.shape[0] - 1
    z[i, :] = z0[min(j, top)]
    k[i] = 0
    integ[i, :] = 0.0
    if top == 0 and src >= 0 and same_cfg:
        out[i, :] = out[src, :]  # the same (z, t, integ, cfg): the same output
        return src
    out[i, :] = 0.0  # what _kernel.observe_batch gives for the row
    _kernel.observe_row(z, i, k, integ, cfg, out)
    return i


@njit(cache=True, nogil=True)
def _scatter_reset(out, rows, z0, z, k, integ, cfg, same_cfg):
    """Reset envs ``rows`` (:func:`_reset_row`): state ``z0[j]`` (row 0 for all if ``z0`` has
    one row), step 0, integral 0, and their rows of ``out`` replaced by the output at the
    reset (computed once if the rows start alike and ``same_cfg``)."""
    src = np.int64(-1)
    for j in range(rows.shape[0]):
        src = _reset_row(rows[j], j, src, out, z0, z, k, integ, cfg, same_cfg)


class ThreadChooser:
    """Picks, step by step, the number of numba threads of the threaded vector step: all of
    them or one, whichever the measured step times say is faster.

    On shared cores a parallel region waits for its slowest thread, and a thread the OS has
    descheduled makes the threaded step slower than one thread would be.  After ``every``
    steps of the current count (first :attr:`PROBE_EVERY`) the chooser probes: it alternates
    the two counts for :attr:`PROBE_STEPS` steps each (the other count first), so that both
    are timed under the same load, and compares the median step times (under load a step's
    time is heavy-tailed: a mean follows its few descheduled steps).  All threads are chosen,
    or kept, only if their median is below :attr:`MARGIN` times one thread's: on a loaded
    machine the two are often within the noise of each other, and then one thread is the
    count that cannot lose to itself.  A probe that confirms the current count doubles
    ``every`` (up to :attr:`MAX_EVERY`), so a steady machine pays for few probes; a switch
    resets it.  The thread count changes no result: a row's bits do not depend on the thread
    it runs on."""

    PROBE_EVERY = 100
    PROBE_STEPS = 8
    MAX_EVERY = 800
    MARGIN = 0.9

    def __init__(self, n_threads: int) -> None:
        self.all = max(1, int(n_threads))
        """The thread count of numba (``NUMBA_NUM_THREADS``; 1: nothing to choose)."""
        self.current = self.all
        """The count the chooser keeps between probes."""
        self.every = self.PROBE_EVERY
        """Steps of the current count before the next probe."""
        self.median: dict[int, float] = {}
        """The last probe's median step time per thread count (s)."""
        self.steps = {1: 0, self.all: 0}
        """Steps run with each thread count so far."""
        self._since = 0  # steps of the current count since the last probe
        self._probe = 0  # probe steps left
        self._times: dict[int, list[float]] = {}  # the probe's step times per count

    def next(self) -> int:
        """The thread count for the next step."""
        if self.all == 1:
            return 1
        if self._probe == 0 and self._since >= self.every:
            self._probe = 2 * self.PROBE_STEPS
            self._times = {1: [], self.all: []}
        if self._probe > 0 and self._probe % 2 == 0:  # the other count, then the current
            return 1 if self.current == self.all else self.all
        return self.current

    def record(self, n_threads: int, seconds: float) -> None:
        """The wall time of a step run with ``n_threads`` threads (the count :meth:`next`
        returned)."""
        self.steps[n_threads] += 1
        if self.all == 1:
            return
        if self._probe == 0:
            self._since += 1
            return
        self._times[n_threads].append(seconds)
        self._probe -= 1
        if self._probe > 0:
            return
        one = statistics.median(self._times[1])
        many = statistics.median(self._times[self.all])
        self.median = {1: one, self.all: many}
        self._since = 0
        best = self.all if many < self.MARGIN * one else 1
        if best != self.current:
            self.current = best
            self.every = self.PROBE_EVERY
        else:
            self.every = min(2 * self.every, self.MAX_EVERY)


@njit(parallel=True, cache=True, nogil=True)
def _step_threaded(a, rows, z0, values, flags, obs, out, a64, pos, z, k, integ, cfg, elapsed,
                   ended, last, ctl, memo, slot, table, keys):
    """:func:`_step_fused` on numba's threads (``N >= 256``): the threaded kernel step
    (:func:`_kernel.step_batch_parallel_memo`'s, the shared table filled first), the scatter
    reset of envs ``rows`` and :func:`_finish_rows` in one parallel region, chunk by chunk.
    The envs reset now are not stepped (their step would be overwritten by the reset); ``pos``
    ``(N,)`` int64 scratch.  Returns ``(ok, number ended, number of nonzero statuses)``, the
    same values and bits as the kernel step followed by :func:`_finish`."""
    n = z.shape[0]
    a64[:] = a
    if not _kernel._all_finite(a64):
        return False, 0, 0
    pos[:] = -1
    for j in range(rows.shape[0]):
        pos[rows[j]] = j
    left, first = _kernel.memo_prepare(k, cfg, memo, slot, table, keys, pos)
    w_rows = _kernel.work_rows(cfg)
    max_sub = _kernel._max_sub(cfg)
    fill = _kernel.FILL_ROWS
    for f in prange((left + fill - 1) // fill):
        _kernel.memo_rows(keys, f * fill, min((f + 1) * fill, left), cfg[first], table, w_rows)
    same_cfg = ctl[5] != 0.0
    per = _kernel.chunk_rows(n)  # (rows per task)
    n_chunks = (n + per - 1) // per
    counts = np.zeros((n_chunks, 2), dtype=np.int64)
    for c in prange(n_chunks):
        lo = c * per
        hi = min(lo + per, n)
        _kernel._step_rows(z, k, integ, a64, cfg, np.bool_(True), out, lo, hi, w_rows, max_sub,
                           np.bool_(True), memo, slot, table, pos)
        src = np.int64(-1)
        for i in range(lo, hi):
            if pos[i] >= 0:
                src = _reset_row(i, pos[i], src, out, z0, z, k, integ, cfg, same_cfg)
        count, n_status = _finish_rows(out, lo, hi, values, flags, obs, k, elapsed, ended,
                                       last, ctl)
        for i in range(lo, hi):
            if pos[i] >= 0:
                elapsed[i] = 0
        counts[c, 0] = count
        counts[c, 1] = n_status
    return True, counts[:, 0].sum(), counts[:, 1].sum()


@njit(cache=True, nogil=True)
def _reset_after(out, rows, z0, values, obs, z, k, integ, cfg, elapsed, ended, last, ctl):
    """Same-step autoreset: :func:`_scatter_reset` of envs ``rows`` after :func:`_finish`,
    then their time, saturation fraction, status (``values``), observation (``obs`` and
    ``last``) and ``elapsed = 0`` from the reset (``ended`` stays: this step's flags).
    Returns the number of nonzero statuses left in ``out``."""
    _scatter_reset(out, rows, z0, z, k, integ, cfg, ctl[5] != 0.0)
    control_dt = ctl[3]
    n_act = ctl[4]
    for j in range(rows.shape[0]):
        i = rows[j]
        elapsed[i] = 0
        values[1, i] = k[i] * control_dt
        values[2, i] = out[i, O_NSAT] / n_act
        values[3, i] = out[i, O_STATUS]
        for c in range(N_OBS):
            v = np.float32(out[i, O_OBS + c])
            obs[i, c] = v
            last[i, c] = v
    n_status = 0
    for i in range(out.shape[0]):
        n_status += out[i, O_STATUS] != 0
    return n_status


@njit(cache=True, nogil=True)
def _step_fused(a, rows, z0, values, flags, obs, out, a64, z, k, integ, cfg, elapsed, ended,
                last, ctl):
    """The single-thread kernel step of normalised actions ``a`` (float32 or float64, copied
    to the float64 scratch ``a64``) into the output rows ``out`` and :func:`_finish` in one
    compiled call.  Returns ``(ok, *_finish(...))``; ``ok`` is False (and nothing changed) if
    an action is not finite.  (The threaded step is not called from here: a cached function
    calling a ``parallel=True`` one crashes when loaded from numba's cache.)
    """
    a64[:] = a
    if not _kernel.step_batch_into(z, k, integ, a64, cfg, np.bool_(True), out):
        return False, 0, 0
    count, n_status = _finish(out, rows, z0, values, flags, obs, z, k, integ, cfg, elapsed,
                              ended, last, ctl)
    return True, count, n_status


def check_info_keys(info_keys, rotor: bool = False) -> tuple[str, ...] | None:
    """``info_keys`` as a tuple of known keys (or ``None`` for all); ``ValueError`` naming
    an unknown key or a bare string."""
    if info_keys is None:
        return None
    allowed = (*INFO_KEYS, "rotor_speeds") if rotor else INFO_KEYS
    if isinstance(info_keys, str):
        raise ValueError(f"info_keys must be a sequence of keys (or None), got the string "
                         f"{info_keys!r}; allowed keys: {list(allowed)}")
    keys = tuple(info_keys)
    unknown = [k for k in keys if k not in allowed]
    if unknown:
        raise ValueError(f"unknown info_keys {unknown}; allowed keys: {list(allowed)}")
    return tuple(dict.fromkeys(keys))


def _draws_only_initial_noise(sim: Simulator) -> bool:
    """Whether a reset of ``sim`` without options draws nothing but the scenario's
    initial-state noise: no plant randomisation, a deterministic disturbance term table (its
    draw is itself), no Python callables."""
    if sim.randomize or sim._ref_callable or sim.scenario.is_mixture:
        return False
    source = sim._source
    if isinstance(source, _dist.CallableDisturbance):
        return False
    sc = sim.scenario
    try:
        return _dist.draw(source, None, sc.max_steps * sc.control_dt) is source
    except Exception:  # a random family needs a generator
        return False


def _autoreset_mode(value) -> AutoresetMode:
    """An :class:`AutoresetMode`, its value (``"SameStep"``) or its name in any case
    (``"same_step"``)."""
    if isinstance(value, AutoresetMode):
        return value
    for m in AutoresetMode:
        if isinstance(value, str) and value in (m.value, m.name, m.name.lower()):
            return m
    raise ValueError(f"autoreset_mode must be an AutoresetMode or one of "
                     f"{[m.name.lower() for m in AutoresetMode]}, got {value!r}")


# ---- batched info in Gymnasium's format ----------------------------------------------------------
def _check_reset_mask(mask, n: int) -> None:
    """The checks of ``SyncVectorEnv.reset`` on ``options["reset_mask"]``."""
    if not isinstance(mask, np.ndarray):
        raise TypeError(f"`options['reset_mask']` must be a numpy array, got {type(mask)}")
    if mask.shape != (n,):
        raise ValueError(f"`options['reset_mask']` must have shape `({n},)`, got {mask.shape}")
    if mask.dtype != np.bool_:
        raise TypeError(f"`options['reset_mask']` must have `dtype=np.bool_`, got {mask.dtype}")
    if not np.any(mask):
        raise ValueError("`options['reset_mask']` must contain a boolean array with at least one "
                         f"True value, got reset_mask={mask}")


def _per_env(value, n: int, name: str, is_batch) -> list:
    """``value`` for each env: a per-env batch (``is_batch(value)``; for ``"state"`` an
    ``(n, 12)`` array) of length ``n``, or one value (or ``None``) shared by all."""
    if name == "state" and value is not None:
        arr = real_array("options['state']", value, ((N_STATE,), (n, N_STATE)))
        return list(arr) if arr.ndim == 2 else [arr] * n
    if value is None or not is_batch(value):
        return [value] * n
    if len(value) != n:
        raise ValueError(f"options[{name!r}] must hold one entry or num_envs={n} entries, "
                         f"got {len(value)}")
    return list(value)


def _scatter(info: dict[str, Any], rows: np.ndarray | None, n: int) -> dict[str, Any]:
    """Vector info (Gymnasium's format: ``key`` arrays and ``_key`` masks) of ``n`` envs from
    the batched ``info`` of envs ``rows`` (``None``: all), exactly as ``VectorEnv._add_info``
    builds it from the single envs' infos: rows not in ``rows`` hold zeros (``None`` for
    objects), masks False."""
    if rows is None:
        out: dict[str, Any] = {}
        every = np.ones(n, dtype=np.bool_)
        for key, value in info.items():
            out[key] = value if isinstance(value, np.ndarray) else np.asarray(value)
            out[f"_{key}"] = every.copy()
        return out
    mask = np.zeros(n, dtype=np.bool_)
    mask[rows] = True
    full = rows.size == n
    out: dict[str, Any] = {}
    for key, value in info.items():
        v = np.asarray(value)
        if full:
            arr = v
        elif v.dtype == object:
            arr = np.full((n, *v.shape[1:]), None, dtype=object)
            arr[rows] = v
        else:
            arr = np.zeros((n, *v.shape[1:]), dtype=v.dtype)
            arr[rows] = v
        out[key] = arr
        out[f"_{key}"] = mask.copy()
    return out


def _final(obs: np.ndarray, info: dict[str, Any], rows: np.ndarray, n: int) -> dict[str, Any]:
    """``final_obs`` / ``final_info`` entries of a same-step autoreset (``SyncVectorEnv``'s)."""
    final_obs = np.full(n, None, dtype=object)
    for j, i in enumerate(rows):
        final_obs[i] = obs[j]
    mask = np.zeros(n, dtype=np.bool_)
    mask[rows] = True
    return {"final_obs": final_obs, "_final_obs": mask,
            "final_info": _scatter(info, rows, n), "_final_info": mask.copy()}
