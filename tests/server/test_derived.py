"""server/derived.py: a shared volume's gradients and normals live once in shared memory for
every worker (the first builds and publishes, the others map), render the same bits as a
private volume's, cost the worker's cache budget nothing, and go with the volume."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest

from renderer.pipeline import RenderParams, render
from renderer.volume import Volume
from server.derived import DerivedBlocks, block_prefix
from server.shm import reclaim_orphans, share


@pytest.fixture
def sv():
    rng = np.random.default_rng(3)
    data = (rng.random((24, 28, 32)) * 200).astype(np.uint8)
    sv = share(Volume(data, (1.0, 1.2, 0.9), name="noise"), index=800 + os.getpid() % 1000)
    yield sv
    sv.close()


def _derived(sv) -> list[str]:
    return sorted(f for f in os.listdir("/dev/shm") if f.startswith(block_prefix(sv.shm.name)))


SCENES = [
    dict(shading=True),  # pre-classified: direction codes
    dict(shading=True, classification="post"),  # packed gradients
    dict(shading=True, normals="exact"),  # the float32 gradient
]


@pytest.mark.parametrize("kw", SCENES)
def test_the_second_worker_maps_what_the_first_built_and_renders_the_same_bits(sv, kw):
    p = RenderParams(20, 30, 10, tf="generic", **kw)
    first, second = sv.volume(), sv.volume()  # two workers' volumes over one block
    private = Volume(np.array(sv.array), sv.spacing)  # no shared store: as before
    a = render(first, p)
    assert a.stage("gradient").status == "ran" and len(_derived(sv)) == 1
    b = render(second, p)
    assert b.stage("gradient").status == "cached"  # built by the other one
    c = render(private, p)
    assert np.array_equal(a.image, c.image) and np.array_equal(b.image, c.image)
    for v in (first, second):
        (arr,) = [getattr(x, "codes", x) for k, x in v.cache._d.items() if k[0] in ("normals", "gradient")]
        assert not arr.flags.writeable  # a view of the block ...
        assert v.cache.nbytes < private.cache.nbytes - arr.nbytes // 2  # ... that costs no budget
    assert len(_derived(sv)) == 1


def test_blocks_go_with_the_volume(sv):
    render(sv.volume(), RenderParams(20, 30, 10, tf="generic", shading=True, classification="post"))
    names = _derived(sv)
    assert len(names) == 1
    sv.close()
    assert _derived(sv) == [] and not os.path.exists(f"/dev/shm/{sv.shm.name}")


def test_the_first_publisher_wins_and_nobody_keeps_two_copies(sv):
    one, two = DerivedBlocks(sv.shm.name), DerivedBlocks(sv.shm.name)
    x = np.arange(1000, dtype=np.uint32).reshape(10, 100)
    a = one.put(("k", 1), x)
    ino = os.stat(one.path(("k", 1))).st_ino
    b = two.put(("k", 1), x + 1)  # a late builder: its copy is dropped for the published one
    assert os.stat(one.path(("k", 1))).st_ino == ino
    assert np.array_equal(a, x) and np.array_equal(b, x) and not b.flags.writeable
    assert two.get(("k", 2)) is None
    assert not [f for f in _derived(sv) if f.endswith(".tmp")]


def test_a_block_of_another_volume_is_not_used(sv, tmp_path):
    store = DerivedBlocks(sv.shm.name)
    store.put(("k",), np.ones(8, np.uint16))
    stranger = DerivedBlocks(sv.shm.name)
    stranger.token = "another volume block"  # e.g. left by a dead server whose pid this one reuses
    assert stranger.get(("k",)) is None and store.get(("k",)) is not None


def test_an_unwritable_store_leaves_the_array_private(sv, monkeypatch):
    store = DerivedBlocks(sv.shm.name)

    def full(*a, **k):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "link", full)
    x = np.arange(64, dtype=np.uint32)
    assert store.put(("k",), x) is x
    assert _derived(sv) == []  # no temporary left behind


def test_a_dead_servers_derived_blocks_are_reclaimed():
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True,
                          text=True, check=True).stdout.strip()
    names = [f"permweb-{dead}-3", f"permweb-{dead}-3-d0123456789abcdef", f"permweb-{dead}-3-d0123456789abcdef.77.tmp"]
    for n in names:
        open(f"/dev/shm/{n}", "wb").close()
    try:
        gone = reclaim_orphans()
        assert set(names) <= set(gone)
    finally:
        for n in names:
            if os.path.exists(f"/dev/shm/{n}"):
                os.unlink(f"/dev/shm/{n}")


def test_a_truncated_block_is_built_again_not_read(sv):
    store = DerivedBlocks(sv.shm.name)
    with open(store.path(("k",)), "wb") as f:
        f.write(b'{"dtype": "<u4", "shape": [1000]')  # cut short: no valid header, no data
    assert store.get(("k",)) is None
    os.unlink(store.path(("k",)))


def test_the_store_sweeps_derived_blocks_left_at_its_end(sv):
    from server.shm import unlink_derived

    store = DerivedBlocks(sv.shm.name)
    store.put(("late",), np.ones(4, np.uint8))  # e.g. published while its volume was dropped
    assert _derived(sv)
    assert unlink_derived(os.getpid()) and _derived(sv) == []
    assert os.path.exists(f"/dev/shm/{sv.shm.name}")  # the volume's own block is its owner's to unlink
