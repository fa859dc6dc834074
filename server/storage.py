"""The data root: where uploaded volumes live, by validated name, strictly inside the root.

* Names match :data:`NAME_RE` (a letter or digit, then up to 63 of ``A-Z a-z 0-9 _ . -``);
  so no separators, no leading dot, no ``..`` components, nothing hidden.
* :meth:`Storage.resolve` maps a *relative* path to a path inside the root: absolute paths,
  ``..`` components, NUL bytes and anything (symlinks included) that resolves outside the
  root are rejected.
* Uploads are written to a hidden temporary file in the root, counted against a size limit
  while streaming, and only then moved to their name (atomically; an existing name is not
  replaced unless ``overwrite=True``), so a rejected or interrupted upload leaves nothing.
* A DICOM series is saved as a directory of files (:meth:`Storage.save_series`).

* A streamed upload (the web tier's ``POST /api/v1/volumes``) goes through a
  :class:`Staging` directory: a hidden ``.upload-*`` directory inside the root that the
  parts are written into as they arrive (one shared byte budget), plus a small metadata
  file (:data:`META`), then renamed to ``<root>/<name>`` in one step.  A stored volume is
  then a directory: the uploaded file(s) under names this module chose, and ``.permweb.json``
  saying how to read them (``kind`` file | header | series, the ``main`` file, raw shape /
  dtype / spacing, modality).
* :meth:`Storage.source` is the only way the render server turns a name into something to
  read: the entry must be a real directory (or a file saved by :meth:`Storage.save`) strictly
  inside the root, holding regular files only - any symbolic link, inside or pointing
  out, is refused before a byte is read.

Errors are :class:`StorageError` (a ValueError) subclasses, so an HTTP layer can map
:class:`NotFound` -> 404, :class:`AlreadyExists` -> 409, :class:`TooLarge` -> 413 and any
other StorageError -> 400.
"""

from __future__ import annotations

import json
import math
import os
import re
import shutil
import tempfile
import time
from collections.abc import Iterable, Mapping
from pathlib import Path, PurePath

#: Default size limit of one upload (a file, or all files of a series together).
DEFAULT_MAX_BYTES = 1 << 30  # 1 GiB

NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")
_TMP_PREFIX = ".upload-"
_CHUNK = 1 << 20
#: The metadata file of a stored volume directory (hidden: not a name, skipped by the readers).
META = ".permweb.json"
#: Files one stored volume may hold (a DICOM series is one file per slice), and the longest
#: client file name kept in its metadata (characters).
MAX_FILES = 10_000
CLIENT_NAME_MAX = 255
#: Largest metadata file read back: per file its stored name (<= 64) and client name, each
#: character at most 12 bytes as JSON (a \\uXXXX surrogate pair), plus the options.
_META_MAX = (64 << 10) + MAX_FILES * (64 + 12 * CLIENT_NAME_MAX + 16)
KINDS = ("file", "header", "series")
#: Read options a stored volume may carry (passed to server.readers.read_volume).
READ_OPTIONS = ("raw_shape", "raw_dtype", "raw_spacing", "modality")


class StorageError(ValueError):
    """A rejected name, path or upload."""


class NotFound(StorageError):
    """No volume of that name."""


class AlreadyExists(StorageError):
    """A volume of that name exists and overwrite was not asked for."""


class TooLarge(StorageError):
    """An upload over the size limit."""


def validate_name(name) -> str:
    """``name`` if it is a valid volume name, else StorageError naming the rule."""
    if not isinstance(name, str) or not NAME_RE.fullmatch(name):
        raise StorageError(
            f"invalid volume name {name!r}: use 1-64 characters A-Z a-z 0-9 _ . -, starting with a letter or digit"
        )
    return name


def _chunks(data) -> Iterable[bytes]:
    """bytes / bytearray / memoryview, a binary file object, or an iterable of byte chunks."""
    if isinstance(data, (bytes, bytearray, memoryview)):
        yield bytes(data)
    elif hasattr(data, "read"):
        while True:
            b = data.read(_CHUNK)
            if not b:
                break
            yield b
    else:
        for b in data:
            if not isinstance(b, (bytes, bytearray, memoryview)):
                raise StorageError(f"upload data must be bytes, got a chunk of {type(b).__name__}")
            yield bytes(b)


