"""PermWeb's renderer core: permutation warping (Wittenbrink, HPL-97-116), pure numpy/numba.

    from renderer import Volume, RenderParams, render
    res = render(Volume(data, spacing=(dz, dy, dx)), RenderParams(rx=30, ry=-20, tf="grey"))
    res.image        # float32 [rows, cols, 4], premultiplied RGBA; rows = screen y
    res.stages       # which stages ran, were cached or skipped, and why; ms each

Conventions live at the top of :mod:`renderer.view`; one module per pipeline stage:
gradient, classify, shade (PPS), warp (VWS), composite (CS), octree, bricks (MIMD).
"""

from .bricks import assign, merge, plan, render_bricked, render_part
from .params import PARAM_CHOICES, PARAM_RANGES, RenderParams
from .pipeline import render
from .record import RenderResult, Stage
from .transfer import TransferFunction
from .view import View
from .volume import Volume

__all__ = [
    "PARAM_CHOICES", "PARAM_RANGES", "RenderParams", "RenderResult", "Stage", "TransferFunction", "View",
    "Volume", "assign", "merge", "plan", "render", "render_bricked", "render_part",
]
