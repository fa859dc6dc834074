"""Dependencies shared by the routes (as in the FastAPI full-stack template's api/deps.py):
the settings, the render-server client and the upload storage live on ``app.state``, set by the lifespan.
They are ``async`` only so that FastAPI calls them inline: a plain ``def`` dependency runs in
its thread pool, a thread round trip per dependency per request for reading an attribute.
:func:`QueryOf` validates a query string as one pydantic model (the GET routes), and
:class:`QueryModelRoute` lists that model's fields in the route's OpenAPI parameters."""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends, Request
from fastapi.routing import APIRoute
from fastapi.exceptions import RequestValidationError
from pydantic import BaseModel, ValidationError

from server.config import Settings
from server.storage import Storage
from web.client import RenderClient


async def get_settings(request: Request) -> Settings:
    return request.app.state.settings


async def get_client(request: Request) -> RenderClient:
    return request.app.state.client


async def get_storage(request: Request) -> Storage:
    return request.app.state.storage


SettingsDep = Annotated[Settings, Depends(get_settings)]
StorageDep = Annotated[Storage, Depends(get_storage)]
ClientDep = Annotated[RenderClient, Depends(get_client)]


def query_model(model: type[BaseModel]):
    """``Depends`` that validates the query string as ``model`` (what FastAPI does for an
    ``Annotated[model, Query()]`` parameter, with the same 422: loc ``["query", field]``).

    Why not FastAPI's own: its query-model path inspects every field's annotation on every
    request (sequence or not, aliases), about 0.5 ms for the 27 render fields, where
    pydantic-core validates the whole dict in tens of microseconds.  As FastAPI reads
    them, a field's repeated key counts once (its last value) and an unknown repeated key
    is the list of its values.  FastAPI's schema does not look inside a ``Depends``: a
    route of :class:`QueryModelRoute` lists the parameters (the dependency names its
    model as ``query_model``)."""
    fields = frozenset(model.model_fields)

    async def validated(request: Request):
        given: dict = {}
        for k, v in request.query_params.multi_items():
            if k in given and k not in fields:
                given[k] = (given[k] if isinstance(given[k], list) else [given[k]]) + [v]
            else:
                given[k] = v
        try:
            return model.model_validate(given)
        except ValidationError as e:
            raise RequestValidationError([{**err, "loc": ("query", *err["loc"])} for err in e.errors(include_url=False)]) from None

    validated.query_model = model
    return Depends(validated)


def QueryOf(model: type[BaseModel]):  # noqa: N802  (used as a type in the route's signature)
    """The annotation of a GET route's parameter that is ``model`` validated from the whole
    query string: ``q: QueryOf(RenderRequest)``."""
    return Annotated[model, query_model(model)]


class QueryModelRoute(APIRoute):
    """An ``APIRoute`` that adds to its OpenAPI parameters the fields of every
    :func:`query_model` dependency of its endpoint (:func:`query_openapi`), so that a route
    names its query model once, in its signature."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        models = [m for m in (getattr(d.call, "query_model", None) for d in self.dependant.dependencies) if m]
        if models:
            extra = dict(self.openapi_extra or {})
            extra["parameters"] = [*extra.get("parameters", []),
                                   *(p for m in models for p in query_openapi(m)["parameters"])]
            self.openapi_extra = extra


def query_openapi(model: type[BaseModel]) -> dict:
    """The route's ``openapi_extra``: one query parameter per field of ``model``, as FastAPI
    would list them for ``Annotated[model, Query()]`` (the field's JSON schema, required or not)."""
    props = model.model_json_schema()["properties"]
    params = []
    for name, f in model.model_fields.items():
        p = {"name": name, "in": "query", "required": f.is_required(), "schema": props[name]}
        if f.description:
            p["description"] = f.description
        params.append(p)
    return {"parameters": params}
