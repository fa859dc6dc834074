"""Numba kernel of the fused volume-warp + composite stage (VWS + CS), in pull form.

For each screen ray (sx, sy) the kernel walks the screen z-range where the ray meets the
owned virtual box grown by the permutation margin, asks the inverse permutation which
object voxel owns each screen voxel, and only if that voxel lies in the owned box [lo, hi)
(the whole volume, or one brick) resamples at the exact reconstruction point and
composites front to back.  That is the paper's push ("object voxel p sends to Perm(p)")
read backwards: both assign exactly one screen voxel to each object voxel.

The plain-numpy twin is :mod:`renderer._kernels.raycast_ref` (one z-slice at a time); the
tests hold the two to 1e-5.

Modes (``MODE_*``) and the accumulator channels of ``out[row, col, :]``:
  OVER_PRE   data = premultiplied (r, g, b, a) per voxel -> out = (R, G, B, A) premultiplied
  OVER_POST  data = scalar [, gx, gy, gz] -> LUT (+ shading) per sample -> out as above
  MIP/MINIP  data = scalar -> out[0] = max/min, out[1] = sample count
  AVERAGE    data = scalar -> out[0] = sum, out[1] = sample count
``zfirst[row, col]`` is the first owned screen z of the ray (ZNONE if none), used to merge
partial images in depth order.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

MODE_OVER_PRE = 0
MODE_OVER_POST = 1
MODE_MIP = 2
MODE_MINIP = 3
MODE_AVERAGE = 4

FILTER_ZOH = 0
FILTER_TRILINEAR = 1

ZNONE = np.int32(2**31 - 1)


@njit(inline="always")
def _round(t):
    # np.floor stays in floating point (one roundsd); math.floor would return an int
    return np.floor(t + 0.5)


@njit(inline="always")
def _unshear(pu, pv, a, b, flip):
    """Undo one axis rotation's three rounded shears, then its 180-degree flip."""
    pu = pu - _round(a * pv)
    pv = pv - _round(b * pu)
    pu = pu - _round(a * pv)
    if flip:
        return -pu, -pv
    return pu, pv


@njit(inline="always")
def unpermute_point(table, o_s, o, sx, sy, sz):
    """Inverse permutation of one screen voxel -> integer virtual object voxel (x, y, z).

    The forward map is Rx then Ry then Rz on the planes (y, z), (z, x), (x, y); the inverse
    undoes z, then y, then x.  (The kernel inlines the same steps with the z-step hoisted
    out of the ray loop: it only involves screen x and y.)
    """
    x, y = _unshear(sx - o_s[0], sy - o_s[1], table[2, 3], table[2, 4], table[2, 2] != 0.0)
    z, x = _unshear(sz - o_s[2], x, table[1, 3], table[1, 4], table[1, 2] != 0.0)
    y, z = _unshear(y, z, table[0, 3], table[0, 4], table[0, 2] != 0.0)
    return x + o[0], y + o[1], z + o[2]


@njit(inline="always")
def _axis(x, n):
    """Clamp-to-edge cell lookup: (i0, i1, frac) with i0 <= x <= i1 inside [0, n-1]."""
    if x <= 0.0:
        return 0, 0, 0.0
    hi = n - 1
    if x >= hi:
        return hi, hi, 0.0
    i0 = int(x)  # x > 0 here, so truncation is floor
    return i0, i0 + 1, x - i0


@njit(inline="always")
def _nearest(x, n):
    if x <= 0.0:
        return 0
    i = int(x + 0.5)  # x + 0.5 > 0, so truncation is floor
    if i > n - 1:
        return n - 1
    return i


