"""Render parameters as they travel (JSON).

The protocol carries JSON, never Python objects, so a transfer function crosses it as one of
  "grey"                                    a preset name (renderer.transfer.PRESETS)
  [[value, r, g, b, a], ...]                custom control points (renderer.transfer.custom:
                                            positions strictly increasing, r g b a in [0, 1])
  {"window": [center, width]}               window/level: the grey ramp
                                            renderer.transfer.window_ramp(center, width,
                                            WINDOW_AMAX, vmin, vmax) over the volume's range
and :func:`params_from_json` builds the :class:`renderer.pipeline.RenderParams` (with a
TransferFunction object) where the volume is known: in the worker that renders, and in
the render server's admission check.

Window/level opacity: the ramp rises from 0 at ``center - width/2`` to :data:`WINDOW_AMAX`
at ``center + width/2`` (grey = the value's place in the volume's range).  0.25 is the
``grey`` preset's opacity, so a window is "the grey preset, placed by hand"; it is fixed
rather than a third parameter because a window in a radiology viewer has two.
"""

from __future__ import annotations

import math

from renderer.pipeline import RenderParams
from renderer.transfer import PRESETS, TransferFunction, custom, window_ramp

WINDOW_AMAX = 0.25


def tf_from_json(tf, stats: dict | None = None) -> str | TransferFunction:
    """A preset name, a TransferFunction from control points, or a window ramp (needs the
    volume's ``stats`` for vmin/vmax).  ValueError names what is wrong."""
    if isinstance(tf, str):
        if tf not in PRESETS:
            raise ValueError(f"tf must be one of {', '.join(PRESETS)} or a list of [value, r, g, b, a] control points, got {tf!r}")
        return tf
    if isinstance(tf, TransferFunction):
        return tf
    if isinstance(tf, dict):
        if set(tf) != {"window"}:
            raise ValueError("a window transfer function is {\"window\": [center, width]}")
        w = tf["window"]
        if not (isinstance(w, (list, tuple)) and len(w) == 2 and all(_number(x) for x in w)):
            raise ValueError("window must be [center, width] (two finite numbers)")
        c, width = float(w[0]), float(w[1])
        if not width > 0:
            raise ValueError(f"window_width must be > 0, got {width:g}")
        st = stats or {"vmin": 0.0, "vmax": 1.0}
        return window_ramp(c, width, WINDOW_AMAX, st["vmin"], st["vmax"])
    if isinstance(tf, (list, tuple)):
        return custom(tf)
    raise ValueError("tf must be a preset name or a list of [value, r, g, b, a] control points")


def _number(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def params_from_json(params: dict, stats: dict | None = None) -> RenderParams:
    """RenderParams from the protocol's JSON ``params`` (TypeError / ValueError if invalid)."""
    if not isinstance(params, dict):
        raise ValueError("params must be an object")
    kw = dict(params)
    if "tf" in kw:
        kw["tf"] = tf_from_json(kw["tf"], stats)
    return RenderParams(**kw)