class Storage:
    """Volumes stored under one root directory (created if missing)."""

    def __init__(self, root: str | os.PathLike, *, max_bytes: int = DEFAULT_MAX_BYTES):
        if isinstance(max_bytes, bool) or not isinstance(max_bytes, int) or max_bytes < 1:
            raise ValueError(f"max_bytes must be a positive integer, got {max_bytes!r}")
        root = Path(root)
        root.mkdir(parents=True, exist_ok=True)
        self.root = root.resolve(strict=True)
        self.max_bytes = max_bytes

    # ---- paths

    def resolve(self, rel: str | os.PathLike) -> Path:
        """The path of ``rel`` inside the root; StorageError if it is not strictly inside."""
        s = os.fspath(rel)
        if isinstance(s, bytes) or not s or "\x00" in s:
            raise StorageError(f"invalid path {rel!r}")
        pure = PurePath(s)
        if pure.is_absolute() or s.startswith(("/", "\\")) or (len(s) > 1 and s[1] == ":"):
            raise StorageError(f"path {s!r} must be relative to the data root")
        if any(part == ".." for part in re.split(r"[\\/]", s)):
            raise StorageError(f"path {s!r} must not contain '..'")
        target = (self.root / pure).resolve()
        if target == self.root or not target.is_relative_to(self.root):
            raise StorageError(f"path {s!r} resolves outside the data root")
        return target

    def path(self, name: str) -> Path:
        """The path of volume ``name`` (which need not exist yet)."""
        return self.resolve(validate_name(name))

    def exists(self, name: str) -> bool:
        p = self.path(name)
        return p.exists()

    def names(self) -> list[str]:
        """Stored volume names, sorted (temporary and hidden entries are left out)."""
        out = []
        for p in self.root.iterdir():
            if not NAME_RE.fullmatch(p.name):
                continue
            try:
                self.resolve(p.name)
            except StorageError:
                continue  # e.g. a symlink pointing out of the root
            out.append(p.name)
        return sorted(out)

    # ---- writing

    def _write_limited(self, fh, data, budget: int, what: str) -> int:
        n = 0
        for b in _chunks(data):
            n += len(b)
            if n > budget:
                raise TooLarge(f"{what} exceeds the upload limit of {self.max_bytes:,} bytes")
            fh.write(b)
        return n

    def save(self, name: str, data, *, overwrite: bool = False) -> Path:
        """Store ``data`` (bytes, file object or iterable of chunks) as volume ``name``."""
        final = self.path(name)
        if final.exists() and not overwrite:
            raise AlreadyExists(f"volume {name!r} already exists")
        if final.is_dir() and not final.is_symlink():
            raise AlreadyExists(f"volume {name!r} is a series directory; delete it first")
        fd, tmp = tempfile.mkstemp(prefix=_TMP_PREFIX, dir=self.root)
        tmp_path = Path(tmp)
        try:
            with os.fdopen(fd, "wb") as fh:
                n = self._write_limited(fh, data, self.max_bytes, f"upload {name!r}")
            if n == 0:
                raise StorageError(f"upload {name!r} is empty")
            if overwrite:
                os.replace(tmp_path, final)
            else:
                try:
                    os.link(tmp_path, final)  # atomic "create if absent"
                except FileExistsError:
                    raise AlreadyExists(f"volume {name!r} already exists") from None
                tmp_path.unlink()
        except BaseException:
            tmp_path.unlink(missing_ok=True)
            raise
        return final

    def save_series(self, name: str, files: Mapping[str, object], *, overwrite: bool = False) -> Path:
        """Store a DICOM series: ``files`` maps file names (validated like volume names) to data."""
        final = self.path(name)
        if not files:
            raise StorageError(f"series {name!r} has no files")
        for fname in files:
            try:
                validate_name(fname)
            except StorageError:
                raise StorageError(f"invalid file name {fname!r} in series {name!r}") from None
        if final.exists() and not overwrite:
            raise AlreadyExists(f"volume {name!r} already exists")
        tmpdir = Path(tempfile.mkdtemp(prefix=_TMP_PREFIX, dir=self.root))
        try:
            budget = self.max_bytes
            for fname, data in files.items():
                with open(tmpdir / fname, "xb") as fh:
                    budget -= self._write_limited(fh, data, budget, f"series {name!r}")
            if overwrite and final.exists():
                self.delete(name)
            try:
                os.rename(tmpdir, final)  # fails if final appeared meanwhile (non-empty dir or file)
            except OSError:
                raise AlreadyExists(f"volume {name!r} already exists") from None
        except BaseException:
            shutil.rmtree(tmpdir, ignore_errors=True)
            raise
        return final

    def ingest(self, name: str, data, *, series: bool = False, **read_kw):
        """Save (never replacing), then read with :func:`server.readers.read_volume`.

        If the upload does not read as a volume it is deleted again and the reader's
        VolumeError propagates, so a rejected upload leaves the store as it was.  Returns
        the Volume, named ``name``.  ``series=True``: ``data`` maps file names to data.
        """
        from server.readers import read_volume  # noqa: PLC0415

        path = self.save_series(name, data) if series else self.save(name, data)
        try:
            vol = read_volume(path, **read_kw)
        except BaseException:
            self.delete(name)
            raise
        vol.name = name
        return vol


    # ---- streamed uploads

    def stage(self) -> "Staging":
        """A new hidden staging directory in the root for one streamed upload."""
        return Staging(self)

    def clean_staging(self, max_age_s: float = 3600.0) -> int:
        """Remove staging leftovers (``.upload-*``) older than ``max_age_s``; returns how many."""
        n, now = 0, time.time()
        for p in self.root.iterdir():
            if not p.name.startswith(_TMP_PREFIX) or p.is_symlink():
                continue
            try:
                if now - p.lstat().st_mtime < max_age_s:
                    continue
                shutil.rmtree(p) if p.is_dir() else p.unlink()
                n += 1
            except OSError:
                pass
        return n

    # ---- reading (render server)

    def source(self, name: str) -> tuple[Path, dict]:
        """(path to read, read_volume keyword options) of stored volume ``name``.

        Refuses (StorageError) anything but a real file or directory strictly inside the
        root holding regular files only, so no symbolic link is ever followed."""
        validate_name(name)
        entry = self.root / name
        if entry.is_symlink():
            raise StorageError(f"stored volume {name!r} is a symbolic link; refusing to follow it")
        if not entry.exists():
            raise NotFound(f"no stored volume {name!r}")
        p = self.path(name)
        if p.is_file():
            return p, {}  # saved by Storage.save: one file, format by content
        if not p.is_dir():
            raise StorageError(f"stored volume {name!r} is not a regular file or directory")
        files = {}
        for e in p.iterdir():
            if e.is_symlink():
                raise StorageError(f"stored volume {name!r}: {e.name} is a symbolic link; stored volumes hold regular files only")
            if not e.is_file():
                raise StorageError(f"stored volume {name!r}: {e.name} is not a regular file")
            files[e.name] = e
        meta = {}
        if META in files:
            if files[META].stat().st_size > _META_MAX:
                raise StorageError(f"stored volume {name!r}: {META} is too large")
            try:
                meta = json.loads(files[META].read_text())
            except (UnicodeDecodeError, json.JSONDecodeError) as e:
                raise StorageError(f"stored volume {name!r}: {META} is not JSON: {e}") from None
            if not isinstance(meta, dict):
                raise StorageError(f"stored volume {name!r}: {META} must be an object")
        kind = meta.get("kind", "series")
        if kind not in KINDS:
            raise StorageError(f"stored volume {name!r}: unknown kind {kind!r}")
        kw = {k: meta[k] for k in READ_OPTIONS if meta.get(k) is not None}
        if kind == "series":
            return p, kw
        main = meta.get("main")
        try:
            validate_name(main)
        except StorageError:
            raise StorageError(f"stored volume {name!r}: invalid main file {main!r}") from None
        if main not in files:
            raise StorageError(f"stored volume {name!r}: main file {main!r} is missing")
        return self.resolve(f"{name}/{main}"), kw

    # ---- deleting

    def delete(self, name: str) -> None:
        """Remove volume ``name`` (a file, or a series directory)."""
        validate_name(name)
        p = self.root / name
        if p.is_symlink():
            p.unlink()  # the link only, never its target
            return
        p = self.path(name)
        if not p.exists():
            raise NotFound(f"no stored volume {name!r}")
        if p.is_dir():
            shutil.rmtree(p)
        else:
            p.unlink()


