"""View geometry and the permutation: the one place that owns PermWeb's conventions.

Conventions (part of the API; the README repeats them)
------------------------------------------------------
* A volume is an array indexed ``[z, y, x]`` (C order, x fastest), voxel centres at
  integer indices, with a spacing ``(dz, dy, dx)`` in millimetres.
* Object points are written ``p = (x, y, z)`` (x first) in *virtual-grid* units: the
  permutation is built on an isotropic grid of spacing ``h`` (default: the smallest
  spacing, so an isotropic volume's virtual grid *is* its data grid).  The virtual grid
  has shape ``nv = max(1, round(n * spacing / h))`` per axis; virtual point ``q`` maps to
  data index ``p = (q - cv) * h / spacing + c`` with ``c = (n - 1) / 2`` and
  ``cv = (nv - 1) / 2`` (centres coincide).
* View: angles ``rx, ry, rz`` in degrees; ``R = Rz(rz) @ Ry(ry) @ Rx(rx)``: first about x,
  then y, then z, right-handed, fixed axes, about the volume centre.  Orthographic.
  An object point goes to screen ``s = R (q - cv) + c_s``.
* Screen: x to the right, y down (image row 0 at the top), rays run along +z, the viewer
  in front of z = 0, so front-to-back is increasing screen z.  Image pixel ``[row, col]``
  is screen ``(x=col, y=row)``.
* Framing (``View.fit``, ``View.zoom``).  ``fit="extent"`` (the default): the screen box
  is the volume's projected extent at this view (the exact rotation of its voxel-centre
  box, per screen axis) plus this view's permutation margin, so at zoom 1 the volume
  fills the picture edge to edge and no voxel is clipped.  ``fit="sphere"``: a cube around
  the bounding sphere plus the worst-case margin ``PERM_MARGIN``, the same for every view
  up to one voxel of parity (the picture does not change size while the user rotates;
  the paper-reproduction figures and the golden images use it).  ``zoom`` > 1 keeps the
  central 1/zoom of that box in screen x and y (the rest is never rendered: rays outside
  the box are not cast); zoom < 1 adds black border.  Screen z (the rays' depth) is never
  zoomed.  Framings differ only by an integer translation of the screen (``o_s``), so the
  same pixel of two framings holds bit-identical values.

The permutation (seed paper section 3.2, Fig. 12/13; design notes)
------------------------------------------------------------------
Each axis rotation acts on a coordinate pair ``(u, v)``: ``(y, z)`` for x, ``(z, x)`` for
y, ``(x, y)`` for z, as ``u' = u cos - v sin, v' = u sin + v cos``.  The angle is reduced
to (-180, 180]; for ``|theta| > 90`` the rotation is ``Rot(theta -+ 180) . (-I)``, the
paper's interval switch, so both shear factors stay in [-1, 1].  Each remaining rotation
is three *rounded* integer shears::

    u += round(a v);  v += round(b u);  u += round(a v);   a = -tan(theta/2), b = sin(theta)

``round(t) = floor(t + 0.5)``.  Applied in integer coordinates about the integer origin
``o = floor(cv)`` of the virtual grid, each shear is exactly invertible, so the 9-shear
map ``Perm`` is a bijection of Z^3.  Object voxel ``q`` is assigned to screen voxel
``Perm(q - o) + o_s``; the screen voxel's reconstruction point is the *exact* inverse
view transform of its centre.  ``c_s = o_s + R (cv - o)``, so the exact transform and the
permutation agree exactly whenever every angle is a multiple of 90 degrees.

Per rotation, a rounding error of at most 1/2 per shear propagates through the exact
shears after it, so one axis rotation moves a voxel by at most
``(|S3 S2| + |S3| + 1) / 2`` (spectral norms); ``PERM_MARGIN`` is the sum over three axes
with the worst factors (|a| = |b| = 1) plus the 1/4 voxel that ``c_s`` may sit off the
grid centre, rounded up.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

#: Axis rotations applied in this order (R = Rz Ry Rx); each entry is (name, u-axis, v-axis)
#: with axis numbers 0 = x, 1 = y, 2 = z in point coordinates.
AXIS_PLANES = (("x", 1, 2), ("y", 2, 0), ("z", 0, 1))

_GOLDEN = (1.0 + math.sqrt(5.0)) / 2.0  # spectral norm of [[1, 1], [0, 1]] and of [[0,-1],[1,1]]
#: Worst-case displacement of Perm from the exact rotation, in voxels (L2), plus 1/4 for c_s.
PERM_DISPLACEMENT_BOUND = 3 * 0.5 * (_GOLDEN + _GOLDEN + 1.0)
PERM_MARGIN = int(math.ceil(PERM_DISPLACEMENT_BOUND + 0.25))


def _check_angle(name: str, value: float) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a finite number of degrees, got {value!r}") from None
    if not math.isfinite(v):
        raise ValueError(f"{name} must be a finite number of degrees, got {value!r}")
    return v


def reduce_angle(deg: float) -> float:
    """Reduce an angle in degrees to (-180, 180].  Exact for every finite float input."""
    r = math.fmod(deg, 360.0)
    if r > 180.0:
        r -= 360.0
    elif r <= -180.0:
        r += 360.0
    return r + 0.0  # turn -0.0 into 0.0


def _rounds(s: "AxisShear") -> bool:
    """Whether an axis rotation's shears round at all: exact factors (0, +-1) round nothing."""
    return not (s.a in (0.0, 1.0, -1.0) and s.b in (0.0, 1.0, -1.0))


