"""The warp kernel's compiled paths (``renderer._kernels.variants``) against the generic
kernel they were cut from.

Each kernel of :data:`variants.PATHS` is ``warp_composite``'s source with its path's mode,
table mode, shading and channel count as constants.  The independent side is the generic
``warp_composite`` itself, run on the same frame (``variants.kernel_for`` patched to return
it).  Tolerance, fixed before measuring: 1e-6 absolute on the float32 image, the numpy twins'
tolerance (the two are the same arithmetic; LLVM may fuse a multiply-add in one and not the
other, which moves a value by an ulp).  A path's kernel must refuse another path's arguments.
"""

from __future__ import annotations

import numpy as np
import pytest

from renderer._kernels import raycast, variants
from renderer.params import RenderParams
from renderer.phantoms import shepp_logan
from renderer.pipeline import render
from renderer.volume import Volume

# the scene of each path: RenderParams keywords (pre-classification of uint8 scalars)
_SCENES = {
    (raycast.MODE_OVER_PRE, 1, False, 1): {},
    (raycast.MODE_OVER_POST, 2, True, 1): {"classification": "post", "shading": True},
}


def _volume():
    return Volume((shepp_logan(40) * 255).astype(np.uint8), name="sl40")


def test_every_path_has_a_scene_here():
    assert set(_SCENES) == set(variants.PATHS)


@pytest.mark.parametrize("key", list(_SCENES), ids=lambda k: variants.PATHS[k].__name__)
@pytest.mark.parametrize("filt", ["trilinear", "zoh"])
def test_a_path_kernel_renders_what_the_generic_kernel_renders(key, filt, monkeypatch):
    vol = _volume()
    params = RenderParams(rx=30, ry=-20, rz=10, tf="grey", ert=0.95, filter=filt, **_SCENES[key])
    used = []
    pick = variants.kernel_for

    def spy(*a):
        k = pick(*a)
        used.append(k)
        return k

    monkeypatch.setattr(variants, "kernel_for", spy)
    fast = render(vol, params)
    assert used and all(k is variants.PATHS[key] for k in used)  # the scene takes the path
    monkeypatch.setattr(variants, "kernel_for", lambda *a: raycast.warp_composite)
    generic = render(vol, params)
    assert fast.image.max() > 0.05  # the scene shows something
    np.testing.assert_allclose(fast.image, generic.image, rtol=0, atol=1e-6)
    assert (fast.samples, fast.visited) == (generic.samples, generic.visited)


def test_a_path_kernel_refuses_another_paths_arguments(monkeypatch):
    vol = _volume()
    pre = variants.PATHS[(raycast.MODE_OVER_PRE, 1, False, 1)]
    monkeypatch.setattr(variants, "kernel_for", lambda *a: pre)
    with pytest.raises(ValueError, match="another path"):
        render(vol, RenderParams(rx=30, tf="grey", classification="post"))
    with pytest.raises(ValueError, match="another path"):
        render(vol, RenderParams(rx=30, tf="grey", shading=True))