class Staging:
    """One streamed upload being written: a hidden directory inside the root.

    ``open(fname)`` gives a writer for one file (``fname`` validated like a volume name);
    every writer draws on one budget of ``storage.max_bytes``; ``commit(name)`` writes the
    metadata and renames the directory to ``<root>/<name>`` (AlreadyExists if the name is
    taken - by anything, a symbolic link included: rename never follows it); ``discard()``
    (also on leaving a ``with`` block without a commit) removes it.
    """

    def __init__(self, storage: Storage):
        self.storage = storage
        self.dir = Path(tempfile.mkdtemp(prefix=_TMP_PREFIX, dir=storage.root))
        self.used = 0
        self.files: dict[str, int] = {}
        self.committed: Path | None = None

    def __enter__(self) -> "Staging":
        return self

    def __exit__(self, *exc) -> None:
        if self.committed is None:
            self.discard()

    def open(self, fname: str) -> "_Writer":
        try:
            validate_name(fname)
        except StorageError:
            raise StorageError(f"invalid file name {fname!r}") from None
        if fname in self.files or fname == META:
            raise StorageError(f"file {fname!r} given twice")
        self.files[fname] = 0
        return _Writer(self, fname, open(self.dir / fname, "xb"))

    def _count(self, fname: str, n: int) -> None:
        self.used += n
        self.files[fname] += n
        if self.used > self.storage.max_bytes:
            raise TooLarge(f"upload exceeds the limit of {self.storage.max_bytes:,} bytes")

    def commit(self, name: str, meta: dict) -> Path:
        validate_name(name)
        if os.path.lexists(self.storage.root / name):  # a file, a directory or a (dangling) link
            raise AlreadyExists(f"volume {name!r} already exists")
        final = self.storage.path(name)
        with open(self.dir / META, "x") as f:
            json.dump(meta, f, allow_nan=False)
        try:
            os.rename(self.dir, final)  # atomic; fails if final appeared meanwhile
        except OSError:
            raise AlreadyExists(f"volume {name!r} already exists") from None
        self.committed = final
        return final

    def discard(self) -> None:
        shutil.rmtree(self.dir, ignore_errors=True)


