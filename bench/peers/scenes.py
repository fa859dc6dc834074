"""Scenes of the peer benchmark: volumes, transfer functions and the rows of the table.

Every row is one (volume, mode, shading, classification, TF, view) that both PermWeb and
VTK render with the same bytes, the same transfer function and the same view.

Volumes (all uint8, as the issue's table):
  shepp_logan256 / shepp_logan128  renderer.phantoms.shepp_logan, rint(255 * v), 1 mm voxels.
  ct512     synthetic CT-like torso, 512 x 512 x 250 (x, y, z), 1 mm isotropic, built from
            Hounsfield values (air, skin/fat, soft tissue, lungs, spine, ribs, sternum,
            aorta with contrast, Gaussian noise) windowed -150..1350 HU to 0..255
            (see :func:`synthetic_ct`).
  mri_head  the built-in head (server/data/mri_head_volpack.npz, 128 x 128 x 84,
            spacing 2 x 2 x 1.946), the ``mri_head`` preset.
  tiny32    Shepp-Logan 32^3, for ``--quick`` and the smoke test.

Transfer functions (control points in data units, piecewise linear, constant beyond):
  ramp      grey colour v/255, opacity 0 at 12.75 rising linearly to 0.2 at 255 (issue 9).
  dense     grey colour v/255, opacity 0.003 + 0.003 v/255 everywhere: every voxel is
            semi-opaque and no ray of a 256^3 volume reaches 0.95 (<= 1 - 0.994^444 = 0.93),
            so early termination never fires and no space can be skipped.
  mri_head  renderer.transfer.preset("mri_head", ...) on the head's own statistics.
  MIP rows  show the raw maximum; VTK gets colour (v - vmin)/(vmax - vmin), opacity 1,
            which is what PermWeb's MIP writes.

Opacities are per sample at a step of one voxel (PermWeb's reference step = the smallest
spacing; VTK's ScalarOpacityUnitDistance = that spacing and SampleDistance = that
spacing), so both renderers composite the same opacity per unit length.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from functools import lru_cache

import numpy as np

from renderer.transfer import TransferFunction, preset
from renderer.volume import Volume

ERT = 0.95  # PermWeb's early ray termination for every composite row (issue 9)
SHADING = dict(ka=0.3, kd=0.6, ks=0.3, shininess=20.0)
DEFAULT_VIEW = (30.0, 20.0, 10.0)


def ramp_tf() -> TransferFunction:
    return TransferFunction(((0.0, 0.0, 0.0, 0.0, 0.0), (12.75, 0.05, 0.05, 0.05, 0.0), (255.0, 1.0, 1.0, 1.0, 0.2)),
                            name="ramp")


def dense_tf() -> TransferFunction:
    return TransferFunction(((0.0, 0.0, 0.0, 0.0, 0.003), (255.0, 1.0, 1.0, 1.0, 0.006)), name="dense")


def mip_tf(vmin: float, vmax: float) -> TransferFunction:
    """What PermWeb's MIP shows, as a TF for a peer: grey (v - vmin)/(vmax - vmin), opaque."""
    if not vmax > vmin:
        vmax = vmin + 1.0
    return TransferFunction(((vmin, 0.0, 0.0, 0.0, 1.0), (vmax, 1.0, 1.0, 1.0, 1.0)), name="mip")


def tf_variant(tf: TransferFunction, k: int) -> TransferFunction:
    """The k-th "user edit" of a TF for the first-frame-after-a-TF-change rows: every
    opacity scaled by (1 - 1e-4 k), a new TF (new cache key) showing almost the same picture."""
    if k == 0:
        return tf
    f = 1.0 - 1e-4 * (k % 1000)
    return TransferFunction(tuple((v, r, g, b, a * f) for v, r, g, b, a in tf.points), name=f"{tf.name}~{k}")


# --------------------------------------------------------------------------------------
# volumes
# --------------------------------------------------------------------------------------


