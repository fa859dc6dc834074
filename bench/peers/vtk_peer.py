"""VTK's CPU ray caster (vtkFixedPointVolumeRayCastMapper) set up to show PermWeb's picture.

The same bytes (a vtkImageData over the same uint8 array, spacing dx, dy, dz), the same
transfer function as vtkColorTransferFunction + vtkPiecewiseFunction (the TF's control
points, piecewise linear, clamped), ScalarOpacityUnitDistance = SampleDistance = PermWeb's
reference step (the smallest spacing), trilinear interpolation, the same Phong
coefficients with a white headlight (ambient, diffuse and specular colour 1), two-sided
lighting, 2 threads, parallel projection, offscreen.

The camera reproduces PermWeb's screen (renderer.view): direction of projection
``R^T (0, 0, 1)``, view-up ``R^T (0, -1, 0)`` (screen y down), one pixel = one virtual
voxel ``h`` (ParallelScale = rows * h / 2), the window PermWeb's image size, and the focal
point placed so that the volume centre lands on PermWeb's screen centre ``c_s``.

Early ray termination is VTK's own and cannot be set: the fixed-point compositor stops a
ray when its remaining opacity drops below 0xff / 0x8000 (accumulated alpha >= 0.992).
"""

from __future__ import annotations

import os
import time

import numpy as np

from renderer.transfer import TransferFunction

if not os.environ.get("DISPLAY"):
    # No X server: use the EGL window (Mesa) straight away instead of failing over to it.
    os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")

import vtkmodules.vtkRenderingOpenGL2  # noqa: E402,F401  (factory overrides)
import vtkmodules.vtkRenderingVolumeOpenGL2  # noqa: E402,F401
from vtkmodules.util import numpy_support  # noqa: E402
from vtkmodules.vtkCommonCore import VTK_UNSIGNED_CHAR, VTK_UNSIGNED_SHORT, vtkVersion  # noqa: E402
from vtkmodules.vtkCommonDataModel import vtkImageData, vtkPiecewiseFunction  # noqa: E402
from vtkmodules.vtkRenderingCore import (  # noqa: E402
    vtkColorTransferFunction,
    vtkLight,
    vtkRenderer,
    vtkRenderWindow,
    vtkVolume,
    vtkVolumeProperty,
    vtkWindowToImageFilter,
)
from vtkmodules.vtkRenderingVolume import vtkFixedPointVolumeRayCastMapper  # noqa: E402

VTK_ERT = 1.0 - 0xFF / 0x8000  # VTK's fixed early-termination opacity


def version() -> str:
    return vtkVersion.GetVTKVersion()