def displacement_bound(shears) -> float:
    """A-priori bound (voxels, L2) on |Perm(q) - exact(q)| for these shear factors: per
    rounded axis rotation (|S3 S2| + |S3| + 1) / 2; exact factors (0, +-1) round nothing."""
    total = 0.0
    for s in shears:
        if not _rounds(s):
            continue
        # S3 = [[1, a], [0, 1]], S2 = [[1, 0], [b, 1]], S3 S2 = [[1 + a b, a], [b, 1]]
        total += 0.5 * (norm2x2(1.0 + s.a * s.b, s.a, s.b, 1.0) + norm2x2(1.0, s.a, 0.0, 1.0) + 1.0)
    return total


def owner_bound(view: "View", shears=None) -> float:
    """A-priori bound (voxels, in each virtual coordinate) on how far the owner
    ``q = Perm^-1(s)`` of a screen voxel lies from its exact virtual point ``virt(s)``: the
    warp kernel clips each ray to the owned box grown by it, and tests ownership only within
    it of the box's faces.  Tighter than :func:`displacement_bound` (an L2 bound in screen
    space summed over the rotations), measured in tests/renderer/test_view.py.

    Rotation i (applied in :data:`AXIS_PLANES` order, R_i its matrix) rounds three shears of
    its (u, v) plane, ``u += round(a v)``, ``v += round(b u)``, ``u += round(a v)``, each
    by at most 1/2 (d1, d2, d3): its point is off the exact rotation of its input by
    e_i = ((1 + ab) d1 + a d2 + d3, b d1 + d2) on (u, v), |e_i| <= ((|1 + ab| + |a| + 1) / 2,
    (|b| + 1) / 2).  Later rotations carry e_i on exactly (their shears compose to their
    rotation), so Perm(q) = R (q - o) + o_s + sum_i R_3..R_(i+1) e_i, and
    q - virt(s) = -sum_i M_i e_i with M_i = (R_i .. R_1)^-1 = R_1^T .. R_i^T.  The bound is
    the largest over the virtual axes k of sum_i |M_i[k, u]| |e_i|_u + |M_i[k, v]| |e_i|_v.
    Exact factors (0, +-1) round nothing.  ``shears``: ``view.shears()``, if the caller has it."""
    m = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]  # M_i, in plain floats (per frame)
    total = [0.0, 0.0, 0.0]
    deg = {"x": view.rx, "y": view.ry, "z": view.rz}
    for s in view.shears() if shears is None else shears:
        u, v = s.u, s.v
        c, sn = _exact_cos_sin(reduce_angle(deg[s.axis]))  # R_i as rotation_matrix builds it
        for row in m:  # M_i = M_(i-1) R_i^T
            row[u], row[v] = row[u] * c - row[v] * sn, row[u] * sn + row[v] * c
        if not _rounds(s):
            continue
        eu = 0.5 * (abs(1.0 + s.a * s.b) + abs(s.a) + 1.0)
        ev = 0.5 * (abs(s.b) + 1.0)
        for k in range(3):
            total[k] += abs(m[k][u]) * eu + abs(m[k][v]) * ev
    return max(total)


def norm2x2(p: float, q: float, r: float, s: float) -> float:
    """Spectral norm (largest singular value) of [[p, q], [r, s]], in closed form: the
    square root of the larger eigenvalue of M^T M, from its trace (the squared Frobenius
    norm f) and determinant (det M)^2 (what np.linalg.norm(M, 2) computes by an SVD, about
    100 times slower for one 2 x 2 matrix, per frame)."""
    f = p * p + q * q + r * r + s * s
    d = p * s - q * r
    return math.sqrt(0.5 * (f + math.sqrt(max(f * f - 4.0 * d * d, 0.0))))


