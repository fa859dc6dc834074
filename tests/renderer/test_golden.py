"""Golden images: the default looks, as PNGs in tests/golden/, so a change of look is a
reviewed change (a new PNG in the diff) and never an accident of a kernel rewrite.

Each case renders through ``renderer.render`` and turns the float RGBA into the 8-bit
picture the API serves with ``renderer.image.encode(image, "png", size=128)`` (Lanczos down
to 128 px on the longer side, greyscale for grey renders), then compares it with the stored
PNG.  Cases cover: the built-in MRI head with its presets mri_head and mri_brain, shaded and
unshaded, pre- and post-classification, zero-order hold and trilinear, MIP of the head, and
CT presets (ct_bone, ct_soft_tissue) on a Shepp-Logan phantom scaled to Hounsfield units;
two views are oblique (three nonzero angles).

Tolerance (fixed before any measurement), on 8-bit values, every channel:
  max |got - golden| <= 2   and   RMS(got - golden) <= 0.5
Why: a ray is composited front to back by one thread, so the thread count changes no pixel;
what may legitimately change under an equivalent kernel (another order of the trilinear
terms, FMA contraction, the octree's homogeneous shortcut) is float32 rounding, relative
~1e-6, which can move an 8-bit value by at most 1 where it sits on a rounding boundary; the
Lanczos resize (negative lobes, sum of |weights| < 2) can turn that into at most 2 in the
output.  Such flips are rare (a 1e-6 band around each of 255 boundaries), far below the
25 % of pixels a 1-level change would need to reach RMS 0.5.  A change of look (a moved
transfer-function point, another filter or classification order, different lighting, a
tilted view) changes many pixels by more: test_tolerance_catches_a_change_of_look holds the
comparison to that with small perturbations, so this test can fail.

Measured after fixing the tolerance (numba 1 thread and 2 threads, and the plain-numpy
twins with backend="numpy", an independent evaluation order in float64): every case max 0,
rms 0 against the PNGs.  The perturbations: kd 0.6 -> 0.55 max 10 / rms 2.0, ry +1 degree
19 / 1.2, ks 0.3 -> 0.25 on the phantom 4 / 0.38 (caught by the max), other filter,
classification or gradient operator 32..52 / 1.8..2.8.

On failure the got / golden / diff PNGs go to an artefact directory named in the message
($PERMWEB_TEST_ARTIFACTS if set, else pytest's base temporary directory / golden-diffs).
Regenerate after an intended change of look with

    .venv/bin/python -m pytest tests/renderer/test_golden.py --regenerate-golden

which rewrites the PNGs and skips the comparison (the run says so); review and commit them.
"""

from __future__ import annotations

import io
import os
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from renderer.image import encode
from renderer.params import RenderParams
from renderer.phantoms import shepp_logan
from renderer.pipeline import render
from renderer.volume import Volume

GOLDEN_DIR = Path(__file__).resolve().parent.parent / "golden"
SIZE = 128
MAX_ABS = 2  # 8-bit levels, any channel of any pixel
MAX_RMS = 0.5  # 8-bit levels, over all channels and pixels

FRONT = (90.0, 0.0, 0.0)  # the README's head view (from above); (0, 0, 0) shows the profile
OBLIQUE = (30.0, -20.0, 75.0)


@dataclass(frozen=True)
class Case:
    name: str
    volume: str  # "head" (server/data's MRI head) or "ct_phantom"
    params: RenderParams


def _framed(*angles, **kw) -> RenderParams:
    """Every case keeps the bounding-sphere framing the goldens were made with (fit=sphere);
    the default fit=extent frame holds the same pixels, cropped (tests/renderer/test_framing.py)."""
    return RenderParams(*angles, fit="sphere", **kw)


