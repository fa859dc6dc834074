"""RenderParams and the registries it is checked against: the one source of every setting.

The CLI, the API schema and the HTML form are generated from ``PARAM_CHOICES`` and
``PARAM_RANGES``; ``RenderParams``, :class:`renderer.shade.Lighting` and
:func:`renderer.view.make_geometry` validate with them, so each bound is typed once.
Error messages start with the field name (the server maps a message to its field by it)
and say what the field allows: ``"sampling must be in [0.25, 4], got 9.0"``.
"""

from __future__ import annotations

import numbers
from dataclasses import dataclass, replace

import numpy as np

from . import composite, normals as normals_stage, octree as octree_stage, shade as shade_stage
from ._kernels.raycast import MODE_AVERAGE, MODE_MINIP, MODE_MIP, MODE_OVER_POST, MODE_OVER_PRE
from .gradient import GRADIENTS
from .transfer import PRESETS, TransferFunction, preset
from .view import FITS, View
from .volume import Volume
from .warp import FILTERS

CLASSIFICATIONS = ("pre", "post")
#: Kernel mode of each projection mode; composite mode's depends on the classification
#: order (:func:`kernel_mode`).
MODE_CODES = {"mip": MODE_MIP, "minip": MODE_MINIP, "average": MODE_AVERAGE}

#: Registries of the choice-valued parameters: the CLI, the API schema and the HTML form
#: are generated from these, never typed twice.
PARAM_CHOICES = {
    "mode": composite.MODES,
    "filter": tuple(FILTERS),
    "classification": CLASSIFICATIONS,
    "gradient": GRADIENTS,
    "tf": PRESETS,
    "octree": octree_stage.OCTREE_MODES,
    "normals": normals_stage.NORMALS,
    "fit": FITS,
}
#: Numeric parameters: (minimum, maximum, minimum is exclusive).  Angles are any finite number.
PARAM_RANGES = {
    "ert": (0.0, 1.0, True),
    "sampling": (0.25, 4.0, False),
    "ka": (0.0, 1.0, False),
    "kd": (0.0, 1.0, False),
    "ks": (0.0, 1.0, False),
    "shininess": (1.0, 256.0, False),
    "octree_threshold": (0.0, 255.0, False),
    "zoom": (0.25, 16.0, False),
}
#: The sampling of the viewer's draft frames (web/stream.py's draft rule should read it from
#: here): the coarsest sampling the service renders often, so a Dask placement's ghost
#: layer is cut to cover it (server.distributed.MIN_SAMPLING) and drafts never re-scatter.
DRAFT_SAMPLING = 0.5
#: How an error message names a field whose bare name says too little.
_MESSAGE_NAMES = {"ert": "ert (early ray termination opacity)"}


def interval(name: str) -> str:
    """The allowed range of a numeric parameter as text, e.g. ``"(0, 1]"``."""
    lo, hi, lo_exclusive = PARAM_RANGES[name]
    return f"{'(' if lo_exclusive else '['}{lo:g}, {hi:g}]"


def check_range(name: str, value) -> None:
    """Raise ValueError naming the field and its range unless ``value`` is a real number in
    ``PARAM_RANGES[name]`` (NaN and infinities never are)."""
    lo, hi, lo_exclusive = PARAM_RANGES[name]
    if not (isinstance(value, numbers.Real) and (lo < value if lo_exclusive else lo <= value) and value <= hi):
        raise ValueError(f"{_MESSAGE_NAMES.get(name, name)} must be in {interval(name)}, got {value!r}")


def check_choice(name: str, value) -> None:
    """Raise ValueError naming the field and its choices unless ``value`` is one of
    ``PARAM_CHOICES[name]``."""
    allowed = PARAM_CHOICES[name]
    if value not in allowed:
        raise ValueError(f"{name} must be one of {', '.join(map(str, allowed))}, got {value!r}")


@dataclass(frozen=True)
class RenderParams:
    """Everything that selects an image.  Field names are the API's and the CLI's."""

    rx: float = 0.0
    ry: float = 0.0
    rz: float = 0.0
    mode: str = "composite"
    filter: str = "trilinear"
    classification: str = "pre"
    tf: str | TransferFunction = "grey"
    shading: bool = False
    gradient: str = "central"
    ka: float = 0.3
    kd: float = 0.6
    ks: float = 0.3
    shininess: float = 20.0
    ert: float = 0.99
    sampling: float = 1.0
    octree: str = "auto"
    octree_threshold: float = 0.0
    normals: str = "quantized"
    zoom: float = 1.0
    fit: str = FITS[0]

    def __post_init__(self) -> None:
        View(self.rx, self.ry, self.rz, self.zoom, self.fit)  # validates the angles and the framing
        for name in PARAM_CHOICES:
            value = getattr(self, name)
            if name == "tf" and not isinstance(value, str):
                if not isinstance(value, TransferFunction):
                    raise ValueError("tf must be a preset name or a TransferFunction")
                continue
            check_choice(name, value)
        for name in PARAM_RANGES:
            check_range(name, getattr(self, name))

    @property
    def view(self) -> View:
        return View(self.rx, self.ry, self.rz, self.zoom, self.fit)

    @property
    def lighting(self) -> shade_stage.Lighting:
        return shade_stage.Lighting(self.ka, self.kd, self.ks, self.shininess)

    def with_(self, **kw) -> "RenderParams":
        return replace(self, **kw)


def kernel_mode(params: RenderParams) -> int:
    """The warp kernel's ``MODE_*`` code for ``params`` (mode and classification order)."""
    if params.mode == "composite":
        return MODE_OVER_PRE if params.classification == "pre" else MODE_OVER_POST
    return MODE_CODES[params.mode]


def resolve_tf(volume: Volume, tf: str | TransferFunction) -> TransferFunction:
    """``tf`` itself, or the named preset placed by ``volume``'s value range and percentiles
    (built once per volume and preset: a TransferFunction is immutable)."""
    if isinstance(tf, TransferFunction):
        return tf
    key = ("preset", tf)
    hit = volume.cache.get(key)
    if hit is None:
        st = volume.stats
        hit = volume.cache.put(key, preset(tf, st["vmin"], st["vmax"], st))
    return hit


def coerce_inputs(volume, params: RenderParams | None, kw: dict) -> tuple[Volume, RenderParams]:
    """The (volume, params) of a render-like call: ``params`` fields may come as keywords,
    a bare array becomes a Volume."""
    if params is None:
        params = RenderParams(**kw)
    elif kw:
        params = replace(params, **kw)
    if not isinstance(volume, Volume):
        volume = Volume(np.asarray(volume))
    return volume, params
