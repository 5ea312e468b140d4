"""The (2,0) wheeled mobile robot of the paper's Section 7 as a symbolic description.

The matrices below are the paper's Eqs. 56–59 with the minus signs that the
text extraction lost restored; :class:`~nhcontrol.systems.nonholonomic.NonholonomicSystem`
reduces them generically, which makes this description an independent check
of the closed-form kernels in :mod:`nhcontrol.systems.wmr`.
"""

from __future__ import annotations

import sympy as sp

from .nonholonomic import NonholonomicSystem
from .wmr import PARAMETER_NAMES, WMRParameters

__all__ = ["wmr_description"]


def wmr_description() -> NonholonomicSystem:
    """The differential-drive WMR: q = [x, y, θ], ϖ = [ϖr, ϖl], params (r, m, L, d, I).

    Outputs y1 = θ, y2 = x cos θ + y sin θ and internal coordinate
    η = x sin θ − y cos θ (= J(q) q) are the defaults of its
    :meth:`~NonholonomicSystem.normal_form`, so that ``T(x)`` is
    ``[eta, xi11, xi12, xi21, xi22]`` as in the kernels.

    Returns
    -------
    NonholonomicSystem
    """
    x, y, th = sp.symbols("x y theta", real=True)
    xd, yd, thd = sp.symbols("x_dot y_dot theta_dot", real=True)
    r, m, L, d, inertia = params = sp.symbols(PARAMETER_NAMES, positive=True)
    c, s = sp.cos(th), sp.sin(th)
    return NonholonomicSystem(
        q=(x, y, th), qdot=(xd, yd, thd),
        J=[[s, -c, 0]],
        S=[[c, 0], [s, 0], [0, 1]],
        Q=sp.Rational(1, 2) * sp.Matrix([[r, r], [r / L, -r / L]]),
        M=[[m, 0, m * d * s], [0, m, -m * d * c], [m * d * s, -m * d * c, inertia]],
        V=[[0, 0, m * d * thd * c], [0, 0, m * d * thd * s], [0, 0, 0]],
        B=sp.Matrix([[c, c], [s, s], [L, -L]]) / r,
        params=params,
        varpi=sp.symbols("omega_r omega_l", real=True),
        outputs=[th, x * c + y * s],
        internal=[x * s - y * c],
        nominal=WMRParameters().array,
        name="WMR (2,0)",
    )
