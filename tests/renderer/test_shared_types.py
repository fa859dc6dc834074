"""A volume whose derived arrays come from shared memory (read-only, as a render server's
workers map them) renders through the same compiled kernels as a private one: its first
frames compile nothing that a warm-up on a private volume did not."""

from __future__ import annotations

import numpy as np
import pytest
from renderer import RenderParams, render
from renderer.phantoms import sphere
from renderer.volume import Volume
from tests.renderer.kernel_signatures import signature_counts


class _ReadOnlyStore:
    """The ``Volume.shared`` protocol in memory: ``put`` keeps a read-only copy, as
    server.derived.DerivedBlocks hands back its mapping."""

    def __init__(self):
        self.blocks = {}

    def get(self, key):
        return self.blocks.get(key)

    def put(self, key, array):
        a = np.array(array)
        a.flags.writeable = False
        self.blocks[key] = a
        return a


class _FullStore(_ReadOnlyStore):
    """A store that cannot write (``/dev/shm`` full): ``put`` hands the caller's own array back,
    as server.derived.DerivedBlocks does then."""

    def put(self, key, array):
        self.blocks[key] = None
        return array


@pytest.mark.parametrize("store", [_ReadOnlyStore, _FullStore], ids=["shared", "full"])
@pytest.mark.parametrize("kw", [dict(shading=True), dict(shading=True, classification="post"),
                                dict(shading=True, normals="exact"),
                                dict(shading=True, classification="post", normals="exact")],
                         ids=["pre", "post", "pre-exact", "post-exact"])
def test_shared_derived_arrays_compile_nothing_new(kw, store):
    a = (sphere(24)[0] * 200.0).astype(np.uint8)
    a.flags.writeable = False
    params = RenderParams(rx=20.0, ry=30.0, **kw)
    private = render(Volume(a), params)  # as the warm-up renders
    before = signature_counts()
    shared_vol = Volume(a)
    shared_vol.shared = store()
    shared = render(shared_vol, params)
    assert shared_vol.shared.blocks, "the shaded frame put its derived arrays into the store"
    after = signature_counts()
    assert after == before
    assert np.array_equal(shared.image, private.image)
