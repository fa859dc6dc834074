"""Numba kernel of the fused volume-warp + composite stage (VWS + CS), in pull form.

For each screen ray (sx, sy) the kernel walks the screen z-range where the ray meets the
owned virtual box grown by the permutation margin, asks the inverse permutation which
object voxel owns each screen voxel, and only if that voxel lies in the owned box [lo, hi)
(the whole volume, or one brick) resamples at the exact reconstruction point and
composites front to back.  That is the paper's push ("object voxel p sends to Perm(p)")
read backwards: both assign exactly one screen voxel to each object voxel.

Where the ownership test is not needed.  A screen voxel's owner lies no farther from the
voxel's exact virtual point, in any coordinate, than the view's bound
(``renderer.view.owner_bound``), and ``margin`` is that bound with 1/4 voxel to spare.  So
a screen voxel whose exact virtual point lies at least ``margin`` inside the owned box in
every coordinate is owned for certain; only the first and last few voxels of each ray run
the two un-shears.

Empty space, per ray.  With ``use_tree`` the ray is cut into runs of one octree leaf (edge
``1 << leaf_shift`` data voxels; a leaf's statistics cover every voxel that a sample inside
it reads).  Composite rays first start and end at the box around the leaves that are not
empty (``leaf_box``), and inside the z range of their tile of rays that can meet such a leaf
(``tile_lo``, ``tile_hi``); a ray whose tile meets no such leaf is written empty before any of its
clipping.  The leaf of a run's first sample is found exactly as for a single
sample; if the leaf can be skipped (empty, or for MIP / MinIP a maximum (minimum) that
cannot change the ray's running value) the ray climbs to the largest such node of the
pyramid and leaps to where it leaves it (composite modes: or, if that is farther, where it
leaves the cube of empty leaves around the leaf, from a per-leaf Chebyshev distance);
otherwise it samples to the exit of the leaf, or (composite modes) of the largest node all
of whose leaves are plain sampled leaves.  A MIP (MinIP) ray first takes its own sample at
the screen z where the ray before it in the row found its maximum (minimum): neighbours
peak at nearly the same depth, so the running value starts near the ray's final one and
more leaves can be leapt.  That sample is one the ray owns, so the result is the maximum
(minimum) of the same samples as without it; ``zfirst`` is still the first owned voxel.
The walk's helpers are in :mod:`renderer._kernels.walk`.  A run ends 1e-7 of a step
before the exit, so a sample on a face is re-tested on its own.  Homogeneous leaves yield
their constant.

Prefetching.  A shaded trilinear sample reads 8 corners of two arrays (the scalars and the
normal codes or packed gradients), whose next slice is rarely in the L1 yet, so it first asks
for the cell ``PREFETCH_AHEAD`` steps on (:func:`renderer._kernels.lanes.prefetch_cell`, a
hint).  Unshaded and projection rays did not gain (docs/performance.md, eighteenth round).

Data and modes (``MODE_*``); the accumulator channels of ``out[row, col, :]``:
  OVER_PRE   data [.., 4] premultiplied (r, g, b, a) per voxel, or data [.., 1] integer
             scalars classified per corner through ``vtab`` (premultiplied float32 [V, 4]
             of value ``vbase + i``; with ``shading``, each corner is shaded through the
             per-frame table ``stab[code]`` = (ambient + diffuse, specular) of its
             quantised normal ``normals[z, y, x]``) -> out = (R, G, B, A) premultiplied
  OVER_POST  data = scalar [, gx, gy, gz] -> LUT (+ shading) per sample -> out as above;
             with ``shading`` and ``gscale`` given, data is the scalar only and the gradient
             is interpolated from the corners' packed gradients ``gpack``
  MIP/MINIP  data = scalar -> out[0] = max/min, out[1] > 0 where the ray owns a voxel
  AVERAGE    data = scalar -> out[0] = sum, out[1] = sample count
``zfirst[row, col]`` is the first owned screen z of the ray (ZNONE if none), used to merge
partial images in depth order.

Several kernels come from the one source (:mod:`renderer._kernels.variants`, which also picks
one): ``warp_composite`` for the over modes, ``warp_project`` for MIP, MinIP and average, and
one for each of the hottest over-mode paths, each compiled without the others' code, all
with multiply-add contraction (:func:`renderer._kernels.threaded`).  The plain-numpy twin
is :mod:`renderer._kernels.raycast_ref` (one z-slice at a time, no clipping, no skipping, no
fused multiply-adds); the tests hold the two to 1e-6.
"""

