"""web.errors: every render-server ErrorCode has one HTTP answer, looked up in one table."""

from __future__ import annotations

import json

import pytest

from server.protocol import ErrorCode, error_header
from web.client import RenderFailed
from web.errors import HTTP_STATUS, render_failed_response


@pytest.mark.parametrize("code, status", [
    (ErrorCode.UNKNOWN_VOLUME, 404), (ErrorCode.VOLUME_DELETED, 404), (ErrorCode.NOT_FOUND, 404),
    (ErrorCode.FORBIDDEN, 403), (ErrorCode.ALREADY_EXISTS, 409), (ErrorCode.BAD_VOLUME, 422),
    (ErrorCode.BAD_NAME, 422), (ErrorCode.BAD_PARAMS, 422), (ErrorCode.TIMEOUT, 504),
    (ErrorCode.NO_DATA_ROOT, 503), (ErrorCode.WORKER_CRASHED, 503), (ErrorCode.SHUTTING_DOWN, 503),
    (ErrorCode.RENDER_ERROR, 500), (ErrorCode.BAD_JOB, 500),
])
def test_each_code_has_its_status(code, status):
    r = render_failed_response(RenderFailed(error_header(code, "why", field="volume", allowed=["a"])), retry_after=3)
    assert r.status_code == status
    body = json.loads(r.body)
    if status == 422:
        assert body["detail"][0]["msg"] == "why" and body["detail"][0]["field"] == "volume"
    elif status == 503:
        assert r.headers["Retry-After"] == "3" and body["detail"] == "why"
    elif status == 500:
        assert body == {"detail": "render failed: why", "code": code.value}
    else:
        assert body["detail"] == "why"
    assert ("allowed" in body) == (code == ErrorCode.UNKNOWN_VOLUME)


def test_default_fields_and_unknown_codes():
    body = json.loads(render_failed_response(RenderFailed(error_header(ErrorCode.ALREADY_EXISTS, "taken"))).body)
    assert body == {"detail": "taken", "field": "name"}
    body = json.loads(render_failed_response(RenderFailed(error_header(ErrorCode.BAD_VOLUME, "truncated"))).body)
    assert body["detail"][0]["field"] == "file"
    r = render_failed_response(RenderFailed({"code": "from_the_future", "message": "?"}))
    assert r.status_code == 500 and json.loads(r.body)["code"] == "from_the_future"
    assert set(HTTP_STATUS) < set(ErrorCode)
