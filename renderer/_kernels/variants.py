"""The compiled versions of the warp kernel (:mod:`renderer._kernels.raycast`) and the choice
among them.

numba compiles a kernel once per argument types, not per value, so every branch on a mode,
a table or shading stays in the machine code of the one source, and its registers with it.
Here the same source is compiled again with module constants in place of those decisions
(numba freezes a global's value into the machine code, and LLVM drops every branch the
constants decide):

- ``warp_project``: MIP, MinIP and average (``PROJECTION``), without the over modes' code
  (classification tables, shading, early termination, screen tiles);
- one kernel per over-mode path that gained most from it (``P_*``, :data:`PATHS`): the
  default (pre-classified integer scalars, unshaded) and post-classified shading from
  packed gradients.  The pre-classified shaded path did not gain, and each kernel adds its
  compile to a cold start, so the rest stay generic;
- ``warp_composite`` itself for every other over-mode path (classified RGBA volumes,
  exact normals).

Each is compiled on its first use and cached on disk under its own name; the same arguments
go to every one, and a kernel refuses arguments of another path (ValueError), so a wrong
choice cannot leave an image blank.  The gain and the compile times are in
docs/performance.md (fourteenth round: MIP; nineteenth round: the paths).
"""

from __future__ import annotations

import types

from . import follow_sources, threaded
from .raycast import MODE_AVERAGE, MODE_MINIP, MODE_MIP, MODE_OVER_POST, MODE_OVER_PRE, warp_composite

PROJECTION_MODES = (MODE_MIP, MODE_MINIP, MODE_AVERAGE)


def _compiled_with(kernel, name, **constants):
    """``kernel``'s Python source compiled again as ``name``, with module globals replaced by
    ``constants``.  Its own name gives it its own on-disk cache index."""
    fn = getattr(kernel, "py_func", kernel)
    env = dict(fn.__globals__)
    env.update(constants)
    twin = types.FunctionType(fn.__code__, env, name, fn.__defaults__, fn.__closure__)
    twin.__qualname__ = name
    twin.__doc__ = fn.__doc__
    twin.__kwdefaults__ = fn.__kwdefaults__
    return threaded(twin, contract=True)  # as warp_composite


warp_project = _compiled_with(warp_composite, "warp_project", PROJECTION=True)


def table_mode(mode: int, ch: int, shading: bool, packed: bool) -> int:
    """The kernel's table mode for these arguments (as ``warp_composite`` decides it): 1 for
    integer scalars classified per corner (pre, one channel), 2 for post-classified shading
    from packed gradients, 0 otherwise."""
    if mode == MODE_OVER_PRE and ch == 1:
        return 1
    if mode == MODE_OVER_POST and shading and packed:
        return 2
    return 0


#: (mode, table mode, shading, channels) -> the kernel compiled for that path alone.
PATHS = {
    key: _compiled_with(warp_composite, name, P_MODE=key[0], P_TABLE=key[1], P_SHADING=key[2], P_CH=key[3])
    for key, name in (
        ((MODE_OVER_PRE, 1, False, 1), "warp_pre_table"),
        ((MODE_OVER_POST, 2, True, 1), "warp_post_packed"),
    )
}


def kernel_for(mode: int, ch: int = 1, shading: bool = False, packed: bool = False):
    """The compiled kernel that renders these arguments: ``mode`` (``MODE_*``), the data's
    channel count ``ch``, whether the warp shades, and whether packed gradients are given
    (a non-empty ``gscale``)."""
    if mode in PROJECTION_MODES:
        return warp_project
    shading = bool(shading)
    return PATHS.get((mode, table_mode(mode, ch, shading, packed), shading, ch), warp_composite)


follow_sources(warp_composite, warp_project, *PATHS.values())
