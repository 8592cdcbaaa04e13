"""What look-dev adds to the stage for viewing only: an orbit camera and light rigs.

Both are authored in the stage's session layer under ``/UsdhairLookdev`` (never in the
look layer, so a saved look carries no viewing state, and never in the source files).
Rig directions are taken in the frame of the stage's own camera, so "front" lights the
side the camera sees on any groom (``usdhair.groom.LOOKDEV_LIGHTS`` gives them in the
frame of the bundled stages, whose cameras look down −Z).
"""

from __future__ import annotations

import math

import numpy as np

from usdhair.errors import SceneError

ROOT = "/UsdhairLookdev"
CAMERA = f"{ROOT}/Camera"
RIG = f"{ROOT}/Rig"
STAGE_RIG = "stage"
DOME_COLOR = (0.03, 0.03, 0.035)        # the dim dome of the bundled look-dev stage
KEY_INTENSITY = 3.0                     # its key light


def _lookdev_rigs():
    from usdhair.groom import LOOKDEV_LIGHTS

    return {f"lookdev:{name}": [("distant", direction, KEY_INTENSITY), ("dome", None, DOME_COLOR)]
            for name, direction in LOOKDEV_LIGHTS.items()}


def rig_names() -> list[str]:
    """The rigs the page offers: the stage's lights, the nine look-dev directions, a
    three-point rig and a dome."""
    return [STAGE_RIG, *_lookdev_rigs(), "three-point", "dome"]


def _rig(name: str):
    rigs = _lookdev_rigs()
    rigs["three-point"] = [("distant", (0.6, 0.7, 0.8), 3.0), ("distant", (-0.8, 0.2, 0.5), 0.8),
                           ("distant", (0.3, 0.6, -0.9), 2.5), ("dome", None, DOME_COLOR)]
    rigs["dome"] = [("dome", None, (0.6, 0.6, 0.6))]
    if name not in rigs:
        raise SceneError(f"unknown light rig {name!r}; choose from {', '.join(rig_names())}")
    return rigs[name]


