"""Error responses: always JSON with a human message, never a traceback.

422  a parameter is out of range, not one of its choices, or unknown: ``detail`` is
     FastAPI's list of errors, each extended with ``field`` (the parameter's name) and
     ``allowed`` (its choices, or {min, max, min_exclusive}); ``message`` sums them up.
404  unknown volume (``allowed`` lists the loaded ones), or one deleted while the request waited.
403  deleting a built-in or start-up volume.
409  uploading under a name that is taken.
413  an upload over PERMWEB_MAX_UPLOAD_BYTES.
503  render server unreachable or busy (busy adds Retry-After).
504  the render took longer than the render server's limit.
500  the renderer failed on a valid request (the render server keeps serving).
"""

from __future__ import annotations

import logging
import math

from fastapi import FastAPI, Request
from fastapi.encoders import jsonable_encoder
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse

from server.protocol import ErrorCode
from web.client import RenderFailed, RenderServerBusy, RenderServerUnavailable
from web.models import RenderRequest, allowed_values

log = logging.getLogger("permweb.web")

_LOC_ROOTS = ("query", "body", "path", "header")


def field_error(field: str | None, msg: str, typ: str = "value_error", where: str = "query", value=None) -> dict:
    item = {"loc": [where] + ([field] if field else []), "msg": msg, "type": typ, "field": field}
    if value is not None:
        item["input"] = _json_safe(value)
    allowed = allowed_values(field) if field else None
    if allowed is not None:
        item["allowed"] = allowed
    return item


def _json_safe(v):
    """NaN and infinities are not JSON: echoed back as text ("nan", "inf")."""
    return str(v) if isinstance(v, float) and not math.isfinite(v) else v


def unprocessable(errors: list[dict]) -> JSONResponse:
    message = "; ".join(f"{e['field']}: {e['msg']}" if e.get("field") else e["msg"] for e in errors)
    return JSONResponse(status_code=422, content=jsonable_encoder({"detail": errors, "message": message}))


async def validation_handler(request: Request, exc: RequestValidationError) -> JSONResponse:
    return unprocessable(describe_errors(exc.errors()))


def describe_errors(raw, known=None) -> list[dict]:
    """pydantic's errors as the API's items: each with ``field`` and, where known, ``allowed``
    (the 422 body's ``detail``; the stream sends the same items)."""
    errors = []
    for e in raw:
        loc = list(e.get("loc", ()))
        field = next((str(x) for x in reversed(loc) if isinstance(x, str) and x not in _LOC_ROOTS), None)
        item = {"loc": loc, "msg": e.get("msg", "invalid"), "type": e.get("type", "value_error"), "field": field}
        if "input" in e and isinstance(e["input"], (str, int, float, bool)):
            item["input"] = _json_safe(e["input"])
        if e.get("type") == "extra_forbidden":
            item["msg"] = f"unknown parameter {field!r}"
            item["allowed"] = list(known if known is not None else RenderRequest.model_fields)
        else:
            allowed = allowed_values(field) if field else None
            if allowed is not None:
                item["allowed"] = allowed
        errors.append(item)
    return errors


def unavailable(message: str, retry_after: int = 1) -> JSONResponse:
    return JSONResponse(status_code=503, content={"detail": message}, headers={"Retry-After": str(retry_after)})


#: The render server's ErrorCode -> (HTTP status, the field the answer names unless the
#: reply names one, whether ``allowed`` is passed on).  422 answers are FastAPI-shaped
#: (``detail`` is a list, see :func:`field_error`); 503 adds Retry-After; a code not listed
#: (render_error, and any newer one) is a 500 that carries the code.
HTTP_STATUS: dict[ErrorCode, tuple[int, str | None, bool]] = {
    ErrorCode.UNKNOWN_VOLUME: (404, "volume", True),
    ErrorCode.VOLUME_DELETED: (404, "volume", False),
    ErrorCode.NOT_FOUND: (404, "volume", False),
    ErrorCode.FORBIDDEN: (403, "volume", False),
    ErrorCode.ALREADY_EXISTS: (409, "name", False),
    ErrorCode.BAD_VOLUME: (422, "file", False),
    ErrorCode.BAD_NAME: (422, "file", False),
    ErrorCode.BAD_PARAMS: (422, None, False),
    ErrorCode.TIMEOUT: (504, None, False),
    ErrorCode.NO_DATA_ROOT: (503, None, False),
    ErrorCode.WORKER_CRASHED: (503, None, False),
    ErrorCode.SHUTTING_DOWN: (503, None, False),
}


def render_failed_response(exc: RenderFailed, where: str = "query", retry_after: int = 1) -> JSONResponse:
    h = exc.header
    status, field, with_allowed = HTTP_STATUS.get(_code(exc.code), (500, None, False))
    if status == 422:
        return unprocessable([field_error(h.get("field", field), h.get("message", "invalid"), where=where)])
    if status == 503:
        return unavailable(h.get("message", exc.code), retry_after)
    if status == 500:
        return JSONResponse(status_code=500, content={"detail": f"render failed: {h.get('message', exc.code)}", "code": exc.code})
    content = {"detail": h.get("message")}
    if field is not None:
        content["field"] = h.get("field", field)
    if with_allowed:
        content["allowed"] = h.get("allowed", [])
    return JSONResponse(status_code=status, content=content)


def _code(code: str) -> ErrorCode | None:
    try:
        return ErrorCode(code)
    except ValueError:
        return None


def install(app: FastAPI) -> None:
    app.add_exception_handler(RequestValidationError, validation_handler)

    @app.exception_handler(RenderServerUnavailable)
    async def _unavailable(request: Request, exc: RenderServerUnavailable):
        return unavailable(str(exc), request.app.state.settings.retry_after)

    @app.exception_handler(RenderServerBusy)
    async def _busy(request: Request, exc: RenderServerBusy):
        return unavailable(f"render server busy: {exc}; retry later", max(exc.retry_after, request.app.state.settings.retry_after))

    @app.exception_handler(RenderFailed)
    async def _failed(request: Request, exc: RenderFailed):
        return render_failed_response(exc, "body" if request.method == "POST" else "query", request.app.state.settings.retry_after)

    @app.exception_handler(Exception)
    async def _internal(request: Request, exc: Exception):
        log.exception("unhandled error on %s %s", request.method, request.url.path)
        return JSONResponse(status_code=500, content={"detail": f"internal error: {type(exc).__name__}"})
