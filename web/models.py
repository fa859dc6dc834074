"""The API's request model, generated from the renderer so no parameter is typed twice.

``RenderRequest`` = every field of :class:`renderer.pipeline.RenderParams` (same name, same
default), typed from the registries: a name in ``PARAM_CHOICES`` becomes a ``Literal`` of
exactly those choices, a name in ``PARAM_RANGES`` a number with those bounds, a ``bool`` a
bool; angles are any finite float.  A field the renderer adds later appears in the API,
the form and the CLI without an edit here, provided it is a bool, a number or a registered
choice.  Field descriptions reuse the form's labels (web/form.py).

Service-level fields added here: ``volume`` (a loaded volume's name), ``window_center`` and
``window_width`` (window/level: both or neither; they replace ``tf`` by the grey ramp
``window_ramp(center, width, 0.25)`` over the volume's range, see server/scene.py),
``quality`` (manual | auto) and ``budget_ms`` (a frame-time budget > 0, required by
auto, ignored by manual: the render server renders the most accurate calibrated setting
predicted to fit it, see server/calibrations.py), ``size`` (longer side of the image in
pixels, 16..2048; default: the native render size) and ``format`` (png | gif).  Unknown field names are rejected (``extra="forbid"``): a typo
such as ``rotx=30`` is a 422, not a silently ignored parameter.

Two models share the fields: :data:`RenderRequest` (GET, query parameters: ``tf`` is a
preset name) and :data:`RenderBody` (POST, JSON: ``tf`` may also be a custom transfer
function, a list of ``[value, r, g, b, a]`` control points, validated by
renderer.transfer.custom - a 422 names the offending row).
"""

from __future__ import annotations

import dataclasses
import functools
import math
import typing
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, create_model, field_validator, model_validator

from renderer.image import MAX_SIZE
from renderer.pipeline import PARAM_CHOICES, PARAM_RANGES, RenderParams
from renderer.transfer import PRESETS, custom
from server.scene import window_tf
from web.form import LABELS

#: Formats the web API serves (the CLI and the render server also write .npy).
API_FORMATS = ("png", "gif")
DEFAULT_VOLUME = "mri_head"
MIN_SIZE = 16

QUALITY_MODES = ("manual", "auto")
WINDOW_FIELDS = ("window_center", "window_width")

GET_TF_MESSAGE = ("custom transfer functions ([[value, r, g, b, a], ...] control points) are accepted only in the JSON "
                  "body of POST /api/v1/render; GET takes a preset name: " + ", ".join(PRESETS))


def _type_name(t) -> str:
    if isinstance(t, str):
        return t.replace(" ", "")
    return getattr(t, "__name__", str(t))


@functools.cache
def render_param_names() -> tuple[str, ...]:
    """The RenderParams fields the API takes (once per process: every request asks)."""
    return tuple(f.name for f in dataclasses.fields(RenderParams) if _field_spec(f) is not None)


def _field_spec(f: dataclasses.Field):
    """(annotation, FieldInfo) for one RenderParams field, or None if it has no API form."""
    name, default, tn = f.name, f.default, _type_name(f.type)
    desc = LABELS.get(name, name)
    if name in PARAM_CHOICES:
        choices = tuple(PARAM_CHOICES[name])
        return Literal[choices], Field(default, description=f"{desc}: one of {', '.join(map(str, choices))}")
    if tn == "bool":
        return bool, Field(default, description=desc)
    if tn in ("float", "int", "int|float", "float|int"):
        kw: dict = {}
        if name in PARAM_RANGES:
            lo, hi, lo_exclusive = PARAM_RANGES[name]
            if lo is not None:
                kw["gt" if lo_exclusive else "ge"] = lo
            if hi is not None:
                kw["le"] = hi
            desc += f" in {'(' if lo_exclusive else '['}{lo:g}, {hi:g}]" if lo is not None and hi is not None else ""
        if tn == "int":
            return int, Field(default, description=desc, **kw)
        return float, Field(default, description=desc, allow_inf_nan=False, **kw)
    return None  # e.g. a TransferFunction object: not expressible as a query parameter


