"""Batched simulator: ``N`` quadrotors of one scenario on the compiled kernel.

The simulator owns the batched state ``(N, 12)``, the integer step counters (time is
``k * control_dt``, never accumulated), the error integrals, and one flat config row per env
(parameters, reference, the disturbance drawn at reset, input bounds, reward weights,
limits).  The env (one row) and the vector env (``N`` rows) are thin shells over it.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from . import _kernel
from . import disturbances as _dist
from . import references as _refs
from ._layout import (
    C_AHOVER,
    C_CTRL_DT,
    C_DIST,
    C_LIFT,
    C_LIM_INT,
    C_LIM_POS,
    C_LIM_RATE,
    C_LIM_TILT,
    C_LIM_VEL,
    C_NSUB,
    C_OBS_HIGH,
    C_OMEGA_BAR,
    C_PARAMS,
    C_REF_AT,
    C_ROTOR_MODE,
    C_SATURATE,
    C_SIM_DT,
    C_UHALF,
    C_UHI,
    C_ULO,
    C_UTRIM,
    C_WERR,
    C_WMAX,
    C_WMIN,
    C_WU,
    N_CFG,
    N_OBS,
    N_PARAMS,
    N_ROTORS,
    N_STATE,
    OBS,
)
from ._validate import real, real_array, reals
from .params import QuadParams
from .randomization import check_randomize, sample_params
from .rotor import hover_rotor_speed, rotor_limits
from .scenarios import Scenario, check_rates

__all__ = ["ActionBounds", "RewardConfig", "Limits", "Simulator", "ACTION_MODES"]

ACTION_MODES = ("virtual", "rotor")
"""``virtual``: the paper's six inputs (Remark 1); ``rotor``: four rotor speeds, eq. (2)."""


def check_start_step(start_step, max_steps: int) -> int:
    """``start_step`` as an int in ``[0, max_steps)`` or ``ValueError`` naming it."""
    if isinstance(start_step, (bool, np.bool_)) or not isinstance(start_step, (int, np.integer)) \
            or not 0 <= int(start_step) < max_steps:
        raise ValueError(f"start_step must be an integer in [0, {max_steps}) (control steps), "
                         f"got {start_step!r}")
    return int(start_step)


def coerce_config(cls, value, name: str):
    """``value`` as a ``cls`` (one of the frozen config dataclasses): ``None`` gives the
    defaults, a mapping its fields (so ``gym.make(..., limits={"angular_rate": 10})`` and
    YAML/JSON ``env_kwargs`` work), an instance is returned as is.  Unknown fields or another
    type raise ``ValueError`` naming ``name`` and the allowed fields."""
    if value is None:
        return cls()
    if isinstance(value, cls):
        return value
    allowed = sorted(f.name for f in dataclasses.fields(cls))
    if isinstance(value, Mapping):
        unknown = sorted(set(value) - set(allowed))
        if unknown:
            raise ValueError(f"{name} has unknown field(s) {unknown}; allowed: {allowed}")
        return cls(**dict(value))
    raise ValueError(f"{name} must be a {cls.__name__}, a mapping of its fields {allowed} or "
                     f"None, got {type(value).__name__}")


def _positive(owner: str, name: str, value, *, upper: float = math.inf) -> float:
    return real(f"{owner}.{name}", value, low=0.0, low_open=True, high=upper)


