"""web.api.deps.QueryOf (and QueryModelRoute's OpenAPI) against FastAPI's own query-model
path: the same OpenAPI parameters and the same answers (values, defaults, 422 bodies) for the same query strings."""

from typing import Annotated

import pytest
from fastapi import FastAPI, Query
from fastapi.testclient import TestClient

from web import errors
from web.api.deps import QueryModelRoute, QueryOf
from web.api.routes.turntable import TurntableQuery
from web.models import RenderRequest, SceneQuery

MODELS = {"render": RenderRequest, "turntable": TurntableQuery, "scene": SceneQuery}


def _apps(model):
    """(FastAPI's own Annotated[model, Query()], the dependency) as two apps with one route."""
    native, ours = FastAPI(), FastAPI()
    errors.install(native)
    errors.install(ours)

    @native.get("/q")
    async def q_native(q: Annotated[model, Query()]):
        return q.model_dump()

    ours.router.route_class = QueryModelRoute

    @ours.get("/q")
    async def q_ours(q: QueryOf(model)):
        return q.model_dump()

    return native, ours


@pytest.mark.parametrize("name", sorted(MODELS))
def test_openapi_parameters_are_fastapis(name):
    native, ours = _apps(MODELS[name])
    assert ours.openapi()["paths"]["/q"]["get"]["parameters"] == native.openapi()["paths"]["/q"]["get"]["parameters"]


QUERIES = [
    "",
    "rx=30&ry=-12.5&tf=mri_head&shading=true&size=256&format=gif",
    "rx=30&rx=40",  # repeated: the last value
    "size=",  # blank form field: the default
    "rx=abc",
    "rx=nan",
    "size=9999",
    "mode=volume",
    "shading=maybe",
    "rotx=30",  # unknown field
    "rotx=1&rotx=2&filter=cubic",
    "tf=%5B%5B0,0,0,0,0%5D%5D",  # custom points refused on GET
    "window_width=-1&window_center=5",
    "frames=1000&axis=w",
]


@pytest.mark.parametrize("name", sorted(MODELS))
def test_answers_are_fastapis(name):
    native, ours = (TestClient(a) for a in _apps(MODELS[name]))
    for qs in QUERIES:
        a, b = native.get("/q?" + qs), ours.get("/q?" + qs)
        assert (a.status_code, a.json()) == (b.status_code, b.json()), qs