class _Writer:
    def __init__(self, staging: Staging, fname: str, fh):
        self.staging, self.fname, self.fh = staging, fname, fh

    def write(self, b: bytes) -> None:
        self.staging._count(self.fname, len(b))
        self.fh.write(b)

    def close(self) -> None:
        self.fh.close()


def check_read_options(opts: dict) -> dict:
    """Upload read options (raw_shape, raw_dtype, raw_spacing, modality) -> JSON-safe values,
    or StorageError naming the option."""
    out = {}
    for k, v in opts.items():
        if k not in READ_OPTIONS:
            raise StorageError(f"unknown read option {k!r}")
        if v is None:
            continue
        if k in ("raw_shape", "raw_spacing"):
            if not (isinstance(v, (list, tuple)) and len(v) == 3):
                raise StorageError(f"{k} must be three numbers (z, y, x)")
            if k == "raw_shape":
                if not all(isinstance(x, int) and not isinstance(x, bool) and x >= 1 for x in v):
                    raise StorageError(f"{k} must be three positive integers (z, y, x), got {list(v)}")
                v = [int(x) for x in v]
            else:
                if not all(isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) and x > 0 for x in v):
                    raise StorageError(f"{k} must be three positive numbers in mm (dz, dy, dx), got {list(v)}")
                v = [float(x) for x in v]
        elif not (isinstance(v, str) and 0 < len(v) <= 32 and re.fullmatch(r"[A-Za-z0-9<>=|_]+", v)):
            raise StorageError(f"{k} must be a short word, got {v!r}")
        out[k] = v
    return out