class VtkPeer:
    """One VTK pipeline over one volume; change TF / mode / shading / view, then render."""

    def __init__(self, data: np.ndarray, spacing_zyx, threads: int = 2):
        data = np.ascontiguousarray(data)
        if data.dtype == np.uint8:
            vtype = VTK_UNSIGNED_CHAR
        elif data.dtype == np.uint16:
            vtype = VTK_UNSIGNED_SHORT
        else:
            raise ValueError(f"VtkPeer takes uint8 or uint16 volumes, got {data.dtype}")
        self._data = data  # the vtk array below borrows this buffer
        nz, ny, nx = data.shape
        dz, dy, dx = (float(s) for s in spacing_zyx)
        self.spacing_xyz = np.array([dx, dy, dz])
        self.shape_xyz = np.array([nx, ny, nz])
        img = vtkImageData()
        img.SetDimensions(nx, ny, nz)
        img.SetSpacing(dx, dy, dz)
        img.SetOrigin(0.0, 0.0, 0.0)
        arr = numpy_support.numpy_to_vtk(data.ravel(), deep=False, array_type=vtype)
        img.GetPointData().SetScalars(arr)
        self._img, self._arr = img, arr
        self.h = float(min(dx, dy, dz))

        m = vtkFixedPointVolumeRayCastMapper()
        m.SetInputData(img)
        m.SetNumberOfThreads(threads)
        m.AutoAdjustSampleDistancesOff()
        m.LockSampleDistanceToInputSpacingOff()
        m.SetSampleDistance(self.h)
        m.SetImageSampleDistance(1.0)
        m.SetBlendModeToComposite()
        self.mapper = m

        self.ctf = vtkColorTransferFunction()
        self.otf = vtkPiecewiseFunction()
        prop = vtkVolumeProperty()
        prop.SetColor(self.ctf)
        prop.SetScalarOpacity(self.otf)
        prop.SetScalarOpacityUnitDistance(self.h)
        prop.SetInterpolationTypeToLinear()
        prop.ShadeOff()
        self.prop = prop

        vol = vtkVolume()
        vol.SetMapper(m)
        vol.SetProperty(prop)
        ren = vtkRenderer()
        ren.AddVolume(vol)
        ren.SetBackground(0.0, 0.0, 0.0)
        # The headlight of PermWeb's Phong model (ka + kd |N.L| + ks |N.L|^n, two-sided).
        # VTK's automatic headlight has ambient colour black, so ka would count for nothing:
        # our own light, white in all three terms, intensity 1.
        light = vtkLight()
        light.SetLightTypeToHeadlight()
        light.SetAmbientColor(1.0, 1.0, 1.0)
        light.SetDiffuseColor(1.0, 1.0, 1.0)
        light.SetSpecularColor(1.0, 1.0, 1.0)
        light.SetIntensity(1.0)
        ren.AutomaticLightCreationOff()
        ren.AddLight(light)
        ren.TwoSidedLightingOn()
        rw = vtkRenderWindow()
        rw.SetOffScreenRendering(1)
        rw.AddRenderer(ren)
        self.ren, self.rw, self.volume = ren, rw, vol
        self._grab = vtkWindowToImageFilter()
        self._grab.SetInput(rw)
        self._grab.ShouldRerenderOff()
        self._grab.SetInputBufferTypeToRGB()
        self._grab.ReadFrontBufferOff()

    # ---- scene ---------------------------------------------------------------------
    def set_tf(self, tf: TransferFunction) -> None:
        self.ctf.RemoveAllPoints()
        self.otf.RemoveAllPoints()
        for v, r, g, b, a in tf.points:
            self.ctf.AddRGBPoint(v, r, g, b)
            self.otf.AddPoint(v, a)
        self.ctf.ClampingOn()
        self.otf.ClampingOn()

    def set_mode(self, mode: str) -> None:
        if mode == "composite":
            self.mapper.SetBlendModeToComposite()
        elif mode == "mip":
            self.mapper.SetBlendModeToMaximumIntensity()
        else:
            raise ValueError(f"VtkPeer has no mode {mode!r}")

    def set_shading(self, on: bool, ka=0.3, kd=0.6, ks=0.3, shininess=20.0) -> None:
        p = self.prop
        if on:
            p.ShadeOn()
            p.SetAmbient(ka)
            p.SetDiffuse(kd)
            p.SetSpecular(ks)
            p.SetSpecularPower(shininess)
        else:
            p.ShadeOff()

    def set_view(self, geom) -> None:
        """Camera = PermWeb's screen for this geometry (see the module docstring)."""
        R = np.asarray(geom.R, dtype=np.float64)
        e1, e2, e3 = R[0], R[1], R[2]  # screen x, y (down), z (into the screen) in object axes
        rows, cols = geom.image_shape
        h = float(geom.h)
        centre = (self.shape_xyz - 1) / 2.0 * self.spacing_xyz
        off = (geom.c_s[0] - (cols - 1) / 2.0) * e1 + (geom.c_s[1] - (rows - 1) / 2.0) * e2
        focal = centre - h * off
        dist = 2.0 * float(np.linalg.norm(self.shape_xyz * self.spacing_xyz)) + 10.0
        cam = self.ren.GetActiveCamera()
        cam.ParallelProjectionOn()
        cam.SetFocalPoint(*focal)
        cam.SetPosition(*(focal - dist * e3))
        cam.SetViewUp(*(-e2))
        cam.SetParallelScale(rows * h / 2.0)
        self.rw.SetSize(int(cols), int(rows))
        self.ren.ResetCameraClippingRange()

    # ---- frames --------------------------------------------------------------------
    def render(self) -> float:
        """One frame; wall milliseconds of vtkRenderWindow.Render()."""
        t = time.perf_counter()
        self.rw.Render()
        return (time.perf_counter() - t) * 1e3

    @property
    def ray_cast_ms(self) -> float:
        """The mapper's own time for the last frame (TimeToDraw), ms."""
        return float(self.mapper.GetTimeToDraw()) * 1e3

    def image(self) -> np.ndarray:
        """The last frame as float RGB in [0, 1], rows top-down (PermWeb's orientation)."""
        self._grab.Modified()
        self._grab.Update()
        out = self._grab.GetOutput()
        w, hgt, _ = out.GetDimensions()
        a = numpy_support.vtk_to_numpy(out.GetPointData().GetScalars()).reshape(hgt, w, -1)
        return a[::-1, :, :3].astype(np.float32) / 255.0
