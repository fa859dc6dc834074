"""Resampling accuracy, the seed paper's Fig. 2 measured: one-pass zoh / trilinear vs multipass.

For a volume sampled from an analytic shape (:class:`renderer.phantoms.Sphere` or
:class:`~renderer.phantoms.Cube`) and a view:

* every object voxel q is sent to its screen voxel s = Perm(q) (renderer.view.permute), and
  that sample's exact point is p = R^-1 (s - c_s) + c (renderer.view.screen_to_data);
* each method estimates the volume at p: one-pass zero-order hold and one-pass trilinear
  are **the shipped warp kernel's own samples** (:func:`kernel_samples`: the compiled
  ``renderer._kernels.raycast.warp_composite`` that renderer.warp.warp_composite runs, so
  the numbers measure what a render resamples, not a copy of the sampler), and multipass
  is the value the 1-D shear passes of :mod:`renderer.multipass` leave at screen voxel s;
* **point error** (Fig. 2): |estimate - shape.value(p)| summed along each ray -> an image;
* **line-integral error**: |sum of the estimates along the ray (step 1 voxel) - exact line
  integral of the shape along that ray| -> an image.  The exact integrals are analytic:
  :func:`renderer.phantoms.sphere_line_integral` for the sphere; for the cube the value
  along a line is a product of three piecewise-linear ramps, a piecewise cubic, which a
  3-point Gauss-Legendre rule integrates exactly between its breakpoints.

RMS and max are taken over the rays that carry at least one sample.  The same owned
screen voxels are used for all methods (the kernel's ownership is checked against
renderer.view.permute), so the comparison is of the resampling only.

How the kernel's individual samples come out of a compositing kernel: the volume is cut
into slabs one voxel thick across the object axis most aligned with the rays (the owned
box ``[lo, hi)`` of a brick), so a ray meets only a few owned voxels of a slab (at most
about 1 / |cos| + 1).  The data is premultiplied RGBA (value, 0, 0, alpha 1/2) and
composited with the over operator, which weights the m-th sample of a ray by 2^-(m-1);
early ray termination at alpha 1 - 0.75 * 2^-(i-1) stops each ray after its i-th sample, so
i calls give the prefix sums and the i-th sample is 2^(i-1) times the difference of two of
them.  The accumulator is float64 (the render path's is float32), so a sample comes back to
within a few ulps of float64.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from . import multipass
from ._kernels import raycast
from .phantoms import Cube, Sphere, sphere_line_integral
from .view import Geometry, View, make_geometry, permute, screen_to_data
from .warp import FILTERS, screen_window, warp_composite

METHODS = ("zoh", "trilinear", "multipass")


def owned_samples(geom: Geometry) -> tuple[np.ndarray, np.ndarray]:
    """(s int64 [M, 3], p float64 [M, 3]): screen voxel and exact data point of each object voxel."""
    nx, ny, nz = (int(n) for n in geom.nv)
    z, y, x = np.meshgrid(np.arange(nz), np.arange(ny), np.arange(nx), indexing="ij")
    q = np.stack([x, y, z], axis=-1).reshape(-1, 3)
    s = permute(geom, q)
    return s, screen_to_data(geom, s.astype(np.float64))


def _composite(data4: np.ndarray, geom: Geometry, filt: int, lo, hi, ert: float):
    """The shipped warp + composite kernel over the owned box [lo, hi), pre-classified
    over operator, float64 accumulators.  Returns (acc [rows, cols, 4], zfirst, window, owned).

    float64 accumulators: float32 would round each sample to 2^-24 and make exactness
    (axis-aligned views, grid-aligned cube: 1e-9) unmeasurable.
    """
    sub = warp_composite(data4, geom, raycast.MODE_OVER_PRE, filt, lo=lo, hi=hi, ert=ert, acc_dtype=np.float64)
    rows, cols = sub.shape
    return sub.acc, sub.zfirst, (sub.row0, sub.col0, rows, cols), sub.owned


def kernel_samples(vol: np.ndarray, geom: Geometry, filter_name: str, s: np.ndarray | None = None) -> np.ndarray:
    """The shipped kernel's sample (float64 [M]) at each owned screen voxel ``s`` [M, 3]
    (default: :func:`owned_samples` order), filter ``"zoh"`` or ``"trilinear"``.

    Raises RuntimeError if the kernel's ownership (which screen voxels of a ray it samples,
    how many, the first screen z) differs from renderer.view.permute's.
    """
    vol = np.asarray(vol)
    if not np.array_equal(geom.nv, np.array(vol.shape[::-1])):
        raise ValueError("kernel samples are taken on isotropic volumes (the virtual grid is the data grid)")
    filt = FILTERS[filter_name]
    nx, ny, nz = (int(n) for n in geom.nv)
    z, y, x = np.meshgrid(np.arange(nz), np.arange(ny), np.arange(nx), indexing="ij")
    q = np.stack([x, y, z], axis=-1).reshape(-1, 3)
    s_all = permute(geom, q)
    if s is not None and not np.array_equal(np.asarray(s), s_all):
        raise ValueError("s must be owned_samples(geom)[0]")
    data4 = np.zeros(vol.shape + (4,), dtype=np.float64)
    data4[..., 0] = vol
    data4[..., 3] = 0.5
    j = int(np.argmax(np.abs(geom.R[2])))  # object axis most aligned with the rays
    est = np.full(len(q), np.nan)
    for k in range(int(geom.nv[j])):
        lo = np.zeros(3, np.int64)
        hi = geom.nv.astype(np.int64).copy()
        lo[j], hi[j] = k, k + 1
        idx = np.nonzero(q[:, j] == k)[0]
        ss = s_all[idx]
        r0, c0, rows, cols = screen_window(geom, lo, hi)
        if idx.size and (ss[:, 1].min() < r0 or ss[:, 1].max() >= r0 + rows or ss[:, 0].min() < c0 or ss[:, 0].max() >= c0 + cols):
            raise RuntimeError("an owned screen voxel lies outside the brick's screen window")
        ray = (ss[:, 1] - r0) * cols + (ss[:, 0] - c0)
        order = np.lexsort((ss[:, 2], ray))  # per ray, front to back
        ray_sorted = ray[order]
        first = np.r_[True, ray_sorted[1:] != ray_sorted[:-1]]
        start = np.maximum.accumulate(np.where(first, np.arange(len(order)), 0))
        rank = np.empty(len(order), np.int64)
        rank[order] = np.arange(len(order)) - start
        n_per_ray = np.bincount(ray, minlength=rows * cols)
        zmin = np.full(rows * cols, raycast.ZNONE, np.int64)
        np.minimum.at(zmin, ray, ss[:, 2])
        prev = np.zeros(rows * cols)
        deepest = int(rank.max()) + 1 if idx.size else 0
        for i in range(1, deepest + 2):  # one call past the deepest: every ray composited whole
            acc, zf, _, owned = _composite(data4, geom, filt, lo, hi, 1.0 - 0.75 * 0.5 ** (i - 1))
            cur = acc[..., 0].reshape(-1)
            m = rank == i - 1
            est[idx[m]] = (cur[ray[m]] - prev[ray[m]]) * 2.0 ** (i - 1)
            prev = cur
        # the last call took every owned sample: its alpha is 1 - 2^-count on every ray
        got_n = np.rint(-np.log2(np.maximum(1.0 - acc[..., 3].reshape(-1), 1e-300))).astype(np.int64)
        if owned != idx.size or not np.array_equal(got_n, n_per_ray) or not np.array_equal(zf.reshape(-1).astype(np.int64), zmin):
            raise RuntimeError(f"kernel ownership differs from renderer.view.permute in slab {k} of axis {j}")
    if np.isnan(est).any():
        raise RuntimeError("some owned voxels were not sampled")
    return est


def _ray_line(geom: Geometry, sx: np.ndarray, sy: np.ndarray):
    """Point at screen z = 0 and unit direction (data index units) of the rays (sx, sy)."""
    s0 = np.stack([sx, sy, np.zeros_like(sx)], axis=-1).astype(np.float64)
    p0 = screen_to_data(geom, s0)
    d = geom.inv_affine[:, 2]
    return p0, d / np.linalg.norm(d)


_GL_X, _GL_W = np.polynomial.legendre.leggauss(3)


def cube_line_integral(cube: Cube, p0: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Exact integral of ``cube.value`` along the lines p0 + t d (|d| = 1); p0 [M, 3]."""
    c = np.asarray(cube.centre, dtype=np.float64)
    x0 = p0 - c  # [M, 3]
    levels = np.array([cube.half + cube.width / 2.0, max(cube.half - cube.width / 2.0, 0.0), 0.0])
    bps = []
    for i in range(3):
        if abs(d[i]) < 1e-15:
            continue
        for lv in levels:
            for sign in (1.0, -1.0):
                bps.append((sign * lv - x0[:, i]) / d[i])
    t = np.sort(np.stack(bps, axis=-1), axis=-1)  # [M, B], every kink of the integrand
    a, b = t[:, :-1], t[:, 1:]
    mid, half = (a + b) / 2.0, (b - a) / 2.0
    total = np.zeros(len(p0))
    for xg, wg in zip(_GL_X, _GL_W):
        tt = mid + half * xg  # [M, B-1]
        pts = p0[:, None, :] + tt[..., None] * d
        total += np.sum(wg * half * cube.value(pts), axis=-1)
    return total