def _frame(z_axis, position=(0.0, 0.0, 0.0)):
    """A transform whose local +Z points along ``z_axis``, +Y as close to world up as it
    can be, its origin at ``position``."""
    from pxr import Gf

    z = np.asarray(z_axis, float)
    z = z / np.linalg.norm(z)
    up = np.array([0.0, 1.0, 0.0]) if abs(z[1]) < 0.999 else np.array([0.0, 0.0, -1.0])
    x = np.cross(up, z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    rows = [[*x, 0.0], [*y, 0.0], [*z, 0.0], [*np.asarray(position, float), 1.0]]
    return Gf.Matrix4d(*np.array(rows).ravel().tolist())


def _look_at(eye, target):
    # Cameras look down their -Z.
    return _frame(np.asarray(eye, float) - np.asarray(target, float), eye)


class Staging:
    """The orbit camera and the light rig of one look-dev stage."""

    def __init__(self, stage, camera_path: str | None = None):
        from pxr import Usd, UsdGeom, UsdLux

        self.stage = stage
        self.layer = stage.GetSessionLayer()
        cameras = [p for p in stage.Traverse() if p.IsA(UsdGeom.Camera)]
        self.source_lights = [str(p.GetPath()) for p in stage.Traverse() if p.HasAPI(UsdLux.LightAPI)]
        self.target, self.radius = self._subject_bounds()
        source = stage.GetPrimAtPath(camera_path) if camera_path else None
        if source is None or not source:
            settings_camera = self._settings_camera()
            source = settings_camera or (cameras[0] if cameras else None)
        with Usd.EditContext(stage, self.layer):
            UsdGeom.Xform.Define(stage, ROOT)
            camera = UsdGeom.Camera.Define(stage, CAMERA)
            if source is not None:
                src = UsdGeom.Camera(source)
                for getter in ("Projection", "FocalLength", "HorizontalAperture", "VerticalAperture",
                               "HorizontalApertureOffset", "VerticalApertureOffset"):
                    getattr(camera, f"Create{getter}Attr")(getattr(src, f"Get{getter}Attr")().Get())
                matrix = np.array(UsdGeom.Xformable(source).ComputeLocalToWorldTransform(Usd.TimeCode.Default()))
            else:
                camera.CreateFocalLengthAttr(50.0)
                camera.CreateHorizontalApertureAttr(24.0)
                camera.CreateVerticalApertureAttr(24.0)
                distance = 2.4 * self.radius / (24.0 / 50.0)
                matrix = np.array(_look_at(self.target + np.array([0.0, 0.0, distance]), self.target))
        # Rows are the camera axes in world space (USD row-vector convention).
        self.view_axes = matrix[:3, :3] / np.linalg.norm(matrix[:3, :3], axis=1, keepdims=True)
        offset = matrix[3, :3] - self.target
        self.distance = float(np.linalg.norm(offset)) or 1.0
        self.yaw = math.degrees(math.atan2(offset[0], offset[2]))
        self.pitch = math.degrees(math.asin(max(-1.0, min(1.0, offset[1] / self.distance))))
        self.home = (self.yaw, self.pitch, self.distance)
        self.rig = STAGE_RIG
        self.set_view(self.yaw, self.pitch, self.distance)

    def _settings_camera(self):
        from pxr import UsdRender

        for prim in self.stage.Traverse():
            if prim.IsA(UsdRender.Settings):
                targets = UsdRender.Settings(prim).GetCameraRel().GetForwardedTargets()
                if targets:
                    return self.stage.GetPrimAtPath(targets[0])
        return None

    def _subject_bounds(self):
        from pxr import Usd, UsdGeom

        cache = UsdGeom.BBoxCache(Usd.TimeCode.Default(), [UsdGeom.Tokens.default_, UsdGeom.Tokens.render])
        box = None
        for prim in self.stage.Traverse():
            if prim.IsA(UsdGeom.BasisCurves):
                r = cache.ComputeWorldBound(prim).ComputeAlignedRange()
                if not r.IsEmpty():
                    box = r if box is None else box.UnionWith(r)
        if box is None:
            return np.zeros(3), 1.0
        lo, hi = np.array(box.GetMin()), np.array(box.GetMax())
        return (lo + hi) / 2.0, max(float(np.linalg.norm(hi - lo)) / 2.0, 1e-6)

    # -- camera ---------------------------------------------------------------------------
    def set_view(self, yaw: float, pitch: float, distance: float) -> None:
        """Put the orbit camera at ``distance`` from the groom's centre, ``yaw`` degrees
        about +Y and ``pitch`` degrees above the horizon, looking at the centre."""
        from pxr import Gf, Usd, UsdGeom

        self.yaw = float(yaw) % 360.0
        self.pitch = max(-85.0, min(85.0, float(pitch)))
        self.distance = max(self.radius * 0.2, float(distance))
        y, p = math.radians(self.yaw), math.radians(self.pitch)
        eye = self.target + self.distance * np.array([math.sin(y) * math.cos(p), math.sin(p),
                                                      math.cos(y) * math.cos(p)])
        with Usd.EditContext(self.stage, self.layer):
            camera = UsdGeom.Camera(self.stage.GetPrimAtPath(CAMERA))
            camera.ClearXformOpOrder()
            camera.AddTransformOp().Set(_look_at(eye, self.target))
            near = max(1e-3, self.distance - 2.0 * self.radius)
            camera.CreateClippingRangeAttr().Set(Gf.Vec2f(near, self.distance + 4.0 * self.radius))

    def orbit(self, d_yaw: float, d_pitch: float, zoom: float = 1.0) -> None:
        self.set_view(self.yaw + d_yaw, self.pitch + d_pitch, self.distance * zoom)

    def reset_view(self) -> None:
        self.set_view(*self.home)

    # -- lights ---------------------------------------------------------------------------
    def set_rig(self, name: str) -> None:
        """Light the groom with the stage's own lights or a preset (``rig_names()``)."""
        from pxr import Gf, Sdf, Usd, UsdLux

        lights = [] if name == STAGE_RIG else _rig(name)
        with Usd.EditContext(self.stage, self.layer):
            if self.stage.GetPrimAtPath(RIG):
                self.stage.RemovePrim(RIG)
            for path in self.source_lights:
                prim = self.stage.GetPrimAtPath(path)
                if prim:
                    if name == STAGE_RIG:
                        prim.ClearActive()
                    else:
                        prim.SetActive(False)
            for index, (kind, direction, value) in enumerate(lights):
                path = Sdf.Path(f"{RIG}/Light{index}")
                if kind == "dome":
                    dome = UsdLux.DomeLight.Define(self.stage, path)
                    dome.CreateIntensityAttr(1.0)
                    dome.CreateColorAttr(Gf.Vec3f(*value))
                    continue
                world = np.asarray(direction, float) @ self.view_axes   # camera frame -> world
                light = UsdLux.DistantLight.Define(self.stage, path)
                light.CreateAngleAttr(1.0)
                light.CreateIntensityAttr(value)
                light.CreateNormalizeAttr(True)
                light.CreateColorAttr(Gf.Vec3f(1.0, 0.97, 0.92))
                light.AddTransformOp().Set(_frame(world))   # a distant light shines down its -Z
        self.rig = name

