"""Linear analysis of the closed loops: HGO poles, Hurwitz checks, margins.

* :mod:`~nhcontrol.analysis.frames` - the tracking-error coordinates that
  make the circle's closed loop time-invariant;
* :mod:`~nhcontrol.analysis.loops` - the loop in those coordinates, closed or
  broken at the wheel torques or the auxiliary inputs; operating point;
  linearization; which registered estimators the analysis takes
  (:func:`analysis_estimators`: state feedback and the continuous-time
  normal-form observers, e.g. ``hgo``, ``ehgo``, ``sta``);
* :mod:`~nhcontrol.analysis.observer` - the HGO's linearized error poles
  against −Lη and the roots of s² + hi,1 s + hi,2 over εi (another
  observer's block against the HGO it equals near e = 0, the STA's:
  ε = √(2δ), hi1 = ki1, hi2 = 2 ki2);
* :mod:`~nhcontrol.analysis.posture` - the heading subsystem and C2;
* :mod:`~nhcontrol.analysis.margins` - gain, phase, stability and disk
  margins, and their time-domain checks;
* :mod:`~nhcontrol.analysis.report` - :func:`analyze` and
  :func:`write_analysis` (``nhcontrol analyze``; keys in ``docs/analysis.md``).
"""

from .loops import (AnalysisConfig, analysis_estimators, analysis_loop, close_loop, linearize,
                    operating_point)
from .digital import delay_margin, delay_margins, max_sample_time, sample_time_margins
from .margins import mimo_disk_margin, siso_margins, stable_gain_interval
from .observer import analytic_hgo_poles, eps_sweep, hgo_pole_check, velocity_error_bound
from .posture import heading_analysis
from .report import Analysis, analyze, write_analysis
from .tradeoff import TradeoffResult, best_eps, predicted_best_eps, tradeoff_sweep

__all__ = ["AnalysisConfig", "analysis_estimators", "analysis_loop", "close_loop", "linearize",
           "operating_point",
           "mimo_disk_margin", "siso_margins", "stable_gain_interval", "analytic_hgo_poles",
           "eps_sweep", "hgo_pole_check", "velocity_error_bound", "heading_analysis", "Analysis",
           "analyze",
           "write_analysis"]
__all__ += ["delay_margin", "delay_margins", "max_sample_time", "sample_time_margins"]
__all__ += ["TradeoffResult", "best_eps", "predicted_best_eps", "tradeoff_sweep"]
