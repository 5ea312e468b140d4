"""Estimators, one per module, behind one face.

Every estimator block outputs the same five signals,
``x_hat, y_hat, theta_hat, v_hat, omega_hat`` (:data:`ESTIMATE_SIGNALS`), so
swapping estimators changes one block of the diagram and nothing else.

* :mod:`.state` - :func:`state_estimator`, the plant state passed through
  (state feedback).
* :mod:`.hgo` - :func:`hgo_estimator`, the paper's full-order high-gain
  observer (Eq. 72).
* :mod:`.ehgo` - :func:`ehgo_estimator`, the extended HGO: one more state
  per channel for what the nominal model misses.
* :mod:`.ekf` - :func:`ekf_estimator`, a filterpy extended Kalman filter,
  discrete time (a sampled-data loop, :mod:`nhcontrol.sampled`).
* :mod:`.sta` - :func:`sta_estimator`, Levant's super-twisting observer
  (smoothed), added as a user would add one (``docs/extending.md``).

The model equations come from :mod:`nhcontrol.systems.wmr`; the kernels
only add the observer terms, so the compiled fast path calls them too.
"""

# in the order the registry lists them
from ...kernel import wrap_angle
from .common import *  # noqa: F401,F403
from .common import __all__ as _common
from .ehgo import *  # noqa: F401,F403
from .ehgo import __all__ as _ehgo
from .ekf import *  # noqa: F401,F403
from .ekf import __all__ as _ekf
from .hgo import *  # noqa: F401,F403
from .hgo import __all__ as _hgo
from .odometry import *  # noqa: F401,F403
from .sta import *  # noqa: F401,F403
from .sta import __all__ as _sta
from .state import *  # noqa: F401,F403
from .state import __all__ as _state

__all__ = [*_common, *_state, *_hgo, *_ehgo, *_ekf, *_sta, "wrap_angle"]
