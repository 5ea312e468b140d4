"""Tracking-error coordinates: the closed loop as a time-invariant system.

On the normal form the reference enters only through ``zr(t) = [ηr, θr,
ωr, ξ2,1r, ξ2,2r]``, and neither the WMR normal form (Eq. 60) nor the
BSMC nor the HGO depends on the heading θ = ξ1,1 except through the
difference θ − θr. For a reference whose other components are constant
(the circle: ηr = R, ωr = w, ξ2,1r = ξ2,2r = 0) the dynamics of the errors
e = z − zr(t) and ê = ẑ − zr(t) are therefore time-invariant; this module
builds them as python-control blocks, so that ``control.linearize`` and
``control.find_operating_point`` apply.

* :func:`error_plant` - the WMR in error coordinates. Its vector field is
  the normal form ``nf_rhs`` (``tests/test_wmr.py`` checks it against the
  chain rule of the plant block's ``plant_rhs``) minus żr; its outputs are
  the plant states ``x = T⁻¹(zr + e)``, so the project's sensor, estimator
  and controller blocks connect to it unchanged.
* :func:`error_observer` - any block whose state is a normal-form estimate
  (the HGO) seen from the reference: state ê = ẑ − zr, the wrapped block's
  own ``dynamics`` and ``output`` evaluated at ẑ = zr + ê.

Both read the reference signals as inputs (the project's reference block
provides them), so nothing about the path is re-typed here:
``zr = [eta_r, theta_ref, omega_ref, xi21_r, xi22_r]`` and
``żr = [omega_ref xi21_r, omega_ref, domega_r, xi22_r, dxi22_r]``.
The claim of time invariance is not assumed: :func:`time_invariance_residual`
measures it.
"""

from __future__ import annotations

from collections.abc import Sequence

import control as ct
import numpy as np

from ..blocks.references import REF_SIGNALS
from ..systems.model import BODY_SPEEDS
from ..systems.wmr import WMRModel, WMRParameters

__all__ = ["ERROR_STATES", "error_plant", "error_observer", "reference_state",
           "reference_rate", "time_invariance_residual"]

#: States of :func:`error_plant`: e = z − zr.
ERROR_STATES = ("eta_e", "e11", "e12", "e21", "e22")
_N_REF = len(REF_SIGNALS)
_R = {name: k for k, name in enumerate(REF_SIGNALS)}


def reference_state(ref: np.ndarray) -> np.ndarray:
    """Normal-form reference ``zr = [ηr, θr, ωr, ξ2,1r, ξ2,2r]`` from a reference vector."""
    return ref[[_R["eta_r"], _R["theta_ref"], _R["omega_ref"], _R["xi21_r"], _R["xi22_r"]]]


def reference_rate(ref: np.ndarray) -> np.ndarray:
    """żr from the same vector: η̇r = ωr ξ2,1r, θ̇r = ωr, then ω̇r, ξ2,2r, ξ̇2,2r."""
    return np.array([ref[_R["omega_ref"]] * ref[_R["xi21_r"]], ref[_R["omega_ref"]],
                     ref[_R["domega_r"]], ref[_R["xi22_r"]], ref[_R["dxi22_r"]]])


