"""The multipass baseline: rotate the volume by successive 1-D linear-interpolation shears.

This is the resampling of shear-warp / EM-Cube style renderers, kept as a yardstick for the
one-pass resampling of the permutation warp (seed paper, Fig. 2).  The same decomposition
as the permutation is used (renderer/view.py): per axis rotation the optional exact flip
``(u, v) -> (-u, -v)`` and the three shears ``u += a v; v += b u; u += a v`` with
``a = -tan(theta/2)``, ``b = sin(theta)``, but with real-valued offsets: every shear is a
1-D resampling of each line along ``u`` (or ``v``) by linear interpolation, so each pass
blurs and aliases a little, and the passes compound.

Coordinates.  The work volume is a dense array indexed ``[x, y, z]`` (point order) whose
index ``k`` along axis ``i`` stands for the point ``k + org[i]`` relative to the volume
centre ``cv``.  A shear along ``u`` writes a new lattice along ``u`` only; its offset
(``org[u] mod 1``) is free, and the last shear along each axis puts it on the screen
lattice (``s - c_s``), so that after the nine shears screen voxel ``s`` holds the
multipass estimate of the volume at its exact point ``R^T (s - c_s) + cv``.  Where the
shears are integral (multiples of 90 degrees) every pass then moves whole voxels and the
result is exact.

Outside the volume the data are taken as zero (the usual convention of shear-warp: the
empty space around the volume).  Each pass writes every output voxel that any input voxel
can reach (the interpolation support grown by one voxel either side), and trims exact-zero
borders afterwards, so no pass ever clips: the sum of all voxels is preserved by every
pass (a 1-D linear resampling at unit spacing preserves the sum), which the tests check.
For points within radius ``r`` of the centre the first shear of a rotation reaches
``|u + a v| <= r sqrt(1 + a^2) <= r sqrt(2)`` (the other two end on the rotated point, within
``r``), and the support grows by at most a voxel per pass, so the work arrays stay near
``2 (r sqrt(2) + 9)`` voxels per axis; they are allocated from the data, not from that bound.

numpy only.  Isotropic volumes with the virtual grid equal to the data grid (sampling 1).
"""

from __future__ import annotations

import math

import numpy as np

from .view import Geometry

__all__ = ["rotate", "rotate_volume", "inside_mask", "composite_z", "project_z", "render"]


def _plan(geom: Geometry):
    """The op list [("flip", u, v) | ("shear", axis, other, factor)], in order."""
    ops = []
    for u, v, flip, a, b in geom.shear_table:
        u, v = int(u), int(v)
        if flip:
            ops.append(("flip", u, v, 0.0))
        if a != 0.0 or b != 0.0:
            ops.append(("shear", u, v, float(a)))
            ops.append(("shear", v, u, float(b)))
            ops.append(("shear", u, v, float(a)))
    return ops


def _trim(w: np.ndarray, org: np.ndarray):
    """Drop exact-zero border planes (lossless), updating the origin."""
    nz = np.any(w != 0, axis=-1)  # over channels
    if not nz.any():
        return w[:1, :1, :1], org
    sl = []
    org = org.copy()
    for ax in range(3):
        other = tuple(a for a in range(3) if a != ax)
        idx = np.flatnonzero(np.any(nz, axis=other))
        sl.append(slice(idx[0], idx[-1] + 1))
        org[ax] += idx[0]
    return w[tuple(sl)], org


def _shear(w: np.ndarray, org: np.ndarray, u: int, v: int, a: float, offset: float):
    """Resample every line along u: out(u', v, .) = in(u' - a v, v, .), linear interpolation.

    The output lattice along u has points ``k + org'`` with ``org' = offset (mod 1)``.
    """
    n_u, n_v = w.shape[u], w.shape[v]
    vc = org[v] + np.arange(n_v)  # v coordinates of the lines
    shift = a * vc
    lo = org[u] + shift.min() - 1.0
    hi = org[u] + n_u - 1 + shift.max() + 1.0
    new_org = offset + math.floor(lo - offset)
    n_out = int(math.ceil(hi - new_org)) + 1
    wt = np.moveaxis(w, (v, u), (-2, -1))  # [other axis, C, v, u]: gather along the last axis
    pad = np.zeros(wt.shape[:-1] + (n_u + 2,), dtype=wt.dtype)
    pad[..., 1:-1] = wt
    uo = new_org + np.arange(n_out)  # output u coordinates
    x = uo[None, :] - shift[:, None] - org[u]  # source index, [v, u']
    i0 = np.floor(x)
    f = x - i0
    i0 = i0.astype(np.int64)
    j0 = np.clip(i0 + 1, 0, n_u + 1)  # +1: padding
    j1 = np.clip(i0 + 2, 0, n_u + 1)
    rows = np.arange(n_v)[:, None]
    out = pad[..., rows, j0] * (1.0 - f) + pad[..., rows, j1] * f  # [..., v, u']
    out = np.moveaxis(out, (-2, -1), (v, u))
    org = org.copy()
    org[u] = new_org
    return out, org


