"""Pointer access for the fused engine's kernels: calling C functions by address (the native
Pinocchio shim, and the controllers' compiled laws), reading buffers in place, and views of
the workspaces made from raw addresses.

Addresses are data, not constants baked into the code, so every kernel stays cacheable by
numba whichever controller or model it runs.
"""

from __future__ import annotations

import numba as nb
from llvmlite import ir
from numba import types
from numba.extending import intrinsic


@intrinsic
def _c_call6(typingctx, fn, a0, a1, a2, a3, a4, a5):  # noqa: ARG001 - intrinsic signature
    """Call the C function at address ``fn`` with six intptr_t arguments (the ABI of
    ``cdm_arm/plant/native/pinocchio_calls.cpp``); the address is data, so kernels stay
    cacheable."""
    sig = types.void(types.int64, types.int64, types.int64, types.int64, types.int64,
                     types.int64, types.int64)

    def codegen(context, builder, signature, args):  # noqa: ARG001
        i64 = ir.IntType(64)
        fnty = ir.FunctionType(ir.VoidType(), [i64] * 6)
        builder.call(builder.inttoptr(args[0], fnty.as_pointer()), list(args[1:]))
        return context.get_dummy_value()

    return sig, codegen


@intrinsic
def _c_read(typingctx, fn, fd, buf, count):  # noqa: ARG001 - intrinsic signature
    """``read(fd, buf, count)`` of the C library at address ``fn`` (``buf`` an address):
    the bytes read, 0 at end of file, -1 on error (EAGAIN: nothing to read)."""
    sig = types.int64(types.int64, types.int64, types.int64, types.int64)

    def codegen(context, builder, signature, args):  # noqa: ARG001
        i64, i32 = ir.IntType(64), ir.IntType(32)
        i8p = ir.IntType(8).as_pointer()
        fnty = ir.FunctionType(i64, [i32, i8p, i64])
        return builder.call(builder.inttoptr(args[0], fnty.as_pointer()),
                            [builder.trunc(args[1], i32), builder.inttoptr(args[2], i8p),
                             args[3]])

    return sig, codegen


@intrinsic
def _as_ptr(typingctx, addr):  # noqa: ARG001 - numba intrinsic signature
    """int64 address -> float64* (to read Pinocchio's Data buffers in place)."""
    sig = types.CPointer(types.float64)(types.int64)

    def codegen(context, builder, signature, args):  # noqa: ARG001
        return builder.inttoptr(args[0], context.get_value_type(types.CPointer(types.float64)))

    return sig, codegen


@nb.njit(cache=True, inline="always")
def _view(addr, size):
    return nb.carray(_as_ptr(addr), (size,))



@intrinsic
def _addr(typingctx, arr):  # noqa: ARG001 - numba intrinsic signature
    """Address (int64) of the first element of an array."""
    sig = types.int64(arr)

    def codegen(context, builder, signature, args):
        ary = context.make_array(signature.args[0])(context, builder, args[0])
        return builder.ptrtoint(ary.data, ir.IntType(64))

    return sig, codegen


@intrinsic
def _call_law(typingctx, fn, t, dt, n, p, x, a0, a1, a2, a3, a4, a5, a6, a7):  # noqa: ARG001
    """Call a compiled law at address ``fn`` (C signature ``control.law.LAW_SIGNATURE``):
    (t, dt, n, p, x) then the addresses of q, q̇, ref, env, P, X, τ, diag."""
    i64, f64 = types.int64, types.float64
    sig = types.void(i64, f64, f64, i64, i64, i64, i64, i64, i64, i64, i64, i64, i64, i64)

    def codegen(context, builder, signature, args):  # noqa: ARG001
        li64, ldbl = ir.IntType(64), ir.DoubleType()
        pd = ldbl.as_pointer()
        fnty = ir.FunctionType(ir.VoidType(), [ldbl, ldbl, li64, li64, li64] + [pd] * 8)
        ptrs = [builder.inttoptr(a, pd) for a in args[6:]]
        builder.call(builder.inttoptr(args[0], fnty.as_pointer()), list(args[1:6]) + ptrs)
        return context.get_dummy_value()

    return sig, codegen


@intrinsic
def _call_applied(typingctx, fn, n, p, x, a0, a1, a2):  # noqa: ARG001 - intrinsic signature
    """Call a compiled ``applied`` at address ``fn`` (``control.law.APPLIED_SIGNATURE``):
    (n, p, x) then the addresses of P, X, τ."""
    i64 = types.int64
    sig = types.void(i64, i64, i64, i64, i64, i64, i64)

    def codegen(context, builder, signature, args):  # noqa: ARG001
        li64 = ir.IntType(64)
        pd = ir.DoubleType().as_pointer()
        fnty = ir.FunctionType(ir.VoidType(), [li64, li64, li64] + [pd] * 3)
        ptrs = [builder.inttoptr(a, pd) for a in args[4:]]
        builder.call(builder.inttoptr(args[0], fnty.as_pointer()), list(args[1:4]) + ptrs)
        return context.get_dummy_value()

    return sig, codegen


# The views are made from raw addresses (nb.carray), not by slicing the workspace: such arrays
# carry no reference count, so passing them between kernels costs no atomic inc/decrements
# (measured: about a third of a stage kernel's time). The Engine keeps the workspace alive.
@intrinsic
def _ptr_at(typingctx, w, k):  # noqa: ARG001 - numba intrinsic signature
    """Pointer to element k of the 1-D array w (typed by w's dtype)."""
    ptr_t = types.CPointer(w.dtype)
    sig = ptr_t(w, types.int64)

    def codegen(context, builder, signature, args):
        ary = context.make_array(signature.args[0])(context, builder, args[0])
        return builder.gep(ary.data, [args[1]])

    return sig, codegen


@nb.njit(cache=True, inline="always")
def _v1(w, off, i, d0):
    return nb.carray(_ptr_at(w, off[i]), (d0,))


@nb.njit(cache=True, inline="always")
def _v2(w, off, i, d0, d1):
    return nb.carray(_ptr_at(w, off[i]), (d0, d1))


@nb.njit(cache=True, inline="always")
def _v3(w, off, i, d0, d1, d2):
    return nb.carray(_ptr_at(w, off[i]), (d0, d1, d2))


@nb.njit(cache=True, inline="always")
def _v4(w, off, i, d0, d1, d2, d3):
    return nb.carray(_ptr_at(w, off[i]), (d0, d1, d2, d3))

