"""The paper's scenarios (Section 8), by name."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from .blocks.bsmc import POSTURE_GAINS, TRACKING_GAINS, BSMCGains
from .blocks.estimators.hgo import HGO_POSTURE, HGO_TRACKING
from .blocks.references import circle, lemniscate, posture
from .registry import REFERENCES, ReferenceEntry

__all__ = ["Scenario", "SCENARIOS", "get_scenario"]


def _pairs(gains):
    return tuple(gains[k] for k in ("h11", "h12", "h21", "h22"))


@dataclass(frozen=True)
class Scenario:
    """Initial conditions, gains and horizon of one of the paper's runs.

    Poses are ``(x [m], y [m], theta [rad])``; ``observer`` holds the HGO
    gains ``(h11, h12, h21, h22)``, ``eps`` and ``L_eta``.

    Output feedback runs with the torque bound ``ofb_tau_max`` by default,
    in every scenario and with every estimator: Khalil's separation result
    for high-gain observers assumes globally bounded control. Unbounded, the
    observer's peaking (estimates ≈ 1/ε times the initial error) throws the
    robot out of any region within 0.01–0.4 s from many starts near the
    paper's (13 of 32 circle runs on the grid of
    ``tests/test_bounded_default.py``; 0 of 96 with the bound). 40 N m sits
    above the state-feedback peaks (17.5 N m circle, 15.6 N m lemniscate,
    34.5 N m posture at +20 %), so the bound is active only while the
    observer peaks. State feedback stays the paper's unbounded law.
    """

    name: str
    reference: str
    gains: BSMCGains
    x0: tuple[float, float, float]
    xhat0: tuple[float, float, float]
    t_final: float
    observer: tuple[float, float, float, float] = _pairs(HGO_TRACKING)
    eps: float = 0.01
    L_eta: float = 5.0
    #: Per-wheel torque bound [N m] applied by default under output feedback
    #: (Khalil's globally bounded control against observer peaking); inf = none.
    ofb_tau_max: float = 40.0
    notes: str = field(default="", compare=False)

    def hgo_gains(self, eps: float | None = None) -> dict[str, float]:
        """The HGO's keyword gains ``h11 … L_eta``, with ε1 = ε2 = ``eps``
        (default ``self.eps``)."""
        e = self.eps if eps is None else eps
        return dict(zip(("h11", "h12", "h21", "h22"), self.observer), eps1=e, eps2=e,
                    L_eta=self.L_eta)


# Tracking gains of Section 8 with the damped inverse δ = 0.01 (the C1 remedy,
# see nhcontrol.blocks.bsmc); δ = 0 is the paper's law exactly.
_TRACKING = TRACKING_GAINS
_TRACK_X0 = (0.3, 0.7, math.radians(45))
_TRACK_XHAT0 = (0.0, 0.0, math.radians(57))

SCENARIOS = {
    "circle": Scenario("circle", "circle", _TRACKING, _TRACK_X0, _TRACK_XHAT0, 30.0,
                       notes="Fig. 4 and Table 2: xr = cos(0.05 t), yr = sin(0.05 t)"),
    "lemniscate": Scenario("lemniscate", "lemniscate", _TRACKING, _TRACK_X0, _TRACK_XHAT0, 160.0,
                           notes="Figs. 2-3: xr = sin(0.04 t), yr = sin(0.08 t), one period 157 s"),
    "posture": Scenario("posture", "posture", POSTURE_GAINS, (5.0, 5.0, math.radians(90)),
                        (0.0, 0.0, math.radians(45)), 10.0, observer=_pairs(HGO_POSTURE),
                        L_eta=HGO_POSTURE["L_eta"],
                        notes="Figs. 5-6: stabilize (5 m, 5 m, 90 deg) to the origin"),
}


_PATHS = {"circle": circle, "lemniscate": lemniscate, "posture": posture}
for _name, _sc in SCENARIOS.items():
    _where, _what = _sc.notes.split(": ", 1)
    REFERENCES.register(ReferenceEntry(_name, _PATHS[_name], _sc, f"{_what} ({_where})"))


def get_scenario(name: str) -> Scenario:
    """The scenario of the registered reference ``name`` (``circle``, ``lemniscate``,
    ``posture``, …)."""
    return REFERENCES[name].scenario
