"""Synthetic volumes with analytic definitions, for tests, benchmarks and the demo list.

Each :class:`Shape` has ``value(p)`` at data-index points ``p`` ([..., 3], x y z) and
``volume(shape_zyx)`` sampling that function at voxel centres.  Sphere and cube have a
linear edge ramp of ``width`` voxels so that their point values and line integrals are
smooth and exactly known (:func:`sphere_line_integral`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def _grid(shape_zyx):
    nz, ny, nx = shape_zyx
    z, y, x = np.meshgrid(np.arange(nz), np.arange(ny), np.arange(nx), indexing="ij")
    return np.stack([x, y, z], axis=-1).astype(np.float64)


def _centre(shape_zyx):
    return (np.array(shape_zyx[::-1], dtype=np.float64) - 1.0) / 2.0


def _ramp(edge: float, width: float, dist):
    """1 up to ``edge - width / 2``, 0 from ``edge + width / 2``, linear in between."""
    return np.clip((edge + width / 2.0 - dist) / width, 0.0, 1.0)


@dataclass(frozen=True)
class Shape:
    """An analytic density about ``centre`` (data index, x y z): :meth:`value` at data-index
    points ``p`` ([..., 3], x y z)."""

    centre: tuple[float, float, float]

    def value(self, p):
        raise NotImplementedError

    def volume(self, shape_zyx, dtype=np.float32):
        """:meth:`value` sampled at the voxel centres of a ``shape_zyx`` grid."""
        return self.value(_grid(shape_zyx)).astype(dtype)


@dataclass(frozen=True)
class Sphere(Shape):
    """Density 1 inside ``radius``, linear ramp of ``width`` across the surface, 0 outside."""

    radius: float
    width: float = 1.0

    def value(self, p):
        return _ramp(self.radius, self.width, np.linalg.norm(np.asarray(p, dtype=np.float64) - self.centre, axis=-1))


@dataclass(frozen=True)
class Cube(Shape):
    """Axis-aligned box of half-edge ``half``, product of per-axis linear edge ramps."""

    half: float
    width: float = 1.0

    def value(self, p):
        return np.prod(_ramp(self.half, self.width, np.abs(np.asarray(p, dtype=np.float64) - self.centre)), axis=-1)


def sphere(n: int = 64, radius_frac: float = 0.35, width: float = 1.0) -> tuple[np.ndarray, Sphere]:
    shp = Sphere(tuple(_centre((n, n, n))), radius_frac * n, width)
    return shp.volume((n, n, n)), shp


def cube(n: int = 64, half_frac: float = 0.25, width: float = 1.0) -> tuple[np.ndarray, Cube]:
    shp = Cube(tuple(_centre((n, n, n))), half_frac * n, width)
    return shp.volume((n, n, n)), shp


def _integral_sqrt(L, d):
    """int_0^L sqrt(d^2 + t^2) dt."""
    r = np.sqrt(d * d + L * L)
    with np.errstate(divide="ignore", invalid="ignore"):
        ash = np.where(d > 0, np.arcsinh(L / np.where(d > 0, d, 1.0)), 0.0)
    return 0.5 * (L * r + d * d * ash)


def sphere_line_integral(s: Sphere, d):
    """Exact integral of ``s.value`` along a full line at distance ``d`` from the centre."""
    d = np.abs(np.asarray(d, dtype=np.float64))
    total = 0.0
    for rr, sign in ((s.radius + s.width / 2.0, 1.0), (max(s.radius - s.width / 2.0, 0.0), -1.0)):
        L = np.sqrt(np.maximum(rr * rr - d * d, 0.0))
        total = total + sign * 2.0 * (rr * L - _integral_sqrt(L, d))
    return total / s.width


# 3-D Shepp-Logan (Kak & Slaney, modified contrast as in Toft): (A, a, b, c, x0, y0, z0, phi_deg)
_SHEPP_LOGAN = (
    (1.0, 0.69, 0.92, 0.81, 0.0, 0.0, 0.0, 0.0),
    (-0.8, 0.6624, 0.874, 0.78, 0.0, -0.0184, 0.0, 0.0),
    (-0.2, 0.11, 0.31, 0.22, 0.22, 0.0, 0.0, -18.0),
    (-0.2, 0.16, 0.41, 0.28, -0.22, 0.0, 0.0, 18.0),
    (0.1, 0.21, 0.25, 0.41, 0.0, 0.35, -0.15, 0.0),
    (0.1, 0.046, 0.046, 0.05, 0.0, 0.1, 0.25, 0.0),
    (0.1, 0.046, 0.046, 0.05, 0.0, -0.1, 0.25, 0.0),
    (0.1, 0.046, 0.023, 0.05, -0.08, -0.605, 0.0, 0.0),
    (0.1, 0.023, 0.023, 0.02, 0.0, -0.606, 0.0, 0.0),
    (0.1, 0.023, 0.046, 0.02, 0.06, -0.605, 0.0, 0.0),
)


def shepp_logan(n: int = 64) -> np.ndarray:
    """3-D Shepp-Logan head phantom, float32 in [0, 1], shape (n, n, n)."""
    g = (_grid((n, n, n)) - _centre((n, n, n))) / ((n - 1) / 2.0)
    x, y, z = g[..., 0], -g[..., 1], g[..., 2]  # y up in the phantom's own frame
    out = np.zeros((n, n, n), dtype=np.float64)
    for A, a, b, c, x0, y0, z0, phi in _SHEPP_LOGAN:
        ph = np.radians(phi)
        xr = (x - x0) * np.cos(ph) + (y - y0) * np.sin(ph)
        yr = -(x - x0) * np.sin(ph) + (y - y0) * np.cos(ph)
        out += A * (((xr / a) ** 2 + (yr / b) ** 2 + ((z - z0) / c) ** 2) <= 1.0)
    return np.clip(out, 0.0, 1.0).astype(np.float32)


def orientation_marker(n: int = 64) -> np.ndarray:
    """A small central sphere plus one blob on +x, two on +y and three on +z (uint8)."""
    c = _centre((n, n, n))
    g = _grid((n, n, n))
    out = np.zeros((n, n, n), dtype=np.float64)
    r = n * 0.06
    out = np.maximum(out, Sphere(tuple(c), n * 0.1).value(g) * 0.5)
    for axis, count in ((0, 1), (1, 2), (2, 3)):
        for k in range(count):
            p = c.copy()
            p[axis] += n * (0.3 + 0.13 * k)
            out = np.maximum(out, Sphere(tuple(p), r).value(g))
    return np.rint(out * 255).astype(np.uint8)


#: name -> builder(n) -> float32 or uint8 volume
PHANTOMS = {
    "sphere": lambda n=64: sphere(n)[0],
    "cube": lambda n=64: cube(n)[0],
    "shepp_logan": shepp_logan,
    "orientation": orientation_marker,
}
