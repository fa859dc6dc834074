"""``POST /api/v1/volumes``: a multipart upload streamed straight into the data root.

The body is parsed as it arrives (python-multipart's push parser) and every file part is
written into a :class:`server.storage.Staging` directory *inside the data root* - never a
temporary file elsewhere (Starlette's own form parser would spool to /tmp) - against one
byte budget (``PERMWEB_MAX_UPLOAD_BYTES``, 413 past it).  Form fields are small and kept in
memory.  Then the upload is classified and committed under its name:

  one file                  kind "file" (.npy, .nii, .nii.gz, .nrrd, raw with shape/dtype/
                            spacing); a lone DICOM file is a one-slice series
  several, one .nhdr/.hdr   kind "header": the header and its detached data file(s), which
                            keep their own names (the header refers to them)
  several otherwise         kind "series": the files of one DICOM series

Client file names are never used as paths: a name that is a plain valid name (no
separators, no leading dot; server.storage rules) is kept, anything else becomes
``part-NNNNN`` with its recognised suffix.  The volume ``name`` field follows the same
rules (422 otherwise).
"""

from __future__ import annotations

import json
import re
import time
from dataclasses import dataclass, field

from python_multipart.exceptions import FormParserError
from python_multipart.multipart import MultipartParser, parse_options_header

from server import storage as st

MAX_FIELDS = 32
MAX_FIELD_BYTES = 64 << 10
MAX_FILES = st.MAX_FILES
#: a body whose Content-Length exceeds the limit by more than this is refused unread
MULTIPART_SLACK = 2 << 20
#: bytes read and thrown away after a 413 so the client gets the answer, not a reset
DRAIN_LIMIT = 64 << 20

FIELDS = ("name", "shape", "dtype", "spacing", "modality")
FILE_FIELDS = ("file", "files")
_SUFFIXES = (".nii.gz", ".img.gz", ".hdr.gz", ".nii", ".hdr", ".img", ".nrrd", ".nhdr", ".npy", ".raw", ".bin", ".dat",
             ".vol", ".dcm", ".gz")
HEADER_SUFFIXES = (".nhdr", ".hdr")


class UploadError(Exception):
    def __init__(self, status: int, message: str, field: str | None = None):
        super().__init__(message)
        self.status, self.message, self.field = status, message, field


@dataclass
class StoredFile:
    client_name: str
    stored_name: str
    nbytes: int = 0


@dataclass
class Upload:
    fields: dict[str, str] = field(default_factory=dict)
    files: list[StoredFile] = field(default_factory=list)

    @property
    def nbytes(self) -> int:
        return sum(f.nbytes for f in self.files)


def _suffix(name: str) -> str:
    low = name.lower()
    return next((s for s in _SUFFIXES if low.endswith(s)), "")


def stored_name(client_name: str, taken, index: int) -> str:
    """The client's base name if it is a valid plain name not yet taken, else part-NNNNN<suffix>."""
    base = re.split(r"[\\/]", client_name)[-1]
    if st.NAME_RE.fullmatch(base) and base not in taken and base != st.META:
        return base
    return f"part-{index:05d}{_suffix(base)}"


class _Parser:
    """python-multipart callbacks writing file parts into a Staging directory."""

    def __init__(self, staging: st.Staging):
        self.staging = staging
        self.upload = Upload()
        self._hname = b""
        self._hvalue = b""
        self._disposition = b""
        self._field: str | None = None
        self._value = bytearray()
        self._writer = None
        self._file: StoredFile | None = None

    def on_part_begin(self) -> None:
        self._disposition, self._field, self._value, self._writer, self._file = b"", None, bytearray(), None, None

    def on_header_field(self, data: bytes, start: int, end: int) -> None:
        self._hname += data[start:end]

    def on_header_value(self, data: bytes, start: int, end: int) -> None:
        self._hvalue += data[start:end]

    def on_header_end(self) -> None:
        if self._hname.lower() == b"content-disposition":
            self._disposition = self._hvalue
        self._hname, self._hvalue = b"", b""

    def on_headers_finished(self) -> None:
        _, opts = parse_options_header(self._disposition)
        name = opts.get(b"name")
        if name is None:
            raise UploadError(422, "a multipart part has no field name")
        self._field = name.decode("utf-8", "replace")
        if b"filename" in opts:
            if self._field not in FILE_FIELDS:
                raise UploadError(422, f"file part in field {self._field!r}; send files as 'file'", self._field)
            if len(self.upload.files) >= MAX_FILES:
                raise UploadError(413, f"more than {MAX_FILES} files in one upload", "file")
            client = opts[b"filename"].decode("utf-8", "replace")
            sname = stored_name(client, {f.stored_name for f in self.upload.files}, len(self.upload.files))
            self._file = StoredFile(client, sname)
            self.upload.files.append(self._file)
            self._writer = self.staging.open(sname)
        else:
            if self._field not in FIELDS:
                raise UploadError(422, f"unknown field {self._field!r}; the upload takes {', '.join(FIELDS)} and file(s)",
                                  self._field)
            if len(self.upload.fields) >= MAX_FIELDS or self._field in self.upload.fields:
                raise UploadError(422, f"field {self._field!r} given twice", self._field)

    def on_part_data(self, data: bytes, start: int, end: int) -> None:
        if self._writer is not None:
            self._writer.write(data[start:end])
            self._file.nbytes += end - start
        else:
            self._value += data[start:end]
            if len(self._value) > MAX_FIELD_BYTES:
                raise UploadError(422, f"field {self._field!r} is longer than {MAX_FIELD_BYTES} bytes", self._field)

    def on_part_end(self) -> None:
        if self._writer is not None:
            self._writer.close()
            self._writer = None
        elif self._field is not None:
            try:
                self.upload.fields[self._field] = self._value.decode("utf-8")
            except UnicodeDecodeError:
                raise UploadError(422, f"field {self._field!r} is not UTF-8 text", self._field) from None

    def close(self) -> None:
        if self._writer is not None:
            self._writer.close()


