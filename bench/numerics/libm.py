"""``libm_pow(x, y)``: the C library's ``pow`` in compiled and in plain Python code alike.

Python's ``x ** y`` on floats (and NumPy's on float64 scalars) calls the C library's
``pow``. Compiled code must get the same bits, but numba/LLVM rewrite ``x ** 2`` (and a call
named ``pow`` with exponent 2.0) into ``x * x``, which differs from glibc's ``pow`` in the last
bit for about 1 in 1,200 arguments. So compiled callers call ``pow`` through a symbol LLVM
does not know (``bench_libm_pow``); plain Python (``BENCH_NO_JIT=1``) uses ``**``.

Compiled callers are cached under a key that covers this file too (``bench._jit``), so a change
here is seen by every cached function that calls it.
"""

from __future__ import annotations

from bench._jit import JIT


def libm_pow(x: float, y: float) -> float:
    """``x ** y`` computed by the C library's ``pow`` (as Python computes it)."""
    return x**y


if JIT:  # pragma: no branch - whichever environment runs
    import ctypes
    import ctypes.util

    import llvmlite.binding as _ll
    from llvmlite import ir as _ir
    from numba.core import cgutils as _cgutils
    from numba.core import types as _types
    from numba.extending import intrinsic as _intrinsic
    from numba.extending import overload as _overload

    _libm = ctypes.CDLL(ctypes.util.find_library("m") or "libm.so.6")
    _ll.add_symbol("bench_libm_pow", ctypes.cast(_libm.pow, ctypes.c_void_p).value)

    @_intrinsic
    def _pow_call(typingctx, x, y):
        sig = _types.float64(_types.float64, _types.float64)

        def codegen(context, builder, signature, args):
            fnty = _ir.FunctionType(_ir.DoubleType(), [_ir.DoubleType(), _ir.DoubleType()])
            fn = _cgutils.get_or_insert_function(builder.module, fnty, "bench_libm_pow")
            return builder.call(fn, args)

        return sig, codegen

    @_overload(libm_pow)
    def _libm_pow_ol(x, y):
        def impl(x, y):
            return _pow_call(float(x), float(y))

        return impl
