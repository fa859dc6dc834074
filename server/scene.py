"""Render parameters as they travel (JSON), and the quality knob's tables.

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

quality=auto: :func:`scene_key` is what a calibration depends on (the volume and every
parameter except the view and the knobs the calibration itself varies); tables travel as
JSON (:func:`calibration_to_json` / :func:`calibration_from_json`).
"""

from __future__ import annotations

import dataclasses
import json
import math

from renderer import quality
from renderer.pipeline import RenderParams
from renderer.transfer import PRESETS, TransferFunction, custom, window_ramp

WINDOW_AMAX = 0.25

#: RenderParams fields that select a calibration's scene; the view (rx, ry, rz and its
#: framing zoom, fit: the calibration renders the default frame), the knobs
#: (quality.KNOBS) and ``octree`` (calibrated as "auto") are the calibration's own.
SCENE_FIELDS = tuple(f.name for f in dataclasses.fields(RenderParams)
                     if f.name not in ("rx", "ry", "rz", "zoom", "fit", "octree", *quality.KNOBS))
_DEFAULTS = {f.name: f.default for f in dataclasses.fields(RenderParams)}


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


def window_tf(center: float, width: float) -> dict:
    """The JSON tf of a window/level (what :func:`tf_from_json` turns into the ramp)."""
    return {"window": [center, width]}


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


def _canonical_tf(tf):
    if isinstance(tf, (list, tuple)):
        return [[float(x) for x in row] for row in tf]
    if isinstance(tf, dict) and "window" in tf:
        return {"window": [float(x) for x in tf["window"]]}
    return tf


def scene(params: dict) -> dict:
    """The scene part of JSON ``params``, defaults filled in, numbers canonical."""
    out = {}
    for k in SCENE_FIELDS:
        v = params.get(k, _DEFAULTS[k])
        if k == "tf":
            v = _canonical_tf(v)
        elif isinstance(v, (int, float)) and not isinstance(v, bool):
            v = float(v)
        out[k] = v
    return out


def scene_key(volume: str, params: dict) -> str:
    return json.dumps({"volume": volume, **scene(params)}, sort_keys=True, separators=(",", ":"))


def override(params: dict, setting: dict) -> dict:
    """JSON ``params`` with a calibrated setting's knobs (and the octree mode it was timed with)."""
    return {**params, **setting, "octree": "auto"}


# ---- calibration tables -----------------------------------------------------------------


def calibration_to_json(cal: quality.Calibration, volume: str, params: dict, frames: int, ms: float, **extra) -> dict:
    return {
        "volume": volume,
        "scene": scene(params),
        "angles": [list(a) for a in cal.angles],
        "frames": frames,
        "calibration_ms": round(ms, 1),
        "points": [{"label": p.label, "setting": p.setting, "ms": round(p.ms, 3), "error": p.error, "frontier": p.frontier}
                   for p in cal.points],
        "frontier": [p.label for p in cal.frontier],
        "reference": quality.label(quality.REFERENCE),
        **extra,
    }


def calibration_from_json(table: dict) -> quality.Calibration:
    pts = [quality.Point(dict(p["setting"]), float(p["ms"]), float(p["error"])) for p in table["points"]]
    return quality.Calibration(table["volume"], pts, tuple(tuple(a) for a in table["angles"]))


def choice_json(choice: quality.Choice, budget_ms: float) -> dict:
    return {"label": choice.label, "setting": choice.setting, "predicted_ms": round(choice.predicted_ms, 3),
            "error": choice.error, "fits": choice.fits, "budget_ms": budget_ms}


def header_value(q: dict) -> str:
    """The X-Quality header: the chosen setting's label, '; over budget' when it does not fit."""
    return q["label"] + ("" if q.get("fits", True) else "; over budget")
