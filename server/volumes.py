"""Volume sources: the built-in head, phantoms by name, and files (see server.readers).

``load_volume(name_or_path)`` returns a :class:`renderer.volume.Volume`.  Names are looked
up first (``mri_head`` is the default); anything else is treated as a file path.
"""

from __future__ import annotations

import json
from importlib import resources
from pathlib import Path

import numpy as np

from renderer.phantoms import PHANTOMS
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


def load_volume(name_or_path: str) -> Volume:
    """A built-in by name, else a file (``.npy`` here; more formats in server.readers)."""
    if name_or_path in builtin_names():
        return load_builtin(name_or_path)
    path = Path(name_or_path)
    if not path.is_file():
        raise ValueError(f"volume {name_or_path!r} is neither a built-in ({', '.join(builtin_names())}) nor a readable file")
    try:
        from server import readers  # noqa: PLC0415 (optional until the readers land)
    except ImportError:
        readers = None
    if readers is not None:
        return readers.read_volume(path)
    if path.suffix != ".npy":
        raise ValueError(f"unsupported volume file {path.name!r}: expected .npy")
    return Volume(np.load(path, allow_pickle=False), name=path.stem)