def _u8(x: np.ndarray) -> np.ndarray:
    return np.rint(np.clip(x, 0.0, 1.0) * 255.0).astype(np.uint8)


def _soft(d: np.ndarray, width: float = 1.5) -> np.ndarray:
    """1 inside (d < 0), 0 outside, a linear edge of ``width`` voxels (partial volume)."""
    return np.clip(0.5 - d / width, 0.0, 1.0)


def _ellipse(x, y, cx, cy, ax, ay):
    """Approximate signed distance (voxels) to an axis-aligned ellipse."""
    r = np.sqrt(((x - cx) / ax) ** 2 + ((y - cy) / ay) ** 2)
    return (r - 1.0) * min(ax, ay)


def synthetic_ct(nx: int = 512, ny: int = 512, nz: int = 250, seed: int = 0) -> np.ndarray:
    """A CT-like torso in Hounsfield units, windowed -150..1350 HU to uint8 [z, y, x].

    Per slice: air (-1000) around an elliptic body whose outline changes slowly with z, a
    4-voxel skin/fat layer (-100), soft tissue (40), two lungs (-850) in the upper 70 % of
    the slices, a vertebral body (cancellous 300 HU inside a 1100 HU cortex) with a spinous
    process, ribs (1000 HU) crossing every 28 slices, a sternum, the aorta with contrast
    (250), a patient table (200) below the body, and Gaussian noise (sigma 15 HU).
    """
    rng = np.random.default_rng(seed)
    y, x = np.mgrid[0:ny, 0:nx].astype(np.float32)
    cx, cy = (nx - 1) / 2.0, (ny - 1) / 2.0
    s = nx / 512.0
    out = np.empty((nz, ny, nx), dtype=np.uint8)
    for k in range(nz):
        t = k / max(nz - 1, 1)
        ax, ay = (200 + 20 * np.sin(np.pi * t)) * s, (140 + 12 * np.sin(np.pi * t)) * s
        hu = np.full((ny, nx), -1000.0, dtype=np.float32)
        body = _soft(_ellipse(x, y, cx, cy, ax, ay))
        inner = _soft(_ellipse(x, y, cx, cy, ax - 4 * s, ay - 4 * s))
        hu += body * 900.0  # skin/fat layer: -100
        hu += inner * 140.0  # soft tissue: 40
        if t < 0.7:
            for sx in (-1, 1):
                lung = _soft(_ellipse(x, y, cx + sx * 0.48 * ax, cy - 0.05 * ay, 0.36 * ax, 0.62 * ay))
                hu -= lung * 890.0
        # spine: vertebral body, cortex, spinous process
        vy = cy + 0.55 * ay
        vb = _ellipse(x, y, cx, vy, 24 * s, 20 * s)
        hu = np.where(vb < 0, 300.0 + 800.0 * _soft(-vb - 3 * s, 2.0), hu).astype(np.float32)
        sp = _soft(_ellipse(x, y, cx, vy + 34 * s, 6 * s, 14 * s))
        hu = hu * (1 - sp) + 1000.0 * sp
        # ribs: arcs just inside the body outline, every 28 slices, 8 slices thick
        if (k % 28) < 8:
            ring = np.abs(_ellipse(x, y, cx, cy, ax - 14 * s, ay - 14 * s)) - 4 * s
            rib = _soft(ring) * (y < cy + 0.5 * ay)
            hu = hu * (1 - rib) + 1000.0 * rib
        st = _soft(_ellipse(x, y, cx, cy - ay + 14 * s, 16 * s, 6 * s))
        hu = hu * (1 - st) + 900.0 * st
        ao = _soft(_ellipse(x, y, cx - 20 * s, vy - 40 * s, 14 * s, 14 * s))
        hu = hu * (1 - ao) + 250.0 * ao
        table = _soft(np.abs(y - (cy + ay + 20 * s)) - 5 * s) * (np.abs(x - cx) < 0.9 * ax)
        hu = hu * (1 - table) + 200.0 * table
        hu += rng.normal(0.0, 15.0, hu.shape).astype(np.float32) * (hu > -900)
        out[k] = _u8((hu + 150.0) / 1500.0)
    return out


