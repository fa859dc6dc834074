"""VWS (+ CS along each ray): the permutation warp of one owned box into a subframe.

The permutation decides *which* screen voxel each object voxel feeds; the sample is taken
at that screen voxel's exact reconstruction point (see :mod:`renderer.view`).  Because the
warp runs in pull form, each ray's samples are composited front to back in the same loop
(the paper's Fig. 15 "VWS/CS(partial)"), so no screen volume is ever stored.

A :class:`Subframe` is the partial image of one owned box (the whole volume or a brick):
accumulators over a window of the screen plus the first owned screen z of each ray, which
orders subframes per ray when they are merged (:mod:`renderer.composite`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ._kernels import raycast, raycast_ref, readonly, tiles, tiles_ref, variants
from ._kernels.raycast import FILTER_TRILINEAR, FILTER_ZOH
from . import normals as normals_stage
from .octree import disabled
from . import threads
from .view import Geometry

FILTERS = {"zoh": FILTER_ZOH, "trilinear": FILTER_TRILINEAR}
#: Composite rays are clipped per tile of 4 x 4 rays to where they can meet a busy leaf
#: (renderer._kernels.tiles; 4 skipped more of the head's leading empty space than 8 or 16
#: at about the same cost per frame: docs/performance.md, ninth round).
TILE_SHIFT = 2
_NO_TILES = np.zeros((0, 0), np.int32)
# The quantised gradients go to the kernel read-only, as the volume does (``readonly``): a
# render server's come from shared memory, read-only, and a writable private array would be
# another numba type, compiled again at the first shaded frame after the warm-up.
_NO_CODES = readonly(np.zeros((1, 1, 1), np.uint16))
_NO_PACKED = readonly(np.zeros((1, 1, 1), np.uint32))
_NO_SCALES = np.zeros(0, np.float64)


@dataclass
class Subframe:
    """acc float32 [rows, cols, 4]; zfirst int32 [rows, cols]; window origin (row0, col0)."""

    acc: np.ndarray
    zfirst: np.ndarray
    row0: int
    col0: int
    owned: int  # samples taken (owned screen voxels that were resampled)
    visited: int  # screen voxels whose ownership was tested
    leapt: int = 0  # screen voxels skipped by the octree
    clipped: bool = False  # over modes: acc already clipped to [0, 1] (finished, nothing to merge)

    @property
    def shape(self) -> tuple[int, int]:
        return self.acc.shape[:2]


def screen_window(geom: Geometry, lo, hi) -> tuple[int, int, int, int]:
    """(row0, col0, rows, cols) of screen pixels that rays through the box [lo, hi) can touch."""
    lo = np.asarray(lo, dtype=np.float64)
    hi = np.asarray(hi, dtype=np.float64) - 1.0
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    s = (corners - geom.cv) @ geom.R.T + geom.c_s
    m = geom.margin + 1
    c0 = max(0, int(np.floor(s[:, 0].min())) - m)
    c1 = min(int(geom.ns[0]), int(np.ceil(s[:, 0].max())) + m + 1)
    r0 = max(0, int(np.floor(s[:, 1].min())) - m)
    r1 = min(int(geom.ns[1]), int(np.ceil(s[:, 1].max())) + m + 1)
    return r0, c0, max(0, r1 - r0), max(0, c1 - c0)


def warp_composite(
    data4: np.ndarray,
    geom: Geometry,
    mode: int,
    filt: int,
    lo=None,
    hi=None,
    lut=None,
    lut_lo: float = 0.0,
    lut_scale: float = 1.0,
    shading: bool = False,
    light=None,
    lighting=None,
    ert: float = 1.0,
    window=None,
    data_off=(0, 0, 0),
    tree=None,
    backend: str = "numba",
    vtab=None,
    vbase: int = 0,
    quant=None,
    stab=None,
    acc_dtype=np.float32,
    clip: bool = False,
) -> Subframe:
    """Warp + composite the owned virtual box [lo, hi) (default: the whole volume).

    data4: [nz, ny, nx, C] (C = 4 premultiplied RGBA for pre-classification; 1 scalar or
    4 = scalar + gradient for post-classification and the projection modes), possibly a
    sub-array starting at data index ``data_off`` (x, y, z); ``tree``: an
    :class:`renderer.octree.Octree` over ``data4`` or None.  ``vtab`` float64 [V, 4]: the
    premultiplied classification of integer values ``vbase + i``, for pre-classification of
    scalar ``data4`` (C = 1) per corner; ``quant`` the :class:`renderer.normals.Quantised`
    direction codes over ``data4`` and ``stab`` float32 [N, 2] this frame's shading table per
    code (pre-classification), or the :class:`renderer.normals.Packed` gradients
    (post-classification interpolates them).  The kernel's parameters are documented in
    :func:`renderer._kernels.raycast.warp_composite`.  ``acc_dtype``: float32 for images;
    float64 where single samples are measured (renderer.accuracy).  ``clip``: the subframe is
    the finished frame (nothing is merged into it): over modes, the kernel stores the
    accumulators clipped to [0, 1] (``clip_out``; ``Subframe.clipped``), and (float32, no
    ``window``) it is the whole image, the volume's rows rendered at full width into it.
    """

    lo = np.zeros(3, np.int64) if lo is None else np.asarray(lo, dtype=np.int64)
    hi = geom.nv.astype(np.int64) if hi is None else np.asarray(hi, dtype=np.int64)
    r0, c0, rows, cols = screen_window(geom, lo, hi) if window is None else window
    image = zimage = None
    if clip and window is None and acc_dtype == np.float32:
        # The finished frame: the window's rows at the image's full width, rendered into the
        # image itself (a C-contiguous block of its rows), the other rows empty.  Finishing
        # then neither allocates the image nor copies the window into it.
        height, width = geom.image_shape
        image, zimage = np.empty((height, width, 4), np.float32), np.empty((height, width), np.int32)
        for a, empty in ((image, 0.0), (zimage, raycast.ZNONE)):
            a[:r0] = empty
            a[r0 + rows:] = empty
        c0, cols = 0, width
        acc, zf = image[r0:r0 + rows], zimage[r0:r0 + rows]  # every ray of these rows is written
    else:
        acc = np.empty((rows, cols, 4), dtype=acc_dtype)  # every ray of the window is written
        zf = np.empty((rows, cols), dtype=np.int32)
    counts = np.zeros((rows, 3), dtype=np.int64)
    use_tree = tree is not None
    if use_tree and mode in (raycast.MODE_MIP, raycast.MODE_MINIP) and not tree.ranges:
        raise ValueError("MIP / MinIP leaps need a tree with the pyramid's scalar ranges (octree.minmax)")
    t = tree if use_tree else disabled()
    vtab = np.zeros((0, 4), np.float64) if vtab is None else vtab
    grey = bool(vtab.shape[0]) and bool((vtab[:, 0] == vtab[:, 1]).all() and (vtab[:, 1] == vtab[:, 2]).all())
    stab = np.zeros((0, 2), np.float32) if stab is None else stab
    codes, gpack, gscale = _NO_CODES, _NO_PACKED, _NO_SCALES
    if isinstance(quant, normals_stage.Packed):
        if shading and mode == raycast.MODE_OVER_POST:
            gpack, gscale = readonly(quant.codes), quant.scales()
    elif quant is not None:
        codes = readonly(quant.codes)
    if lut is None:
        lut = np.zeros((2, 4), dtype=np.float32)
    # The kernel reads its small tables as float64 (no conversion per corner; the float32
    # values are exact in float64, so the results are the same): converted per frame, or
    # cached as float64 (vtab).  The shading table stays float32: it is read at
    # random by normal code, and at 512 KB instead of 1 MB it leaves more of the cache to
    # the volume (its values are float32 either way).
    lut = np.ascontiguousarray(lut, dtype=np.float64)
    stab = np.ascontiguousarray(stab, dtype=np.float32)
    light = np.zeros(3) if light is None else np.asarray(light, dtype=np.float64)
    ka, kd, ks, sh = (0.0, 0.0, 0.0, 1.0) if lighting is None else (lighting.ka, lighting.kd, lighting.ks, lighting.shininess)
    tile_lo = tile_hi = _NO_TILES
    if use_tree and rows and cols and mode in (raycast.MODE_OVER_PRE, raycast.MODE_OVER_POST):
        tile_lo, tile_hi = tile_ranges(geom, lo, hi, data_off, t, (r0, c0, rows, cols), backend)
    if rows and cols:
        args = (
            readonly(data4), np.asarray(data_off, dtype=np.float64), geom.shear_table, geom.o.astype(np.float64),
            geom.o_s.astype(np.float64), geom.inv_affine, geom.virt_affine, lo, hi, float(geom.own_margin),
            int(geom.ns[2]), int(filt), int(mode), lut, float(lut_lo), float(lut_scale), vtab, int(vbase), grey,
            codes, gpack, gscale, stab, bool(shading), light, float(ka), float(kd), float(ks), float(sh), float(ert),
            use_tree, int(t.leaf_shift), t.flag, t.hconst, t.pyr_off, t.pyr_dims, t.leaf_node, t.leaf_dist,
            t.leaf_box, TILE_SHIFT, tile_lo, tile_hi, t.pyr_min, t.pyr_max,
            int(r0), int(c0), acc, zf, counts, bool(clip), np.zeros(1, np.int64),  # the parts claim rows from it
        )
        kernel = variants.kernel_for(mode, data4.shape[3], bool(shading), gscale.shape[0] > 0)
        threads.run(backend, kernel, raycast_ref.warp_composite, args)
    clipped = bool(clip) and mode in (raycast.MODE_OVER_PRE, raycast.MODE_OVER_POST)
    if image is not None:
        acc, zf, r0, c0 = image, zimage, 0, 0
    return Subframe(acc, zf, r0, c0, int(counts[:, 0].sum()), int(counts[:, 1].sum()), int(counts[:, 2].sum()),
                    clipped=clipped)


def tile_ranges(geom: Geometry, lo, hi, data_off, tree, window, backend: str = "numba"):
    """(tile_lo, tile_hi) int32 [tiles_y, tiles_x]: per tile of ``1 << TILE_SHIFT`` rays of
    ``window`` = (row0, col0, rows, cols), the screen z range where its rays can meet a leaf
    of ``tree`` (over data starting at data index ``data_off``) that is not empty, for the
    warp of the owned virtual box [lo, hi) (:mod:`renderer._kernels.tiles`)."""
    r0, c0, rows, cols = window
    kern = tiles if backend == "numba" else tiles_ref
    fwd, pmin, pmax = kern.frame(geom.inv_affine, geom.virt_affine, geom.o_s.astype(np.float64),
                                 np.asarray(data_off, dtype=np.float64), np.asarray(lo, np.float64),
                                 np.asarray(hi, np.float64), float(geom.own_margin))
    n = (-(-int(rows) >> TILE_SHIFT), -(-int(cols) >> TILE_SHIFT))
    tile_lo = np.full(n, tiles.NONE_LO, np.int32)
    tile_hi = np.full(n, tiles.NONE_HI, np.int32)
    kern.z_ranges(tree.shell, np.array(tree.flag.shape[::-1], np.int64), int(tree.leaf_shift), fwd, pmin, pmax,
                  int(r0), int(c0), TILE_SHIFT, tile_lo, tile_hi)
    return tile_lo, tile_hi
