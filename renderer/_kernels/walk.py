"""The warp kernel's walk along one ray: where it meets a box, which octree leaf holds a
point, where it leaves a leaf, a node or a cube of empty leaves, and whether it owns a
screen voxel (the inverse permutation's un-shears); numba helpers of ``raycast``.  Its numpy
twin ``raycast_ref`` samples every owned voxel, found with ``renderer.view.unpermute_table``,
and needs none of them.

Coordinates: a ray's point in data index space is ``p0 + t * dp`` per axis (t = screen z
minus the screen origin's z); a leaf ``b`` of edge ``bsize`` holds [b * bsize, (b + 1) * bsize)
along an axis, the first and last leaves extended to -inf and +inf as clamping maps the
points outside the data in (:func:`leaf_of`).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from . import helper

#: A run ends this far (in screen steps) before the ray leaves its leaf or node, so that a
#: sample on a face is tested on its own (``raycast``, :func:`march`).
RUN_EPS = 1e-7


@helper
def leaf_of(p, n, shift, nb):
    """Leaf block (edge ``1 << shift``) of a (clamped) data coordinate along one axis."""
    if p <= 0.0:
        return 0
    if p > n - 1:
        p = n - 1.0
    b = int(p) >> shift
    return b if b < nb else nb - 1


@helper
def exit_t(p0, idp, b, bsize, nb):
    """Ray parameter where p0 + t dp leaves the node b (of edge bsize) along one axis;
    ``idp`` = 1 / dp, or 0 where the ray runs parallel to the axis' faces.

    The first node extends to -inf and the last to +inf, as clamping maps those points in.
    """
    if idp > 0.0:
        if b >= nb - 1:
            return np.inf
        return ((b + 1) * bsize - p0) * idp
    if idp < 0.0:
        if b <= 0:
            return np.inf
        return (b * bsize - p0) * idp
    return np.inf


@helper
def cube_exit(p0, idp, b, d, bsize, nb):
    """Ray parameter where p0 + t dp leaves the leaves b - d + 1 .. b + d - 1 (edge
    ``bsize``) along one axis; as in :func:`exit_t`, the first and last leaves extend to
    -inf and +inf."""
    if idp > 0.0:
        if b + d >= nb:
            return np.inf
        return ((b + d) * bsize - p0) * idp
    if idp < 0.0:
        if b + 1 - d <= 0:
            return np.inf
        return ((b + 1 - d) * bsize - p0) * idp
    return np.inf


@helper
def leapable(pyr_min, pyr_max, k, acc, mip):
    """Whether node ``k`` of the pyramid (flat index; level 0 = the leaves) cannot change the
    ray's running maximum (``mip``) or minimum ``acc``."""
    if mip:
        return pyr_max[k] <= acc
    return pyr_min[k] >= acc


@helper
def march(px0, py0, pz0, idpx, idpy, idpz, bx, by, bz, bsize, nbx, nby, nbz, pyr_min, pyr_max, acc, mip, tlim):
    """Ray parameter where a MIP (``mip``) or MinIP ray that leaps leaf (bx, by, bz) stops
    leaping: it steps from leaf to neighbouring leaf through the face it leaves each one by
    (a 3-D DDA over the leaves, each exit as :func:`exit_t` computes it) while the next leaf
    cannot change ``acc`` either, and returns the exit of the last such leaf.

    It stops early, which is always safe, where the ray's exit comes within ``RUN_EPS`` of
    a second face (near an edge or a corner the neighbour across one face need not be the
    leaf the next points lie in), past ``tlim`` and at the grid's side.  Every point before
    the returned parameter (less ``RUN_EPS``) lies in a leaf that was tested."""
    tx = exit_t(px0, idpx, bx, bsize, nbx)
    ty = exit_t(py0, idpy, by, bsize, nby)
    tz = exit_t(pz0, idpz, bz, bsize, nbz)
    sx = 1 if idpx > 0.0 else -1
    sy = 1 if idpy > 0.0 else -1
    sz = 1 if idpz > 0.0 else -1
    t = min(tx, ty, tz)
    while t < tlim:
        if tx == t:
            if ty - t < RUN_EPS or tz - t < RUN_EPS:
                break
            if not leapable(pyr_min, pyr_max, (bz * nby + by) * nbx + bx + sx, acc, mip):
                break
            bx += sx
            tx = exit_t(px0, idpx, bx, bsize, nbx)
        elif ty == t:
            if tx - t < RUN_EPS or tz - t < RUN_EPS:
                break
            if not leapable(pyr_min, pyr_max, (bz * nby + by + sy) * nbx + bx, acc, mip):
                break
            by += sy
            ty = exit_t(py0, idpy, by, bsize, nby)
        else:
            if tx - t < RUN_EPS or ty - t < RUN_EPS:
                break
            if not leapable(pyr_min, pyr_max, ((bz + sz) * nby + by) * nbx + bx, acc, mip):
                break
            bz += sz
            tz = exit_t(pz0, idpz, bz, bsize, nbz)
        t = min(tx, ty, tz)
    return t


@helper
def inverse(d):
    return 1.0 / d if abs(d) > 1e-12 else 0.0


@helper
def _slab(q0, d, lo, hi, tmin, tmax, flat):
    """[tmin, tmax] cut to where q0 + t d lies in [lo, hi] (either bound may be infinite);
    a ray with d = 0 or ``|d| < flat`` counts as parallel to the slab (inside it throughout,
    or never)."""
    if d == 0.0 or abs(d) < flat:
        if q0 < lo or q0 > hi:
            return 1.0, 0.0
        return tmin, tmax
    t1 = (lo - q0) / d
    t2 = (hi - q0) / d
    if t1 > t2:
        t1, t2 = t2, t1
    return max(tmin, t1), min(tmax, t2)


