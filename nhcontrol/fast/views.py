"""Borrowed arrays: views that hold no reference, for the compiled hot loops.

numba counts references to every array it holds: each slice ``y[0:5]``, row
``D[k]`` or argument stored in a variable increments and later decrements
its owner's count with a locked (atomic) instruction. In the closed loop's
right-hand side and the integrator's step these counts took 14 % of a
profile of the output-feedback circle (``benchmarks/perf_profile.py``), 4 %
once the arrays were borrowed. A *borrowed*
array is the same array with no owner (``meminfo`` NULL): numba's reference
counting skips it, and so it skips every slice and row taken from it.

The price is the one of a borrowed reference in C: a borrowed array must not
outlive the array it was taken from. So borrow a function's *arguments* only
(its caller holds them for the call): a borrowed local would be freed under
it as soon as numba drops the local's own reference. The generated loop
functions and the integrator borrow their arguments, and a kernel called
from them only reads or returns values; no borrowed array is stored or
handed back to Python.
"""

from llvmlite import ir
from numba import types
from numba.extending import intrinsic
from numba.np.arrayobj import make_array

__all__ = ["borrowed"]


@intrinsic
def borrowed(typingctx, arr):
    """``arr`` itself (same data, shape and strides) without a reference to its owner."""
    if not isinstance(arr, types.Array):
        return None

    def codegen(context, builder, signature, args):
        out = make_array(signature.return_type)(context, builder, args[0])
        out.meminfo = ir.Constant(out.meminfo.type, None)
        out.parent = ir.Constant(out.parent.type, None)
        return out._getvalue()

    return arr(arr), codegen
