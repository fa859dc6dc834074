"""The warp kernel's walk helpers (renderer/_kernels/walk.py) against brute force.

``march`` lets a MIP / MinIP ray leap on from leaf to leaf.  Checked on random leaf grids and
rays: every point before the parameter it returns (less ``RUN_EPS``) lies in a leaf that
cannot change the ray's extreme (points sampled every 1/400 of a step, their leaf found as
the kernel finds a sample's; ``leaf_of`` itself for the point after the stop), and, where it stopped inside the grid
and not at a near tie of two faces, the point just after lies in a leaf that can.
"""

from __future__ import annotations

import numpy as np
import pytest

from renderer._kernels.walk import RUN_EPS, inverse, leaf_of, march

SHIFT = 2  # leaves of 4 voxels


def _leaf(p, n, nb):
    return [leaf_of(float(p[i]), int(n[i]), SHIFT, int(nb[i])) for i in range(3)]


def _leaves(points, n, nb):
    """(x, y, z) leaf indices [k, 3] of points [k, 3], as ``leaf_of`` finds them: clamped
    into the data, then the 4-voxel block, the last one taking what lies beyond."""
    q = np.clip(points, 0.0, n - 1.0)
    return np.minimum(np.floor(q).astype(np.int64) >> SHIFT, nb - 1)


@pytest.mark.nojit
@pytest.mark.parametrize("mip", [True, False])
@pytest.mark.parametrize("seed", range(12))
def test_a_march_leaps_only_leaves_that_cannot_change_the_extreme(seed, mip):
    rng = np.random.default_rng(seed)
    nb = rng.integers(3, 8, 3)  # leaves along x, y, z
    n = nb * 4 - rng.integers(0, 3, 3)  # voxels: the last leaf may be partial
    # about two thirds of the leaves can be leapt by a ray whose extreme is 2 (max <= 2 / min >= 2)
    stat = rng.choice([0.0, 1.0, 2.0, 3.0], size=(nb[2], nb[1], nb[0]), p=[0.25, 0.25, 0.2, 0.3])
    if not mip:
        stat = 4.0 - stat
    flat = np.ascontiguousarray(stat.ravel())
    acc = 2.0
    leapable = (lambda k: flat[k] <= acc) if mip else (lambda k: flat[k] >= acc)

    def index(b):
        return (b[2] * nb[1] + b[1]) * nb[0] + b[0]

    stopped_inside = 0
    for _ in range(25):
        p0 = rng.uniform(0, n - 1)
        d = rng.normal(size=3)
        d /= np.linalg.norm(d)
        b0 = _leaf(p0, n, nb)
        flat[index(b0)] = 0.0 if mip else 4.0  # the ray leaps its first leaf
        idp = [inverse(float(x)) for x in d]
        t = march(*map(float, p0), *idp, *b0, 4, *map(int, nb), flat, flat, acc, mip, np.inf)
        assert t > 0.0
        s = np.arange(0.0, min(t - RUN_EPS, 4.0 * n.max()), 1 / 400)
        b = _leaves(p0 + s[:, None] * d, n, nb)
        ok = leapable((b[:, 2] * nb[1] + b[:, 1]) * nb[0] + b[:, 0])
        assert ok.all(), (s[~ok][:3], t)
        if np.isfinite(t):
            q = p0 + t * d  # on a face of the leaf grid: on two at a near tie
            near_tie = np.count_nonzero(np.abs(q - 4 * np.round(q / 4)) < 1e-5) >= 2
            if not near_tie:
                after = _leaf(p0 + (t + 1e-6) * d, n, nb)
                stopped_inside += 1
                assert not leapable(index(after)), t
    assert stopped_inside > 0
