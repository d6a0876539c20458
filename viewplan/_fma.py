"""``fma(a, b, c)``: ``a * b + c`` rounded once, inside numba kernels.

LLVM's ``llvm.fma.f64``: the processor's fused multiply-add where it has one, a correctly
rounded software routine where it has not, so the value is the same on every machine.  (The
kernels that use it keep their sums in their own files: numba's cache of a kernel is renewed
when its own file changes, not when a function it inlines from another file does.)
"""

from __future__ import annotations

from llvmlite import ir
from numba import types
from numba.extending import intrinsic

__all__ = ["fma"]


@intrinsic
def fma(typingctx, a, b, c):  # pragma: no cover - compiled
    """``a * b + c`` with one rounding (float64 arguments)."""
    sig = types.float64(types.float64, types.float64, types.float64)

    def codegen(context, builder, signature, args):
        d = ir.DoubleType()
        fn = builder.module.declare_intrinsic("llvm.fma", [d], fnty=ir.FunctionType(d, [d, d, d]))
        return builder.call(fn, args)

    return sig, codegen
