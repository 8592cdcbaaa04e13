"""Shared fixtures: small stages built in code, so tests need no bundled files."""

import math

import numpy as np
import pytest

import usdhair  # noqa: F401  (registers the schema first)

from pxr import Gf, Usd, UsdGeom, UsdLux, UsdRender


def build_sheet_stage(
    path=None,
    *,
    n_curves=24,
    length=2.0,
    spacing=0.08,
    width=0.03,
    light_dir=(0.3, 0.4, 1.0),
    ms=True,
    look=None,
    resolution=(48, 48),
    basis="bspline",
    head=False,
    bend=0.0,
    n_pts=6,
):
    """A sheet of parallel vertical hairs facing an orthographic camera on +Z, lit by a
    distant light. ``bend`` (radians) curves each hair in the y-z plane so its tangent
    sweeps ±bend toward the camera (every longitudinal angle in range appears in the
    image). Returns the stage (saved to ``path`` when given)."""
    stage = Usd.Stage.CreateNew(str(path)) if path else Usd.Stage.CreateInMemory()
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, 0.01)
    world = UsdGeom.Xform.Define(stage, "/World")
    stage.SetDefaultPrim(world.GetPrim())
    curves = UsdGeom.BasisCurves.Define(stage, "/World/Hair")
    x = (np.arange(n_curves) - (n_curves - 1) / 2) * spacing
    pts = np.zeros((n_curves, n_pts, 3), np.float32)
    pts[:, :, 0] = x[:, None]
    if bend > 0:
        radius = length / (2 * bend)
        s = np.linspace(-bend, bend, n_pts)
        pts[:, :, 1] = (radius * np.sin(s))[None, :]
        pts[:, :, 2] = (radius * np.cos(s) - radius)[None, :]
    else:
        pts[:, :, 1] = np.linspace(-length / 2, length / 2, n_pts)[None, :]
    curves.CreateTypeAttr("cubic" if basis != "linear" else "linear")
    if basis != "linear":
        curves.CreateBasisAttr(basis)
    curves.CreateCurveVertexCountsAttr([n_pts] * n_curves)
    curves.CreatePointsAttr(pts.reshape(-1, 3).tolist())
    curves.CreateWidthsAttr([width])
    curves.SetWidthsInterpolation(UsdGeom.Tokens.constant)
    prim = curves.GetPrim()
    prim.ApplyAPI("HairShadingAPI")
    prim.GetAttribute("hair:multipleScattering:enable").Set(bool(ms))
    for name, value in (look or {}).items():
        prim.GetAttribute(name).Set(value)
    if head:
        mesh = UsdGeom.Mesh.Define(stage, "/World/Backdrop")
        mesh.CreatePointsAttr([(-2, -2, -0.5), (2, -2, -0.5), (2, 2, -0.5), (-2, 2, -0.5)])
        mesh.CreateFaceVertexCountsAttr([4])
        mesh.CreateFaceVertexIndicesAttr([0, 1, 2, 3])
        mesh.CreateDisplayColorAttr([(0.5, 0.4, 0.3)])
    cam = UsdGeom.Camera.Define(stage, "/World/Camera")
    cam.CreateProjectionAttr("orthographic")
    cam.CreateHorizontalApertureAttr(float(n_curves * spacing * 10 + 2))
    cam.CreateVerticalApertureAttr(float(n_curves * spacing * 10 + 2))
    cam.CreateClippingRangeAttr(Gf.Vec2f(0.1, 100))
    cam.AddTranslateOp().Set(Gf.Vec3d(0, 0, 10))
    light = UsdLux.DistantLight.Define(stage, "/World/Key")
    d = np.asarray(light_dir, float)
    d /= np.linalg.norm(d)
    rot = Gf.Rotation(Gf.Vec3d(0, 0, 1), Gf.Vec3d(*d))
    light.AddOrientOp().Set(Gf.Quatf(rot.GetQuat()))
    light.CreateIntensityAttr(2.0)
    light.CreateNormalizeAttr(True)
    light.CreateAngleAttr(0.0)
    settings = UsdRender.Settings.Define(stage, "/Render/Settings")
    settings.CreateResolutionAttr(Gf.Vec2i(*resolution))
    settings.CreateCameraRel().SetTargets([cam.GetPath()])
    stage.SetMetadata("renderSettingsPrimPath", "/Render/Settings")
    if path:
        stage.Save()
    return stage


@pytest.fixture
def sheet_stage():
    return build_sheet_stage()


@pytest.fixture
def sheet_file(tmp_path):
    path = tmp_path / "sheet.usda"
    build_sheet_stage(path)
    return path


def typical_artist_row(dtype=np.float64):
    """A typical artist single-scattering set in layout.py columns (radians), the one the
    shading tests were written against (it predates the current schema fallbacks)."""
    from usdhair.shading import layout as L

    d = math.radians
    p = np.zeros(L.SINGLE_SIZE, dtype)
    p[L.R_COLOR : L.R_COLOR + 3] = (1.0, 1.0, 1.0)
    p[L.R_SCALE], p[L.R_ROUGHNESS], p[L.R_OFFSET] = 0.5, d(7), d(-5)
    p[L.TT_COLOR : L.TT_COLOR + 3] = (0.85, 0.55, 0.32)
    p[L.TT_SCALE], p[L.TT_ROUGHNESS], p[L.TT_OFFSET], p[L.TT_SPREAD] = 1.0, d(3.5), d(2.5), d(20)
    p[L.TRT_COLOR : L.TRT_COLOR + 3] = (0.62, 0.38, 0.2)
    p[L.TRT_SCALE], p[L.TRT_ROUGHNESS], p[L.TRT_OFFSET] = 0.6, d(14), d(7.5)
    p[L.G_COLOR : L.G_COLOR + 3] = (0.62, 0.38, 0.2)
    p[L.G_SCALE], p[L.G_SPREAD], p[L.G_ANGLE], p[L.G_VARIATION] = 1.5, d(6), d(35), d(45)
    return p


def build_small_groom(tt_factor=1.0, black_head=False):
    """The 300-strand straight groom, its own lights off, one distant key from the front
    (3, 1 degree), glint variation off, Transmission scale × ``tt_factor``; with
    ``black_head`` the head reflects nothing (no mesh bounce light)."""
    from usdhair import groom

    from pxr import Vt

    stage = groom.build_groom_stage("straight", 300, seed=0)
    for prim in list(stage.Traverse()):
        if prim.HasAPI(UsdLux.LightAPI):
            prim.SetActive(False)
        elif prim.IsA(UsdGeom.BasisCurves):
            scale = prim.GetAttribute("hair:transmission:scale")
            scale.Set(float(scale.Get()) * tt_factor)
            prim.CreateAttribute("hair:glints:variation", scale.GetTypeName()).Set(0.0)
        elif black_head and prim.IsA(UsdGeom.Mesh):
            UsdGeom.Mesh(prim).GetDisplayColorAttr().Set(Vt.Vec3fArray([Gf.Vec3f(0, 0, 0)]))
    groom.define_distant_light(stage, "/TestKey", (0.0, 0.25, 1.0), 3.0, angle=1.0)
    return stage
