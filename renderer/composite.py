"""CS: the over operator (seed eq. 1), projection modes, and merging of partial images.

Associated colours throughout: ``C_new = (1 - a_front) C_back + C_front``,
``a_new = (1 - a_front) a_back + a_front``.  Partial images (subframes) of object-space
bricks merge pairwise, as a binary tree: per ray the subframe whose first owned screen z
is smaller is in front (every ray meets each brick in one contiguous run, so this is the
exact visibility order).  MIP takes the max, MinIP the min, average sums values and counts.
"""

from __future__ import annotations

import numpy as np

from ._kernels import finish as finish_kernels
from ._kernels import finish_ref
from ._kernels.raycast import MODE_AVERAGE, MODE_MINIP, MODE_MIP, MODE_OVER_POST, MODE_OVER_PRE, ZNONE
from .warp import Subframe

MODES = ("composite", "mip", "minip", "average")


def over(front: np.ndarray, back: np.ndarray) -> np.ndarray:
    """Premultiplied RGBA ``front over back`` (arrays [..., 4])."""
    return front + (1.0 - front[..., 3:4]) * back


def _merge_acc(a: np.ndarray, za: np.ndarray, b: np.ndarray, zb: np.ndarray, mode: int):
    if mode in (MODE_OVER_PRE, MODE_OVER_POST):
        a_front = (za <= zb)[..., None]
        front = np.where(a_front, a, b)
        back = np.where(a_front, b, a)
        return over(front, back).astype(np.float32)
    out = a.copy()
    if mode == MODE_MIP:
        out[..., 0] = np.maximum(a[..., 0], b[..., 0])
    elif mode == MODE_MINIP:
        out[..., 0] = np.minimum(a[..., 0], b[..., 0])
    else:
        out[..., 0] = a[..., 0] + b[..., 0]
    out[..., 1] = a[..., 1] + b[..., 1]
    return out


def empty_subframe(rows: int, cols: int, mode: int, row0: int = 0, col0: int = 0) -> Subframe:
    acc = np.zeros((rows, cols, 4), dtype=np.float32)
    if mode == MODE_MIP:
        acc[..., 0] = -np.inf
    elif mode == MODE_MINIP:
        acc[..., 0] = np.inf
    return Subframe(acc, np.full((rows, cols), ZNONE, np.int32), row0, col0, 0, 0)


def merge_pair(a: Subframe, b: Subframe, mode: int) -> Subframe:
    """Merge two subframes into one over the union of their windows."""
    r0, c0 = min(a.row0, b.row0), min(a.col0, b.col0)
    r1 = max(a.row0 + a.shape[0], b.row0 + b.shape[0])
    c1 = max(a.col0 + a.shape[1], b.col0 + b.shape[1])
    out = empty_subframe(r1 - r0, c1 - c0, mode, r0, c0)
    for s in (a, b):
        sl = (slice(s.row0 - r0, s.row0 - r0 + s.shape[0]), slice(s.col0 - c0, s.col0 - c0 + s.shape[1]))
        out.acc[sl] = _merge_acc(out.acc[sl], out.zfirst[sl], s.acc, s.zfirst, mode)
        out.zfirst[sl] = np.minimum(out.zfirst[sl], s.zfirst)
    out.owned, out.visited = a.owned + b.owned, a.visited + b.visited
    return out


def merge(subframes: list[Subframe], mode: int) -> Subframe:
    """Binary-tree (pairwise) merge, the paper's parallel product, of any number of subframes."""
    if not subframes:
        raise ValueError("merge needs at least one subframe")
    level = list(subframes)
    while len(level) > 1:
        nxt = [merge_pair(level[i], level[i + 1], mode) for i in range(0, len(level) - 1, 2)]
        if len(level) % 2:
            nxt.append(level[-1])
        level = nxt
    return level[0]


def finish(sub: Subframe, shape: tuple[int, int], mode: int, vmin: float, vmax: float,
           consume: bool = False, backend: str = "numba") -> np.ndarray:
    """Accumulators -> float32 RGBA image [rows, cols, 4] (premultiplied; over black).

    ``consume``: the caller is done with ``sub``, so a float32 subframe that covers the
    whole image becomes the image in place (a composite one clipped, a projection's written
    over by its grey picture: :mod:`renderer._kernels.finish`), and no second array of the
    image's size is made per frame.  ``backend="numpy"``: the kernel's plain-numpy twin."""
    sl = (slice(sub.row0, sub.row0 + sub.shape[0]), slice(sub.col0, sub.col0 + sub.shape[1]))
    whole = (consume and sub.acc.dtype == np.float32 and (sub.row0, sub.col0) == (0, 0)
             and tuple(sub.shape) == tuple(shape))
    if mode in (MODE_OVER_PRE, MODE_OVER_POST):
        if whole:
            # the kernel clipped it as it stored it (Subframe.clipped), or clip it here
            return sub.acc if sub.clipped else np.clip(sub.acc, 0.0, 1.0, out=sub.acc)
        img = np.zeros(shape + (4,), dtype=np.float32)
        # clipped as stored: 0 and 1 are exact in float32, so this is the float64 clip's result
        np.clip(sub.acc, 0.0, 1.0, out=img[sl])
        return img
    img = sub.acc if whole else np.zeros(shape + (4,), dtype=np.float32)
    span = vmax - vmin if vmax > vmin else 1.0
    kern = finish_ref if backend == "numpy" else finish_kernels
    kern.grey(sub.acc, mode == MODE_AVERAGE, float(vmin), float(span), img, sub.row0, sub.col0)
    return img