@dataclass(frozen=True)
class AxisShear:
    """One axis rotation as (optional 180-degree flip) + three rounded shears."""

    axis: str
    u: int
    v: int
    theta: float  # reduced angle in degrees, in (-180, 180]
    flip: bool  # rotate by theta -+ 180 after the exact flip (u, v) -> (-u, -v)
    a: float  # -tan(theta'/2), |a| <= 1
    b: float  # sin(theta'), |b| <= 1


def axis_shear(axis: str, u: int, v: int, deg: float) -> AxisShear:
    """Shear factors of one axis rotation, with the paper's interval switch (Fig. 13)."""
    t = reduce_angle(deg)
    flip = abs(t) > 90.0
    if flip:
        t = t - 180.0 if t > 0 else t + 180.0
    # Multiples of 90 get exact factors; tan(pi/4) is 0.9999999999999999 in floating point.
    if t == 90.0 or t == -90.0:
        a, b = -math.copysign(1.0, t), math.copysign(1.0, t)
    elif t == 0.0:
        a, b = 0.0, 0.0
    else:
        rad = math.radians(t)
        a, b = -math.tan(rad / 2.0), math.sin(rad)
    return AxisShear(axis, u, v, t, flip, a, b)


def rotation_matrix(rx: float, ry: float, rz: float) -> np.ndarray:
    """``R = Rz(rz) @ Ry(ry) @ Rx(rx)`` acting on column vectors (x, y, z); degrees.

    Multiples of 90 degrees give exact 0/+-1 entries.
    """
    mats = []
    for name, u, v in AXIS_PLANES:
        deg = {"x": rx, "y": ry, "z": rz}[name]
        t = reduce_angle(deg)
        c, s = _exact_cos_sin(t)
        m = np.eye(3)
        m[u, u], m[u, v], m[v, u], m[v, v] = c, -s, s, c
        mats.append(m)
    mx, my, mz = mats
    return mz @ my @ mx


def _exact_cos_sin(t: float) -> tuple[float, float]:
    table = {0.0: (1.0, 0.0), 90.0: (0.0, 1.0), 180.0: (-1.0, 0.0), -90.0: (0.0, -1.0)}
    if t in table:
        return table[t]
    rad = math.radians(t)
    return math.cos(rad), math.sin(rad)


#: Framings of the screen box (module conventions); the first is the default.
FITS = ("extent", "sphere")


@dataclass(frozen=True)
class View:
    """A viewing direction (rotation angles in degrees) and its framing: ``zoom`` (screen
    magnification, 1 = the framing's box) and ``fit`` (one of :data:`FITS`); see the module
    conventions."""

    rx: float = 0.0
    ry: float = 0.0
    rz: float = 0.0
    zoom: float = 1.0
    fit: str = FITS[0]

    def __post_init__(self) -> None:
        from .params import check_choice, check_range  # params imports this module

        for n in ("rx", "ry", "rz"):
            object.__setattr__(self, n, _check_angle(n, getattr(self, n)))
        check_range("zoom", self.zoom)
        check_choice("fit", self.fit)
        object.__setattr__(self, "zoom", float(self.zoom))

    def matrix(self) -> np.ndarray:
        return rotation_matrix(self.rx, self.ry, self.rz)

    def shears(self) -> tuple[AxisShear, AxisShear, AxisShear]:
        deg = {"x": self.rx, "y": self.ry, "z": self.rz}
        return tuple(axis_shear(n, u, v, deg[n]) for n, u, v in AXIS_PLANES)  # type: ignore[return-value]


