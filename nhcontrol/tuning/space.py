"""The search space of a tuning: which gains, and their bounds.

A tuned gain is one of the controller's gains (the fields of its gains
dataclass, e.g. :class:`~nhcontrol.blocks.bsmc.BSMCGains`) or one of the
estimator's (the keys of its entry's ``gains(kind, eps)``, e.g. the HGO's
``h11 … L_eta``), or ``eps``, which sets both ε1 and ε2 of a high-gain
observer. Every gain is searched log-uniformly (they are positive and span
decades). The default bounds are one decade either side of the baseline
value (the gains the loop would run with: the paper's, or a robot preset's),
``[b/10, 10 b]``; a baseline of 0 (the paper's δ = 0) has no decade, so it
needs bounds given (``delta=1e-4:1``).

Default gains per controller (:data:`DEFAULT_GAINS`): the BSMC's backstepping
gains, switching gains, boundary layers and δ (not a1, a2, which are bounds
on the uncertainty, nor the torque bound, a property of the robot); the
backstepping controller's k1, k3, k4, c1, c2, λ1, λ2, δ; a user's controller:
every positive finite field but ``tau_max``. Per estimator: ``eps`` for an
estimator that uses it (its polynomials keep their roots' pattern, ε scales
them), else every positive gain of its entry's defaults.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, fields, is_dataclass

from ..exceptions import ParameterError

__all__ = ["Bound", "SearchSpace", "DEFAULT_GAINS", "parse_bound", "search_space"]

#: The gains tuned by default, per registered controller (others: every positive field but
#: ``tau_max``) and estimator (others: ``eps`` where it applies, else every positive gain).
DEFAULT_GAINS = {
    "bsmc": ("k1", "k3", "k4", "gamma1", "gamma2", "mu1", "mu2", "delta"),
    "backstepping": ("k1", "k3", "k4", "c1", "c2", "lam1", "lam2", "delta"),
}
#: Gains never tuned by default (a robot's property, or a bound on the uncertainty).
_NOT_BY_DEFAULT = ("tau_max", "a1", "a2")
#: How far the default bounds reach from the baseline value (a factor each way).
DECADE = 10.0


@dataclass(frozen=True)
class Bound:
    """One tuned gain: where it goes and its log-uniform bounds.

    Attributes
    ----------
    name : str
        Its name in the study, ``trials.csv`` and ``--tune`` (the gain's own
        name, or ``controller.NAME`` / ``estimator.NAME`` where both have one).
    block : {"controller", "estimator"}
        Whose gain it is.
    gain : str
        The gain's name in its block (``eps``: ε1 and ε2 together).
    low, high : float
        Bounds, 0 < low < high.
    baseline : float
        The value the loop runs with untuned (NaN: the baseline has none).
    """

    name: str
    block: str
    gain: str
    low: float
    high: float
    baseline: float

    def record(self) -> dict:
        """JSON-able: ``{"block", "gain", "low", "high"}``."""
        return {"block": self.block, "gain": self.gain, "low": self.low, "high": self.high}


def parse_bound(text: str) -> tuple[str, tuple[float, float] | None]:
    """Parse ``NAME``, ``NAME=LOW:HIGH``: a gain and its bounds (None: the defaults).

    Examples
    --------
    >>> from nhcontrol.tuning.space import parse_bound
    >>> parse_bound("k1=0.5:10")
    ('k1', (0.5, 10.0))
    >>> parse_bound("eps")
    ('eps', None)
    """
    name, sep, rest = text.partition("=")
    name = name.strip()
    if not name:
        raise ParameterError(f"expected NAME or NAME=LOW:HIGH, e.g. k1=0.5:10, got {text!r}")
    if not sep:
        return name, None
    low, colon, high = rest.partition(":")
    try:
        if not colon:
            raise ValueError
        return name, (float(low), float(high))
    except ValueError:
        raise ParameterError(f"bounds of {name} must be LOW:HIGH, two numbers, e.g. "
                             f"{name}=0.5:10, got {rest!r}") from None


def _check_bounds(name: str, low: float, high: float) -> tuple[float, float]:
    low, high = float(low), float(high)
    if not (math.isfinite(low) and math.isfinite(high)):
        raise ParameterError(f"bounds of {name} must be finite, got {low!r}:{high!r}")
    if not low > 0:
        raise ParameterError(f"bounds of {name} must be > 0 (the gains are searched "
                             f"log-uniformly), got lower bound {low!r}")
    if not low < high:
        raise ParameterError(f"bounds of {name}: the lower bound {low!r} is not below the "
                             f"upper {high!r}")
    return low, high


def _controller_gains(spec) -> dict[str, float]:
    g = spec.gains
    if not is_dataclass(g):
        return {}
    return {f.name: float(getattr(g, f.name)) for f in fields(g)}


def _estimator_gains(spec) -> dict[str, float]:
    gains = dict(spec.estimator_gains or {})
    if spec.estimator.uses_eps and {"eps1", "eps2"} <= set(gains):
        gains = {"eps": float(gains["eps1"]) if gains["eps1"] == gains["eps2"] else math.nan,
                 **gains}
    return {k: float(v) for k, v in gains.items()}


def _default_names(spec, ctrl: Mapping, est: Mapping) -> list[tuple[str, str]]:
    own = DEFAULT_GAINS.get(spec.controller.name)
    names = [("controller", n) for n in (own if own is not None else
             [n for n, v in ctrl.items() if n not in _NOT_BY_DEFAULT and 0 < v < math.inf])]
    if "eps" in est and math.isfinite(est["eps"]):
        names.append(("estimator", "eps"))
    elif est:
        names += [("estimator", n) for n, v in est.items()
                  if n not in ("eps1", "eps2") and 0 < v < math.inf]
    return names


@dataclass(frozen=True)
class SearchSpace:
    """The tuned gains of a loop, with the baseline they start from.

    Attributes
    ----------
    bounds : tuple of Bound
    controller : dict
        The controller's baseline gains by name (every field, the torque bound too).
    estimator : dict or None
        The estimator's baseline gains by name (None: it has none).

    See Also
    --------
    search_space : makes one from a resolved loop.
    """

    bounds: tuple
    controller: dict
    estimator: dict | None

    @property
    def names(self) -> list[str]:
        return [b.name for b in self.bounds]

    def baseline_params(self) -> dict[str, float]:
        """The baseline's values of the tuned gains (by study name), clipped into the bounds."""
        return {b.name: min(max(b.baseline, b.low), b.high) for b in self.bounds
                if math.isfinite(b.baseline)}

    def baseline_inside(self) -> bool:
        """Every tuned gain's baseline value lies within its bounds."""
        return all(b.low <= b.baseline <= b.high for b in self.bounds)

    def gains(self, params: Mapping[str, float]) -> tuple[dict, dict | None]:
        """The controller's and the estimator's gains for the study's ``params``.

        Every gain not tuned keeps its baseline value; ``eps`` sets ε1 and ε2.
        """
        ctrl = dict(self.controller)
        est = None if self.estimator is None else dict(self.estimator)
        for b in self.bounds:
            if b.name not in params:
                continue
            v = float(params[b.name])
            if b.block == "controller":
                ctrl[b.gain] = v
            elif b.gain == "eps":
                est.update(eps1=v, eps2=v)
            else:
                est[b.gain] = v
        return ctrl, est

    def record(self) -> dict:
        """JSON-able: each tuned gain's block, name and bounds, by study name."""
        return {b.name: b.record() for b in self.bounds}


