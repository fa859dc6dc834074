"""Volume sources: the built-in head, phantoms by name, and files (see server.readers).

``load_volume(name_or_path)`` returns a :class:`renderer.volume.Volume`.  Names are looked
up first (``mri_head`` is the default); anything else is a file or a DICOM series folder,
read by :func:`server.readers.read_volume` (format by content, then extension).
"""

from __future__ import annotations

import json
from importlib import resources
from pathlib import Path

import numpy as np

from renderer.phantoms import PHANTOMS
from server import readers
from renderer.volume import Volume

DEFAULT_VOLUME = "mri_head"
PHANTOM_SIZE = 64


def builtin_head() -> Volume:
    base = resources.files("server") / "data"
    meta = json.loads((base / "mri_head_volpack.json").read_text())
    with (base / "mri_head_volpack.npz").open("rb") as f:
        data = np.load(f)["data"]
    return Volume(np.ascontiguousarray(data), tuple(meta["spacing_zyx_mm"]), name="mri_head", modality="MRI")


def builtin_names() -> tuple[str, ...]:
    return (DEFAULT_VOLUME, *PHANTOMS)


def load_builtin(name: str) -> Volume:
    if name == DEFAULT_VOLUME:
        return builtin_head()
    if name in PHANTOMS:
        return Volume(PHANTOMS[name](PHANTOM_SIZE), name=name, modality="phantom")
    raise KeyError(name)


def load_volume(name_or_path: str, *, max_voxels: int | None = None, modality: str | None = None, **raw) -> Volume:
    """A built-in by name, else a file or DICOM series directory (see server.readers).

    ``raw`` passes ``raw_shape``, ``raw_dtype`` and ``raw_spacing`` through for raw files.
    """
    if name_or_path in builtin_names():
        return load_builtin(name_or_path)
    path = Path(name_or_path)
    if not path.exists():
        raise ValueError(f"volume {name_or_path!r} is neither a built-in ({', '.join(builtin_names())}) nor an existing file or directory")
    kw = dict(raw)
    if max_voxels is not None:
        kw["max_voxels"] = max_voxels
    if modality is not None:
        kw["modality"] = modality
    return readers.read_volume(path, **kw)