CASES = [
    # the form's opening look (web/pages.py FORM_DEFAULTS on the API's view): shaded mri_head,
    # pre-classified, trilinear
    Case("head_mri_head_shaded", "head", _framed(tf="mri_head", shading=True)),
    # mri_brain, post-classified and shaded per sample inside the warp
    Case("head_mri_brain_post_shaded", "head", _framed(*FRONT, tf="mri_brain", classification="post", shading=True)),
    # unshaded, zero-order hold, oblique
    Case("head_mri_head_zoh_oblique", "head", _framed(*OBLIQUE, tf="mri_head", filter="zoh")),
    # unshaded post-classification, zero-order hold
    Case("head_mri_brain_post_zoh", "head", _framed(*FRONT, tf="mri_brain", classification="post", filter="zoh")),
    # the API's bare default (grey ramp, no shading) and a MIP
    Case("head_default", "head", _framed()),
    Case("head_mip", "head", _framed(*FRONT, mode="mip")),
    # CT presets on a phantom in Hounsfield units
    Case("phantom_ct_bone_shaded_oblique", "ct_phantom", _framed(*OBLIQUE, tf="ct_bone", shading=True)),
    Case("phantom_ct_soft_tissue_post_zoh", "ct_phantom",
         _framed(20.0, 35.0, 0.0, tf="ct_soft_tissue", classification="post", filter="zoh")),
]


@lru_cache(maxsize=None)
def _volume(name: str) -> Volume:
    return _load(name)


def _load(name: str) -> Volume:
    if name == "head":
        from server.volumes import builtin_head

        return builtin_head()
    if name == "ct_phantom":
        # Shepp-Logan (values 0..1: skull 1, brain 0.2, features 0.1..0.3) mapped to HU:
        # skull +1300 (bone), brain -540, background air -1000.
        return Volume((shepp_logan(64) * 2300.0 - 1000.0).astype(np.int16), name="ct_phantom", modality="CT")
    raise KeyError(name)


def picture(case: Case, params: RenderParams | None = None, backend: str = "numba") -> np.ndarray:
    """The case's served 8-bit picture, decoded: uint8 [rows, cols] (grey) or [rows, cols, 3]."""
    vol = _volume(case.volume) if backend == "numba" else _load(case.volume)  # fresh caches
    res = render(vol, params or case.params, backend=backend)
    png = encode(res.image, "png", SIZE)
    return np.asarray(Image.open(io.BytesIO(png)))


def compare(got: np.ndarray, want: np.ndarray) -> tuple[int, float]:
    """(max abs difference, RMS difference) in 8-bit levels."""
    if got.shape != want.shape:
        return 255, 255.0
    d = got.astype(np.float64) - want.astype(np.float64)
    return int(np.abs(d).max()), float(np.sqrt(np.mean(d * d)))


def within(got: np.ndarray, want: np.ndarray) -> bool:
    mx, rms = compare(got, want)
    return mx <= MAX_ABS and rms <= MAX_RMS


def artefact_dir(tmp_path_factory) -> Path:
    env = os.environ.get("PERMWEB_TEST_ARTIFACTS")
    base = Path(env) if env else tmp_path_factory.getbasetemp()
    d = base / "golden-diffs"
    d.mkdir(parents=True, exist_ok=True)
    return d


def write_diff(d: Path, name: str, got: np.ndarray, want: np.ndarray) -> list[Path]:
    """got, golden and an amplified |difference| image (x16, so 1 level shows) side by side."""
    paths = [d / f"{name}.got.png", d / f"{name}.golden.png", d / f"{name}.diff.png"]
    Image.fromarray(got).save(paths[0])
    Image.fromarray(want).save(paths[1])
    if got.shape == want.shape:
        diff = np.abs(got.astype(np.int16) - want.astype(np.int16))
        Image.fromarray(np.clip(diff * 16, 0, 255).astype(np.uint8)).save(paths[2])
    else:
        paths = paths[:2]
    return paths