def search_space(spec, given: Mapping[str, tuple | None] | Iterable[str] | None = None
                 ) -> SearchSpace:
    """The search space of the loop ``spec`` (a :class:`~nhcontrol.spec.LoopSpec`).

    Parameters
    ----------
    spec : LoopSpec
        The resolved loop; its gains are the baseline.
    given : mapping or iterable, optional
        The gains to tune: ``{name: (low, high)}`` (None for the default
        bounds) or names alone. A name is a controller gain, an estimator
        gain or ``eps``; one that both blocks have is written
        ``controller.NAME`` or ``estimator.NAME``. Default: :data:`DEFAULT_GAINS`.

    Returns
    -------
    SearchSpace

    Raises
    ------
    ParameterError
        An unknown gain, bounds that are not 0 < low < high, or a gain whose
        baseline is 0 without bounds given.

    Examples
    --------
    >>> import nhcontrol
    >>> from nhcontrol.tuning import search_space
    >>> spec = nhcontrol.resolve("posture", estimator="hgo")
    >>> space = search_space(spec, {"k1": (0.5, 10.0), "eps": None})
    >>> [(b.name, b.low, b.high) for b in space.bounds]
    [('k1', 0.5, 10.0), ('eps', 0.001, 0.1)]
    >>> space.gains({"k1": 3.0, "eps": 0.02})[1]["eps2"]
    0.02
    """
    ctrl, est = _controller_gains(spec), _estimator_gains(spec)
    if given is None:
        wanted = {f"{block}.{n}": None for block, n in _default_names(spec, ctrl, est)}
    elif isinstance(given, Mapping):
        wanted = dict(given)
    else:
        wanted = dict.fromkeys(given)
    if not wanted:
        raise ParameterError("nothing to tune: give at least one gain")
    both = set(ctrl) & set(est)
    bounds, seen = [], set()
    for key, lim in wanted.items():
        block, _, gain = key.rpartition(".")
        if block and block not in ("controller", "estimator"):
            raise ParameterError(f"unknown gain {key!r}: a prefix is controller. or estimator.")
        if not block:
            if gain in both:
                raise ParameterError(f"both the controller and the estimator have a gain "
                                     f"{gain!r}: write controller.{gain} or estimator.{gain}")
            block = "controller" if gain in ctrl else "estimator" if gain in est else ""
        values = ctrl if block == "controller" else est if block == "estimator" else {}
        if gain not in values:
            raise ParameterError(
                f"unknown gain {key!r}: the {spec.controller.name!r} controller's gains are "
                f"{', '.join(ctrl) or 'none'}; the {spec.estimator.name!r} estimator's "
                f"{', '.join(est) or 'none'}")
        name = f"{block}.{gain}" if gain in both else gain
        if name in seen:
            raise ParameterError(f"gain {name} is given twice")
        seen.add(name)
        base = values[gain]
        if lim is None:
            if not (math.isfinite(base) and base > 0):
                raise ParameterError(f"{name} has baseline {base:g}, so no default bounds "
                                     f"(a decade either side); give them: {name}=LOW:HIGH")
            lim = (base / DECADE, base * DECADE)
        low, high = _check_bounds(name, *lim)
        bounds.append(Bound(name, block, gain, low, high, base))
    est_base = dict(spec.estimator_gains) if spec.estimator_gains is not None else None
    return SearchSpace(tuple(bounds), ctrl, est_base)
