"""Named controllers: the one place the benchmark's classical controllers are configured.

Every table, study and the residual env's default expert build their controllers from this
registry, so a controller added here appears everywhere with no other edit::

    from baselines import register_controller, make_controller
    register_controller("my-pd", lambda params, dt: MyPD(params, dt=dt))
    ctrl = make_controller("my-pd", "paper", dt=0.01)

A *factory* is called as ``factory(params, dt=control_dt)`` with the scenario's parameters
as the controller's nominal model (a :class:`~quadsmc_gym.params.QuadParams` or a preset
name) and returns a controller: an object with ``reset(num)``, ``reset_rows(mask)``, a
period ``dt`` and either ``compute(E, E', q', phi, theta, q_d'')`` (the virtual-input law,
:class:`baselines.base.Controller`) or ``__call__(t, state, reference)``.

:func:`build_controller` is the one rule for "controller instance or factory?" and the one
``dt`` check, used by :func:`baselines.run_closed_loop`, :class:`baselines.ControllerPolicy`
and the residual env.
"""

from __future__ import annotations

import functools
import inspect
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

__all__ = ["ControllerSpec", "register_controller", "unregister_controller", "get_controller",
           "make_controller", "controller_names", "build_controller", "is_controller",
           "check_dt", "ACTION_MODES"]

ACTION_MODES = ("virtual", "rotor")
"""Action modes of the ``QuadSMC-v0`` env a controller can drive."""


@dataclass(frozen=True)
class ControllerSpec:
    """A registered controller: its name, factory, the env action mode it drives, a summary."""

    name: str
    factory: Callable[..., Any]
    action_mode: str = "virtual"
    description: str = ""

    def build(self, params: Any, dt: float) -> Any:
        """A fresh controller with nominal model ``params`` and period ``dt``."""
        return build_controller(self.factory, params, dt, what=f"controller {self.name!r}")


_REGISTRY: dict[str, ControllerSpec] = {}


def is_controller(obj: Any) -> bool:
    """``True`` if ``obj`` is a controller instance (not a class or factory): it has callable
    ``reset`` and ``compute`` or ``reset`` and ``reset_rows`` and is not a class."""
    if inspect.isclass(obj):
        return False
    has = lambda name: callable(getattr(obj, name, None))  # noqa: E731
    return has("reset") and (has("compute") or has("reset_rows"))


def check_dt(ctrl: Any, control_dt: float, what: str = "controller") -> None:
    """Raise ``ValueError`` unless ``ctrl.dt`` (when it has one) equals ``control_dt``: a
    controller integrates its internal states once per call, over its own ``dt``."""
    dt = getattr(ctrl, "dt", None)
    if dt is not None and not math.isclose(float(dt), float(control_dt), rel_tol=1e-9):
        raise ValueError(f"{what}.dt must equal control_dt={control_dt!r} (it integrates its "
                         f"internal states once per call), got {dt!r}")


def build_controller(controller: Any, params: Any, dt: float, *,
                     kwargs: Mapping[str, Any] | None = None, what: str = "controller",
                     kwargs_name: str = "kwargs") -> Any:
    """Resolve ``controller`` to a controller instance of period ``dt``.

    Parameters
    ----------
    controller : str, factory or controller
        A registered name (:func:`controller_names`), a factory called as
        ``factory(params, dt=dt, **kwargs)`` (e.g. a controller class), or an instance (used
        as it is; ``kwargs`` must then be empty).  A ``gains`` keyword given as a mapping is
        turned into the factory's ``gains_type`` (e.g. :class:`baselines.NTSMCGains`).
    params : QuadParams or preset name
        Nominal model of a factory-built controller.
    dt : float
        Control period [s]; the controller's ``dt`` must equal it.
    what, kwargs_name : str
        Names of the controller and of the keyword arguments in error messages.
    """
    kwargs = dict(kwargs or {})
    if isinstance(controller, str):
        controller = get_controller(controller).factory
    if is_controller(controller):
        if kwargs:
            raise ValueError(f"{kwargs_name} must be empty when {what} is a controller "
                             f"instance, got {sorted(kwargs)}")
        ctrl = controller
    elif callable(controller):
        gains = kwargs.get("gains")
        if isinstance(gains, Mapping):
            gains_type = getattr(controller, "gains_type", None)
            if gains_type is None and isinstance(controller, functools.partial):
                gains_type = getattr(controller.func, "gains_type", None)
            if gains_type is None:
                raise ValueError(f"{kwargs_name}['gains'] is a mapping but {controller!r} has no "
                                 "gains_type to build it with; pass a gains object")
            kwargs["gains"] = gains_type(**gains)
        ctrl = controller(params, dt=dt, **kwargs)
        if not is_controller(ctrl):
            raise ValueError(f"{what}: the factory {controller!r} returned "
                             f"{type(ctrl).__name__}, which has no reset/compute or "
                             "reset/reset_rows (the baselines.Controller interface)")
    else:
        raise ValueError(f"{what} must be a registered name, a controller or a "
                         f"factory(params, dt=...), got {controller!r}")
    check_dt(ctrl, dt, what)
    return ctrl