def _fields(body: bool = False) -> dict:
    out: dict = {
        "volume": (str, Field(DEFAULT_VOLUME, min_length=1, max_length=256,
                              description="name of a loaded volume (GET /api/v1/volumes)")),
    }
    for f in dataclasses.fields(RenderParams):
        spec = _field_spec(f)
        if spec is not None:
            out[f.name] = spec
    if body:
        ann, info = out["tf"]
        out["tf"] = (typing.Union[ann, list[list[float]]],
                     Field(info.default, description="a preset name (" + ", ".join(PRESETS) + ") or custom control points "
                           "[[value, r, g, b, a], ...]: value in data units, strictly increasing; r, g, b, a in [0, 1]"))
    out["window_center"] = (typing.Optional[float], Field(None, allow_inf_nan=False,
                                                          description="window/level centre in data units (with window_width)"))
    out["window_width"] = (typing.Optional[float], Field(None, gt=0, allow_inf_nan=False,
                                                         description="window/level width in data units, > 0 (with window_center)"))
    out["quality"] = (Literal[QUALITY_MODES], Field("manual", description="manual: the parameters as given; auto: the most "
                      "accurate calibrated setting (filter, classification, sampling, ert, octree_threshold) predicted to fit budget_ms"))
    out["budget_ms"] = (typing.Optional[float], Field(None, gt=0, allow_inf_nan=False,
                                                      description="frame-time budget in ms for quality=auto (> 0)"))
    out["size"] = (typing.Optional[int], Field(None, ge=MIN_SIZE, le=MAX_SIZE,
                                               description=f"longer image side in pixels [{MIN_SIZE}, {MAX_SIZE}]; default native"))
    out["format"] = (Literal[API_FORMATS], Field("png", description="png or gif"))
    return out


class _Base(BaseModel):
    model_config = ConfigDict(extra="forbid")

    @model_validator(mode="before")
    @classmethod
    def _blank_is_default(cls, data):
        """An empty form field (``size=``) means "the default", as a browser sends it."""
        if isinstance(data, dict):
            return {k: v for k, v in data.items() if v != ""}
        return data

    def render_params(self) -> dict:
        """The RenderParams keyword arguments (JSON-safe) for the render server; the window,
        if given, travels as tf = {"window": [center, width]} (server/scene.py)."""
        return self._with_window({n: getattr(self, n) for n in render_param_names()})

    def _with_window(self, params: dict) -> dict:
        """``params`` with the window, when both numbers are given, as its tf."""
        if self.window_center is not None and self.window_width is not None:
            params["tf"] = window_tf(self.window_center, self.window_width)
        return params

    def to_render_params(self) -> RenderParams:
        from server.scene import params_from_json

        return params_from_json(self.render_params())

    def cross_field_errors(self, where: str) -> list[tuple[str, str]]:
        """(field, message) for rules across fields: a window needs both numbers and no tf."""
        errs = []
        given = [f for f in WINDOW_FIELDS if getattr(self, f) is not None]
        if len(given) == 1:
            missing = next(f for f in WINDOW_FIELDS if f not in given)
            errs.append((missing, f"window/level needs both window_center and window_width; {given[0]} was given alone"))
        elif given and "tf" in self.model_fields_set:
            errs.append(("tf", "give either tf or window_center/window_width, not both (the window is a transfer function)"))
        elif given:
            c, w = self.window_center, self.window_width
            lo, hi = c - w / 2, c + w / 2
            if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
                errs.append(("window_width", f"window_center ± window_width/2 must be two distinct finite numbers; "
                                             f"got center {c:g}, width {w:g}"))
        if getattr(self, "quality", "manual") == "auto" and self.budget_ms is None:
            errs.append(("budget_ms", "quality=auto needs budget_ms, the frame-time budget in milliseconds (> 0)"))
        return errs

    def quality_header(self) -> dict | None:
        """The RENDER header's ``quality`` (auto only)."""
        return {"budget_ms": self.budget_ms} if self.quality == "auto" else None


