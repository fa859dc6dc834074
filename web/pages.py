"""GET / : the PermWeb form (after the original's parameter page, Fig. 17), generated.

Every control comes from :class:`web.models.RenderRequest`, i.e. from RenderParams and
the renderer's registries: a ``Literal`` field becomes a <select> of its choices, a bool a
checkbox, a number an <input type=number> with the registry's bounds; the volume list
comes from the render server.  The form is a plain GET form on /api/v1/render (it works
without JavaScript: the browser shows the image).  With JavaScript the page is the viewer:
static/viewer.js makes the picture the control (drag, keys, wheel, double-click) and the
form live, streams frames over /api/v1/stream (HTTP when the socket fails) and keeps the
view in the URL; static/app.js gives it the form's query and the equivalent CLI command;
static/turntable.js makes the turntable GIF.
"""

from __future__ import annotations

import html
import json
import typing
from importlib import resources
from string import Template

import annotated_types as at
from fastapi import APIRouter
from fastapi.responses import HTMLResponse

from web.api.deps import ClientDep, SettingsDep
from web.client import RenderServerUnavailable
from web.form import ADVANCED, LABELS, PLACEHOLDERS
from renderer.params import PARAM_RANGES
from web.api.routes import turntable  # noqa: F401 - registers the turntable's ranges
from web.models import ROUTE_RANGES, RenderRequest
from web.stream import DRAFT_RULE, DRAFT_RULE_LABEL, REFINE_MS

router = APIRouter(include_in_schema=False)

#: Form defaults that differ from the API's (the API's size default is the native size).
#: A person opening the page gets a shaded, coloured head at once; the API keeps the
#: renderer's plain defaults (grey ramp, no shading) so a bare request stays cheap.
FORM_DEFAULTS = {"size": 256, "tf": "mri_head", "shading": True}


def _template() -> Template:
    return Template((resources.files("web") / "templates" / "form.html").read_text())


def _bounds(info) -> dict:
    out = {}
    for m in info.metadata:
        if isinstance(m, at.Ge):
            out["min"] = m.ge
        elif isinstance(m, at.Gt):
            out["min"] = m.gt
            out["exclusive"] = True
        elif isinstance(m, at.Le):
            out["max"] = m.le
        elif isinstance(m, at.Lt):
            out["max"] = m.lt
    return out


def _attr(v) -> str:
    return html.escape(str(v), quote=True)


def control(name: str, info, value, volumes: list[str] | None = None) -> str:
    """One labelled control for a RenderRequest field."""
    label = html.escape(LABELS.get(name, name))
    ann = info.annotation
    default = info.default
    shown = "" if default is None else (str(default).lower() if isinstance(default, bool) else default)
    data = f'data-default="{_attr(shown)}"'
    if name == "volume":
        opts = "".join(f'<option{" selected" if v == value else ""}>{html.escape(v)}</option>' for v in (volumes or [value]))
        return f'<label>{label}<select name="volume" {data}>{opts}</select></label>'
    if typing.get_origin(ann) is typing.Literal:
        opts = "".join(f'<option{" selected" if c == value else ""}>{html.escape(str(c))}</option>' for c in typing.get_args(ann))
        return f'<label>{label}<select name="{name}" {data}>{opts}</select></label>'
    if ann is bool:
        checked = " checked" if value else ""
        return f'<label class="check"><input type="checkbox" name="{name}" value="true"{checked} {data}> {label}</label>'
    b = _bounds(info)
    rng = "".join(f' {k}="{_attr(b[k])}"' for k in ("min", "max") if k in b)
    step = "1" if ann in (int, typing.Optional[int]) else "any"
    placeholder = f' placeholder="{_attr(PLACEHOLDERS.get(name, "native"))}"' if default is None else ""
    val = "" if value is None else _attr(value)
    hint = ""
    if "min" in b and "max" in b:
        hint = f'<small>{"(" if b.get("exclusive") else "["}{b["min"]:g}, {b["max"]:g}]</small>'
    return (f'<label>{label} {hint}<input type="number" name="{name}" value="{val}" step="{step}"{rng}'
            f'{placeholder} {data}></label>')


def viewer_config() -> dict:
    """What static/viewer.js takes from the registries and web/stream.py rather than typing
    it again: the zoom range, the pause before the full frame, the draft rule (its HTTP
    fallback renders the stream's rule itself)."""
    lo, hi, _ = PARAM_RANGES["zoom"]
    return {"zoom_min": lo, "zoom_max": hi, "refine_ms": REFINE_MS, "draft_rule": DRAFT_RULE,
            "draft_rule_label": DRAFT_RULE_LABEL}


def render_form(volumes: list[str], notice: str = "") -> str:
    main, advanced = [], []
    for name, info in RenderRequest.model_fields.items():
        value = FORM_DEFAULTS.get(name, info.default)
        if name == "volume" and volumes and value not in volumes:
            value = volumes[0]
        (advanced if name in ADVANCED else main).append(control(name, info, value, volumes))
    return _template().substitute(
        controls="\n      ".join(main),
        advanced="\n        ".join(advanced),
        notice=f'<p class="notice">{html.escape(notice)}</p>' if notice else "",
        tt_min_frames=ROUTE_RANGES["frames"][0], tt_max_frames=ROUTE_RANGES["frames"][1],
        viewer_config=json.dumps(viewer_config()).replace("<", "\\u003c"),
    )


@router.get("/", response_class=HTMLResponse)
async def form(client: ClientDep, settings: SettingsDep) -> HTMLResponse:
    notice = ""
    try:
        names = [v["name"] for v in await client.volumes()]
    except RenderServerUnavailable as e:
        names, notice = list(settings.volumes), f"{e}. Renders will fail until it is running."
    return HTMLResponse(render_form(names, notice))
