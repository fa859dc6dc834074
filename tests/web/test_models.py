"""The API model, the form and the CLI are generated from RenderParams and its registries:
same names, same defaults, same choices and bounds (no process needed)."""

from __future__ import annotations

import argparse
import dataclasses
import typing

import pytest
from pydantic import ValidationError

from renderer.pipeline import PARAM_CHOICES, PARAM_RANGES, RenderParams
from server.config import Settings
from web.cli import build_parser
from web.models import API_FORMATS, RenderBody, RenderRequest, allowed_values

#: fields of the service, after the renderer's own
SERVICE_FIELDS = ["window_center", "window_width", "quality", "budget_ms", "size", "format"]
from web.pages import render_form


def test_request_model_is_renderparams_plus_service_fields():
    names = list(RenderRequest.model_fields)
    assert names == ["volume", *[f.name for f in dataclasses.fields(RenderParams)], *SERVICE_FIELDS]
    assert list(RenderBody.model_fields) == names  # POST: the same names (tf may also be control points)
    for f in dataclasses.fields(RenderParams):
        assert RenderRequest.model_fields[f.name].default == f.default, f.name
    assert RenderRequest().to_render_params() == RenderParams() == RenderBody().to_render_params()


def test_choices_and_ranges_come_from_the_registries():
    for name, choices in PARAM_CHOICES.items():
        if name in RenderRequest.model_fields:
            ann = RenderRequest.model_fields[name].annotation
            assert typing.get_args(ann) == tuple(choices)
            assert allowed_values(name) == list(choices)
    for name, (lo, hi, excl) in PARAM_RANGES.items():
        RenderRequest(**{name: hi})
        with pytest.raises(ValidationError, match=name):
            RenderRequest(**{name: hi + 1})
        if excl:
            with pytest.raises(ValidationError, match=name):
                RenderRequest(**{name: lo})
        else:
            RenderRequest(**{name: lo})
    assert typing.get_args(RenderRequest.model_fields["format"].annotation) == API_FORMATS


def test_octree_threshold_is_exposed_exactly_when_the_renderer_has_it():
    has = "octree_threshold" in {f.name for f in dataclasses.fields(RenderParams)}
    assert ("octree_threshold" in RenderRequest.model_fields) == has
    assert ('name="octree_threshold"' in render_form(["mri_head"])) == has


def test_unknown_names_blank_values_and_non_finite_angles():
    with pytest.raises(ValidationError, match="rotx"):
        RenderRequest(rotx=1)
    with pytest.raises(ValidationError, match="rx"):
        RenderRequest(rx=float("inf"))
    assert RenderRequest(size="").size is None  # an empty form field means the default


def test_cli_render_options_have_the_same_names():
    ap = build_parser()
    sub = next(a for a in ap._actions if isinstance(a, argparse._SubParsersAction))
    render = sub.choices["render"]
    dests = {a.dest for a in render._actions}
    assert {f.name for f in dataclasses.fields(RenderParams)} | {"volume", "size"} <= dests
    assert {"render", "render-server", "serve", "web", "status"} <= set(sub.choices)
    ns = ap.parse_args(["serve", "--volume", "mri_head", "--volume", "sphere", "--workers", "1", "--port", "8123"])
    assert ns.volumes == ["mri_head", "sphere"] and ns.workers == 1 and ns.port == 8123


def test_settings_from_environment(monkeypatch):
    monkeypatch.setenv("PERMWEB_VOLUMES", "mri_head, sphere")
    monkeypatch.setenv("PERMWEB_WORKERS", "3")
    monkeypatch.setenv("PERMWEB_RENDER_TCP", "127.0.0.1:9100")
    s = Settings()
    assert s.host == "127.0.0.1" and s.port == 8000
    assert s.volumes == ["mri_head", "sphere"] and s.workers == 3 and s.render_address == "tcp:127.0.0.1:9100"
    monkeypatch.setenv("PERMWEB_VOLUMES", '["a.npy"]')
    assert Settings().volumes == ["a.npy"]