@njit(inline="always")
def sample(data, px, py, pz, filt, ch, buf, alpha_first):
    """Sample ``ch`` (1 or 4) channels of data[z, y, x, :] at data index (px, py, pz).

    ``alpha_first`` (premultiplied RGBA data): channel 3 is sampled first and, where it is
    0, the colours are not read: non-negative weights make them exactly 0 too.
    """
    nz, ny, nx = data.shape[0], data.shape[1], data.shape[2]
    if filt == FILTER_ZOH:
        ix = _nearest(px, nx)
        iy = _nearest(py, ny)
        iz = _nearest(pz, nz)
        buf[0] = data[iz, iy, ix, 0]
        if ch == 4:
            buf[1] = data[iz, iy, ix, 1]
            buf[2] = data[iz, iy, ix, 2]
            buf[3] = data[iz, iy, ix, 3]
        return
    x0, x1, fx = _axis(px, nx)
    y0, y1, fy = _axis(py, ny)
    z0, z1, fz = _axis(pz, nz)
    gx = 1.0 - fx
    w00 = (1.0 - fy) * (1.0 - fz)
    w01 = fy * (1.0 - fz)
    w10 = (1.0 - fy) * fz
    w11 = fy * fz
    if ch == 1:
        buf[0] = (
            (data[z0, y0, x0, 0] * gx + data[z0, y0, x1, 0] * fx) * w00
            + (data[z0, y1, x0, 0] * gx + data[z0, y1, x1, 0] * fx) * w01
            + (data[z1, y0, x0, 0] * gx + data[z1, y0, x1, 0] * fx) * w10
            + (data[z1, y1, x0, 0] * gx + data[z1, y1, x1, 0] * fx) * w11
        )
        return
    if alpha_first:
        buf[3] = (
            (data[z0, y0, x0, 3] * gx + data[z0, y0, x1, 3] * fx) * w00
            + (data[z0, y1, x0, 3] * gx + data[z0, y1, x1, 3] * fx) * w01
            + (data[z1, y0, x0, 3] * gx + data[z1, y0, x1, 3] * fx) * w10
            + (data[z1, y1, x0, 3] * gx + data[z1, y1, x1, 3] * fx) * w11
        )
        if buf[3] <= 0.0:
            buf[0] = 0.0
            buf[1] = 0.0
            buf[2] = 0.0
            return
        last = 3
    else:
        last = 4
    for c in range(last):
        buf[c] = (
            (data[z0, y0, x0, c] * gx + data[z0, y0, x1, c] * fx) * w00
            + (data[z0, y1, x0, c] * gx + data[z0, y1, x1, c] * fx) * w01
            + (data[z1, y0, x0, c] * gx + data[z1, y0, x1, c] * fx) * w10
            + (data[z1, y1, x0, c] * gx + data[z1, y1, x1, c] * fx) * w11
        )


@njit(inline="always")
def lut_lookup(lut, lut_lo, lut_scale, v, rgba):
    """Piecewise-linear table lookup: lut[K, 4] holds (r, g, b, a) at K equally spaced values."""
    k = lut.shape[0]
    t = (v - lut_lo) * lut_scale
    if not (t > 0.0):  # also catches NaN
        t = 0.0
    if t > k - 1:
        t = k - 1.0
    i = int(t)
    if i >= k - 1:
        i = k - 2 if k > 1 else 0
    f = t - i
    j = i + 1 if k > 1 else 0
    for c in range(4):
        rgba[c] = lut[i, c] * (1.0 - f) + lut[j, c] * f


@njit(inline="always")
def shade_factor(gx, gy, gz, lx, ly, lz, ka, kd, ks, shininess):
    """Blinn-Phong headlight (two-sided): returns (diffuse+ambient factor, specular)."""
    g2 = gx * gx + gy * gy + gz * gz
    if g2 < 1e-20:
        return ka + kd, 0.0
    inv = 1.0 / math.sqrt(g2)
    ndl = -(gx * lx + gy * ly + gz * lz) * inv  # N = -grad / |grad|
    if ndl < 0.0:
        ndl = -ndl
    spec = 0.0
    if ks > 0.0:
        spec = ks * ndl**shininess
    return ka + kd * ndl, spec


@njit(inline="always")
def _leaf(p, n, shift, nb):
    """Leaf block (edge ``1 << shift``) of a (clamped) data coordinate along one axis."""
    if p <= 0.0:
        return 0
    if p > n - 1:
        p = n - 1.0
    b = int(p) >> shift
    return b if b < nb else nb - 1


@njit(inline="always")
def _exit_t(p0, dp, b, bsize, nb):
    """Ray parameter where p0 + t dp leaves the node b (of edge bsize) along one axis.

    The first node extends to -inf and the last to +inf, as clamping maps those points in.
    """
    if dp > 1e-12:
        if b >= nb - 1:
            return np.inf
        return ((b + 1) * bsize - p0) / dp
    if dp < -1e-12:
        if b <= 0:
            return np.inf
        return (b * bsize - p0) / dp
    return np.inf