from __future__ import annotations

import math

import numpy as np

from . import threaded
from .lanes import lut_rgba4, prefetch_cell
from .normals import PACK_EXPONENTS
from .rows import claim
from .sampling import FILTER_TRILINEAR, FILTER_ZOH, sample  # noqa: F401  (FILTER_* re-exported)
from .shading import lut_lookup, shade_factor  # noqa: F401  (lut_lookup re-exported)
from .walk import (RUN_EPS, box_range, clip, cube_exit, exit_t, inverse, leaf_bounds, leaf_of, leapable, march, owns,
                   unshear)

MODE_OVER_PRE = 0
MODE_OVER_POST = 1
MODE_MIP = 2
MODE_MINIP = 3
MODE_AVERAGE = 4

ZNONE = np.int32(2**31 - 1)

#: Compile-time constants of the kernel body below (:mod:`renderer._kernels.variants`
#: compiles it again with other values): ``PROJECTION`` True for MIP, MinIP and average,
#: False for the over modes; ``P_TABLE`` >= 0 for a kernel of one over-mode path, whose
#: mode, table mode, shading and channel count (``P_*``) become constants.
PROJECTION = False
P_TABLE, P_MODE, P_SHADING, P_CH = -1, -1, False, 0

#: How many screen steps ahead of its sample a shaded trilinear ray prefetches the cell it
#: will read there (the scalars and the normal codes or packed gradients).
PREFETCH_AHEAD = 2

#: Leaf flags of ``leaf_flag`` (uint8 [nbz, nby, nbx]).
LEAF_SAMPLE = 0
LEAF_EMPTY = 1
LEAF_HOMOGENEOUS = 2


