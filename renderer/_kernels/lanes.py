"""Four-lane (SIMD) device functions of the warp kernel: the trilinear blend of the four
channels of eight corners at once.

A pre-classified sample reads each of its 8 corners' (r, g, b, a): a row of the per-value
table ``vtab`` [V, 4] (integer scalars; shaded per corner or not), or a voxel of a stored
[nz, ny, nx, 4] RGBA volume.  Written per channel, that is 32 scalar loads and 4 x 19
scalar flops; numba compiles with LLVM's SLP vectorizer off, so it stays scalar.  Here each
corner is one 256-bit load (a <4 x double>; float32 or integer rows are widened), and the
blend is 19 vector operations on the four channels together.  Post-classified shading blends
the scalar and its packed gradient (``renderer._kernels.normals``) in one set of lanes too,
the word unpacked by vector shifts and masks, its mantissas made doubles by or-ing them into
2**52's bits (no integer-to-float conversion).  (The LUT's interpolation, and the gradient
while it was looked up per direction code, took as long as the scalar code:
docs/performance.md, tenth round.)

One hint lives here too, for the same reason (LLVM IR that numba does not expose):
:func:`prefetch_cell` asks for the cache lines of the cell a later sample reads.

Every lane does exactly the scalar operations of :func:`tri` in the same order (no
reassociation: plain IEEE ``fmul`` / ``fadd`` in LLVM IR), so a channel comes out bit for
bit as the scalar blend gives it, compiled alike.  Inside the warp kernels, which are
compiled with multiply-add contraction (``renderer._kernels.threaded``), numba marks these
operations contractible too, and LLVM may fuse a product into the add that takes it: one
rounding instead of two, within an ulp.  With ``NUMBA_DISABLE_JIT=1`` the same names are
plain-Python functions that do the scalar arithmetic.

Corner order throughout: d[z y x] = 000, 001, 010, 011, 100, 101, 110, 111; weights as
:func:`tri` takes them: ``gx = 1 - fx``, ``w00 = (1 - fy)(1 - fz)``, ``w01 = fy (1 - fz)``,
``w10 = (1 - fy) fz``, ``w11 = fy fz``.
"""

from __future__ import annotations

import numpy as np
from llvmlite import ir
from numba import config, njit, types
from numba.core import cgutils
from numba.extending import intrinsic

from .normals import PACK_EXP_SHIFT, PACK_MANT, PACK_MASK, PACK_SHIFTS
from .normals_ref import unpack
from .shading import lut_at


def tri(d000, d001, d010, d011, d100, d101, d110, d111, gx, fx, w00, w01, w10, w11):
    """Trilinear blend of the 8 corners d[z y x] (scalars or arrays).  This is the one
    order of operations every sampling path uses, so they agree bit for bit: the kernels
    through ``sampling._tri`` (this function compiled), the lanes below op for op, and their
    Python fallbacks by calling it."""
    return (d000 * gx + d001 * fx) * w00 + (d010 * gx + d011 * fx) * w01 + (d100 * gx + d101 * fx) * w10 + (
        d110 * gx + d111 * fx
    ) * w11