def _flip(w: np.ndarray, org: np.ndarray, u: int, v: int):
    """Exact (u, v) -> (-u, -v): reverse both axes; index k now stands for -(k' + org)."""
    org = org.copy()
    for ax in (u, v):
        org[ax] = -(org[ax] + w.shape[ax] - 1)
    return np.flip(w, axis=(u, v)), org


def rotate_volume(data: np.ndarray, geom: Geometry, trim: bool = True):
    """Multipass rotation of ``data[z, y, x(, C)]`` into a screen-lattice work volume.

    Returns ``(w, s0)``: ``w[x, y, z, C]`` float64 and the screen voxel ``s0`` (x, y, z) of
    ``w[0, 0, 0]``; nothing is cropped (every nonzero value of the rotated volume is kept).
    """
    if data.ndim not in (3, 4):
        raise ValueError("data must be [z, y, x] or [z, y, x, C]")
    nv = np.array(data.shape[:3][::-1])
    if not np.array_equal(nv, geom.nv) or len(set(geom.spacing_zyx)) != 1:
        raise ValueError("multipass resampling needs an isotropic volume at sampling 1")
    d = np.asarray(data, dtype=np.float64)
    if d.ndim == 3:
        d = d[..., None]
    w = np.ascontiguousarray(np.transpose(d, (2, 1, 0, 3)))  # [x, y, z, C]
    org = -geom.cv.astype(np.float64)  # index 0 is the point -cv relative to the centre
    # screen lattice: point s - c_s, i.e. offset -c_s (mod 1) per axis
    target = np.mod(-geom.c_s, 1.0)
    ops = _plan(geom)
    last = {}
    for k, op in enumerate(ops):
        if op[0] == "shear":
            last[op[1]] = k
    for k, op in enumerate(ops):
        if op[0] == "flip":
            w, org = _flip(w, org, op[1], op[2])
            continue
        _, u, v, fac = op
        if last.get(u) == k:
            # the flips after this shear negate the offset; pre-compensate
            nflip = sum(1 for o in ops[k + 1:] if o[0] == "flip" and u in (o[1], o[2]))
            offset = target[u] if nflip % 2 == 0 else np.mod(-target[u], 1.0)
        else:
            offset = np.mod(org[u] + fac * org[v], 1.0)  # keeps integral shears exact
        w, org = _shear(w, org, u, v, fac, float(offset))
        if trim:
            w, org = _trim(w, org)
    s0 = org + geom.c_s
    r = np.rint(s0)
    if np.abs(s0 - r).max() > 1e-6:
        raise AssertionError(f"multipass lattice is off the screen lattice by {s0 - r}")
    return w, r.astype(np.int64)


def rotate(data: np.ndarray, geom: Geometry) -> np.ndarray:
    """Multipass estimate on the screen box: float64 ``[nsz, nsy, nsx(, C)]``.

    Screen voxel ``s`` holds the estimate of the volume at ``R^T (s - c_s) + cv``.  Values
    that would fall outside the screen box (there are none for the renderer's box, which
    contains the bounding sphere plus a margin) are dropped.
    """
    w, s0 = rotate_volume(data, geom)
    ns = geom.ns
    out = np.zeros((int(ns[0]), int(ns[1]), int(ns[2]), w.shape[3]))
    src, dst = [], []
    for ax in range(3):
        a0 = max(0, -s0[ax])
        a1 = min(w.shape[ax], int(ns[ax]) - s0[ax])
        src.append(slice(a0, max(a0, a1)))
        dst.append(slice(a0 + s0[ax], max(a0, a1) + s0[ax]))
    out[tuple(dst)] = w[tuple(src)]
    out = np.transpose(out, (2, 1, 0, 3))
    return out[..., 0] if data.ndim == 3 else out


def inside_mask(geom: Geometry) -> np.ndarray:
    """Screen voxels whose exact point lies in the volume box [-1/2, n - 1/2)^3: [nsz, nsy, nsx]."""
    nx, ny, nz = (int(n) for n in geom.ns)
    z, y, x = np.meshgrid(np.arange(nz), np.arange(ny), np.arange(nx), indexing="ij")
    s = np.stack([x, y, z], axis=-1).astype(np.float64)
    p = s @ geom.virt_affine[:, :3].T + geom.virt_affine[:, 3]
    return np.all((p >= -0.5) & (p < geom.nv - 0.5), axis=-1)


