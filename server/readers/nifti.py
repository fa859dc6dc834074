"""NIfTI (``.nii``, ``.nii.gz``, ``.hdr``/``.img`` pairs) through nibabel; see the package docstring."""

from __future__ import annotations

import contextlib
import gzip
import math
import struct
from pathlib import Path

import numpy as np

from renderer.volume import Volume

from .common import DEFAULT_MAX_VOXELS, NIFTI_SUFFIXES, VolumeError, check_max_voxels, check_voxels, make_volume, volume_name


def read_nifti(path: str | Path, *, max_voxels: int = DEFAULT_MAX_VOXELS, modality: str | None = None) -> Volume:
    """NIfTI-1/2 (.nii, .nii.gz, .hdr/.img) -> RAS+ canonical Volume with scaling applied."""
    import nibabel as nib  # noqa: PLC0415

    path = Path(path)
    label = path.name
    max_voxels = check_max_voxels(max_voxels)
    with contextlib.ExitStack() as stack:
        try:
            if path.name.lower().endswith(NIFTI_SUFFIXES):
                img = nib.load(str(path))
            else:  # NIfTI content under another name: nibabel goes by the extension, so open it ourselves
                with open(path, "rb") as f:
                    gz = f.read(2) == b"\x1f\x8b"
                fobj = stack.enter_context(gzip.open(path, "rb") if gz else open(path, "rb"))
                hdr = fobj.read(348)
                fobj.seek(0)
                if hdr[344:348] == b"ni1\x00":
                    raise VolumeError(f"{label}: a NIfTI header of a .hdr/.img pair; name the files .hdr and .img")
                sizeof_hdr = hdr[:4]
                klass = nib.Nifti2Image if 540 in struct.unpack("<i", sizeof_hdr) + struct.unpack(">i", sizeof_hdr) else nib.Nifti1Image
                holder = nib.FileHolder(filename=str(path), fileobj=fobj)
                img = klass.from_file_map({"image": holder, "header": holder})
        except VolumeError:
            raise
        except Exception as e:  # nibabel raises many types for bad headers
            raise VolumeError(f"{label}: not a readable NIfTI file (truncated or corrupt header?): {e}") from None
        return _nifti_volume(nib, img, path, label, max_voxels, modality)


def _nifti_volume(nib, img, path: Path, label: str, max_voxels: int, modality: str | None) -> Volume:
    if not isinstance(img, (nib.Nifti1Image, nib.Nifti2Image, nib.Nifti1Pair, nib.Nifti2Pair)):
        raise VolumeError(f"{label}: {type(img).__name__} is not a NIfTI image")
    shape = tuple(int(s) for s in img.shape)
    if len(shape) > 3 and all(s == 1 for s in shape[3:]):
        img = nib.squeeze_image(img)
        shape = tuple(int(s) for s in img.shape)
    if len(shape) != 3:
        extra = f" ({shape[3]} volumes along the 4th axis; extract one first)" if len(shape) == 4 else ""
        raise VolumeError(f"{label}: NIfTI image has shape {shape}; expected a 3-D volume{extra}")
    if min(shape) < 1:
        raise VolumeError(f"{label}: NIfTI image is empty, shape {shape}")
    check_voxels(label, shape, max_voxels)
    try:
        canon = nib.as_closest_canonical(img)
    except Exception as e:
        raise VolumeError(f"{label}: cannot reorient the NIfTI image (degenerate affine?): {e}") from None
    zooms = tuple(float(z) for z in canon.header.get_zooms()[:3])
    if not all(math.isfinite(z) and z > 0 for z in zooms):
        raise VolumeError(f"{label}: NIfTI voxel sizes (pixdim) must be positive, got {zooms}")
    proxy = canon.dataobj
    slope = getattr(proxy, "slope", 1.0)
    inter = getattr(proxy, "inter", 0.0)
    try:
        if slope == 1.0 and inter == 0.0:
            data = np.asanyarray(proxy)
        else:
            data = canon.get_fdata(dtype=np.float32)
    except Exception as e:
        raise VolumeError(f"{label}: cannot read the NIfTI voxel data (truncated file?): {e}") from None
    data = np.asarray(data)
    if data.dtype.kind not in "uifb":
        raise VolumeError(f"{label}: NIfTI data type {data.dtype} is not a scalar integer or float type")
    # canonical array axes are (x=R, y=A, z=S); the renderer wants [z, y, x]
    data = data.transpose(2, 1, 0)
    spacing_zyx = zooms[::-1]
    return make_volume(label, data, spacing_zyx, volume_name(path), modality or "unknown")