class _QueryBase(_Base):
    @field_validator("tf", mode="before", check_fields=False)
    @classmethod
    def _tf_preset_only(cls, v):
        if isinstance(v, (list, dict)) or (isinstance(v, str) and v.lstrip().startswith(("[", "{"))):
            raise ValueError(GET_TF_MESSAGE)
        return v


class _BodyBase(_Base):
    @field_validator("tf", mode="wrap", check_fields=False)
    @classmethod
    def _tf_preset_or_points(cls, v, handler):
        if isinstance(v, str):
            if v not in PRESETS:
                raise ValueError(f"tf must be one of {', '.join(PRESETS)} or a list of [value, r, g, b, a] control points, got {v!r}")
            return v
        if isinstance(v, list):
            tf = custom(v)  # ValueError "control point i: ..." names the row
            return [list(row) for row in tf.points]
        raise ValueError("tf must be a preset name or a list of [value, r, g, b, a] control points")


RenderRequest: type[_Base] = create_model("RenderRequest", __base__=_QueryBase,
                                          __doc__="A render (query parameters): RenderParams fields + volume, window, size, format.",
                                          **_fields())
RenderBody: type[_Base] = create_model("RenderBody", __base__=_BodyBase,
                                       __doc__="A render (JSON body): as RenderRequest, and tf may be custom control points.",
                                       **_fields(body=True))


def _scene_fields() -> dict:
    from server.scene import SCENE_FIELDS

    f = _fields()
    return {k: f[k] for k in (*SCENE_FIELDS, *WINDOW_FIELDS)}


class _SceneBase(_QueryBase):
    def scene_params(self) -> dict:
        from server.scene import SCENE_FIELDS

        return self._with_window({k: getattr(self, k) for k in SCENE_FIELDS})


SceneQuery: type[_Base] = create_model("SceneQuery", __base__=_SceneBase,
                                       __doc__="The scene a calibration is for: RenderParams minus the view and the quality knobs.",
                                       **_scene_fields())


#: Ranges (min, max, min_exclusive) of fields that routes add to the render fields (the
#: turntable's frames, duration_ms): registered by the route that declares them, so its 422
#: names the range like the render fields' do.
ROUTE_RANGES: dict[str, tuple[float, float, bool]] = {}


def allowed_values(name: str):
    """What a field accepts, for error messages and the form: a list of choices, a range
    dict {min, max, min_exclusive}, or None."""
    if name in PARAM_CHOICES:
        return list(PARAM_CHOICES[name])
    if name == "format":
        return list(API_FORMATS)
    if name == "quality":
        return list(QUALITY_MODES)
    if name == "budget_ms":
        return {"min": 0, "max": None, "min_exclusive": True}
    if name == "size":
        return {"min": MIN_SIZE, "max": MAX_SIZE, "min_exclusive": False}
    if name in PARAM_RANGES or name in ROUTE_RANGES:
        lo, hi, ex = PARAM_RANGES.get(name) or ROUTE_RANGES[name]
        return {"min": lo, "max": hi, "min_exclusive": ex}
    f = RenderRequest.model_fields.get(name)
    if f is not None and f.annotation is bool:
        return [True, False]
    return None


class VolumeInfo(BaseModel):
    name: str
    shape: list[int] = Field(description="[z, y, x]")
    dtype: str
    spacing: list[float] = Field(description="(dz, dy, dx) in mm")
    modality: str
    value_range: list[float]
    percentiles: dict[str, float]
    nbytes: int
    shm: str | None = Field(None, description="the render server's shared-memory block (/dev/shm/NAME)")
    origin: str = Field("builtin", description="builtin | file (loaded at start-up) | upload (the data root)")
    deletable: bool = Field(False, description="only uploads can be deleted")
    recommended_presets: list[str] = Field(default_factory=list,
                                           description="the presets that apply to this modality (renderer.transfer.presets_for), most specific first")
    presets: list[dict] = Field(description="transfer-function presets placed for this volume")


class VolumeList(BaseModel):
    volumes: list[VolumeInfo]


class UploadResult(BaseModel):
    volume: VolumeInfo
    read_ms: float | None = Field(None, description="the render server's time to read it into shared memory")
    stored: dict = Field(description="kind (file | header | series), files, bytes")