def register_controller(name: str, factory: Callable[..., Any], *, action_mode: str = "virtual",
                        description: str = "", overwrite: bool = False) -> ControllerSpec:
    """Add ``factory`` under ``name``; every script and :func:`baselines.evaluate` then know it.

    Parameters
    ----------
    name : str
        Non-empty, without whitespace (used as a table row and a CLI value).
    factory : callable
        ``factory(params, dt=control_dt) -> controller`` (module docstring).
    action_mode : {"virtual", "rotor"}
        The env action mode the controller's output is for (six virtual inputs or four rotor
        speeds).
    description : str
        One line for listings.
    overwrite : bool
        Replace an existing entry of the same name (otherwise that is a ``ValueError``).
    """
    if not (isinstance(name, str) and name and not any(c.isspace() for c in name)):
        raise ValueError(f"name must be a non-empty string without whitespace, got {name!r}")
    if not callable(factory) or is_controller(factory):
        raise ValueError(f"factory must be a callable factory(params, dt=...) (not a controller "
                         f"instance), got {factory!r}")
    if action_mode not in ACTION_MODES:
        raise ValueError(f"action_mode must be one of {ACTION_MODES}, got {action_mode!r}")
    if name in _REGISTRY and not overwrite:
        raise ValueError(f"controller {name!r} is already registered (pass overwrite=True)")
    spec = ControllerSpec(name, factory, action_mode, str(description))
    _REGISTRY[name] = spec
    return spec


def unregister_controller(name: str) -> None:
    """Remove ``name`` from the registry (``KeyError``-free: a ``ValueError`` if unknown)."""
    get_controller(name)
    del _REGISTRY[name]


def get_controller(name: str) -> ControllerSpec:
    """The :class:`ControllerSpec` registered as ``name``."""
    try:
        return _REGISTRY[name]
    except (KeyError, TypeError):
        raise ValueError(f"controller must be one of {list(_REGISTRY)}, got {name!r}") from None


def controller_names(action_mode: str | None = None) -> tuple[str, ...]:
    """Registered names in registration order (only those of ``action_mode`` if given)."""
    return tuple(n for n, s in _REGISTRY.items() if action_mode in (None, s.action_mode))


def make_controller(name: str, params: Any, dt: float) -> Any:
    """A fresh controller ``name`` with nominal model ``params`` and period ``dt``."""
    return get_controller(name).build(params, dt)


# ---- the benchmark's controllers -------------------------------------------------------------
def _ntsmc(cls_name: str, gains_name: str, **gains: Any) -> Callable[..., Any]:
    from . import gains as gains_mod
    from . import ntsmc

    cls = getattr(ntsmc, cls_name)
    return functools.partial(cls, gains=getattr(gains_mod, gains_name)(**gains))


def _pid(params: Any, dt: float) -> Any:
    from .pid import PID

    return PID(params, dt=dt)


def _cascade(params: Any, dt: float) -> Any:
    from .cascade import CascadeNTSMC  # imported on use: it needs scipy

    return CascadeNTSMC(params, dt=dt)


_TANH = {"switching": "tanh", "h": 0.01}
register_controller("expert-sgn", _ntsmc("BarrierAdaptiveNTSMC", "NTSMCGains"),
                    description="barrier-adaptive NTSMC, the paper's expert, sgn switching "
                                "(eq. (27))")
register_controller("expert-tanh", _ntsmc("BarrierAdaptiveNTSMC", "NTSMCGains", **_TANH),
                    description="barrier-adaptive NTSMC with tanh(sigma/h), h = 0.01 "
                                "(Remark 3); the residual env's default expert")
register_controller("fixed-gain-tanh", _ntsmc("FixedGainNTSMC", "FixedGainNTSMCGains", **_TANH),
                    description="fixed-gain NTSMC (Theorem 1), tanh switching")
register_controller("adaptive-tanh", _ntsmc("AdaptiveNTSMC", "NTSMCGains", **_TANH),
                    description="adaptive NTSMC without barrier (eq. (29)), tanh switching")
register_controller("equivalent-control", _ntsmc("EquivalentControl", "NTSMCGains", **_TANH),
                    description="equivalent control only (eq. (14)), no robust term")
register_controller("pid", _pid, description="PID with the default PIDGains")
register_controller("cascade", _cascade, action_mode="rotor",
                    description="the expert as a position/attitude cascade on the four rotor "
                                "speeds")