def error_plant(true=None, torque_inputs: Sequence[str] = ("tau_r", "tau_l"),
                name: str = "plant", model=None) -> ct.NonlinearIOSystem:
    """A system of the class in tracking-error coordinates e = T(x) − zr(t), disturbance-free.

    Parameters
    ----------
    true : WMRParameters or DerivedParameters, optional
        The plant's true parameters (default the WMR's nominal).
    torque_inputs : pair of str
        Names of the applied-torque inputs; rename them to break the loop at
        the plant input (the controller's ``tau_r, tau_l`` then go elsewhere).
    name : str
        Block name.
    model : optional
        The system's normal form (``SystemEntry.model()``: its ``nf_rhs``,
        ``state_from_normal`` and ``state_labels``); default the WMR's
        closed forms (:class:`~nhcontrol.systems.wmr.WMRModel`).

    Returns
    -------
    control.NonlinearIOSystem
        States :data:`ERROR_STATES`; inputs the two torques then
        :data:`REF_SIGNALS`; outputs the plant state (the WMR's ``x, y,
        theta, omega_r, omega_l``) at ``T⁻¹(zr + e)``, then its body speeds
        ``v, omega``, as every plant block.
    """
    model = model or WMRModel()
    p = (true or WMRParameters()).array
    no_disturbance = np.zeros(2)

    def updfcn(t, e, u, prm):
        ref = u[2:]
        z = reference_state(ref) + e
        return model.nf_rhs(z, u[:2], no_disturbance, p) - reference_rate(ref)

    states = list(model.state_labels)
    speeds = [n for n in BODY_SPEEDS if n not in states]

    def outfcn(t, e, u, prm):
        z = reference_state(u[2:]) + e
        # y2 = x cos θ + y sin θ gives ξ22 = v − ω η1, and ξ12 = ω, for every system
        # of the class in the BSMC's coordinates
        body = {"v": z[4] + z[2] * z[0], "omega": z[2]}
        return np.concatenate([model.state_from_normal(z, p), [body[n] for n in speeds]])

    return ct.nlsys(updfcn, outfcn, name=name, states=list(ERROR_STATES),
                    inputs=[*torque_inputs, *REF_SIGNALS], outputs=states + speeds)


def error_observer(block: ct.NonlinearIOSystem, input_names: Sequence[str] | None = None,
                   name: str | None = None) -> ct.NonlinearIOSystem:
    """A normal-form estimator block seen from the reference: state ê = ẑ − zr.

    Parameters
    ----------
    block : control.NonlinearIOSystem
        A block whose first five states are a normal-form estimate ``[η̂,
        ξ̂11, ξ̂12, ξ̂21, ξ̂22]`` (the HGO of
        :func:`nhcontrol.blocks.estimators.hgo_estimator`); further states
        (the extended HGO's σ̂) estimate quantities that are zero along the
        nominal reference and pass through unchanged.
    input_names : sequence of str, optional
        Rename the wrapped block's inputs (default: its own labels).
    name : str, optional
        Block name (default: the wrapped block's).

    Returns
    -------
    control.NonlinearIOSystem
        States ``<state>_e``; inputs the block's inputs then :data:`REF_SIGNALS`;
        the block's outputs.
    """
    if block.nstates < 5:
        raise ValueError(f"error_observer wraps a normal-form estimator (at least 5 states), "
                         f"got {block.nstates} states")
    n_in, extra = block.ninputs, np.zeros(block.nstates - 5)

    def shift(ref, rate=False):
        return np.concatenate([reference_rate(ref) if rate else reference_state(ref), extra])

    def updfcn(t, ehat, u, prm):
        ref = u[n_in:]
        return block.dynamics(t, shift(ref) + ehat, u[:n_in]) - shift(ref, rate=True)

    def outfcn(t, ehat, u, prm):
        return block.output(t, shift(u[n_in:]) + ehat, u[:n_in])

    return ct.nlsys(updfcn, outfcn, name=name or block.name,
                    states=[f"{s}_e" for s in block.state_labels],
                    inputs=[*(input_names or block.input_labels), *REF_SIGNALS],
                    outputs=list(block.output_labels))


def time_invariance_residual(sys: ct.NonlinearIOSystem, x: np.ndarray, u=0.0,
                             times: Sequence[float] = (0.0, 7.3, 41.0, 113.0)) -> float:
    """max over ``times`` of |f(t, x, u) − f(0, x, u)|, relative to |f(0, x, u)| + 1.

    Zero (to round-off) when the error dynamics really are time-invariant.
    """
    f0 = sys.dynamics(0.0, x, u)
    return max(float(np.max(np.abs(sys.dynamics(t, x, u) - f0))) for t in times) \
        / (1.0 + float(np.max(np.abs(f0))))