@pytest.mark.parametrize("case", CASES, ids=lambda c: c.name)
def test_golden(case, regenerate_golden, tmp_path_factory):
    got = picture(case)
    path = GOLDEN_DIR / f"{case.name}.png"
    if regenerate_golden:
        GOLDEN_DIR.mkdir(exist_ok=True)
        Image.fromarray(got).save(path, optimize=True)
        pytest.skip(f"--regenerate-golden: wrote {path}; review it and commit it as a change of look")
    if not path.exists():
        pytest.fail(f"no golden image {path}; create it with pytest {__file__} --regenerate-golden and review it")
    want = np.asarray(Image.open(path))
    mx, rms = compare(got, want)
    print(f"{case.name}: max {mx}, rms {rms:.4f} (8-bit levels; tolerance max {MAX_ABS}, rms {MAX_RMS})")
    if not (mx <= MAX_ABS and rms <= MAX_RMS):
        files = write_diff(artefact_dir(tmp_path_factory), case.name, got, want)
        shape = "" if got.shape == want.shape else f" (shape {got.shape} vs golden {want.shape})"
        pytest.fail(
            f"{case.name} differs from {path}{shape}: max {mx} levels (tolerance {MAX_ABS}), rms {rms:.3f} "
            f"(tolerance {MAX_RMS}); got/golden/diff images in {files[0].parent}: "
            + ", ".join(p.name for p in files)
            + ". If the new look is intended, rerun with --regenerate-golden and commit the PNGs."
        )


def test_golden_images_are_small_and_not_blank():
    """The stored set itself: every case has a PNG of at most 128 px a side with content."""
    for case in CASES:
        img = np.asarray(Image.open(GOLDEN_DIR / f"{case.name}.png"))
        assert max(img.shape[:2]) == SIZE, case.name
        assert img.max() > 100 and (img > 0).mean() > 0.05, case.name  # a picture, not black
    names = {p.stem for p in GOLDEN_DIR.glob("*.png")}
    assert names == {c.name for c in CASES}  # no stale goldens


#: Small changes of look the comparison must catch (each is one knob a little off).
PERTURBED = [
    ("head_mri_head_shaded", {"kd": 0.55}),  # diffuse 0.6 -> 0.55
    ("head_mri_head_shaded", {"ry": 1.0}),  # one degree of turn
    ("head_mri_head_shaded", {"filter": "zoh"}),  # another filter
    ("head_mri_brain_post_shaded", {"classification": "pre"}),  # another classification order
    ("head_mri_brain_post_shaded", {"gradient": "sobel"}),  # another gradient operator
    ("head_mip", {"filter": "zoh"}),
    ("phantom_ct_bone_shaded_oblique", {"shading": False}),
    ("phantom_ct_bone_shaded_oblique", {"ks": 0.25}),  # specular 0.3 -> 0.25
]


@pytest.mark.parametrize("name, change", PERTURBED, ids=lambda x: x if isinstance(x, str) else ",".join(f"{k}={v}" for k, v in x.items()))
def test_tolerance_catches_a_change_of_look(name, change):
    case = next(c for c in CASES if c.name == name)
    want = np.asarray(Image.open(GOLDEN_DIR / f"{name}.png"))
    assert within(picture(case), want)  # the unperturbed render passes ...
    other = picture(case, case.params.with_(**change))
    mx, rms = compare(other, want)
    print(f"{name} with {change}: max {mx}, rms {rms:.3f}")
    assert not within(other, want), (name, change, mx, rms)  # ... and a small change of look does not


@pytest.mark.parametrize("name", ["phantom_ct_bone_shaded_oblique", "phantom_ct_soft_tissue_post_zoh", "head_mip",
                                  "head_mri_brain_post_zoh"])
def test_numpy_twins_match_the_goldens(name):
    """The plain-numpy twins of every kernel (another evaluation order, float64 throughout)
    stay within the tolerance: what it must absorb, an equivalent kernel, it does."""
    case = next(c for c in CASES if c.name == name)
    want = np.asarray(Image.open(GOLDEN_DIR / f"{name}.png"))
    got = picture(case, backend="numpy")
    assert within(got, want), compare(got, want)