class _Vec:
    """IR helpers for <4 x double> work inside one intrinsic's codegen."""

    def __init__(self, context, builder):
        self.context, self.b = context, builder
        self.v4 = ir.VectorType(ir.DoubleType(), 4)
        self.i32 = ir.IntType(32)

    def row(self, aryty, aryval, *index):
        """Row ``index`` (all but the last axis) of a numeric array whose last axis has at least
        4 entries: its channels 0-3 as <4 x double> (converted as numba converts a scalar of
        that dtype to float64).  One vector load from a C-contiguous array; four scalar loads
        from any other layout (a brick's view), whose channels need not be adjacent.

        A C-contiguous table (2-D) must have exactly 4 columns (the kernel checks): its row k
        starts at element 4 k, a shift, where the general address multiplies k by the
        table's width on every corner's critical path (the multiplier is a single port)."""
        ary = self.context.make_array(aryty)(self.context, self.b, aryval)
        shape, strides = cgutils.unpack_tuple(self.b, ary.shape), cgutils.unpack_tuple(self.b, ary.strides)
        elt = self.context.get_data_type(aryty.dtype)
        velt = ir.VectorType(elt, 4)

        def ptr(c):
            return cgutils.get_item_pointer2(self.context, self.b, ary.data, shape, strides, aryty.layout,
                                             [*index, self.context.get_constant(types.intp, c)])

        if aryty.layout == "C" and aryty.ndim == 2:
            k4 = self.b.shl(index[0], ir.Constant(index[0].type, 2))
            vec = self.b.load(self.b.bitcast(self.b.gep(ary.data, [k4]), velt.as_pointer()),
                              align=aryty.dtype.bitwidth // 8)
        elif aryty.layout == "C":
            vec = self.b.load(self.b.bitcast(ptr(0), velt.as_pointer()), align=aryty.dtype.bitwidth // 8)
        else:
            vec = ir.Constant(velt, ir.Undefined)
            for c in range(4):
                vec = self.b.insert_element(vec, self.b.load(ptr(c)), ir.Constant(self.i32, c))
        return self._widen(aryty, vec)

    def value_row(self, aryty, aryval, vbase, v, vty):
        """Row ``v - vbase`` of a table (``v`` a stored integer value of numba type ``vty``,
        ``vbase`` intp) as ``row`` gives it.  In a C-contiguous table the row starts at byte
        (data - vbase * rowbytes) + v * rowbytes: the first term is the same for every corner
        and sample, so LLVM computes it once outside the loops, and no subtraction is left per
        corner."""
        vi = self.context.cast(self.b, v, vty, types.intp)
        if not (aryty.layout == "C" and aryty.ndim == 2):
            return self.row(aryty, aryval, self.b.sub(vi, vbase))
        ptr = self._value_ptr(aryty, aryval, vbase, vi, 4)
        return self._widen(aryty, self.b.load(ptr, align=aryty.dtype.bitwidth // 8))

    def value_alpha(self, aryty, aryval, vbase, v, vty):
        """Channel 3 of row ``v - vbase`` (as ``value_row``), as float64."""
        vi = self.context.cast(self.b, v, vty, types.intp)
        if not (aryty.layout == "C" and aryty.ndim == 2):
            x = self.item(aryty, aryval, self.b.sub(vi, vbase), self.context.get_constant(types.intp, 3))
        else:
            x = self.b.load(self._value_ptr(aryty, aryval, vbase, vi, 1, 3))
        return self.context.cast(self.b, x, aryty.dtype, types.float64)

    def _value_ptr(self, aryty, aryval, vbase, vi, lanes, channel=0):
        i64 = ir.IntType(64)
        ary = self.context.make_array(aryty)(self.context, self.b, aryval)
        elt = self.context.get_data_type(aryty.dtype)
        size = aryty.dtype.bitwidth // 8
        rowbytes = ir.Constant(i64, 4 * size)
        base = self.b.sub(self.b.ptrtoint(ary.data, i64), self.b.mul(vbase, rowbytes))
        at = self.b.add(base, self.b.add(self.b.mul(vi, rowbytes), ir.Constant(i64, channel * size)))
        return self.b.inttoptr(at, (ir.VectorType(elt, lanes) if lanes > 1 else elt).as_pointer())

    def _widen(self, aryty, vec):
        if aryty.dtype == types.float64:
            return vec
        if isinstance(aryty.dtype, types.Float):
            return self.b.fpext(vec, self.v4)
        if aryty.dtype.signed:
            return self.b.sitofp(vec, self.v4)
        return self.b.uitofp(vec, self.v4)

    def item(self, aryty, aryval, *index):
        """Element ``index`` of an array, as stored (no conversion)."""
        ary = self.context.make_array(aryty)(self.context, self.b, aryval)
        shape, strides = cgutils.unpack_tuple(self.b, ary.shape), cgutils.unpack_tuple(self.b, ary.strides)
        return self.b.load(cgutils.get_item_pointer2(self.context, self.b, ary.data, shape, strides, aryty.layout,
                                                     list(index)))

    def splat(self, x):
        u = self.b.insert_element(ir.Constant(self.v4, ir.Undefined), x, ir.Constant(self.i32, 0))
        return self.b.shuffle_vector(u, ir.Constant(self.v4, ir.Undefined), ir.Constant(ir.VectorType(self.i32, 4), [0] * 4))

    def blend(self, d, gx, fx, w00, w01, w10, w11, lanes: bool = True):
        """:func:`tri` lane by lane over the 8 corner vectors ``d``, or (``lanes`` False)
        over 8 float64 scalars."""
        b = self.b
        lift = self.splat if lanes else (lambda x: x)
        sgx, sfx = lift(gx), lift(fx)

        def pair(p, q, w):
            return b.fmul(b.fadd(b.fmul(p, sgx), b.fmul(q, sfx)), lift(w))

        acc = b.fadd(pair(d[0], d[1], w00), pair(d[2], d[3], w01))
        acc = b.fadd(acc, pair(d[4], d[5], w10))
        return b.fadd(acc, pair(d[6], d[7], w11))

    def lane(self, v, i):
        return self.b.extract_element(v, ir.Constant(self.i32, i))

    def with_lane3(self, v, w):
        """v with lane 3 taken from w."""
        return self.b.shuffle_vector(v, w, ir.Constant(ir.VectorType(self.i32, 4), [0, 1, 2, 7]))

    def tuple4(self, sig, v):
        return self.context.make_tuple(self.b, sig.return_type, [self.lane(v, i) for i in range(4)])


def _table(tab, ndim=2):
    return isinstance(tab, types.Array) and tab.ndim == ndim and isinstance(tab.dtype, (types.Float, types.Integer))


def _intp(context, builder, signature, args, i):
    return context.cast(builder, args[i], signature.args[i], types.intp)


def _values(context, builder, signature, args, first):
    """The intp ``vbase`` at ``args[first]`` and the 8 (value, numba type) pairs after it."""
    vb = _intp(context, builder, signature, args, first)
    return vb, [(args[first + 1 + i], signature.args[first + 1 + i]) for i in range(8)]


@intrinsic
def _blend_rows(typingctx, tab, vbase, k0, k1, k2, k3, k4, k5, k6, k7, gx, fx, w00, w01, w10, w11):
    if not _table(tab):
        return None
    sig = types.UniTuple(types.float64, 4)(tab, vbase, k0, k1, k2, k3, k4, k5, k6, k7, gx, fx, w00, w01, w10, w11)

    def codegen(context, builder, signature, args):
        v = _Vec(context, builder)
        vb, values = _values(context, builder, signature, args, 1)
        rows = [v.value_row(signature.args[0], args[0], vb, x, xty) for x, xty in values]
        return v.tuple4(signature, v.blend(rows, *args[10:16]))

    return sig, codegen


@intrinsic
def _blend_alpha(typingctx, tab, vbase, k0, k1, k2, k3, k4, k5, k6, k7, gx, fx, w00, w01, w10, w11):
    if not _table(tab):
        return None
    sig = types.float64(tab, vbase, k0, k1, k2, k3, k4, k5, k6, k7, gx, fx, w00, w01, w10, w11)

    def codegen(context, builder, signature, args):
        v = _Vec(context, builder)
        vb, values = _values(context, builder, signature, args, 1)
        d = [v.value_alpha(signature.args[0], args[0], vb, x, xty) for x, xty in values]
        return v.blend(d, *args[10:16], lanes=False)

    return sig, codegen


@intrinsic
def _blend_voxels(typingctx, data, z0, z1, y0, y1, x0, x1, gx, fx, w00, w01, w10, w11):
    if not _table(data, 4):
        return None
    sig = types.UniTuple(types.float64, 4)(data, z0, z1, y0, y1, x0, x1, gx, fx, w00, w01, w10, w11)

    def codegen(context, builder, signature, args):
        v = _Vec(context, builder)
        z, y, x = ((_intp(context, builder, signature, args, i), _intp(context, builder, signature, args, i + 1))
                   for i in (1, 3, 5))
        rows = [v.row(signature.args[0], args[0], z[i], y[j], x[k]) for i in (0, 1) for j in (0, 1) for k in (0, 1)]
        return v.tuple4(signature, v.blend(rows, *args[7:13]))

    return sig, codegen


@intrinsic
def _blend_shaded_rows(typingctx, tab, vbase, k0, k1, k2, k3, k4, k5, k6, k7, f0, f1, f2, f3, f4, f5, f6, f7,
                       s0, s1, s2, s3, s4, s5, s6, s7, gx, fx, w00, w01, w10, w11):
    if not _table(tab):
        return None
    sig = types.UniTuple(types.float64, 4)(tab, vbase, k0, k1, k2, k3, k4, k5, k6, k7, f0, f1, f2, f3, f4, f5, f6,
                                           f7, s0, s1, s2, s3, s4, s5, s6, s7, gx, fx, w00, w01, w10, w11)

    def codegen(context, builder, signature, args):
        v = _Vec(context, builder)
        vb, values = _values(context, builder, signature, args, 1)
        corners = []
        for i, (x, xty) in enumerate(values):
            row = v.value_row(signature.args[0], args[0], vb, x, xty)
            a = v.splat(v.lane(row, 3))
            c = builder.fadd(builder.fmul(row, v.splat(args[10 + i])), builder.fmul(a, v.splat(args[18 + i])))
            c = builder.select(builder.fcmp_ordered("<", c, a), c, a)
            corners.append(v.with_lane3(c, row))
        return v.tuple4(signature, v.blend(corners, *args[26:32]))

    return sig, codegen


def _packed(tab):
    return isinstance(tab, types.Array) and tab.ndim == 3 and tab.dtype == types.uint32


@intrinsic
def _blend_packed(typingctx, data, gpack, gscale, z0, z1, y0, y1, x0, x1, gx, fx, w00, w01, w10, w11):
    if not (_table(data, 4) and _packed(gpack) and _table(gscale, 1) and gscale.dtype == types.float64):
        return None
    sig = types.UniTuple(types.float64, 4)(data, gpack, gscale, z0, z1, y0, y1, x0, x1, gx, fx, w00, w01, w10, w11)

    def codegen(context, builder, signature, args):
        v = _Vec(context, builder)
        i32, i64 = v.i32, ir.IntType(64)
        v4i = ir.VectorType(i32, 4)
        v4l = ir.VectorType(i64, 4)
        shifts = ir.Constant(v4l, [0, *PACK_SHIFTS])  # lane 0 is the scalar's
        masks = ir.Constant(v4l, [0] + [PACK_MASK] * 3)
        # a mantissa field M < 2**52 or'ed into 2**52's bits is the double 2**52 + M exactly:
        # less 2**52 + 255 it is m, with no integer-to-float conversion
        magic = ir.Constant(v4l, [0x4330000000000000] * 4)
        bias = ir.Constant(v.v4, [2.0**52] + [2.0**52 + PACK_MANT] * 3)
        z, y, x = ((_intp(context, builder, signature, args, i), _intp(context, builder, signature, args, i + 1))
                   for i in (3, 5, 7))
        zero = context.get_constant(types.intp, 0)
        dty = signature.args[0].dtype
        corners = []
        for i in (0, 1):
            for j in (0, 1):
                for k in (0, 1):
                    val = context.cast(builder, v.item(signature.args[0], args[0], z[i], y[j], x[k], zero), dty,
                                       types.float64)
                    w = v.item(signature.args[1], args[1], z[i], y[j], x[k])
                    e = builder.zext(builder.lshr(w, ir.Constant(i32, PACK_EXP_SHIFT)), i64)
                    scale = v.item(signature.args[2], args[2], e)
                    wl = builder.zext(w, i64)
                    wv = builder.shuffle_vector(builder.insert_element(ir.Constant(v4l, ir.Undefined), wl,
                                                                       ir.Constant(i32, 0)),
                                                ir.Constant(v4l, ir.Undefined), ir.Constant(v4i, [0] * 4))
                    m = builder.or_(builder.and_(builder.lshr(wv, shifts), masks), magic)
                    g = builder.fmul(builder.fsub(builder.bitcast(m, v.v4), bias), v.splat(scale))
                    corners.append(builder.insert_element(g, val, ir.Constant(i32, 0)))
        return v.tuple4(signature, v.blend(corners, *args[9:15]))

    return sig, codegen


@intrinsic
def _blend_pair(typingctx, tab, i, j, g, f):
    if not _table(tab):
        return None
    sig = types.UniTuple(types.float64, 4)(tab, i, j, g, f)

    def codegen(context, builder, signature, args):
        v = _Vec(context, builder)
        ri = v.row(signature.args[0], args[0], _intp(context, builder, signature, args, 1))
        rj = v.row(signature.args[0], args[0], _intp(context, builder, signature, args, 2))
        b = builder
        return v.tuple4(signature, b.fadd(b.fmul(ri, v.splat(args[3])), b.fmul(rj, v.splat(args[4]))))

    return sig, codegen


@intrinsic
def _prefetch_cell(typingctx, arr, z, y, x):
    if not (isinstance(arr, types.Array) and arr.ndim in (3, 4)):
        return None
    sig = types.void(arr, z, y, x)

    def codegen(context, builder, signature, args):
        ary = context.make_array(signature.args[0])(context, builder, args[0])
        strides = cgutils.unpack_tuple(builder, ary.strides)
        i64, i32 = ir.IntType(64), ir.IntType(32)
        i8p = ir.IntType(8).as_pointer()
        zi, yi, xi = (context.cast(builder, args[i], signature.args[i], types.intp) for i in (1, 2, 3))
        off = builder.add(builder.add(builder.mul(zi, strides[0]), builder.mul(yi, strides[1])),
                          builder.mul(xi, strides[2]))
        at = builder.add(builder.ptrtoint(ary.data, i64), off)
        # llvm.prefetch(address, read, locality 3 (keep in every level), data cache)
        fn = cgutils.get_or_insert_function(builder.module, ir.FunctionType(ir.VoidType(), [i8p, i32, i32, i32]),
                                            "llvm.prefetch.p0i8")
        for step in (0, strides[1], strides[0], builder.add(strides[0], strides[1])):
            p = builder.inttoptr(at if step == 0 else builder.add(at, step), i8p)
            builder.call(fn, [p, ir.Constant(i32, 0), ir.Constant(i32, 3), ir.Constant(i32, 1)])
        return context.get_dummy_value()

    return sig, codegen


def _py_rows(tab, vbase, values):
    """The float64 rows ``value - vbase`` of ``tab`` (channels 0-3), one per value."""
    return [np.asarray(tab[int(k) - vbase, :4], dtype=np.float64) for k in values]


def _py_blend_rows(tab, vbase, k0, k1, k2, k3, k4, k5, k6, k7, gx, fx, w00, w01, w10, w11):
    """``blend_rows``: (c0, c1, c2, c3) float64, channels 0-3 of the rows ``k - vbase`` of
    ``tab`` [V, 4] (k0..k7: the 8 corners' stored integer values, in corner order) blended with
    the weights.  (Any C >= 4 here and in a non-contiguous view; the compiled version reads a
    C-contiguous table's rows 4 apart: ``_Vec.value_row``.)"""
    rows = _py_rows(tab, vbase, (k0, k1, k2, k3, k4, k5, k6, k7))
    return tuple(float(c) for c in tri(*rows, gx, fx, w00, w01, w10, w11))


def _py_blend_alpha(tab, vbase, k0, k1, k2, k3, k4, k5, k6, k7, gx, fx, w00, w01, w10, w11):
    """``blend_alpha``: channel 3 of ``blend_rows`` alone (the scalar blend of the corners'
    alphas), float64."""
    rows = _py_rows(tab, vbase, (k0, k1, k2, k3, k4, k5, k6, k7))
    return float(tri(*(r[3] for r in rows), gx, fx, w00, w01, w10, w11))


def _py_blend_voxels(data, z0, z1, y0, y1, x0, x1, gx, fx, w00, w01, w10, w11):
    """``blend_voxels``: (c0, c1, c2, c3) float64, channels 0-3 of the 8 voxels
    ``data[z, y, x]`` (z in (z0, z1), y in (y0, y1), x in (x0, x1); data [nz, ny, nx, C >= 4])
    blended with the weights."""
    rows = [np.asarray(data[z, y, x, :4], dtype=np.float64) for z in (z0, z1) for y in (y0, y1) for x in (x0, x1)]
    return tuple(float(c) for c in tri(*rows, gx, fx, w00, w01, w10, w11))


def _py_blend_shaded_rows(tab, vbase, k0, k1, k2, k3, k4, k5, k6, k7, f0, f1, f2, f3, f4, f5, f6, f7,
                          s0, s1, s2, s3, s4, s5, s6, s7, gx, fx, w00, w01, w10, w11):
    """``blend_shaded_rows``: as ``blend_rows`` for premultiplied rows (r, g, b, a) shaded per
    corner first: corner i's colour is ``min(c f_i + a s_i, a)`` per channel (f: ambient +
    diffuse, s: specular, from the frame's table of its normal code), its alpha unchanged."""
    corners = []
    for row, f, s in zip(_py_rows(tab, vbase, (k0, k1, k2, k3, k4, k5, k6, k7)), (f0, f1, f2, f3, f4, f5, f6, f7),
                         (s0, s1, s2, s3, s4, s5, s6, s7)):
        a = row[3]
        c = row * f + a * s
        c = np.where(c < a, c, a)
        c[3] = a
        corners.append(c)
    return tuple(float(c) for c in tri(*corners, gx, fx, w00, w01, w10, w11))


def _py_blend_packed(data, gpack, gscale, z0, z1, y0, y1, x0, x1, gx, fx, w00, w01, w10, w11):
    """``blend_packed``: (v, gx, gy, gz) float64, the scalar ``data[z, y, x, 0]`` and the
    gradient unpacked from ``gpack[z, y, x]`` (uint32 words, ``gscale`` float64 [32] the
    weight per exponent: renderer._kernels.normals) of the 8 corners, blended together."""
    rows = [np.concatenate([[float(data[z, y, x, 0])], unpack(gpack[z, y, x], gscale)])
            for z in (z0, z1) for y in (y0, y1) for x in (x0, x1)]
    return tuple(float(c) for c in tri(*rows, gx, fx, w00, w01, w10, w11))


def _py_blend_pair(tab, i, j, g, f):
    """``blend_pair``: (c0, c1, c2, c3) float64, ``tab[i, c] * g + tab[j, c] * f`` for the
    channels 0-3 of rows i and j of ``tab`` [K, 4] (a table lookup between two rows; the
    same contract as ``blend_rows``)."""
    return tuple(float(tab[i, c]) * g + float(tab[j, c]) * f for c in range(4))


def _py_prefetch_cell(arr, z, y, x):
    """``prefetch_cell``: ask the CPU to bring into its caches the lines of the four rows
    ``arr[z, y, x]``, ``arr[z, y + 1, x]``, ``arr[z + 1, y, x]`` and ``arr[z + 1, y + 1, x]``
    (a 3-D array, or channel 0 of a 4-D one), the cell a later trilinear sample reads.  A
    hint only: it changes no value, and indices outside the array are harmless (a prefetch
    never faults).  Without the JIT it does nothing."""
    return None


if config.DISABLE_JIT:
    blend_rows, blend_alpha, blend_voxels = _py_blend_rows, _py_blend_alpha, _py_blend_voxels
    blend_shaded_rows, blend_packed = _py_blend_shaded_rows, _py_blend_packed
    prefetch_cell, blend_pair = _py_prefetch_cell, _py_blend_pair
else:
    blend_rows, blend_alpha, blend_voxels = _blend_rows, _blend_alpha, _blend_voxels
    blend_shaded_rows, blend_packed = _blend_shaded_rows, _blend_packed
    prefetch_cell, blend_pair = _prefetch_cell, _blend_pair


@njit(inline="always")
def lut_rgba4(lut, lut_lo, lut_scale, v):
    """:func:`renderer._kernels.shading.lut_rgba` for a C-contiguous [K, 4] table (the warp
    kernel checks), its two rows blended in SIMD lanes (:func:`blend_pair`): the same bits,
    with two vector loads instead of eight and no multiply by the table's width."""
    i, j, g, f = lut_at(lut, lut_lo, lut_scale, v)
    return blend_pair(lut, i, j, g, f)
