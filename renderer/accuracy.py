"""Resampling accuracy, the seed paper's Fig. 2 measured: one-pass zoh / trilinear vs multipass.

For a volume sampled from an analytic shape (:class:`renderer.phantoms.Sphere` or
:class:`~renderer.phantoms.Cube`) and a view:

* every object voxel q is sent to its screen voxel s = Perm(q) (renderer.view.permute), and
  that sample's exact point is p = R^-1 (s - c_s) + c (renderer.view.screen_to_data);
* each method estimates the volume at p: one-pass zero-order hold (floor(p + 1/2),
  clamped), one-pass trilinear (clamp-to-edge), and multipass (the value the 1-D shear
  passes of :mod:`renderer.multipass` leave at screen voxel s);
* **point error** (Fig. 2): |estimate - shape.value(p)| summed along each ray -> an image;
* **line-integral error**: |sum of the estimates along the ray (step 1 voxel) - exact line
  integral of the shape along that ray| -> an image.  The exact integrals are analytic:
  :func:`renderer.phantoms.sphere_line_integral` for the sphere; for the cube the value
  along a line is a product of three piecewise-linear ramps, a piecewise cubic, which a
  3-point Gauss-Legendre rule integrates exactly between its breakpoints.

RMS and max are taken over the rays that carry at least one sample.  The same owned
screen voxels are used for all methods, so the comparison is of the resampling only.
numpy only.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from . import multipass
from .phantoms import Cube, Sphere, sphere_line_integral
from .view import Geometry, View, make_geometry, permute, screen_to_data

METHODS = ("zoh", "trilinear", "multipass")


def sample_zoh(vol: np.ndarray, p: np.ndarray) -> np.ndarray:
    """vol[z, y, x] at floor(p + 1/2) clamped into the volume; p [M, 3] (x, y, z)."""
    n = np.array(vol.shape[::-1])
    i = np.clip(np.floor(p + 0.5).astype(np.int64), 0, n - 1)
    return vol[i[:, 2], i[:, 1], i[:, 0]].astype(np.float64)


def sample_trilinear(vol: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Clamp-to-edge trilinear interpolation of vol[z, y, x] at p [M, 3] (x, y, z)."""
    n = np.array(vol.shape[::-1])
    d = vol.astype(np.float64)
    x = np.clip(p, 0.0, n - 1.0)
    i0 = np.minimum(np.floor(x).astype(np.int64), np.maximum(n - 2, 0))
    f = x - i0
    i1 = np.minimum(i0 + 1, n - 1)
    out = np.zeros(len(p))
    for cz in (0, 1):
        iz, wz = (i1[:, 2], f[:, 2]) if cz else (i0[:, 2], 1.0 - f[:, 2])
        for cy in (0, 1):
            iy, wy = (i1[:, 1], f[:, 1]) if cy else (i0[:, 1], 1.0 - f[:, 1])
            for cx in (0, 1):
                ix, wx = (i1[:, 0], f[:, 0]) if cx else (i0[:, 0], 1.0 - f[:, 0])
                out += wx * wy * wz * d[iz, iy, ix]
    return out


def owned_samples(geom: Geometry) -> tuple[np.ndarray, np.ndarray]:
    """(s int64 [M, 3], p float64 [M, 3]): screen voxel and exact data point of each object voxel."""
    nx, ny, nz = (int(n) for n in geom.nv)
    z, y, x = np.meshgrid(np.arange(nz), np.arange(ny), np.arange(nx), indexing="ij")
    q = np.stack([x, y, z], axis=-1).reshape(-1, 3)
    s = permute(geom, q)
    return s, screen_to_data(geom, s.astype(np.float64))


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
        if m == "zoh":
            est = sample_zoh(vol, p)
        elif m == "trilinear":
            est = sample_trilinear(vol, p)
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
