"""DICOM series folders through pydicom; see the package docstring."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from renderer.volume import Volume

from .common import DEFAULT_MAX_VOXELS, VolumeError, check_max_voxels, check_voxels, make_volume


#: Smallest slice (rows and columns) a series may have: a series of thousands of 1 x 1 or
#: 2 x 2 "images" is not a scan, and costs a header parse per file to find out.
MIN_SLICE_SIDE = 4


def _dicom_modality(tag: str | None) -> str:
    t = (tag or "").strip().upper()
    if not t:
        return "unknown"
    return {"CT": "CT", "MR": "MRI"}.get(t, t)


def _floats(ds, keyword: str, n: int, label: str) -> np.ndarray:
    val = ds.get(keyword)
    if val is None:
        raise VolumeError(f"{label}: {keyword} is missing; cannot place the slice")
    try:
        v = np.array([float(x) for x in val], dtype=np.float64)
    except (TypeError, ValueError):
        raise VolumeError(f"{label}: {keyword} is not numeric: {val!r}") from None
    if v.shape != (n,) or not np.isfinite(v).all():
        raise VolumeError(f"{label}: {keyword} must be {n} finite numbers, got {val!r}")
    return v


def _check_decoder(dirlabel: str, fname: str, ts) -> None:
    from pydicom.pixels import get_decoder  # noqa: PLC0415

    if not ts.is_compressed:
        return
    try:
        dec = get_decoder(ts)
    except NotImplementedError:
        raise VolumeError(
            f"{dirlabel}: {fname} has compressed pixel data in transfer syntax {ts.name} ({ts}), "
            "which pydicom cannot decode"
        ) from None
    if not dec.is_available:
        missing = "; ".join(getattr(dec, "missing_dependencies", []) or [])
        raise VolumeError(
            f"{dirlabel}: {fname} has compressed pixel data in transfer syntax {ts.name} ({ts}) "
            f"and no decoder for it is installed" + (f" (install one of: {missing})" if missing else "")
        )


def read_dicom_series(path: str | Path, *, max_voxels: int = DEFAULT_MAX_VOXELS, modality: str | None = None) -> Volume:
    """A directory holding exactly one DICOM series -> Volume (rescaled, sorted along the normal)."""
    import pydicom  # noqa: PLC0415
    from pydicom.errors import InvalidDicomError  # noqa: PLC0415
    from pydicom.uid import ImplicitVRLittleEndian  # noqa: PLC0415

    d = Path(path)
    dl = d.name or str(d)
    max_voxels = check_max_voxels(max_voxels)
    if not d.is_dir():
        raise VolumeError(f"{dl}: a DICOM series is read from a directory holding its files")
    files = sorted(p for p in d.iterdir() if p.is_file() and not p.name.startswith(".") and p.name.upper() != "DICOMDIR")
    if not files:
        raise VolumeError(f"{dl}: directory holds no DICOM files")

    # ---- pass 1: headers only
    heads = []
    for f in files:
        try:
            ds = pydicom.dcmread(str(f), stop_before_pixels=True)
        except InvalidDicomError:
            raise VolumeError(f"{dl}: {f.name} is not a DICOM file; the directory must hold one DICOM series and nothing else") from None
        except Exception as e:
            raise VolumeError(f"{dl}: {f.name} is not a readable DICOM file (truncated?): {e}") from None
        if not heads:  # refused at the first file, not after reading thousands of tiny ones
            r, c = int(ds.get("Rows", 0) or 0), int(ds.get("Columns", 0) or 0)
            if 0 < min(r, c) < MIN_SLICE_SIDE:
                raise VolumeError(f"{dl}: {f.name} is an image of {r} x {c} pixels; the slices of a volume must be at "
                                  f"least {MIN_SLICE_SIDE} x {MIN_SLICE_SIDE}")
        heads.append((f, ds))

    series: dict[str, list[str]] = {}
    for f, ds in heads:
        series.setdefault(str(ds.get("SeriesInstanceUID", "") or "(none)"), []).append(f.name)
    if len(series) > 1:
        parts = ", ".join(f"{uid} ({len(names)} files)" for uid, names in series.items())
        raise VolumeError(f"{dl}: mixed series: the directory holds {len(series)} DICOM series ({parts}); put one series per directory")

    f0, ds0 = heads[0]
    rows, cols = int(ds0.get("Rows", 0) or 0), int(ds0.get("Columns", 0) or 0)
    if rows < 1 or cols < 1:
        raise VolumeError(f"{dl}: {f0.name} has no image (Rows={rows}, Columns={cols})")
    iop0 = _floats(ds0, "ImageOrientationPatient", 6, f"{dl}: {f0.name}")
    ps0 = _floats(ds0, "PixelSpacing", 2, f"{dl}: {f0.name}")
    if not (ps0 > 0).all():
        raise VolumeError(f"{dl}: {f0.name} PixelSpacing must be positive, got {list(ps0)}")
    positions = []
    for f, ds in heads:
        lab = f"{dl}: {f.name}"
        nframes = int(ds.get("NumberOfFrames", 1) or 1)
        if nframes != 1:
            raise VolumeError(f"{lab}: multi-frame image ({nframes} frames) is not supported; expected one slice per file")
        spp = int(ds.get("SamplesPerPixel", 1) or 1)
        if spp != 1:
            raise VolumeError(f"{lab}: {spp} samples per pixel (colour); expected a greyscale image")
        r, c = int(ds.get("Rows", 0) or 0), int(ds.get("Columns", 0) or 0)
        if (r, c) != (rows, cols):
            raise VolumeError(f"{dl}: differing image sizes: {f.name} is {r} x {c}, {f0.name} is {rows} x {cols}")
        iop = _floats(ds, "ImageOrientationPatient", 6, lab)
        if np.abs(iop - iop0).max() > 1e-4:
            raise VolumeError(
                f"{dl}: differing orientations: {f.name} has ImageOrientationPatient {list(iop)}, "
                f"{f0.name} has {list(iop0)}"
            )
        ps = _floats(ds, "PixelSpacing", 2, lab)
        if np.abs(ps - ps0).max() > 1e-4 * ps0.max():
            raise VolumeError(f"{dl}: differing pixel spacings: {f.name} has {list(ps)}, {f0.name} has {list(ps0)}")
        positions.append(_floats(ds, "ImagePositionPatient", 3, lab))
        ts = getattr(getattr(ds, "file_meta", None), "TransferSyntaxUID", None) or ImplicitVRLittleEndian
        _check_decoder(dl, f.name, ts)

    row_dir, col_dir = iop0[:3], iop0[3:]
    if abs(np.linalg.norm(row_dir) - 1) > 1e-3 or abs(np.linalg.norm(col_dir) - 1) > 1e-3 or abs(row_dir @ col_dir) > 1e-3:
        raise VolumeError(f"{dl}: ImageOrientationPatient {list(iop0)} is not two orthogonal unit vectors")
    normal = np.cross(row_dir, col_dir)
    pos = np.array(positions)
    along = pos @ normal
    order = np.argsort(along, kind="stable")
    along = along[order]
    heads = [heads[i] for i in order]
    pos = pos[order]
    n = len(heads)
    check_voxels(dl, (n, rows, cols), max_voxels)

    # in-plane offsets must not drift (sheared stack, e.g. gantry tilt)
    inplane = np.stack([(pos - pos[0]) @ row_dir, (pos - pos[0]) @ col_dir], axis=1)
    drift = np.abs(inplane).max(axis=0) / ps0[::-1]  # in pixels: row dir <-> column spacing
    if n > 1 and drift.max() > 0.5:
        raise VolumeError(
            f"{dl}: slices are not stacked along the slice normal (in-plane offset up to {drift.max():.2f} pixels; "
            "gantry tilt or sheared stack is not supported)"
        )

    if n == 1:
        dz = float(ds0.get("SpacingBetweenSlices", 0) or ds0.get("SliceThickness", 0) or 1.0)
    else:
        gaps = np.diff(along)
        dup = int(np.argmin(gaps))
        if gaps[dup] < 1e-3:
            raise VolumeError(
                f"{dl}: duplicate slice position {along[dup]:.3f} mm along the normal "
                f"({heads[dup][0].name} and {heads[dup + 1][0].name})"
            )
        step = float(np.median(gaps))
        for i, g in enumerate(gaps):
            k = g / step
            if abs(k - 1.0) > 0.05:
                if k > 1.5 and abs(k - round(k)) < 0.1:
                    miss = int(round(k)) - 1
                    raise VolumeError(
                        f"{dl}: missing slices: {miss} slice(s) missing between positions {along[i]:.3f} and "
                        f"{along[i + 1]:.3f} mm ({heads[i][0].name} and {heads[i + 1][0].name}; slice step {step:.3f} mm)"
                    )
                raise VolumeError(
                    f"{dl}: non-uniform slice spacing: gap of {g:.3f} mm between {heads[i][0].name} and "
                    f"{heads[i + 1][0].name}, the median step is {step:.3f} mm"
                )
        dz = float((along[-1] - along[0]) / (n - 1))

    # ---- pass 2: pixel data
    raws, slopes, inters = [], [], []
    for f, _ in heads:
        lab = f"{dl}: {f.name}"
        try:
            ds = pydicom.dcmread(str(f))
        except Exception as e:
            raise VolumeError(f"{lab}: cannot read DICOM file (truncated?): {e}") from None
        ts = getattr(getattr(ds, "file_meta", None), "TransferSyntaxUID", None) or ImplicitVRLittleEndian
        if "PixelData" not in ds:
            raise VolumeError(f"{lab}: has no pixel data")
        try:
            arr = np.asarray(ds.pixel_array)
        except Exception as e:
            raise VolumeError(f"{lab}: cannot decode pixel data (transfer syntax {ts.name}, {ts}): {e}") from None
        if arr.shape != (rows, cols):
            raise VolumeError(f"{lab}: pixel data shape {arr.shape} does not match Rows x Columns {rows} x {cols}")
        raws.append(arr)
        slope, inter = ds.get("RescaleSlope"), ds.get("RescaleIntercept")
        try:
            slopes.append(1.0 if slope is None or slope == "" else float(slope))
            inters.append(0.0 if inter is None or inter == "" else float(inter))
        except (TypeError, ValueError):
            raise VolumeError(f"{lab}: RescaleSlope/RescaleIntercept are not numeric") from None

    stack = np.stack(raws)
    slopes_a, inters_a = np.array(slopes), np.array(inters)
    if not (np.isfinite(slopes_a).all() and np.isfinite(inters_a).all()):
        raise VolumeError(f"{dl}: RescaleSlope/RescaleIntercept must be finite")
    if stack.dtype.kind in "ui" and (slopes_a == 1.0).all() and (inters_a == np.round(inters_a)).all():
        if (inters_a == 0).all():
            data = stack
        else:
            v = stack.astype(np.int64) + inters_a.astype(np.int64)[:, None, None]
            lo, hi = int(v.min()), int(v.max())
            for dt in (np.int16, np.int32):
                if np.iinfo(dt).min <= lo and hi <= np.iinfo(dt).max:
                    break
            data = v.astype(dt)
    else:
        data = (stack.astype(np.float64) * slopes_a[:, None, None] + inters_a[:, None, None]).astype(np.float32)
    mod = modality or _dicom_modality(ds0.get("Modality"))
    return make_volume(dl, data, (dz, float(ps0[0]), float(ps0[1])), d.name, mod)