@dataclass(frozen=True)
class ActionBounds:
    """Physical input bounds of the virtual (six-input) mode.

    The normalised action ``a`` in ``[-1, 1]^6`` maps affinely onto ``[u_lo, u_hi]``:
    ``u = (u_lo + u_hi)/2 + a (u_hi - u_lo)/2``, so ``a = 0`` is hover at level attitude
    for the default ``thrust_to_weight = 2`` (otherwise ``a = 0`` gives
    ``u_z = thrust_to_weight M g / 2``).

    Attributes
    ----------
    thrust_to_weight : float
        ``u_z`` in ``[0, thrust_to_weight * M g]`` [N].  Default 2 (the reference vehicle),
        which puts hover at ``a_z = 0``.
    direction_max : float
        ``|u_x|, |u_y| <= direction_max`` [-]: they are components of the thrust direction
        (``u_x = cos phi sin theta cos psi + sin phi sin psi``), so at most 1.
    angular_accel_max : tuple of 3 floats
        Authority of ``u_phi, u_theta, u_psi`` as angular acceleration [rad/s^2]:
        ``|u_phi| <= a_max I_xx / D``, ``|u_theta| <= a_max I_yy / D``,
        ``|u_psi| <= a_max I_zz / C_D``.
    """

    thrust_to_weight: float = 2.0
    direction_max: float = 1.0
    angular_accel_max: tuple[float, float, float] = (50.0, 50.0, 50.0)

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        set_(self, "thrust_to_weight",
             _positive("ActionBounds", "thrust_to_weight", self.thrust_to_weight))
        set_(self, "direction_max",
             _positive("ActionBounds", "direction_max", self.direction_max, upper=1.0))
        set_(self, "angular_accel_max", reals("ActionBounds.angular_accel_max",
                                              self.angular_accel_max, 3, low=0.0, low_open=True))

    def physical(self, params: QuadParams) -> tuple[np.ndarray, np.ndarray]:
        """``(u_lo, u_hi)`` in physical units for ``params``."""
        ixx, iyy, izz = params.inertia
        ax, ay, az = self.angular_accel_max
        att = np.array([ax * ixx / params.arm_length, ay * iyy / params.arm_length,
                        az * izz / params.yaw_coefficient])
        hi = np.concatenate([[self.direction_max, self.direction_max,
                              self.thrust_to_weight * params.hover_thrust], att])
        lo = np.concatenate([[-self.direction_max, -self.direction_max, 0.0], -att])
        return lo, hi


@dataclass(frozen=True)
class RewardConfig:
    """``r = -sum_i w_i E_i^2 - action_weight * |a|^2`` per control step (``a`` normalised,
    after clipping and saturation).

    The error term is capped at its largest clipped value ``sum_i w_i high_i^2`` (``high`` the
    error bounds of :meth:`Limits.observation_high`); only a diverged state (non-finite, or
    huge within one step; the episode terminates) reaches the cap, so the reward is always
    finite, also in float32."""

    error_weights: tuple[float, ...] = (1.0, 1.0, 1.0, 1.0, 1.0, 1.0)
    action_weight: float = 0.01

    def __post_init__(self) -> None:
        object.__setattr__(self, "error_weights",
                           reals("RewardConfig.error_weights", self.error_weights, 6, low=0.0))
        object.__setattr__(self, "action_weight",
                           real("RewardConfig.action_weight", self.action_weight, low=0.0))


@dataclass(frozen=True)
class Limits:
    """Divergence bounds (the episode terminates beyond them) and the integral clip.

    Attributes
    ----------
    position_error : float   [m], on ``|E_x|, |E_y|, |E_z|``
    speed : float            [m/s], on ``|x'|, |y'|, |z'|``
    tilt : float             [rad], on ``|phi|, |theta|`` (``cos phi cos theta`` -> 0 beyond)
    angular_rate : float     [rad/s], on ``|phi'|, |theta'|, |psi'|``
    error_integral : float   clip of each ``int E dt`` in the observation [m s or rad s]
    """

    position_error: float = 10.0
    speed: float = 20.0
    tilt: float = 1.4
    angular_rate: float = 50.0
    error_integral: float = 5.0

    def __post_init__(self) -> None:
        for name in ("position_error", "speed", "angular_rate", "error_integral"):
            object.__setattr__(self, name, _positive("Limits", name, getattr(self, name)))
        object.__setattr__(self, "tilt", _positive("Limits", "tilt", self.tilt, upper=math.pi / 2))

    def observation_high(self) -> np.ndarray:
        """Per-component bound of the observation (its ``Box`` high)."""
        h = np.empty(N_OBS)
        ang = 4.0 * math.pi
        h[OBS["error"]] = [self.position_error] * 3 + [ang] * 3
        h[OBS["error_rate"]] = [2 * self.speed] * 3 + [2 * self.angular_rate] * 3
        h[OBS["error_integral"]] = self.error_integral
        h[OBS["ref_velocity"]] = 1e3
        h[OBS["ref_acceleration"]] = 1e3
        h[OBS["attitude"]] = [self.tilt, self.tilt, ang]
        return h.astype(np.float32).astype(np.float64)