@dataclass(frozen=True)
class Geometry:
    """Everything the warp needs for one (volume shape, spacing, view, sampling).

    Attributes (all vectors in point order x, y, z):
      data_shape_zyx, spacing_zyx: of the data array.
      h: virtual-grid spacing in mm.
      nv: virtual grid shape (x, y, z); o: its integer origin; cv: its centre.
      ns: screen grid shape (x, y, z); o_s: integer screen origin; c_s: exact screen centre.
      R: rotation matrix; shear_table: float64 [3, 5] rows (u, v, flip, a, b) per axis rotation.
      inv_affine: 3x4 matrix mapping a screen point s to the data index p (x, y, z),
        relative to the integer screen origin: p = inv_affine[:, :3] @ (s - o_s) + inv_affine[:, 3].
        (Relative to o_s the offset is exact wherever the geometry is, so points that lie
        exactly on k + 1/2 stay there and zero-order hold breaks the tie by floor(p + 1/2).)
      margin: this view's bound on the permutation's displacement (+1/4 for c_s), rounded
        up.  The screen box grows by it under fit="extent" (fit="sphere" uses the worst case
        PERM_MARGIN, so its size does not change with the angle), and so do the screen
        window of a box and a brick's data around its owned box.
      own_margin: :func:`owner_bound` of the view plus 1/4 (voxels, float): rays own voxels
        only inside the owned box grown by it, and every voxel at least this far inside it.
    """

    data_shape_zyx: tuple[int, int, int]
    spacing_zyx: tuple[float, float, float]
    view: View
    h: float
    nv: np.ndarray
    o: np.ndarray
    cv: np.ndarray
    ns: np.ndarray
    o_s: np.ndarray
    c_s: np.ndarray
    R: np.ndarray
    shear_table: np.ndarray
    inv_affine: np.ndarray
    virt_affine: np.ndarray
    margin: int = PERM_MARGIN
    own_margin: float = float(PERM_MARGIN)

    @property
    def image_shape(self) -> tuple[int, int]:
        """(rows, cols) of the rendered image = (screen y, screen x)."""
        return int(self.ns[1]), int(self.ns[0])


def check_shape(shape) -> tuple[int, int, int]:
    if len(shape) != 3:
        raise ValueError(f"volume must be a 3-D array indexed [z, y, x], got {len(shape)}-D shape {tuple(shape)}")
    if min(shape) < 1:
        raise ValueError(f"volume must not be empty, got shape {tuple(shape)}")
    return tuple(int(s) for s in shape)  # type: ignore[return-value]


def check_spacing(spacing) -> tuple[float, float, float]:
    sp = tuple(float(s) for s in spacing)
    if len(sp) != 3 or not all(math.isfinite(s) and s > 0 for s in sp):
        raise ValueError(f"spacing must be three positive finite numbers (dz, dy, dx), got {spacing!r}")
    return sp  # type: ignore[return-value]


def screen_size(nv: np.ndarray, R: np.ndarray, f: np.ndarray, margin: int, view: View) -> np.ndarray:
    """Screen box shape (x, y, z) of a framing (module conventions), int64 [3].

    Half-extent per screen axis: fit="extent" the rotated voxel-centre box,
    ``sum_j |R_ij| (nv_j - 1) / 2``, plus this view's ``margin``; fit="sphere" the bounding
    sphere's radius plus PERM_MARGIN.  A box of ``m`` voxels covers ``2 * half + 1`` of them,
    divided by ``zoom`` in x and y; the parity of ``m`` is chosen so that the exact screen
    centre ``c_s`` lands within 1/4 voxel of the box centre.
    """
    if view.fit == "sphere":
        half = np.full(3, float(np.linalg.norm((nv - 1) / 2.0)) + PERM_MARGIN)
    else:
        half = np.abs(R) @ ((nv - 1) / 2.0) + margin
    ns = np.empty(3, dtype=np.int64)
    for i in range(3):
        k = int(np.rint(2.0 * f[i]))  # parity so that c_s lands within 1/4 voxel of the centre
        span = 2.0 * half[i] + 1.0
        if i < 2:
            span /= view.zoom
        m = max(1, int(math.ceil(span)))
        if (m - 1 - k) % 2:
            m += 1
        ns[i] = m
    return ns


