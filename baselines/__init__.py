"""Controllers for quadsmc-gym with one interface, the closed-loop runner and the metrics.

* :class:`BarrierAdaptiveNTSMC` -- the paper's expert (eq. (7)-(30));
* ablations :class:`FixedGainNTSMC` (Theorem 1), :class:`AdaptiveNTSMC` (eq. (29) forever),
  :class:`EquivalentControl` (eq. (14), no robust term), and :class:`PID`;
* :class:`CascadeNTSMC` -- the expert as a position/attitude cascade for rotor mode;
* :class:`ControllerPolicy` -- a ``predict`` adapter so SB3's ``evaluate_policy`` scores them;
* :func:`run_closed_loop` and :func:`metrics` -- the one evaluation code path of every table.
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
from .gains import FixedGainNTSMCGains, NTSMCGains, PIDGains
from .metrics import metrics, summarize
from .ntsmc import AdaptiveNTSMC, BarrierAdaptiveNTSMC, EquivalentControl, FixedGainNTSMC
from .pid import PID
from .policy import ControllerPolicy
from .runner import STATUS_REASONS, run_closed_loop

CONTROLLERS = {
    "barrier": BarrierAdaptiveNTSMC,
    "fixed": FixedGainNTSMC,
    "adaptive": AdaptiveNTSMC,
    "equivalent": EquivalentControl,
    "pid": PID,
}
"""Controller classes by short name (each is a ``factory(params, dt=...)``)."""

__all__ = [
    "Controller", "NominalModel", "sig_power", "SIGNALS", "MODE_FIXED", "MODE_ADAPTIVE",
    "MODE_BARRIER", "MODE_REVERTED", "NTSMCGains", "FixedGainNTSMCGains", "PIDGains",
    "BarrierAdaptiveNTSMC", "FixedGainNTSMC", "AdaptiveNTSMC", "EquivalentControl", "PID",
    "CascadeGains", "CascadeNTSMC", "ControllerPolicy", "run_closed_loop", "STATUS_REASONS", "metrics", "summarize",
    "CONTROLLERS",
]