def exact_line_integrals(shape, geom: Geometry, sx: np.ndarray, sy: np.ndarray) -> np.ndarray:
    """Exact integral of the shape along the screen rays (sx, sy) (isotropic unit spacing)."""
    p0, d = _ray_line(geom, np.asarray(sx), np.asarray(sy))
    if isinstance(shape, Sphere):
        r = np.asarray(shape.centre, dtype=np.float64) - p0
        perp = r - (r @ d)[:, None] * d
        return sphere_line_integral(shape, np.linalg.norm(perp, axis=-1))
    if isinstance(shape, Cube):
        return cube_line_integral(shape, p0, d)
    raise TypeError(f"no exact line integral for {type(shape).__name__}")


@dataclass
class Accuracy:
    """Error images [rows, cols] per method and their statistics."""

    geom: Geometry
    point_error: dict[str, np.ndarray]  # sum along each ray of |estimate - exact value|
    line_error: dict[str, np.ndarray]  # |sum of estimates along the ray - exact line integral|
    hit: np.ndarray  # rays with at least one sample
    stats: dict[str, dict[str, float]] = field(default_factory=dict)

    def table(self) -> str:
        head = f"{'method':10s} {'point rms':>10s} {'point max':>10s} {'line rms':>10s} {'line max':>10s} {'sample rms':>10s}"
        rows = [head]
        for m in self.point_error:
            s = self.stats[m]
            rows.append(
                f"{m:10s} {s['point_rms']:10.4f} {s['point_max']:10.4f} {s['line_rms']:10.4f} "
                f"{s['line_max']:10.4f} {s['sample_rms']:10.5f}"
            )
        return "\n".join(rows)