@njit(parallel=True, cache=True)
def warp_composite(
    data,
    data_off,
    table,
    o,
    o_s,
    inv_affine,
    virt_affine,
    lo,
    hi,
    margin,
    ns_z,
    filt,
    mode,
    lut,
    lut_lo,
    lut_scale,
    shading,
    light,
    ka,
    kd,
    ks,
    shininess,
    ert,
    use_tree,
    tree_empty,
    tree_off,
    tree_dims,
    leaf_size,
    homog,
    hconst,
    row0,
    col0,
    out,
    zfirst,
    counts,
):
    """Render the rays of a window of the screen: ``out[r, c]`` is screen (x = col0 + c,
    y = row0 + r); see the module docstring.

    ``data`` may be a sub-array of the volume starting at data index ``data_off`` (x, y, z);
    it must cover every reconstruction point of the owned box (renderer.bricks ensures it).
    Octree (``use_tree``): level l has dims ``tree_dims[l]`` (z, y, x) and flags
    ``tree_empty[tree_off[l]:]`` in C order, node edge ``leaf_size << l`` voxels of ``data`` (a power of two);
    a sample whose leaf is empty is skipped and the ray leaps to the exit of the largest
    empty node around it; a homogeneous leaf (``homog``) yields its constant ``hconst``.
    counts[row] += (samples taken, screen voxels visited, screen voxels leapt over).
    """
    rows, cols = out.shape[0], out.shape[1]
    ch = data.shape[3]
    nzd, nyd, nxd = data.shape[0], data.shape[1], data.shape[2]
    d0 = virt_affine[0, 2]
    d1 = virt_affine[1, 2]
    d2 = virt_affine[2, 2]
    ax, bx, fx = table[0, 3], table[0, 4], table[0, 2] != 0.0
    ay, by, fy = table[1, 3], table[1, 4], table[1, 2] != 0.0
    az, bz, fz = table[2, 3], table[2, 4], table[2, 2] != 0.0
    pre = mode == MODE_OVER_PRE
    lo0, lo1, lo2 = lo[0] - o[0], lo[1] - o[1], lo[2] - o[2]  # owned box about the origin
    hi0, hi1, hi2 = hi[0] - o[0], hi[1] - o[1], hi[2] - o[2]
    dpx, dpy, dpz = inv_affine[0, 2], inv_affine[1, 2], inv_affine[2, 2]
    nlev = tree_dims.shape[0]
    leaf_shift = 0
    while (1 << leaf_shift) < leaf_size:
        leaf_shift += 1
    for r in prange(rows):
        sy = row0 + r
        buf = np.zeros(4, dtype=np.float64)
        rgba = np.zeros(4, dtype=np.float64)
        n_owned = 0
        n_visit = 0
        n_leap = 0
        for c in range(cols):
            sx = col0 + c
            # Clip the ray to the owned virtual box grown by the margin (slab method).
            tmin = 0.0
            tmax = ns_z - 1.0
            for i in range(3):
                q0 = virt_affine[i, 0] * sx + virt_affine[i, 1] * sy + virt_affine[i, 3]
                d = d0 if i == 0 else (d1 if i == 1 else d2)
                blo = lo[i] - margin
                bhi = hi[i] - 1 + margin
                if abs(d) < 1e-12:
                    if q0 < blo or q0 > bhi:
                        tmin = 1.0
                        tmax = 0.0
                else:
                    t1 = (blo - q0) / d
                    t2 = (bhi - q0) / d
                    if t1 > t2:
                        t1, t2 = t2, t1
                    if t1 > tmin:
                        tmin = t1
                    if t2 < tmax:
                        tmax = t2
            z_start = int(math.ceil(tmin))
            z_end = int(math.floor(tmax))
            acc0 = 0.0
            acc1 = 0.0
            acc2 = 0.0
            acc3 = 0.0
            if mode == MODE_MIP:
                acc0 = -np.inf
            elif mode == MODE_MINIP:
                acc0 = np.inf
            zf = ZNONE
            # inverse permutation, z-rotation step: depends on screen x, y only
            ux, uy = _unshear(sx - o_s[0], sy - o_s[1], az, bz, fz)
            # reconstruction point at sz = 0, in the coordinates of ``data``
            # (affine relative to the integer screen origin o_s; see renderer.view.Geometry)
            rx_ = sx - o_s[0]
            ry_ = sy - o_s[1]
            px0 = inv_affine[0, 0] * rx_ + inv_affine[0, 1] * ry_ + (inv_affine[0, 3] - data_off[0])
            py0 = inv_affine[1, 0] * rx_ + inv_affine[1, 1] * ry_ + (inv_affine[1, 3] - data_off[1])
            pz0 = inv_affine[2, 0] * rx_ + inv_affine[2, 1] * ry_ + (inv_affine[2, 3] - data_off[2])
            sz = z_start
            while sz <= z_end:
                rz_ = sz - o_s[2]
                px = px0 + dpx * rz_
                py = py0 + dpy * rz_
                pz = pz0 + dpz * rz_
                homogeneous = False
                if use_tree:
                    bxl = _leaf(px, nxd, leaf_shift, tree_dims[0, 2])
                    byl = _leaf(py, nyd, leaf_shift, tree_dims[0, 1])
                    bzl = _leaf(pz, nzd, leaf_shift, tree_dims[0, 0])
                    if tree_empty[(bzl * tree_dims[0, 1] + byl) * tree_dims[0, 2] + bxl]:
                        # climb to the largest empty node, then leap to where the ray leaves it
                        lev = 0
                        while lev + 1 < nlev:
                            l1 = lev + 1
                            k = tree_off[l1] + ((bzl >> l1) * tree_dims[l1, 1] + (byl >> l1)) * tree_dims[l1, 2] + (bxl >> l1)
                            if not tree_empty[k]:
                                break
                            lev = l1
                        edge = leaf_size << lev
                        # exit parameter in units of sz - o_s[2], then back to sz
                        t = _exit_t(px0, dpx, bxl >> lev, edge, tree_dims[lev, 2])
                        t = min(t, _exit_t(py0, dpy, byl >> lev, edge, tree_dims[lev, 1]))
                        t = min(t, _exit_t(pz0, dpz, bzl >> lev, edge, tree_dims[lev, 0])) + o_s[2]
                        nxt = sz + 1
                        if t < z_end + 1.0:
                            ft = int(math.floor(t))
                            if ft > nxt:
                                nxt = ft
                        else:
                            nxt = z_end + 1
                        n_visit += 1
                        n_leap += nxt - sz
                        sz = nxt
                        continue
                    homogeneous = homog[bzl, byl, bxl] != 0
                n_visit += 1
                qz, qx = _unshear(sz - o_s[2], ux, ay, by, fy)
                if qx < lo0 or qx >= hi0:
                    sz += 1
                    continue
                qy, qz = _unshear(uy, qz, ax, bx, fx)
                if qy < lo1 or qy >= hi1 or qz < lo2 or qz >= hi2:
                    sz += 1
                    continue
                n_owned += 1
                if zf == ZNONE:
                    zf = sz
                if homogeneous:
                    for k in range(ch):
                        buf[k] = hconst[bzl, byl, bxl, k]
                else:
                    sample(data, px, py, pz, filt, ch, buf, pre)
                sz += 1
                if mode == MODE_OVER_PRE:
                    if buf[3] <= 0.0:
                        continue
                    t = 1.0 - acc3
                    acc0 += t * buf[0]
                    acc1 += t * buf[1]
                    acc2 += t * buf[2]
                    acc3 += t * buf[3]
                    if acc3 >= ert:
                        break
                elif mode == MODE_OVER_POST:
                    lut_lookup(lut, lut_lo, lut_scale, buf[0], rgba)
                    a = rgba[3]
                    if a <= 0.0:
                        continue
                    cr = rgba[0]
                    cg = rgba[1]
                    cb = rgba[2]
                    if shading:
                        f, spec = shade_factor(buf[1], buf[2], buf[3], light[0], light[1], light[2], ka, kd, ks, shininess)
                        cr = min(cr * f + spec, 1.0)
                        cg = min(cg * f + spec, 1.0)
                        cb = min(cb * f + spec, 1.0)
                    t = (1.0 - acc3) * a
                    acc0 += t * cr
                    acc1 += t * cg
                    acc2 += t * cb
                    acc3 += t
                    if acc3 >= ert:
                        break
                elif mode == MODE_MIP:
                    if buf[0] > acc0:
                        acc0 = buf[0]
                    acc1 += 1.0
                elif mode == MODE_MINIP:
                    if buf[0] < acc0:
                        acc0 = buf[0]
                    acc1 += 1.0
                else:
                    acc0 += buf[0]
                    acc1 += 1.0
            out[r, c, 0] = acc0
            out[r, c, 1] = acc1
            out[r, c, 2] = acc2
            out[r, c, 3] = acc3
            zfirst[r, c] = zf
        counts[r, 0] += n_owned
        counts[r, 1] += n_visit
        counts[r, 2] += n_leap