@lru_cache(maxsize=None)
def volume(name: str) -> Volume:
    from renderer.phantoms import shepp_logan

    if name.startswith("shepp_logan"):
        n = int(name[len("shepp_logan"):])
        return Volume(_u8(shepp_logan(n)), name=name, modality="phantom")
    if name == "tiny32":
        return Volume(_u8(shepp_logan(32)), name=name, modality="phantom")
    if name == "ct512":
        return Volume(synthetic_ct(), name=name, modality="CT")
    if name == "mri_head":
        from server.volumes import builtin_head

        return builtin_head()
    raise KeyError(name)


def volume_tf(vol: Volume, tf_name: str) -> TransferFunction:
    if tf_name == "ramp":
        return ramp_tf()
    if tf_name == "dense":
        return dense_tf()
    st = vol.stats
    return preset(tf_name, st["vmin"], st["vmax"], st)


# --------------------------------------------------------------------------------------
# rows
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Row:
    scene: str  # group name, selectable with --scenes
    volume: str
    label: str  # what the row is, for the table
    mode: str = "composite"  # composite | mip
    shading: bool = False
    classification: str = "pre"
    tf: str = "ramp"
    view: tuple = DEFAULT_VIEW
    tf_change: bool = False  # time the first frame after a TF edit
    volpack: bool = False  # also run VolPack on this row

    @property
    def kind(self) -> str:
        if self.mode == "mip":
            return "MIP"
        s = "shaded " + self.classification if self.shading else "unshaded"
        return ("first frame after TF change, " if self.tf_change else "") + s


def _block(scene: str, vol: str, tf: str, view=DEFAULT_VIEW, mip: bool = True, tf_change: bool = True,
           volpack: bool = False, unshaded: bool = True):
    rows = []
    if unshaded:
        rows.append(Row(scene, vol, "composite", tf=tf, view=view, volpack=volpack))
    rows += [
        Row(scene, vol, "composite", shading=True, classification="pre", tf=tf, view=view, volpack=volpack),
        Row(scene, vol, "composite", shading=True, classification="post", tf=tf, view=view),
    ]
    if mip:
        rows.append(Row(scene, vol, "MIP", mode="mip", tf=tf, view=view))
    if tf_change:
        rows.append(Row(scene, vol, "composite", tf=tf, view=view, tf_change=True))
        rows.append(Row(scene, vol, "composite", shading=True, tf=tf, view=view, tf_change=True))
    return rows


HEAD_VIEW = (90.0, 20.0, 0.0)  # upright head, as the README's examples (rx 90)

SCENES: dict[str, list[Row]] = {
    "sl256": _block("sl256", "shepp_logan256", "ramp", volpack=True),
    "sl128": _block("sl128", "shepp_logan128", "ramp"),
    "ct": _block("ct", "ct512", "ramp", volpack=True),
    "head": _block("head", "mri_head", "mri_head", view=HEAD_VIEW, volpack=True),
    "dense": _block("dense", "shepp_logan256", "dense", mip=False, tf_change=False),
}
QUICK_SCENES: dict[str, list[Row]] = {
    "tiny": _block("tiny", "tiny32", "ramp", volpack=True),
}


def select(names: list[str] | None, quick: bool) -> list[Row]:
    table = QUICK_SCENES if quick else SCENES
    if not names:
        names = list(table)
    unknown = [n for n in names if n not in table and n not in SCENES and n not in QUICK_SCENES]
    if unknown:
        raise SystemExit(f"unknown scene(s) {', '.join(unknown)}; choose from {', '.join([*SCENES, *QUICK_SCENES])}")
    rows: list[Row] = []
    for n in names:
        rows += (table.get(n) or SCENES.get(n) or QUICK_SCENES[n])
    return rows


def with_view(row: Row, view) -> Row:
    return replace(row, view=tuple(view))


