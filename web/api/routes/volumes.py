"""Volumes: list (GET), upload (POST, multipart), one (GET /{name}), delete (DELETE /{name}).

Upload: the body streams into the data root (web/upload.py; 413 past
PERMWEB_MAX_UPLOAD_BYTES), is committed under its name (409 if taken), and the render
server is asked to read it into shared memory (ADD_VOLUME).  If it does not read as a
volume (truncated, unsupported, over PERMWEB_MAX_VOXELS, ...) the stored files are deleted
again and the answer is a 422 whose message is the reader's; the render server's other
volumes are untouched.  201 answers the volume's record (as in the list).

Delete: the render server drops the name first (its queued requests fail, new ones get
404), then the stored files go.  Built-in volumes and ``--volume`` files are not
deletable (403); an unknown name is 404.
"""

from __future__ import annotations

import contextlib
import os

from fastapi import APIRouter, Request, Response
from fastapi.responses import JSONResponse

from server import storage as st
from web import upload as up
from web.api.deps import ClientDep, SettingsDep, StorageDep
from web.client import RenderFailed
from web.errors import field_error, render_failed_response, unprocessable
from web.models import UploadResult, VolumeInfo, VolumeList

router = APIRouter(tags=["volumes"])

UPLOAD_BODY = {
    "requestBody": {
        "required": True,
        "content": {"multipart/form-data": {"schema": {
            "type": "object",
            "required": ["name", "file"],
            "properties": {
                "name": {"type": "string", "pattern": st.NAME_RE.pattern,
                         "description": "the volume's name: 1-64 of A-Z a-z 0-9 _ . -, starting with a letter or digit"},
                "file": {"type": "array", "items": {"type": "string", "format": "binary"},
                         "description": "one .npy / .nii / .nii.gz / .nrrd / raw file; a .nhdr with its data file(s); "
                                        "or every file of one DICOM series"},
                "shape": {"type": "string", "description": "raw files: z,y,x"},
                "dtype": {"type": "string", "description": "raw files: numpy dtype, e.g. <u2, >i2, float32"},
                "spacing": {"type": "string", "description": "raw and .npy files: dz,dy,dx in mm"},
                "modality": {"type": "string", "description": "override the file's modality (CT, MRI, ...)"},
            },
        }}},
    },
}


@router.get("/volumes", response_model=VolumeList, summary="Loaded volumes: name, shape, dtype, spacing, value range, presets")
async def list_volumes(client: ClientDep) -> dict:
    return {"volumes": await client.volumes()}


@router.get("/volumes/{name}", response_model=VolumeInfo, summary="One loaded volume",
            responses={404: {"description": "unknown volume"}})
async def get_volume(name: str, client: ClientDep):
    vols = await client.volumes()
    for v in vols:
        if v["name"] == name:
            return v
    return JSONResponse(status_code=404, content={"detail": f"unknown volume {name!r}", "field": "volume",
                                                  "allowed": [v["name"] for v in vols]})


def _error(e: up.UploadError) -> JSONResponse:
    if e.status == 422:
        return unprocessable([field_error(e.field, e.message, where="body")])
    return JSONResponse(status_code=e.status, content={"detail": e.message, "message": e.message})


@router.post("/volumes", status_code=201, response_model=UploadResult, openapi_extra=UPLOAD_BODY,
             summary="Upload a volume (multipart: name + file(s))",
             responses={409: {"description": "the name is taken"}, 413: {"description": "over PERMWEB_MAX_UPLOAD_BYTES"},
                        415: {"description": "not multipart/form-data"},
                        422: {"description": "invalid name or field, or the file is not a usable volume (the message says why)"}})
async def upload_volume(request: Request, client: ClientDep, settings: SettingsDep, storage: StorageDep):
    with storage.stage() as staging:
        try:
            upload = await up.receive(request, staging, storage.max_bytes)
            try:
                name = st.validate_name(upload.fields.get("name"))
            except st.StorageError as e:
                msg = "the upload needs a 'name' field" if "name" not in upload.fields else str(e)
                raise up.UploadError(422, msg, "name") from None
            meta = up.metadata(upload, staging)
            try:
                staging.commit(name, meta)
            except st.AlreadyExists as e:
                raise up.UploadError(409, str(e), "name") from None
        except up.UploadError as e:
            if e.status == 413:
                await up.drain(request)
            return _error(e)
    try:
        added = await client.add_volume(name)
    except RenderFailed as e:
        with contextlib.suppress(st.StorageError):
            storage.delete(name)  # not a usable volume (or the name is taken): nothing stays behind
        if e.code in ("bad_volume", "read_error"):
            return unprocessable([field_error("file", e.header.get("message", "not a usable volume"), where="body")])
        if e.code == "already_exists":
            return JSONResponse(status_code=409, content={"detail": e.header.get("message"), "field": "name"})
        return render_failed_response(e, "body", settings.retry_after)
    except BaseException:
        with contextlib.suppress(st.StorageError):
            storage.delete(name)
        raise
    return JSONResponse(status_code=201, headers={"Location": f"{request.url.path}/{name}"},
                        content={"volume": added["volume"], "read_ms": added.get("read_ms"),
                                 "stored": {"kind": meta["kind"], "files": len(upload.files), "bytes": upload.nbytes}})


@router.delete("/volumes/{name}", status_code=204, response_class=Response, summary="Delete an uploaded volume",
               responses={403: {"description": "a built-in or start-up volume"}, 404: {"description": "unknown volume"}})
async def delete_volume(name: str, client: ClientDep, settings: SettingsDep, storage: StorageDep):
    try:
        await client.drop_volume(name)
    except RenderFailed as e:
        if e.code == "unknown_volume" and _stored(storage, name):
            storage.delete(name)  # stored but not loaded (it did not read at start-up)
            return Response(status_code=204)
        return render_failed_response(e, "path", settings.retry_after)
    with contextlib.suppress(st.NotFound):
        storage.delete(name)
    return Response(status_code=204)


def _stored(storage: st.Storage, name: str) -> bool:
    try:
        st.validate_name(name)
    except st.StorageError:
        return False
    return os.path.lexists(storage.root / name)