def make_geometry(
    shape_zyx,
    view: View,
    spacing_zyx=(1.0, 1.0, 1.0),
    sampling: float = 1.0,
) -> Geometry:
    """Build the screen geometry for one frame.

    ``sampling`` >= 1 refines the virtual grid: ``h = min(spacing) / sampling``.
    """
    from .params import check_range  # params imports this module

    shape = check_shape(shape_zyx)
    sp = check_spacing(spacing_zyx)
    check_range("sampling", sampling)
    n = np.array(shape[::-1], dtype=np.float64)  # x, y, z
    spx = np.array(sp[::-1], dtype=np.float64)
    h = float(spx.min()) / float(sampling)
    nv = np.maximum(1, np.rint(n * spx / h)).astype(np.int64)
    cv = (nv - 1) / 2.0
    o = np.floor(cv)
    c = (n - 1) / 2.0
    R = view.matrix()
    f = R @ (cv - o)  # where the volume centre sits relative to the integer origin, rotated
    shears = view.shears()
    margin = min(PERM_MARGIN, int(math.ceil(displacement_bound(shears) + 0.25)))
    ns = screen_size(nv, R, f, margin, view)
    o_s = np.rint((ns - 1) / 2.0 - f)
    c_s = o_s + f
    Rinv = R.T
    scale = h / spx  # virtual units -> data index units, per axis
    # p = diag(scale) Rinv (s - c_s) + c = diag(scale) Rinv (s - o_s) + c - scale (cv - o),
    # since Rinv (c_s - o_s) = cv - o exactly.
    A = scale[:, None] * Rinv
    t = c - scale * (cv - o)
    inv_affine = np.concatenate([A, t[:, None]], axis=1)
    # virtual point q = Rinv (s - c_s) + cv
    virt_affine = np.concatenate([Rinv, (cv - Rinv @ c_s)[:, None]], axis=1)
    table = np.array([[s.u, s.v, float(s.flip), s.a, s.b] for s in shears], dtype=np.float64)
    return Geometry(
        data_shape_zyx=shape,
        spacing_zyx=sp,
        view=view,
        h=h,
        nv=nv,
        o=o.astype(np.int64),
        cv=cv,
        ns=ns,
        o_s=o_s.astype(np.int64),
        c_s=c_s,
        R=R,
        shear_table=table,
        inv_affine=inv_affine,
        virt_affine=virt_affine,
        margin=margin,
        own_margin=min(float(margin), owner_bound(view, shears) + 0.25),
    )


# --------------------------------------------------------------------------------------
# The permutation in plain numpy (vectorised over points).  The numba warp kernel applies
# the inverse shears per screen voxel itself (renderer/_kernels/raycast.py, _unshear);
# its ownership is checked against permute() by renderer.accuracy.kernel_samples.
# --------------------------------------------------------------------------------------


def _round(t):
    return np.floor(t + 0.5)


def permute(geom: Geometry, q_xyz: np.ndarray) -> np.ndarray:
    """Screen voxel (int64, x y z) assigned to each virtual object voxel ``q`` ([..., 3])."""
    p = np.asarray(q_xyz, dtype=np.float64) - geom.o
    p = p.copy()
    for u, v, flip, a, b in geom.shear_table:
        u, v = int(u), int(v)
        pu, pv = p[..., u], p[..., v]
        if flip:
            pu, pv = -pu, -pv
        pu = pu + _round(a * pv)
        pv = pv + _round(b * pu)
        pu = pu + _round(a * pv)
        p[..., u], p[..., v] = pu, pv
    return (p + geom.o_s).astype(np.int64)


def unpermute_table(table: np.ndarray, o_s, o, s_xyz: np.ndarray) -> np.ndarray:
    """The inverse permutation from its parts (shear table, origins); float64 result."""
    p = np.asarray(s_xyz, dtype=np.float64) - o_s
    p = p.copy()
    for u, v, flip, a, b in table[::-1]:
        u, v = int(u), int(v)
        pu, pv = p[..., u], p[..., v]
        pu = pu - _round(a * pv)
        pv = pv - _round(b * pu)
        pu = pu - _round(a * pv)
        if flip:
            pu, pv = -pu, -pv
        p[..., u], p[..., v] = pu, pv
    return p + o


def unpermute(geom: Geometry, s_xyz: np.ndarray) -> np.ndarray:
    """Inverse of :func:`permute`: the virtual object voxel that owns screen voxel ``s``."""
    return unpermute_table(geom.shear_table, geom.o_s, geom.o, s_xyz).astype(np.int64)


def screen_to_data(geom: Geometry, s_xyz: np.ndarray) -> np.ndarray:
    """Exact reconstruction point (data index, x y z) of screen points ``s`` ([..., 3])."""
    s = np.asarray(s_xyz, dtype=np.float64) - geom.o_s
    return s @ geom.inv_affine[:, :3].T + geom.inv_affine[:, 3]


def data_to_screen(geom: Geometry, p_xyz: np.ndarray) -> np.ndarray:
    """Exact screen position of data-index points ``p`` (x y z)."""
    p = np.asarray(p_xyz, dtype=np.float64)
    n = np.array(geom.data_shape_zyx[::-1], dtype=np.float64)
    spx = np.array(geom.spacing_zyx[::-1], dtype=np.float64)
    c = (n - 1) / 2.0
    q = (p - c) * spx / geom.h
    return q @ geom.R.T + geom.c_s