def composite_z(rgba: np.ndarray, ert: float = 1.0) -> np.ndarray:
    """Front-to-back over of a premultiplied screen volume ``[nz, ny, nx, 4]`` -> image [ny, nx, 4]."""
    acc = np.zeros(rgba.shape[1:], dtype=np.float64)
    for z in range(rgba.shape[0]):
        A = acc[..., 3:4]
        acc += np.where(A < ert, (1.0 - A) * rgba[z], 0.0)
    return np.clip(acc, 0.0, 1.0).astype(np.float32)


def project_z(scalar: np.ndarray, mask: np.ndarray, mode: str, vmin: float, vmax: float) -> np.ndarray:
    """MIP / MinIP / average along z of the masked screen volume -> grey RGBA image."""
    count = mask.sum(axis=0)
    hit = count > 0
    if mode == "mip":
        r = np.where(mask, scalar, -np.inf).max(axis=0)
    elif mode == "minip":
        r = np.where(mask, scalar, np.inf).min(axis=0)
    elif mode == "average":
        r = np.where(mask, scalar, 0.0).sum(axis=0) / np.maximum(count, 1)
    else:
        raise ValueError(f"mode must be mip, minip or average, got {mode!r}")
    span = vmax - vmin if vmax > vmin else 1.0
    g = np.where(hit, np.clip((np.where(hit, r, vmin) - vmin) / span, 0.0, 1.0), 0.0)
    return np.stack([g, g, g, hit.astype(np.float64)], axis=-1).astype(np.float32)


def render(volume, params=None, **kw) -> np.ndarray:
    """A whole frame by multipass resampling (the baseline image for comparisons).

    Composite mode: pre-classification rotates the classified (and shaded) RGBA volume;
    post-classification rotates the scalar (and gradient) and classifies per screen voxel.
    Only screen voxels whose exact point lies inside the volume box are composited.
    Returns the float32 premultiplied RGBA image, the layout of renderer.pipeline.render.
    """
    from . import classify as classify_stage
    from . import shade as shade_stage
    from .gradient import gradient
    from .params import coerce_inputs, resolve_tf
    from .view import make_geometry

    volume, params = coerce_inputs(volume, params, kw)
    geom = make_geometry(volume.shape, params.view, volume.spacing, params.sampling)
    st = volume.stats
    mask = inside_mask(geom)
    if params.mode != "composite":
        return project_z(rotate(volume.data, geom), mask, params.mode, st["vmin"], st["vmax"])
    tf = resolve_tf(volume, params.tf)
    light = shade_stage.headlight(geom.R)
    lg = params.lighting
    if params.classification == "pre":
        vox, _ = classify_stage.classify(volume, tf, 1.0, backend="numpy")
        if params.shading:
            g = gradient(volume.data, volume.spacing, params.gradient)
            vox = shade_stage.shade(vox, g, light, lg, backend="numpy")
        rgba = rotate(vox, geom)
    else:
        lut, lo, scale = classify_stage.table(volume, tf, 1.0)
        chans = volume.data.astype(np.float64)[..., None]
        if params.shading:
            chans = np.concatenate([chans, gradient(volume.data, volume.spacing, params.gradient)], axis=-1)
        rot = rotate(chans, geom)
        k = lut.shape[0]
        t = np.clip((rot[..., 0] - lo) * scale, 0.0, k - 1.0)
        i = np.minimum(np.floor(t).astype(np.int64), max(k - 2, 0))
        f = (t - i)[..., None]
        L = lut.astype(np.float64)
        c = L[i] * (1.0 - f) + L[np.minimum(i + 1, k - 1)] * f
        col = c[..., :3]
        if params.shading:
            g = rot[..., 1:4]
            g2 = np.sum(g * g, axis=-1)
            flat = g2 < 1e-20
            ndl = np.abs(g @ light) / np.sqrt(np.where(flat, 1.0, g2))
            fac = np.where(flat, lg.ka + lg.kd, lg.ka + lg.kd * ndl)
            spec = np.where(flat, 0.0, lg.ks * ndl**lg.shininess)
            col = np.minimum(col * fac[..., None] + spec[..., None], 1.0)
        rgba = np.concatenate([col * c[..., 3:4], c[..., 3:4]], axis=-1)
    rgba = np.where(mask[..., None], rgba, 0.0)
    return composite_z(rgba, params.ert)
