"""C99 export of the digital controller and observer (``nhcontrol export c``).

:func:`export_c` writes ``nhcontrol_ctrl.h/.c``, an example ``main.c``, a README
fragment and a stored measurement sequence; the C is translated from the toolbox's
kernels by :mod:`nhcontrol.export.cgen`. ``docs/export.md`` has the interface and the
processor-in-the-loop figures.
"""

from .cgen import CModule, TranslationError
from .module import (
    supported_controllers,
    supported_estimators,
    CExport,
    ExportError,
    build_module,
    export_c,
    export_spec,
)

__all__ = ["export_c", "export_spec", "build_module", "CExport", "ExportError", "CModule",
           "TranslationError", "supported_controllers",
           "supported_estimators"]
