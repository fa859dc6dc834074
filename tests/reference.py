"""A slow, independent reference renderer (push form), for testing renderer.pipeline.render.

Written from the seed paper's description (HPL-97-116, section 3.2, Fig. 12/13) and the
conventions in renderer/view.py's docstring, *not* from the kernels: nothing here imports
renderer._kernels or renderer.view.permute/unpermute.  What it does take from the renderer
are definitions only:

* the screen geometry numbers of renderer.view.make_geometry (ns, o, o_s, c_s, cv): the
  size and placement of the screen box are a convention, not an algorithm;
* renderer.transfer (the transfer function and its lookup *table*, whose entries define the
  classification) and renderer.volume.Volume.stats (vmin, vmax, percentiles for presets);
* renderer.gradient.gradient (tested separately against scipy.ndimage.sobel / np.gradient).

Algorithm (the paper's push form, the opposite of the kernel's pull form):

1. For every object voxel q, its screen voxel s = Perm(q - o) + o_s, where Perm is the
   9-shear rounded permutation (axis planes (y,z) for x, (z,x) for y, (x,y) for z; order x,
   y, z; angle reduced to (-180, 180]; for |theta| > 90 the flip (u,v) -> (-u,-v) and
   theta -+ 180; u += round(a v), v += round(b u), u += round(a v); a = -tan(theta/2),
   b = sin(theta), round(t) = floor(t + 0.5)).  The map is checked to be injective and to
   land inside the screen box.
2. The sample of s is taken at its exact reconstruction point R^T (s - c_s) + cv of the
   virtual grid, mapped to the data index (qv - cv) h / spacing + c (the identity for
   isotropic volumes at sampling 1), with
   scipy.ndimage.map_coordinates(order=1, mode='nearest') for trilinear and explicit
   clipped floor(p + 0.5) indexing for zero-order hold.
3. Classification: pre = classify voxels (table lookup with linear interpolation between
   table entries, colours associated), optional shading, then resample the four channels;
   post = resample the scalar (and gradient), then look up (and shade).
4. The samples are scattered into a dense screen volume (a bucket sort of each ray's samples
   by screen z) and composited front to back with the over operator; MIP / MinIP / average
   reduce the raw scalar along z.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from renderer.gradient import gradient
from renderer.params import RenderParams, coerce_inputs
from renderer.transfer import TransferFunction, preset
from renderer.view import Geometry, View, make_geometry
from renderer.volume import Volume

# --------------------------------------------------------------------------------------
# Rotation and the permutation, from the paper
# --------------------------------------------------------------------------------------

#: (axis name, u axis, v axis) in point coordinates 0 = x, 1 = y, 2 = z, in application order.
PLANES = (("x", 1, 2), ("y", 2, 0), ("z", 0, 1))


def reduce_deg(theta: float) -> float:
    """theta in degrees reduced to (-180, 180]."""
    t = math.fmod(float(theta), 360.0)
    if t > 180.0:
        t -= 360.0
    if t <= -180.0:
        t += 360.0
    return t


def cos_sin_deg(theta: float) -> tuple[float, float]:
    """cos and sin of an angle in degrees, exact at multiples of 90."""
    t = reduce_deg(theta)
    exact = {0.0: (1.0, 0.0), 90.0: (0.0, 1.0), 180.0: (-1.0, 0.0), -90.0: (0.0, -1.0)}
    if t in exact:
        return exact[t]
    return math.cos(math.radians(t)), math.sin(math.radians(t))


def rotation(rx: float, ry: float, rz: float) -> np.ndarray:
    """R = Rz @ Ry @ Rx on column vectors (x, y, z): u' = u cos - v sin, v' = u sin + v cos."""
    R = np.eye(3)
    for (_, u, v), deg in zip(PLANES, (rx, ry, rz)):
        c, s = cos_sin_deg(deg)
        m = np.eye(3)
        m[u, u], m[u, v], m[v, u], m[v, v] = c, -s, s, c
        R = m @ R
    return R


def shear_factors(theta: float) -> tuple[bool, float, float]:
    """(flip, a, b) of one axis rotation after the paper's interval switch (Fig. 13)."""
    t = reduce_deg(theta)
    flip = abs(t) > 90.0
    if flip:
        t = t - 180.0 if t > 0 else t + 180.0
    rad = math.radians(t)
    return flip, -math.tan(rad / 2.0), math.sin(rad)


def rnd(t):
    return np.floor(t + 0.5)


def perm(angles, p: np.ndarray) -> np.ndarray:
    """The rounded 9-shear permutation of integer points p [..., 3] (x, y, z) about 0."""
    p = np.array(p, dtype=np.float64, copy=True)
    for (_, u, v), deg in zip(PLANES, angles):
        flip, a, b = shear_factors(deg)
        pu, pv = p[..., u], p[..., v]
        if flip:
            pu, pv = -pu, -pv
        pu = pu + rnd(a * pv)
        pv = pv + rnd(b * pu)
        pu = pu + rnd(a * pv)
        p[..., u], p[..., v] = pu, pv
    return p