def measure(shape, volume: np.ndarray, view: View, methods=METHODS) -> Accuracy:
    """Fig. 2 errors of ``volume`` (sampled from ``shape``) seen from ``view``."""
    vol = np.asarray(volume)
    geom = make_geometry(vol.shape, view)
    if not np.array_equal(geom.nv, np.array(vol.shape[::-1])):
        raise ValueError("accuracy is measured on isotropic volumes")
    s, p = owned_samples(geom)
    truth = shape.value(p)
    rows, cols = geom.image_shape
    flat = s[:, 1] * cols + s[:, 0]
    count = np.bincount(flat, minlength=rows * cols).reshape(rows, cols)
    hit = count > 0
    ry, rx = np.nonzero(hit)
    exact = np.zeros((rows, cols))
    exact[ry, rx] = exact_line_integrals(shape, geom, rx, ry)
    point, line, stats = {}, {}, {}
    for m in methods:
        if m in ("zoh", "trilinear"):
            est = kernel_samples(vol, geom, m, s)
        elif m == "multipass":
            M = multipass.rotate(vol, geom)
            est = M[s[:, 2], s[:, 1], s[:, 0]]
        else:
            raise ValueError(f"unknown method {m!r}")
        err = np.abs(est - truth)
        pe = np.bincount(flat, weights=err, minlength=rows * cols).reshape(rows, cols)
        li = np.bincount(flat, weights=est, minlength=rows * cols).reshape(rows, cols)
        le = np.where(hit, np.abs(li - exact), 0.0)
        point[m], line[m] = pe, le
        stats[m] = {
            "point_rms": float(np.sqrt(np.mean(pe[hit] ** 2))),
            "point_max": float(pe.max()),
            "line_rms": float(np.sqrt(np.mean(le[hit] ** 2))),
            "line_max": float(le.max()),
            "sample_rms": float(np.sqrt(np.mean(err**2))),
        }
    return Accuracy(geom, point, line, hit, stats)
