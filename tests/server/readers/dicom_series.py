"""DICOM series for the tests, written slice by slice with pydicom: :func:`write_slice` (one
file, any transfer syntax, orientation and rescale) and :func:`make_series` (a folder of
them).  Used by the reader, upload, CLI and hostile-input tests."""

from __future__ import annotations

import numpy as np
import pydicom
from pydicom.dataset import Dataset, FileMetaDataset
from pydicom.uid import CTImageStorage, ExplicitVRLittleEndian, MRImageStorage, generate_uid


def rotation(ax_deg, az_deg):
    a, b = np.radians(ax_deg), np.radians(az_deg)
    rx = np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
    rz = np.array([[np.cos(b), -np.sin(b), 0], [np.sin(b), np.cos(b), 0], [0, 0, 1]])
    return rx @ rz


def _ds_str(x):
    return f"{x:.6f}"


def write_slice(
    path,
    pixels,
    *,
    ipp,
    iop,
    ps=(0.7, 0.8),
    slope=1.0,
    inter=0.0,
    modality="CT",
    series_uid,
    instance=1,
    ts=ExplicitVRLittleEndian,
    pixel_bytes=None,
):
    meta = FileMetaDataset()
    sop_class = CTImageStorage if modality == "CT" else MRImageStorage
    meta.MediaStorageSOPClassUID = sop_class
    meta.MediaStorageSOPInstanceUID = generate_uid()
    meta.TransferSyntaxUID = ts
    ds = Dataset()
    ds.file_meta = meta
    ds.SOPClassUID = sop_class
    ds.SOPInstanceUID = meta.MediaStorageSOPInstanceUID
    ds.StudyInstanceUID = "1.2.3.4"
    ds.SeriesInstanceUID = series_uid
    ds.Modality = modality
    ds.InstanceNumber = instance
    ds.ImagePositionPatient = [_ds_str(x) for x in ipp]
    ds.ImageOrientationPatient = [_ds_str(x) for x in iop]
    ds.PixelSpacing = [_ds_str(x) for x in ps]
    ds.SliceThickness = "2.5"
    ds.RescaleSlope = _ds_str(slope)
    ds.RescaleIntercept = _ds_str(inter)
    ds.Rows, ds.Columns = pixels.shape
    ds.SamplesPerPixel = 1
    ds.PhotometricInterpretation = "MONOCHROME2"
    ds.BitsAllocated = ds.BitsStored = 16
    ds.HighBit = 15
    ds.PixelRepresentation = 1 if pixels.dtype.kind == "i" else 0
    if pixel_bytes is None:
        ds.PixelData = pixels.tobytes()
    else:
        ds.PixelData = pixel_bytes
        ds["PixelData"].VR = "OB"
        if ts.is_compressed:
            ds["PixelData"].is_undefined_length = True
    ds.save_as(path, enforce_file_format=True)


ORDER = (3, 0, 4, 1, 2)  # file name / InstanceNumber of the slice at sorted position k
STEP = 2.5


def make_series(d, *, n=5, shape=(6, 7), modality="CT", slope=0.5, inter=-1024.0, dtype=np.uint16, skip=(), per_slice=None, series_uid="1.2.3.4.5"):
    """A series with an oblique orientation, shuffled names and InstanceNumbers.

    Returns the expected [z, y, x] volume after rescaling, in order along the normal.
    """
    d.mkdir(parents=True, exist_ok=True)
    R = rotation(30.0, 20.0)
    row, col, normal = R[:, 0], R[:, 1], R[:, 2]
    iop = [*row, *col]
    origin = np.array([-40.0, 12.5, 100.0])
    per_slice = per_slice or {}
    want = []
    base = np.arange(shape[0] * shape[1]).reshape(shape)
    for k in range(n):
        pix = (base + 100 * k + 10).astype(dtype)
        want.append(pix.astype(np.float64) * slope + inter)
        if k in skip:
            continue
        # the positions run *against* the file names: ORDER maps k to a shuffled label
        label = ORDER[k % len(ORDER)] + 10 * (k // len(ORDER))
        kw = dict(ipp=origin + k * STEP * normal, iop=iop, slope=slope, inter=inter, modality=modality, series_uid=series_uid, instance=n - label)
        kw.update(per_slice.get(k, {}))
        write_slice(d / f"IM{label:04d}.dcm", pix, **kw)
    return np.stack(want)