@threaded(contract=True)
def warp_composite(
    data, data_off, table, o, o_s, inv_affine, virt_affine, lo, hi, margin, ns_z,
    filt, mode, lut, lut_lo, lut_scale, vtab, vbase, grey, normals, gpack, gscale, stab,
    shading, light, ka, kd, ks, shininess, ert,
    use_tree, leaf_shift, leaf_flag, hconst, pyr_off, pyr_dims, leaf_node, leaf_dist, leaf_box,
    tile_shift, tile_lo, tile_hi, pyr_min, pyr_max, row0, col0, out, zfirst, counts, clip_out, rowq, part, nparts,
):
    """Render this part's rows of a window of the screen: ``out[r, c]`` is screen (x = col0 + c,
    y = row0 + r); see the module docstring.  The kernel runs without the GIL, so ``nparts``
    threads can each render one part (``renderer.threads``); with ``rowq`` the parts claim
    their rows one by one from a counter they share (:mod:`renderer._kernels.rows`), else
    part ``part`` renders rows ``part, part + nparts, ...``.

    Parameters
    ----------
    data : [nz, ny, nx, C] array (any real dtype; integer for ``vtab``)
        The (sub)volume read, starting at data index ``data_off`` (x, y, z) float64 [3]; it
        must cover every reconstruction point of the owned box (renderer.bricks ensures it).
    table : float64 [3, 5]
        Shear table of the view, rows (u, v, flip, a, b) per axis rotation x, y, z.
    o, o_s : float64 [3]
        Integer origins of the virtual grid and of the screen.
    inv_affine, virt_affine : float64 [3, 4]
        Screen point -> data index (relative to o_s) and -> virtual point.
    lo, hi : int64 [3]
        The owned virtual box [lo, hi) (x, y, z).
    margin : float
        This view's bound on how far a screen voxel's owner lies from its exact virtual
        point, per coordinate (voxels; ``renderer.view.owner_bound`` plus 1/4).
    ns_z : int
        Screen depth: rays run over sz in [0, ns_z).
    filt, mode : int
        ``FILTER_*`` and ``MODE_*``: an over mode for ``warp_composite``, a projection for
        ``warp_project`` (:func:`kernel_for`); any other raises ValueError.
    lut, lut_lo, lut_scale : float64 [K, 4], float, float
        Post-classification table (value v at index (v - lut_lo) * lut_scale).
    vtab, vbase : float64 [V, 4], int
        Per-value premultiplied classification for pre-classification of integer scalars
        (``data`` with C = 1); V = 0 otherwise.
    grey : bool
        ``vtab`` has r == g == b in every row: zero-order hold reads one colour channel (the
        trilinear blend takes all four in one set of SIMD lanes either way).
    normals : uint16 [nz, ny, nx]
        Quantised normal (direction code) per voxel of ``data``, for pre-classified shading.
    gpack, gscale : uint32 [nz, ny, nx], float64 [32]
        Packed gradient per voxel of ``data`` and the weight of a mantissa per exponent
        (``renderer._kernels.normals``); gscale empty unless post-classified shading uses them.
    stab : float32 [N, 2]
        This frame's shading table per direction code (pre-classified shading per corner);
        N = 0 unless used.
    shading : bool
        Shade (post: per sample; pre with ``vtab``: per corner through ``stab``).
    light : float64 [3]; ka, kd, ks, shininess : float
        Headlight direction (object x, y, z) and Blinn-Phong coefficients.
    ert : float
        Early ray termination opacity (1 = off).
    use_tree, leaf_shift : bool, int
        Per-ray empty-space skipping over leaves of edge ``1 << leaf_shift``.
    leaf_flag : uint8 [nbz, nby, nbx]
        ``LEAF_SAMPLE`` / ``LEAF_EMPTY`` / ``LEAF_HOMOGENEOUS`` per leaf (composite modes).
    hconst : float32 [nbz, nby, nbx, 4]
        A homogeneous leaf's sample (the first ``C`` channels, or the 4 classified ones).
    pyr_off, pyr_dims : int64 [L], int64 [L, 3]
        Node pyramid over the leaves: level l (edge ``2**l`` leaves) has dims
        ``pyr_dims[l]`` (z, y, x) and starts at ``pyr_off[l]`` in the flat arrays below.
    leaf_node : int8 [nbz, nby, nbx]
        Composite modes, per leaf: ``-1 - l`` for an empty leaf (leap over its largest
        all-empty node, at level l), else the level of the largest node around it whose
        leaves are all sampled (``LEAF_SAMPLE``), or for a homogeneous leaf all homogeneous
        with its constant: a run goes on to that node's exit.
    leaf_dist : int8 [nbz, nby, nbx]
        Composite modes, per empty leaf: the Chebyshev distance d (in leaves) to the nearest
        leaf that is not empty, so the (2d - 1)^3 leaves around it are all empty (127: at
        least that far; 0 where not computed).  With d > 1 the ray leaps out of that cube
        too, wherever that takes it farther than the node.
    leaf_box : int64 [6]
        Composite modes: the leaf indices (x0, x1, y0, y1, z0, z1) of the box around every
        leaf that is not empty.  A ray starts and ends at that box (all outside it is empty).
    tile_shift, tile_lo, tile_hi : int, int32 [tiles_y, tiles_x] (twice)
        Composite modes (no tiles: shape (0, 0)): the screen z range where the rays of each
        tile of ``1 << tile_shift`` rows and columns of the window can meet a leaf that is
        not empty (:mod:`renderer._kernels.tiles`); a ray starts and ends inside it too.
    pyr_min, pyr_max : float64 [sum of level sizes]
        Scalar range per node, for the MIP / MinIP leaps.
    row0, col0 : int
        Screen origin of the window.
    out : float32 [rows, cols, 4]; zfirst : int32 [rows, cols]; counts : int64 [rows, 3]
        Accumulators, first owned z, and per row (samples taken, screen voxels visited,
        screen voxels leapt over).
    clip_out : bool
        Over modes: store each ray's accumulators clipped to [0, 1], as the finished image
        has them (the frame is this one window: nothing is merged into it afterwards, and
        no second pass over the image is needed).  Ignored by the projections.
    rowq : int64 [1] (writable, 0 before the first part starts) or [0]
        The next row to claim, shared by all ``nparts`` calls of one frame; empty: rows are
        dealt round-robin.
    part, nparts : int
        Which share of the rows this call renders: claimed from ``rowq``, or (``rowq``
        empty, or one part) ``r % nparts == part``.  Every other row of ``out``, ``zfirst``
        and ``counts`` is left as it is.
    """
    if PROJECTION != (mode == MODE_MIP or mode == MODE_MINIP or mode == MODE_AVERAGE):
        raise ValueError("mode is not one this kernel renders: see variants.kernel_for")
    if vtab.shape[1] != 4 or lut.shape[1] != 4:  # these and the checks below: reads unchecked
        raise ValueError("vtab and lut must have 4 columns (lanes reads their rows 4 apart)")
    rows, cols = out.shape[0], out.shape[1]
    ch = data.shape[3]
    nzd, nyd, nxd = data.shape[0], data.shape[1], data.shape[2]
    ax, bx, fx = table[0, 3], table[0, 4], table[0, 2] != 0.0
    ay, by, fy = table[1, 3], table[1, 4], table[1, 2] != 0.0
    az, bz, fz = table[2, 3], table[2, 4], table[2, 2] != 0.0
    table_mode = 0
    if PROJECTION:
        shading = False
    elif mode == MODE_OVER_PRE and ch == 1:
        table_mode = 1
    elif mode == MODE_OVER_POST and shading and gscale.shape[0] > 0:
        table_mode = 2
    if P_TABLE >= 0:  # one path's kernel: its arguments must take that path, then it is constant
        if mode != P_MODE or table_mode != P_TABLE or shading != P_SHADING or ch != P_CH:
            raise ValueError("these arguments take another path: see variants.kernel_for")
        mode, table_mode, shading, ch = P_MODE, P_TABLE, P_SHADING, P_CH
    shade_corners = table_mode == 1 and shading
    if table_mode == 2 and (gpack.shape[0] != nzd or gpack.shape[1] != nyd or gpack.shape[2] != nxd):
        raise ValueError("gpack must have data's shape [nz, ny, nx]")
    if shade_corners and (normals.shape[0] != nzd or normals.shape[1] != nyd or normals.shape[2] != nxd):
        raise ValueError("normals must have data's shape [nz, ny, nx]")
    if table_mode == 2 and gscale.shape[0] < PACK_EXPONENTS:
        raise ValueError("gscale must hold a weight for each of the 32 exponents")
    prefetch = filt == FILTER_TRILINEAR and (table_mode == 2 or shade_corners)
    composite = not PROJECTION
    lo0, lo1, lo2 = lo[0] - o[0], lo[1] - o[1], lo[2] - o[2]  # owned box about the origin
    hi0, hi1, hi2 = hi[0] - o[0], hi[1] - o[1], hi[2] - o[2]
    dpx, dpy, dpz = inv_affine[0, 2], inv_affine[1, 2], inv_affine[2, 2]
    nbz, nby, nbx = leaf_flag.shape[0], leaf_flag.shape[1], leaf_flag.shape[2]
    bsize = 1 << leaf_shift
    nlev = pyr_dims.shape[0]
    idpx, idpy, idpz = inverse(inv_affine[0, 2]), inverse(inv_affine[1, 2]), inverse(inv_affine[2, 2])
    zmax = ns_z - 1.0
    box_clip = use_tree and composite and not leaf_bounds(leaf_box, bsize, nbx, nby, nbz)[6]
    tile_clip = use_tree and composite and tile_lo.shape[0] > 0
    seed = PROJECTION and use_tree and (mode == MODE_MIP or mode == MODE_MINIP)
    # Rows are claimed one at a time, or dealt out round-robin: either way every part gets rows
    # from the whole window (the middle cost most).
    claiming = rowq.shape[0] > 0 and nparts > 1
    r = claim(rowq) if claiming else part
    while r < rows:
        sy = row0 + r
        n_owned = 0
        n_visit = 0
        n_leap = 0
        z_seed = -1  # screen z of the last ray's maximum (MIP) / minimum (MinIP); -1: none
        for c in range(cols):
            sx = col0 + c
            zt_lo = 0
            zt_hi = 0
            if tile_clip:
                zt_lo = np.int64(tile_lo[r >> tile_shift, c >> tile_shift])
                zt_hi = np.int64(tile_hi[r >> tile_shift, c >> tile_shift])
                if zt_lo > zt_hi:
                    # no leaf that is not empty meets this tile's rays: the ray stays empty,
                    # and none of its clipping below need be done
                    out[r, c, 0] = 0.0
                    out[r, c, 1] = 0.0
                    out[r, c, 2] = 0.0
                    out[r, c, 3] = 0.0
                    zfirst[r, c] = ZNONE
                    continue
            # the ray's screen z-range where it can own voxels (box grown by the margin) ...
            z_start, z_end = clip(virt_affine, sx, sy, lo[0] - margin, lo[1] - margin, lo[2] - margin,
                                   hi[0] - 1 + margin, hi[1] - 1 + margin, hi[2] - 1 + margin, 0.0, zmax)
            # ... and where it owns every voxel (box shrunk by the margin): no test there
            zi0, zi1 = clip(virt_affine, sx, sy, lo[0] + margin, lo[1] + margin, lo[2] + margin,
                             hi[0] - 1 - margin, hi[1] - 1 - margin, hi[2] - 1 - margin, 0.0, zmax)
            if box_clip:  # ... and where it is inside the box of the leaves that are not empty
                z_start, z_end = box_range(inv_affine, data_off, sx - o_s[0], sy - o_s[1], leaf_box, bsize, nbx, nby,
                                           nbz, o_s[2], z_start, z_end)
            if tile_clip:  # ... and where its tile's rays can meet a leaf that is not empty
                if zt_lo > z_start:
                    z_start = zt_lo
                if zt_hi < z_end:
                    z_end = zt_hi
            acc0 = 0.0
            acc1 = 0.0
            acc2 = 0.0
            acc3 = 0.0
            clear = False  # the ray's last sample was transparent (``sample``'s ``lazy``)
            if mode == MODE_MIP:
                acc0 = -np.inf
            elif mode == MODE_MINIP:
                acc0 = np.inf
            zf = ZNONE
            # inverse permutation, z-rotation step: depends on screen x, y only
            ux, uy = unshear(sx - o_s[0], sy - o_s[1], az, bz, fz)
            # reconstruction point at sz = o_s[2], in the coordinates of ``data``
            # (affine relative to the integer screen origin o_s; see renderer.view.Geometry)
            rx_ = sx - o_s[0]
            ry_ = sy - o_s[1]
            px0 = inv_affine[0, 0] * rx_ + inv_affine[0, 1] * ry_ + (inv_affine[0, 3] - data_off[0])
            py0 = inv_affine[1, 0] * rx_ + inv_affine[1, 1] * ry_ + (inv_affine[1, 3] - data_off[1])
            pz0 = inv_affine[2, 0] * rx_ + inv_affine[2, 1] * ry_ + (inv_affine[2, 3] - data_off[2])
            z_arg = -1
            sz = z_start
            seeding = False  # the first run is the seed voxel alone; the walk then starts at z_start
            if seed:
                # the first owned voxel (what the walk from an unset extreme records) ...
                for s in range(z_start, z_end + 1):
                    if owns(s, zi0, zi1, o_s[2], ux, uy, ay, by, fy, ax, bx, fx, lo0, lo1, lo2, hi0, hi1, hi2):
                        zf = s
                        break
                # ... and this ray's own voxel at the depth of the left neighbour's extreme
                if zf <= z_seed <= z_end:
                    seeding = True
                    sz = z_seed
            done = False
            while sz <= z_end and not done:
                last = z_end
                homogeneous = False
                bxl = 0
                byl = 0
                bzl = 0
                if use_tree:
                    rz_ = sz - o_s[2]
                    bxl = leaf_of(px0 + dpx * rz_, nxd, leaf_shift, nbx)
                    byl = leaf_of(py0 + dpy * rz_, nyd, leaf_shift, nby)
                    bzl = leaf_of(pz0 + dpz * rz_, nzd, leaf_shift, nbz)
                    if composite:
                        # looked up per leaf: leap over its largest all-empty node, or run on
                        # to the exit of the largest node whose leaves are all sampled
                        node = np.int64(leaf_node[bzl, byl, bxl])
                        lev = -1 - node
                        if node < 0:
                            node = lev
                    else:
                        lev = -1  # the largest node around the leaf that the ray can leap over
                        while lev + 1 < nlev:
                            l1 = lev + 1
                            k = pyr_off[l1] + ((bzl >> l1) * pyr_dims[l1, 1] + (byl >> l1)) * pyr_dims[l1, 2] + (bxl >> l1)
                            if not leapable(pyr_min, pyr_max, k, acc0, mode == MODE_MIP):
                                break
                            lev = l1
                        node = lev if lev >= 0 else 0
                    if seed and lev == 0 and not seeding:
                        # a MIP / MinIP ray that leaps one leaf: on through the next leaves
                        # as long as they cannot change its extreme either
                        t = march(px0, py0, pz0, idpx, idpy, idpz, bxl, byl, bzl, bsize, nbx, nby, nbz,
                                  pyr_min, pyr_max, acc0, mode == MODE_MIP, z_end + 1.0 - o_s[2])
                    else:
                        edge = bsize << node
                        t = exit_t(px0, idpx, bxl >> node, edge, pyr_dims[node, 2])
                        t = min(t, exit_t(py0, idpy, byl >> node, edge, pyr_dims[node, 1]))
                        t = min(t, exit_t(pz0, idpz, bzl >> node, edge, pyr_dims[node, 0]))
                    if composite and lev >= 0:
                        # an empty leaf: the cube of empty leaves around it may reach farther
                        d = np.int64(leaf_dist[bzl, byl, bxl])
                        if d > 1:
                            tc = cube_exit(px0, idpx, bxl, d, bsize, nbx)
                            tc = min(tc, cube_exit(py0, idpy, byl, d, bsize, nby))
                            tc = min(tc, cube_exit(pz0, idpz, bzl, d, bsize, nbz))
                            if tc > t:
                                t = tc
                    t += o_s[2]
                    if t - RUN_EPS < z_end + 1.0:
                        last = int(math.ceil(t - RUN_EPS)) - 1
                        if last < sz:
                            last = sz
                    if seeding:
                        last = sz
                    elif lev >= 0:
                        n_visit += 1
                        n_leap += last - sz
                        sz = last + 1
                        continue
                    if composite:
                        homogeneous = leaf_flag[bzl, byl, bxl] == LEAF_HOMOGENEOUS
                # counted per run: every voxel of the run visited and owned, less the unowned
                # ones and, where the ray stops early, the rest of the run
                n_visit += last + 1 - sz
                n_owned += last + 1 - sz
                rzf = (sz - 1) - o_s[2]  # s - o_s[2] as a float, counted (no conversion per sample)
                for s in range(sz, last + 1):
                    rzf += 1.0
                    if not owns(s, zi0, zi1, o_s[2], ux, uy, ay, by, fy, ax, bx, fx, lo0, lo1, lo2, hi0, hi1, hi2):
                        n_owned -= 1
                        continue
                    if zf == ZNONE:
                        zf = s
                    if homogeneous:
                        b0 = np.float64(hconst[bzl, byl, bxl, 0])
                        b1 = np.float64(hconst[bzl, byl, bxl, 1])
                        b2 = np.float64(hconst[bzl, byl, bxl, 2])
                        b3 = np.float64(hconst[bzl, byl, bxl, 3])
                    else:
                        rz_ = rzf
                        if prefetch:
                            ahead = rz_ + PREFETCH_AHEAD
                            qx = np.int64(px0 + dpx * ahead)
                            qy = np.int64(py0 + dpy * ahead)
                            qz = np.int64(pz0 + dpz * ahead)
                            prefetch_cell(data, qz, qy, qx)
                            if table_mode == 2:
                                prefetch_cell(gpack, qz, qy, qx)
                            else:
                                prefetch_cell(normals, qz, qy, qx)
                        b0, b1, b2, b3 = sample(data, px0 + dpx * rz_, py0 + dpy * rz_, pz0 + dpz * rz_, filt, ch,
                                                vtab, vbase, stab, normals, gpack, gscale,
                                                table_mode, shade_corners, grey, lut, lut_lo, lut_scale, clear)
                    if mode == MODE_OVER_PRE and not PROJECTION:
                        # A transparent premultiplied sample is (0, 0, 0, 0) exactly, so
                        # compositing it changes nothing; only the shaded corners' lazy order
                        # needs to know of it (and is skipped past it).  Unshaded, the sample
                        # is composited without the test, which made the loop faster
                        # (docs/performance.md, seventeenth round).
                        if shade_corners:
                            if b3 <= 0.0:
                                clear = True
                                continue
                            clear = False
                        t = 1.0 - acc3
                        acc0 += t * b0
                        acc1 += t * b1
                        acc2 += t * b2
                        acc3 += t * b3
                        if acc3 >= ert:
                            done = True
                            n_visit -= last - s
                            n_owned -= last - s
                            break
                    elif mode == MODE_OVER_POST and not PROJECTION:
                        cr, cg, cb, a = lut_rgba4(lut, lut_lo, lut_scale, b0)
                        if a <= 0.0:
                            clear = True
                            continue
                        clear = False
                        if shading:
                            f, spec = shade_factor(b1, b2, b3, light[0], light[1], light[2],
                                                   ka, kd, ks, shininess)
                            cr = min(cr * f + spec, 1.0)
                            cg = min(cg * f + spec, 1.0)
                            cb = min(cb * f + spec, 1.0)
                        t = (1.0 - acc3) * a
                        acc0 += t * cr
                        acc1 += t * cg
                        acc2 += t * cb
                        acc3 += t
                        if acc3 >= ert:
                            done = True
                            n_visit -= last - s
                            n_owned -= last - s
                            break
                    elif mode == MODE_MIP and PROJECTION:
                        acc1 += 1.0
                        if b0 > acc0:
                            acc0 = b0
                            z_arg = s
                            # a run starts only below the leaf's maximum, so only a rise can reach it
                            if use_tree and pyr_max[(bzl * nby + byl) * nbx + bxl] <= acc0:
                                n_visit -= last - s
                                n_owned -= last - s
                                break  # nothing later in this leaf can raise the maximum
                    elif mode == MODE_MINIP and PROJECTION:
                        acc1 += 1.0
                        if b0 < acc0:
                            acc0 = b0
                            z_arg = s
                            if use_tree and pyr_min[(bzl * nby + byl) * nbx + bxl] >= acc0:
                                n_visit -= last - s
                                n_owned -= last - s
                                break
                    elif PROJECTION:
                        acc0 += b0
                        acc1 += 1.0
                sz = last + 1
                if seeding:
                    seeding = False
                    sz = z_start
            if z_arg >= 0:
                z_seed = z_arg
            if clip_out and composite:
                # 0 <= acc <= 1 but for rounding; clipped as np.clip would clip the stored
                # float32 (0 and 1 are exact there, and the rounding is monotonic)
                acc0 = min(max(acc0, 0.0), 1.0)
                acc1 = min(max(acc1, 0.0), 1.0)
                acc2 = min(max(acc2, 0.0), 1.0)
                acc3 = min(max(acc3, 0.0), 1.0)
            out[r, c, 0] = acc0
            out[r, c, 1] = acc1
            out[r, c, 2] = acc2
            out[r, c, 3] = acc3
            zfirst[r, c] = zf
        counts[r, 0] += n_owned
        counts[r, 1] += n_visit
        counts[r, 2] += n_leap
        r = claim(rowq) if claiming else r + nparts