# --------------------------------------------------------------------------------------
# Resampling, classification, shading
# --------------------------------------------------------------------------------------


def trilinear(data: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Clamp-to-edge trilinear samples of data[z, y, x, C] at data points p [M, 3] (x y z)."""
    coords = np.stack([p[:, 2], p[:, 1], p[:, 0]])  # map_coordinates wants array axis order
    d = data.astype(np.float64)
    return np.stack(
        [ndimage.map_coordinates(d[..., c], coords, order=1, mode="nearest", output=np.float64) for c in range(d.shape[-1])],
        axis=-1,
    )


def nearest(data: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Zero-order hold: data at floor(p + 0.5), clipped into the volume."""
    n = np.array(data.shape[2::-1])
    i = np.clip(np.floor(p + 0.5).astype(np.int64), 0, n - 1)
    return data[i[:, 2], i[:, 1], i[:, 0]].astype(np.float64)


def lookup(lut: np.ndarray, lo: float, scale: float, v: np.ndarray) -> np.ndarray:
    """Table lookup with linear interpolation between entries, clamped to the table."""
    k = lut.shape[0]
    t = (np.asarray(v, dtype=np.float64) - lo) * scale
    t = np.clip(np.nan_to_num(t, nan=0.0), 0.0, k - 1.0)
    i = np.minimum(np.floor(t).astype(np.int64), max(k - 2, 0))
    f = (t - i)[..., None]
    j = np.minimum(i + 1, k - 1)
    L = lut.astype(np.float64)
    return L[i] * (1.0 - f) + L[j] * f


def shade_terms(g: np.ndarray, light: np.ndarray, ka, kd, ks, shininess):
    """Blinn-Phong headlight, two-sided (renderer/shade.py): (ambient+diffuse factor, specular)."""
    g2 = np.sum(g * g, axis=-1)
    flat = g2 < 1e-20
    norm = np.sqrt(np.where(flat, 1.0, g2))
    ndl = np.abs(-(g @ light) / norm)
    f = np.where(flat, ka + kd, ka + kd * ndl)
    spec = np.where(flat, 0.0, ks * ndl**shininess if ks > 0 else 0.0)
    return f, spec


# --------------------------------------------------------------------------------------
# The renderer
# --------------------------------------------------------------------------------------


@dataclass
class RefResult:
    image: np.ndarray  # float32 [rows, cols, 4], premultiplied RGBA
    geom: Geometry
    owned: int  # samples taken = virtual object voxels
    s: np.ndarray  # int64 [M, 3] screen voxel of each object voxel (x y z)
    p: np.ndarray  # float64 [M, 3] exact reconstruction points


def push_samples(geom: Geometry, R: np.ndarray):
    """Screen voxel and exact data point of every virtual object voxel.

    The virtual grid (renderer/view.py conventions) has shape geom.nv; virtual point qv maps
    to data index (qv - cv) * h / spacing + c with c = (n - 1) / 2.  For an isotropic volume
    at sampling 1 this is the identity.
    """
    nx, ny, nz = (int(k) for k in geom.nv)
    z, y, x = np.meshgrid(np.arange(nz), np.arange(ny), np.arange(nx), indexing="ij")
    q = np.stack([x, y, z], axis=-1).reshape(-1, 3).astype(np.float64)
    v = geom.view
    s = perm((v.rx, v.ry, v.rz), q - geom.o) + geom.o_s
    s = s.astype(np.int64)
    if (s < 0).any() or (s >= geom.ns).any():
        raise AssertionError("the permutation sent a voxel outside the screen box")
    key = (s[:, 2] * geom.ns[1] + s[:, 1]) * geom.ns[0] + s[:, 0]
    if np.unique(key).size != key.size:
        raise AssertionError("the permutation is not injective")
    # R^T (s - c_s) + cv, written as R^T (s - o_s) + o: the same point, since
    # c_s = o_s + R (cv - o), but exact wherever it should be (s = o_s, quarter turns), so
    # that zero-order hold breaks exact ties by floor(p + 1/2) and not by rounding noise.
    qv = (s - geom.o_s) @ R + geom.o  # row-vector form of R^T (s - o_s) + o
    n = np.array(geom.data_shape_zyx[::-1], dtype=np.float64)
    spx = np.array(geom.spacing_zyx[::-1], dtype=np.float64)
    p = (qv - geom.cv) * (geom.h / spx) + (n - 1.0) / 2.0
    return s, p


def resolve(volume: Volume, tf) -> TransferFunction:
    if isinstance(tf, TransferFunction):
        return tf
    st = volume.stats
    return preset(tf, st["vmin"], st["vmax"], st)


def render_reference(volume, params: RenderParams | None = None, **kw) -> RefResult:
    """Render like renderer.pipeline.render, by the push form (any spacing and sampling)."""
    volume, params = coerce_inputs(volume, params, kw)
    if getattr(params, "octree_threshold", 0.0) > 0.0:
        raise NotImplementedError("the reference renders the exact image (octree threshold 0)")
    data = volume.data
    vmin, vmax = float(data.min()), float(data.max())
    geom = make_geometry(data.shape, params.view, volume.spacing, params.sampling)
    R = rotation(params.rx, params.ry, params.rz)
    s, p = push_samples(geom, R)
    resample = trilinear if params.filter == "trilinear" else nearest
    light = R.T @ np.array([0.0, 0.0, -1.0])
    lk = (params.ka, params.kd, params.ks, params.shininess)

    if params.mode == "composite":
        tf = resolve(volume, params.tf)
        lut, lo, scale = tf.table(vmin, vmax, 1.0 / params.sampling)  # opacity per step
        if params.classification == "pre":
            rgba = lookup(lut, lo, scale, data)  # non-associated, [z, y, x, 4]
            a = rgba[..., 3:4]
            vox = np.concatenate([rgba[..., :3] * a, a], axis=-1)  # associated colours
            if params.shading:
                g = gradient(data, volume.spacing, params.gradient).astype(np.float64)
                f, spec = shade_terms(g, light, *lk)
                col = np.minimum(vox[..., :3] * f[..., None] + a * spec[..., None], a)
                vox = np.concatenate([np.where(a > 0, col, 0.0), a], axis=-1)
            smp = resample(vox, p)  # associated (r, g, b, a) per sample
        else:
            val = resample(data[..., None], p)[:, 0]
            rgba = lookup(lut, lo, scale, val)
            col = rgba[:, :3]
            if params.shading:
                g = resample(gradient(data, volume.spacing, params.gradient), p)
                f, spec = shade_terms(g, light, *lk)
                col = np.minimum(col * f[:, None] + spec[:, None], 1.0)
            smp = np.concatenate([col * rgba[:, 3:4], rgba[:, 3:4]], axis=-1)
        image = composite_over(smp, s, geom.ns, params.ert)
    else:
        val = resample(data[..., None], p)[:, 0]
        image = project(val, s, geom.ns, params.mode, vmin, vmax)
    return RefResult(image.astype(np.float32), geom, len(s), s, p)


def _dense(values: np.ndarray, s: np.ndarray, ns, fill: float):
    """Scatter per-sample values [M, C] into a screen volume [nz, ny, nx, C] plus a mask."""
    nx, ny, nz = (int(n) for n in ns)
    vol = np.full((nz, ny, nx, values.shape[1]), fill, dtype=np.float64)
    mask = np.zeros((nz, ny, nx), dtype=bool)
    vol[s[:, 2], s[:, 1], s[:, 0]] = values
    mask[s[:, 2], s[:, 1], s[:, 0]] = True
    return vol, mask


def composite_over(smp: np.ndarray, s: np.ndarray, ns, ert: float = 1.0) -> np.ndarray:
    """Front-to-back over of associated RGBA samples along increasing screen z."""
    vol, mask = _dense(smp, s, ns, 0.0)
    acc = np.zeros(vol.shape[1:], dtype=np.float64)
    for z in range(vol.shape[0]):
        A = acc[..., 3]
        # a sample counts while the opacity in front of it is below the termination level
        live = mask[z] & (A < ert)
        acc += np.where(live[..., None], (1.0 - A)[..., None] * vol[z], 0.0)
    return np.clip(acc, 0.0, 1.0)


def project(val: np.ndarray, s: np.ndarray, ns, mode: str, vmin: float, vmax: float) -> np.ndarray:
    """MIP / MinIP / average of the scalar along each ray; grey normalised by [vmin, vmax]."""
    fill = {"mip": -np.inf, "minip": np.inf, "average": 0.0}[mode]
    vol, mask = _dense(val[:, None], s, ns, fill)
    vol = vol[..., 0]
    count = mask.sum(axis=0)
    hit = count > 0
    if mode == "mip":
        r = vol.max(axis=0)
    elif mode == "minip":
        r = vol.min(axis=0)
    else:
        r = vol.sum(axis=0) / np.maximum(count, 1)
    span = vmax - vmin if vmax > vmin else 1.0
    g = np.where(hit, np.clip((np.where(hit, r, vmin) - vmin) / span, 0.0, 1.0), 0.0)
    return np.stack([g, g, g, hit.astype(np.float64)], axis=-1)
