"""Controllers for quadsmc-gym with one interface, the closed-loop runner and the metrics.

* :class:`BarrierAdaptiveNTSMC` -- the paper's expert (eq. (7)-(30));
* ablations :class:`FixedGainNTSMC` (Theorem 1), :class:`AdaptiveNTSMC` (eq. (29) forever),
  :class:`EquivalentControl` (eq. (14), no robust term), and :class:`PID`;
* :class:`CascadeNTSMC` -- the expert as a position/attitude cascade for rotor mode;
* :class:`ControllerPolicy` -- a ``predict`` adapter so SB3's ``evaluate_policy`` scores them;
* :func:`register_controller`, :func:`make_controller` -- the named controllers of the tables
  (:mod:`baselines.registry`);
* :func:`evaluate` and :func:`load_policy` -- score any controller or trained run in one call
  (:mod:`baselines.evaluation`);
* :func:`run_closed_loop` (the batched fast path of the classical controllers) and
  :func:`metrics` -- the one definition of every metric.
"""

from .base import (
    MODE_ADAPTIVE,
    MODE_BARRIER,
    MODE_FIXED,
    MODE_REVERTED,
    SIGNALS,
    Controller,
    NominalModel,
    sig_power,
)
from .cascade import CascadeGains, CascadeNTSMC
from .evaluation import LoadedPolicy, evaluate, load_policy
from .gains import FixedGainNTSMCGains, NTSMCGains, PIDGains
from .metrics import group_rmse, metrics, summarize
from .ntsmc import AdaptiveNTSMC, BarrierAdaptiveNTSMC, EquivalentControl, FixedGainNTSMC
from .pid import PID
from .policy import ControllerPolicy
from .registry import (
    ControllerSpec,
    controller_names,
    get_controller,
    make_controller,
    register_controller,
    unregister_controller,
)
from .runfiles import RunFileError
from .runner import STATUS_REASONS, run_closed_loop

__all__ = [
    "Controller", "NominalModel", "sig_power", "SIGNALS", "MODE_FIXED", "MODE_ADAPTIVE",
    "MODE_BARRIER", "MODE_REVERTED", "NTSMCGains", "FixedGainNTSMCGains", "PIDGains",
    "BarrierAdaptiveNTSMC", "FixedGainNTSMC", "AdaptiveNTSMC", "EquivalentControl", "PID",
    "CascadeGains", "CascadeNTSMC", "ControllerPolicy", "run_closed_loop", "STATUS_REASONS", "metrics", "summarize",
    "ControllerSpec", "register_controller", "unregister_controller", "get_controller",
    "make_controller", "controller_names", "evaluate", "load_policy", "LoadedPolicy",
    "RunFileError", "group_rmse",
]