async def receive(request, staging: st.Staging, max_bytes: int) -> Upload:
    """Parse the multipart body into ``staging``; UploadError (413 / 415 / 422) otherwise."""
    ctype = request.headers.get("content-type", "")
    kind, opts = parse_options_header(ctype)
    if kind != b"multipart/form-data" or b"boundary" not in opts:
        raise UploadError(415, "upload a volume as multipart/form-data (curl -F name=... -F file=@...)")
    length = request.headers.get("content-length")
    if length and length.isdigit() and int(length) > max_bytes + MULTIPART_SLACK:
        raise UploadError(413, f"upload of {int(length):,} bytes exceeds the limit of {max_bytes:,} bytes (PERMWEB_MAX_UPLOAD_BYTES)")
    p = _Parser(staging)
    cb = {k: getattr(p, k) for k in ("on_part_begin", "on_part_data", "on_part_end", "on_header_field", "on_header_value",
                                     "on_header_end", "on_headers_finished")}
    parser = MultipartParser(opts[b"boundary"], cb)
    try:
        async for chunk in request.stream():
            if chunk:
                parser.write(chunk)
        parser.finalize()
    except st.TooLarge as e:
        raise UploadError(413, f"{e} (PERMWEB_MAX_UPLOAD_BYTES)") from None
    except st.StorageError as e:
        raise UploadError(422, str(e), "file") from None
    except FormParserError as e:
        raise UploadError(422, f"malformed multipart body: {e}") from None
    finally:
        p.close()
    return p.upload


async def drain(request, limit: int = DRAIN_LIMIT) -> None:
    """Read and discard what is left of the body (so a 413 reaches the client)."""
    n = 0
    try:
        async for chunk in request.stream():
            n += len(chunk)
            if n > limit:
                return
    except Exception:  # noqa: BLE001 - the stream may already be consumed or gone
        return


def _triple(field_name: str, text: str, conv, what: str) -> list:
    t = text.strip()
    try:
        vals = json.loads(t) if t.startswith("[") else [x for x in re.split(r"[,x\s]+", t) if x]
        out = [conv(x) for x in vals]
    except (ValueError, TypeError):
        raise UploadError(422, f"{field_name} must be {what}, got {text!r}", field_name) from None
    if len(out) != 3:
        raise UploadError(422, f"{field_name} must be {what}, got {text!r}", field_name)
    return out


def _int(x) -> int:
    if isinstance(x, float) and not x.is_integer():
        raise ValueError
    return int(x)


def read_options(fields: dict[str, str]) -> dict:
    """The form's raw shape / dtype / spacing and modality as read_volume options."""
    opts: dict = {}
    if "shape" in fields:
        opts["raw_shape"] = _triple("shape", fields["shape"], _int, "three positive integers z,y,x")
    if "spacing" in fields:
        opts["raw_spacing"] = _triple("spacing", fields["spacing"], float, "three positive numbers dz,dy,dx in mm")
    if "dtype" in fields:
        opts["raw_dtype"] = fields["dtype"].strip()
    if fields.get("modality", "").strip():
        opts["modality"] = fields["modality"].strip()
    if ("raw_shape" in opts) != ("raw_dtype" in opts) or (("raw_shape" in opts) and "raw_spacing" not in opts):
        missing = [f for f, k in (("shape", "raw_shape"), ("dtype", "raw_dtype"), ("spacing", "raw_spacing")) if k not in opts]
        raise UploadError(422, f"a raw file needs shape, dtype and spacing (missing: {', '.join(missing)})", missing[0])
    try:
        return st.check_read_options(opts)
    except st.StorageError as e:
        fld = next((f for f, k in (("shape", "raw_shape"), ("dtype", "raw_dtype"), ("spacing", "raw_spacing"),
                                   ("modality", "modality")) if k in str(e)), None)
        raise UploadError(422, str(e).replace("raw_", ""), fld) from None


def classify(upload: Upload, staging: st.Staging) -> dict:
    """The stored volume's metadata: kind, main file, client names (UploadError if unusable)."""
    from server.readers import sniff

    files = upload.files
    if not files:
        raise UploadError(422, "the upload holds no file (send it in a 'file' part)", "file")
    names = {f.stored_name: f.client_name[: st.CLIENT_NAME_MAX] for f in files}
    if len(files) == 1:
        only = files[0].stored_name
        kind = "series" if sniff(staging.dir / only) == "dicom_file" else "file"
        return {"kind": kind, "main": only if kind == "file" else None, "files": names}
    headers = [f.stored_name for f in files if f.stored_name.lower().endswith(HEADER_SUFFIXES)]
    if len(headers) > 1:
        raise UploadError(422, f"several header files in one upload ({', '.join(headers)}); upload one volume at a time", "file")
    if headers:
        return {"kind": "header", "main": headers[0], "files": names}
    return {"kind": "series", "main": None, "files": names}


def metadata(upload: Upload, staging: st.Staging) -> dict:
    meta = classify(upload, staging)
    meta.update(read_options(upload.fields))
    meta.update(uploaded=round(time.time(), 3), bytes=upload.nbytes)
    return meta