@helper
def clip(virt_affine, sx, sy, blo0, blo1, blo2, bhi0, bhi1, bhi2, tmin, tmax):
    """Screen-z interval [zs, ze] (integers) where the exact virtual point of ray (sx, sy)
    lies in the box [blo, bhi] (slab method); empty when zs > ze."""
    if blo0 > bhi0 or blo1 > bhi1 or blo2 > bhi2:
        return 1, 0
    for i in range(3):
        q0 = virt_affine[i, 0] * sx + virt_affine[i, 1] * sy + virt_affine[i, 3]
        blo = blo0 if i == 0 else (blo1 if i == 1 else blo2)
        bhi = bhi0 if i == 0 else (bhi1 if i == 1 else bhi2)
        tmin, tmax = _slab(q0, virt_affine[i, 2], blo, bhi, tmin, tmax, 1e-12)
    if not (tmin <= tmax):
        return 1, 0
    return int(math.ceil(tmin)), int(math.floor(tmax))


@helper
def leaf_bounds(leaf_box, bsize, nbx, nby, nbz):
    """The data-space box of the leaves ``leaf_box`` = (x0, x1, y0, y1, z0, z1) (inclusive
    leaf indices; x1 < x0: no leaf): (xlo, xhi, ylo, yhi, zlo, zhi, whole, none), a bound
    infinite where the box reaches the grid's side; ``whole``: every bound is infinite."""
    x0, x1, y0, y1, z0, z1 = leaf_box[0], leaf_box[1], leaf_box[2], leaf_box[3], leaf_box[4], leaf_box[5]
    xlo = -np.inf if x0 <= 0 else np.float64(x0 * bsize)
    xhi = np.inf if x1 >= nbx - 1 else np.float64((x1 + 1) * bsize)
    ylo = -np.inf if y0 <= 0 else np.float64(y0 * bsize)
    yhi = np.inf if y1 >= nby - 1 else np.float64((y1 + 1) * bsize)
    zlo = -np.inf if z0 <= 0 else np.float64(z0 * bsize)
    zhi = np.inf if z1 >= nbz - 1 else np.float64((z1 + 1) * bsize)
    whole = (xlo == -np.inf and xhi == np.inf and ylo == -np.inf and yhi == np.inf
             and zlo == -np.inf and zhi == np.inf)
    return xlo, xhi, ylo, yhi, zlo, zhi, whole, x1 < x0


@helper
def box_range(inv_affine, data_off, rx, ry, leaf_box, bsize, nbx, nby, nbz, z0, z_start, z_end):
    """[z_start, z_end] cut to the screen z where the data point of the ray at (rx, ry)
    (screen x, y about the screen origin) lies in the box of the leaves ``leaf_box``
    (:func:`leaf_bounds`), one step wider at each end (so no point in the box is cut off by
    rounding); empty when z_start > z_end.  ``z0`` is the screen origin's z; the point at
    screen z is ``inv_affine @ (rx, ry, z - z0, 1) - data_off``.  The bounds are worked out
    here, per ray, so that the kernel's loops hold no registers for them."""
    xlo, xhi, ylo, yhi, zlo, zhi, _whole, none = leaf_bounds(leaf_box, bsize, nbx, nby, nbz)
    if none:
        return z_start, z_start - 1
    tlo, thi = -np.inf, np.inf
    for i in range(3):
        q0 = inv_affine[i, 0] * rx + inv_affine[i, 1] * ry + (inv_affine[i, 3] - data_off[i])
        lo = xlo if i == 0 else (ylo if i == 1 else zlo)
        hi = xhi if i == 0 else (yhi if i == 1 else zhi)
        tlo, thi = _slab(q0, inv_affine[i, 2], lo, hi, tlo, thi, 0.0)
    a = tlo + z0
    b = thi + z0
    if not (a <= b) or a > z_end + 1 or b < z_start - 1:
        return z_start, z_start - 1
    if a > z_start:
        z_start = max(z_start, int(math.floor(a)) - 1)
    if b < z_end:
        z_end = min(z_end, int(math.ceil(b)) + 1)
    return z_start, z_end


@njit(inline="always")
def _round(t):
    # np.floor stays in floating point (one roundsd); math.floor would return an int
    return np.floor(t + 0.5)


@helper
def unshear(pu, pv, a, b, flip):
    """Undo one axis rotation's three rounded shears, then its 180-degree flip."""
    pu = pu - _round(a * pv)
    pv = pv - _round(b * pu)
    pu = pu - _round(a * pv)
    if flip:
        return -pu, -pv
    return pu, pv


@helper
def owns(s, zi0, zi1, o_sz, ux, uy, ay, by, fy, ax, bx, fx, lo0, lo1, lo2, hi0, hi1, hi2):
    """Whether the ray's screen voxel at screen z ``s`` is owned: inside [zi0, zi1] for
    certain, elsewhere by the inverse permutation's two remaining un-shears."""
    if zi0 <= s <= zi1:
        return True
    qz, qx = unshear(s - o_sz, ux, ay, by, fy)
    if qx < lo0 or qx >= hi0:
        return False
    qy, qz = unshear(uy, qz, ax, bx, fx)
    return not (qy < lo1 or qy >= hi1 or qz < lo2 or qz >= hi2)