class Simulator:
    """``num`` copies of ``scenario`` stepped together by the compiled kernel.

    Parameters
    ----------
    scenario : Scenario
    num : int
        Batch size ``N``.
    bounds, reward, limits
        See :class:`ActionBounds`, :class:`RewardConfig`, :class:`Limits`.
    saturate : bool
        Clip physical inputs to the bounds (the env always does; the paper reproduction
        runs unsaturated, as the paper does).
    action_mode : {"virtual", "rotor"}
        ``virtual``: actions are the six inputs of eq. (1) (``bounds`` apply).  ``rotor``:
        actions are the four rotor speeds, normalised affinely onto the preset's
        ``rotor_speed_limits`` (``w = (w_min + w_max)/2 + a (w_max - w_min)/2``) or in rad/s
        (``normalized=False``), mixed by eq. (2) in the kernel (docs/derivation.md, "Rotor
        mode"); the params must have ``lift_factor`` and ``rotor_speed_limits``.
    randomize : mapping, optional
        Relative half-widths of the plant's domain randomisation, e.g. ``{"mass": 0.1,
        "inertia": 0.2, "drag": 0.5}`` (:mod:`quadsmc_gym.randomization`), drawn in
        :meth:`reset_env` from its generator, on top of the scenario's own
        :attr:`~quadsmc_gym.scenarios.Scenario.randomize` (these keys win).  ``None``: the
        scenario's.

    A mixture scenario (:attr:`~quadsmc_gym.scenarios.Scenario.components`) draws the
    component of each episode first; the row then runs that component's plant, reference,
    disturbance and initial state (:attr:`episode_scenarios`).
    """

    def __init__(self, scenario: Scenario, num: int = 1, *, bounds: ActionBounds | None = None,
                 reward: RewardConfig | None = None, limits: Limits | None = None,
                 saturate: bool = True, action_mode: str = "virtual",
                 randomize: dict[str, float] | None = None) -> None:
        if not (isinstance(num, (int, np.integer)) and num >= 1):
            raise ValueError(f"num must be an integer >= 1, got {num!r}")
        if action_mode not in ACTION_MODES:
            raise ValueError(f"action_mode must be one of {ACTION_MODES}, got {action_mode!r}")
        self.action_mode = action_mode
        self.n_actions = N_ROTORS if action_mode == "rotor" else 6
        if randomize is not None:
            check_randomize(randomize)  # the type and the widths, before the merge
        self._randomize_arg = dict(randomize or {})
        self.randomize = check_randomize({**dict(scenario.randomize), **self._randomize_arg})
        self.scenario = scenario
        self.num = int(num)
        self.bounds = coerce_config(ActionBounds, bounds, "bounds")
        self.reward = coerce_config(RewardConfig, reward, "reward")
        self.limits = coerce_config(Limits, limits, "limits")
        self.n_substeps = check_rates(scenario.sim_dt, scenario.control_dt)
        model = scenario.model  # the action map and bounds: the nominal model's
        self.u_lo, self.u_hi = self.bounds.physical(model)
        self._reference = _refs.as_reference(scenario.reference)
        self._ref_callable = isinstance(self._reference, _refs.CallableReference)
        self._source = _dist.as_disturbance(scenario.disturbance)
        ref_block = (self._reference.pack_at(0.0) if self._ref_callable
                     else self._reference.pack())
        # a mixture: each component's disturbance source, reference block and plant widths
        self._components = [
            (c, _dist.as_disturbance(c.disturbance), c.reference.pack(),
             check_randomize({**dict(c.randomize), **self._randomize_arg}))
            for c in scenario.components]
        ref_cap = max([ref_block.size] + [b.size for _, _, b, _ in self._components])
        ref_block = np.concatenate([ref_block, np.zeros(ref_cap - ref_block.size)])
        row = np.zeros(N_CFG)
        row[C_PARAMS : C_PARAMS + N_PARAMS] = scenario.params.to_array()
        row[C_ULO : C_ULO + 6] = self.u_lo
        row[C_UHI : C_UHI + 6] = self.u_hi
        row[C_UTRIM : C_UTRIM + 6] = 0.5 * (self.u_lo + self.u_hi)
        row[C_UHALF : C_UHALF + 6] = 0.5 * (self.u_hi - self.u_lo)
        row[C_SIM_DT] = scenario.sim_dt
        row[C_NSUB] = self.n_substeps
        row[C_CTRL_DT] = scenario.control_dt
        row[C_SATURATE] = 1.0 if saturate else 0.0
        row[C_WERR : C_WERR + 6] = self.reward.error_weights
        row[C_WU] = self.reward.action_weight
        row[C_LIM_POS] = self.limits.position_error
        row[C_LIM_VEL] = self.limits.speed
        row[C_LIM_TILT] = self.limits.tilt
        row[C_LIM_RATE] = self.limits.angular_rate
        row[C_LIM_INT] = self.limits.error_integral
        row[C_OMEGA_BAR] = 0.0  # virtual mode: no rotor speeds (docs/design.md)
        row[C_OBS_HIGH : C_OBS_HIGH + N_OBS] = self.limits.observation_high()
        if action_mode == "rotor":
            _, w_lo, w_hi = rotor_limits(model)
            w_h = hover_rotor_speed(model)
            kp, _, _ = rotor_limits(scenario.params)  # the plant's lift factor
            row[C_ROTOR_MODE] = 1.0
            row[C_LIFT] = kp
            row[C_WMIN] = w_lo
            row[C_WMAX] = w_hi
            row[C_AHOVER] = (w_h - 0.5 * (w_lo + w_hi)) / (0.5 * (w_hi - w_lo))
            self.action_trim = np.full(N_ROTORS, 0.5 * (w_lo + w_hi))
            self.action_half = np.full(N_ROTORS, 0.5 * (w_hi - w_lo))
        else:
            self.action_trim = row[C_UTRIM : C_UTRIM + 6].copy()
            self.action_half = row[C_UHALF : C_UHALF + 6].copy()
        self._ref_size = ref_block.size
        self._dist_cap = 1  # an empty term table until reset
        row = np.concatenate([row, [0.0], ref_block])
        row[C_REF_AT] = C_DIST + self._dist_cap
        self.cfg = np.tile(row, (self.num, 1))
        self._callables: dict[int, _dist.CallableDisturbance] = {}
        self.z = np.zeros((self.num, N_STATE))
        self.k = np.zeros(self.num, dtype=np.int64)
        self.integ = np.zeros((self.num, 6))
        self.disturbances: list = [None] * self.num
        self.plant_params: list[QuadParams] = [scenario.params] * self.num
        """The plant parameters of each row (the scenario's plant unless set at reset)."""
        self.episode_scenarios: list = [scenario] * self.num
        """The scenario each row runs: the scenario, or for a mixture the component drawn at
        the row's last reset."""
        self.component = np.zeros(self.num, dtype=np.int64)
        """The component index of each row's episode (0 for a scenario that is not a
        mixture)."""
        self._row_ref = [None] * self.num  # the component whose reference row i holds
        self._parallel = self.num >= 256
        # Rows that hold the scenario's own deterministic disturbance (and its compiled
        # reference) share their grid and step-end values per step index
        # (_kernel.step_batch_parallel_memo); the buffers are made at the first step.
        self._shared_source = None
        self._can_share = (self._parallel and action_mode == "virtual" and not self._components
                           and not self._ref_callable
                           and not isinstance(self._source, _dist.CallableDisturbance))
        # a disturbance drawn per episode whose blocks share their leading rows (the rows
        # before the first noise row): whether they do, found at the first noisy reset
        self._noisy_shares = None
        if self._can_share:
            try:
                horizon = scenario.max_steps * scenario.control_dt
                if _dist.draw(self._source, None, horizon) is self._source:
                    self._shared_source = self._source
            except Exception:  # a random family needs a generator: nothing to share
                pass
        self._memo = np.zeros(self.num, dtype=np.bool_)
        self._memo_buffers = None
        self._max_steps = scenario.max_steps
        # the plain reset (reset_env's fast path): a deterministic disturbance, no mixture,
        # randomisation or callable; (the source, the fixed z(0) or None if it is drawn)
        self._plain = None
        self._noisy = None
        if (not self._components and not self.randomize and not self._ref_callable
                and not isinstance(self._source, _dist.CallableDisturbance)):
            try:
                horizon = self._max_steps * scenario.control_dt
                deterministic = _dist.draw(self._source, None, horizon) is self._source
            except Exception:  # a random family needs a generator
                deterministic = False
            fixed = scenario.initial_noise == 0 and not any(
                v > 0 for v in scenario.initial_spread)
            z0 = np.array(scenario.initial_state, dtype=float) if fixed else None
            if deterministic:
                self._plain = (self._source, z0)
            elif isinstance(self._source, _dist.Disturbance):
                # the noisy reset (reset_env's fast path): a sum of terms whose noise terms are
                # drawn at each reset, and nothing else drawn but z(0)
                self._noisy = (self._source, z0, horizon, (scenario.sim_dt, self.n_substeps))

    @property
    def parallel(self) -> bool:
        """The step spreads the rows over threads (:func:`_kernel.step_batch_parallel`)."""
        return self._parallel

    @property
    def compiled_only(self) -> bool:
        """No Python callable (disturbance or reference) to evaluate before a step: the
        whole step is the compiled kernel."""
        return not (self._ref_callable or self._callables)

    # ---- time -------------------------------------------------------------------------------
    @property
    def control_dt(self) -> float:
        return self.scenario.control_dt

    @property
    def time(self) -> np.ndarray:
        return self.k * self.scenario.control_dt

    @property
    def u_trim(self) -> np.ndarray:
        return self.cfg[0, C_UTRIM : C_UTRIM + 6].copy()

    @property
    def u_half(self) -> np.ndarray:
        return self.cfg[0, C_UHALF : C_UHALF + 6].copy()

    # ---- reset ------------------------------------------------------------------------------
    def reset_env(self, i: int, rng: np.random.Generator, state=None, disturbance=None,
                  params: QuadParams | None = None, start_step: int = 0) -> None:
        """Reset row ``i``: set its plant, draw its disturbance and initial state from ``rng``
        (only).

        The plant is ``params`` if given, else the scenario's plant randomised by
        :attr:`randomize` (drawn first, from ``rng``), else the scenario's plant
        (:attr:`Scenario.params`; the action map keeps :attr:`Scenario.model`).
        ``start_step`` (``0 <= start_step < scenario.max_steps``) starts the episode at
        ``t = start_step * control_dt`` (reference and disturbance at that time); the episode
        still ends at the scenario's duration.  ``state`` is 12 values, or a callable
        ``state(scenario) -> 12 values`` called with the row's episode scenario (a mixture's
        drawn component, else the scenario) after the other draws.
        """
        sc = self.scenario
        plain = self._plain
        if (plain is not None and state is None and disturbance is None and params is None
                and self.disturbances[i] is plain[0] and self.plant_params[i] is sc.params):
            # the row already holds the scenario's plant and disturbance: only z(0) to set
            # (the same draws and values as below)
            self.k[i] = check_start_step(start_step, self._max_steps)
            self.z[i] = plain[1] if plain[1] is not None else sc.sample_initial_state(rng)
            self.integ[i] = 0.0
            self._memo[i] = self._shared_source is not None
            return
        noisy = self._noisy
        if (noisy is not None and state is None and disturbance is None and params is None
                and self.plant_params[i] is sc.params):
            # the plant stays, the disturbance's noise is drawn: the draws and values below
            self.k[i] = check_start_step(start_step, self._max_steps)
            d = noisy[0].sample(rng, noisy[2])
            self.disturbances[i] = d
            if self._callables:
                self._callables.pop(i, None)
            self._set_dist_block(i, d.pack(noisy[3]))
            self._memo[i] = self._shares_rows(i)
            self.z[i] = noisy[1] if noisy[1] is not None else sc.sample_initial_state(rng)
            self.integ[i] = 0.0
            return
        start_step = check_start_step(start_step, self._max_steps)
        state_fn = state if callable(state) else None
        if state is not None and state_fn is None:
            z0 = real_array("initial state (reset option 'state')", state, (N_STATE,))
        if disturbance is not None and not callable(getattr(disturbance, "sample", None)):
            raise ValueError("reset option 'disturbance' must be a Disturbance or a random family "
                             "(the protocol: a sample(rng) method returning a Disturbance), got "
                             f"{type(disturbance).__name__} {disturbance!r}")
        if params is not None and not isinstance(params, QuadParams):
            raise ValueError("reset option 'params' must be a QuadParams, got "
                             f"{type(params).__name__}")
        source, widths = self._source, self.randomize
        if self._components:  # a mixture: the component first, then its draws
            c, ep = sc.draw_component(rng)
            _, source, ref_block, widths = self._components[c]
            self.component[i] = c
            self.episode_scenarios[i] = ep
            if self._row_ref[i] != c:
                start = int(self.cfg[i, C_REF_AT])
                self.cfg[i, start:start + self._ref_size] = 0.0
                self.cfg[i, start:start + ref_block.size] = ref_block
                self._row_ref[i] = c
            sc = ep
        if params is None:
            params = sample_params(sc.params, widths, rng)
        self.set_params(i, params)
        if disturbance is not None:
            source = _dist.as_disturbance(disturbance)
        d = _dist.draw(source, rng, sc.max_steps * sc.control_dt)
        if d is not self.disturbances[i]:  # deterministic disturbances return themselves
            self.disturbances[i] = d
            if isinstance(d, _dist.CallableDisturbance):
                self._callables[i] = d
            else:
                self._callables.pop(i, None)
                self._set_dist_block(i, d.pack((self.scenario.sim_dt, self.n_substeps)))
        self._memo[i] = d is self._shared_source
        if state_fn is not None:
            z0 = real_array("initial state (reset option 'state', returned by the callable)",
                            state_fn(sc), (N_STATE,))
        elif state is None:  # the scenario's z(0) was validated by Scenario
            z0 = sc.sample_initial_state(rng)
        self.z[i] = z0
        self.k[i] = start_step
        self.integ[i] = 0.0
        if i in self._callables or self._ref_callable:
            self._slow_path([i])

    def reset_noisy(self, rows, rngs) -> None:
        """:meth:`reset_env` of rows ``rows`` without options, row ``rows[j]`` from
        ``rngs[j]``: the same draws and values.  For a scenario whose only draws are its noise
        terms and ``z(0)`` (the fast path of :meth:`reset_env`), once a draw has made the
        disturbance's block template, the rows that hold the scenario's plant are reset
        together: each generator draws its white noise (one call), and one compiled call
        filters it and writes every row's block (:func:`_kernel.noise_rows`)."""
        rows = [int(i) for i in rows]
        noisy = self._noisy
        sc = self.scenario
        batch = []
        if noisy is not None:
            template = noisy[0]._template(noisy[3], noisy[2])
            if template is not None and template[0].size <= self._dist_cap:
                batch = [j for j, i in enumerate(rows)
                         if self.plant_params[i] is sc.params and i not in self._callables]
        if len(batch) < 2:
            for i, rng in zip(rows, rngs, strict=True):
                self.reset_env(i, rng)
            return
        block, fills, plan = template
        in_batch = set(batch)
        for j, (i, rng) in enumerate(zip(rows, rngs, strict=True)):
            if j not in in_batch:
                self.reset_env(i, rng)
        idx = np.array([rows[j] for j in batch], dtype=np.int64)
        gens = [rngs[j] for j in batch]
        draws, w, x = noisy[0]._sample_rows(gens, plan)
        _kernel.noise_rows(w, plan[3], plan[4], x, block, fills, self.cfg, idx, C_DIST)
        x.flags.writeable = False
        for i, d in zip(idx.tolist(), draws, strict=True):
            self.disturbances[i] = d
        self._memo[idx] = self._shares_rows(int(idx[0]))
        self.k[idx] = 0
        if noisy[1] is not None:
            self.z[idx] = noisy[1]
        else:  # each row's z(0) after its disturbance, from its generator
            self.z[idx] = np.stack([sc.sample_initial_state(g) for g in gens])
        self.integ[idx] = 0.0

    def _shares_rows(self, i: int) -> bool:
        """Whether the rows of the noisy reset share the leading rows of their disturbance
        blocks through the table of the threaded step (``i``: a row just reset that way): a
        block on the grid with rows before its first noise row, in a step that can share
        (:func:`_kernel.shared_rows`; the same bits as its own grid)."""
        if self._noisy_shares is None:
            block = self.cfg[i, C_DIST:]
            n = int(block[0])
            self._noisy_shares = bool(self._can_share and n >= _kernel.GRID_MIN_ROWS
                                      and 0 < _kernel.shared_rows(block) < n)
        return self._noisy_shares

    @property
    def shares_steps(self) -> bool:
        """Rows of the threaded step share their disturbance grid and step ends per step
        index (:func:`_kernel.step_batch_parallel_memo`)."""
        return self._shared_source is not None or bool(self._noisy_shares)

    # ---- the variable-length blocks -----------------------------------------------------------
    def _set_dist_block(self, i: int, block: np.ndarray) -> None:
        """Write the disturbance block of row ``i``, widening every row if needed (the
        reference block moves behind the new capacity)."""
        if block.size > self._dist_cap:
            cap = max(block.size, 2 * self._dist_cap)
            new = np.zeros((self.num, C_DIST + cap + self._ref_size))
            new[:, :C_DIST + self._dist_cap] = self.cfg[:, :C_DIST + self._dist_cap]
            new[:, C_DIST + cap:] = self.cfg[:, C_DIST + self._dist_cap:]
            new[:, C_REF_AT] = C_DIST + cap
            self.cfg = new
            self._dist_cap = cap
        self.cfg[i, C_DIST : C_DIST + block.size] = block

    def _slow_path(self, rows) -> None:
        """Python callables (the slow path): write their values for the coming control step
        -- the disturbance at its RK4 times, the reference at the step's end -- or, after a
        reset, at the current time."""
        sc = self.scenario
        dt = sc.sim_dt
        n_sub = self.n_substeps
        half = 0.5 * dt
        j = np.arange(n_sub + 1)
        for i in rows:
            t0 = self.k[i] * sc.control_dt
            f = self._callables.get(i)
            if f is not None:
                nodes = t0 + j * dt
                times = np.empty(2 * n_sub + 1)
                times[0::2] = nodes
                times[1::2] = nodes[:-1] + half
                self._set_dist_block(i, f.pack_samples(times, self.z[i].copy()))
            if self._ref_callable:
                start = int(self.cfg[i, C_REF_AT])
                self.cfg[i, start:start + self._ref_size] = self._reference.pack_at(t0)

    def set_params(self, i: int, params: QuadParams) -> None:
        """Set the plant parameters of row ``i`` (model mismatch; controllers keep theirs).

        The action map and the input / rotor-speed bounds stay those of the scenario's
        nominal model (:attr:`Scenario.model`); in rotor mode the lift factor is the
        plant's.
        """
        if params is self.plant_params[i]:
            return
        if not isinstance(params, QuadParams):
            raise ValueError(f"params must be a QuadParams, got {type(params).__name__}")
        if self.action_mode == "rotor":
            kp, _, _ = rotor_limits(params)
            self.cfg[i, C_LIFT] = kp
        self.cfg[i, C_PARAMS : C_PARAMS + N_PARAMS] = params.to_array()
        self.plant_params[i] = params

    def reset(self, rngs) -> np.ndarray:
        """Reset every row, row ``i`` from ``rngs[i]``; return the output rows at ``t = 0``."""
        for i in range(self.num):
            self.reset_env(i, rngs[i])
        return self.observe()

    def observe(self) -> np.ndarray:
        return _kernel.observe_batch(self.z, self.k, self.integ, self.cfg)

    # ---- step -------------------------------------------------------------------------------
    def step(self, action: np.ndarray, normalized: bool = True) -> np.ndarray:
        """Advance every row by one control interval; ``action`` is ``(N, n_actions)``.

        ``normalized``: ``action`` in ``[-1, 1]`` (clipped); else physical inputs (rotor
        speeds [rad/s] in rotor mode).  A non-finite action raises ``ValueError`` and changes
        nothing.
        """
        a = np.asarray(action, dtype=np.float64)
        if a.shape != (self.num, self.n_actions):
            raise ValueError(f"action must have shape ({self.num}, {self.n_actions}), "
                             f"got {a.shape}")
        if not self.compiled_only:
            if not np.all(np.isfinite(a)):
                raise ValueError("action contains NaN or inf; the state was not changed")
            self._prepare_step()
        if self._parallel:
            out = self.kernel_step(a, normalized)
        else:
            out = _kernel.step_batch(self.z, self.k, self.integ, a, self.cfg, normalized)
        if out.shape[0] == 0:
            raise ValueError("action contains NaN or inf; the state was not changed")
        return out

    def kernel_step(self, a: np.ndarray, normalized: bool = True) -> np.ndarray:
        """The threaded compiled step of ``a`` (float64 ``(N, n_actions)``, unchecked): what
        :meth:`step` runs for ``N >= 256``.  Rows holding the scenario's own deterministic
        disturbance share its grid and the step's end per step index
        (:func:`_kernel.step_batch_parallel_memo`; the same bits).  No output rows if an action
        is not finite."""
        if not self.shares_steps:
            return _kernel.step_batch_parallel(self.z, self.k, self.integ, a, self.cfg,
                                               normalized)
        slot, table, keys = self._memo_arrays()
        return _kernel.step_batch_parallel_memo(self.z, self.k, self.integ, a, self.cfg,
                                                normalized, self._memo, slot, table, keys)

    def _memo_arrays(self):
        """The slot, table and key buffers of :func:`_kernel.step_batch_parallel_memo`: one
        slot per step index of an episode, a table row per distinct index."""
        if self._memo_buffers is None:
            n_idx = self.scenario.max_steps + 1
            cap = min(self.num, n_idx)
            width = _kernel.N_PRE + 6 * (2 * self.n_substeps + 1)
            self._memo_buffers = (np.full(n_idx, -1, dtype=np.int64), np.zeros((cap, width)),
                                  np.zeros(cap, dtype=np.int64))
        return self._memo_buffers

    def _prepare_step(self) -> None:
        rows = sorted(set(self._callables) | (set(range(self.num)) if self._ref_callable
                                              else set()))
        self._slow_path(rows)
        if self._ref_callable:  # the kernel reads the reference at the step's end
            ctrl = self.scenario.control_dt
            for i in range(self.num):
                start = int(self.cfg[i, C_REF_AT])
                self.cfg[i, start:start + self._ref_size] = \
                    self._reference.pack_at((self.k[i] + 1) * ctrl)
