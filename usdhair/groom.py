"""Procedural grooms written as USD stages: the bundled examples and a look-dev scene.

Kinds (``--kind``):

- ``straight``: a long straight wig rooted on the upper/back part of a head sphere,
  draped over it under gravity;
- ``wavy``: the same drape with a sinusoidal wave growing from the root;
- ``curly``: a shorter drape wound into helices around its own centre line;
- ``furball``: short fur over a whole sphere, combed slightly downward.

Every strand is a cubic B-spline (``BasisCurves`` type cubic, basis bspline, wrap
nonperiodic) whose first and last control points are reflected phantoms
(``p[-1] = 2 p[0] - p[1]``), so the curve starts exactly at the root and ends at the
tip. Widths taper root -> tip with vertex interpolation. The strands get
``HairShadingAPI`` with an authored look; the head or ball is an opaque ``Mesh`` with a
``displayColor``. Each stage also carries a camera framing the groom, a key
``DistantLight``, a ``SphereLight`` fill, a dim ``DomeLight`` and ``/Render/Settings``
(the stage's ``renderSettingsPrimPath``) with one product and one render var per AOV.

Units: centimeters (``metersPerUnit = 0.01``), Y up; the subject faces +Z before its
per-kind turn about Y, the camera sits on +Z looking down -Z.

Everything is vectorized over strands (numpy, one Python iteration per segment, never
per vertex), and the same ``--seed`` reproduces the same groom bit for bit.

Regenerate the bundled examples with ``python -m usdhair.groom --all examples/``.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from dataclasses import dataclass

import numpy as np

import usdhair  # noqa: F401  (registers the HairShadingAPI schema before pxr is used)

from pxr import Gf, Sdf, Usd, UsdGeom, UsdLux, UsdRender, Vt

SCHEMA_API = "HairShadingAPI"
METERS_PER_UNIT = 0.01  # centimeters
RESOLUTION = (320, 320)
AOV_SOURCES = (
    "color",
    "specular",
    "transmission",
    "subspecular",
    "glints",
    "volumeDiffuse",
    "volumeTransmission",
)
DOWN = np.array([0.0, -1.0, 0.0])
BACK = np.array([0.0, 0.0, -1.0])

# Positional precision written to the examples: 10 um is far below a strand's width
# and keeps the .usda text small.
POINT_DECIMALS = 3
WIDTH_DECIMALS = 4


# --------------------------------------------------------------------------- looks


def _look(
    tt_color,
    trt_color,
    *,
    specular_offset=-5.0,
    specular_roughness=7.0,
    specular_scale=0.05,
    transmission_spread=20.0,
    glint_scale=0.2,
    volume_diffuse=(1.0, 1.0, 1.0),
) -> dict[str, tuple[str, object]]:
    """A HairShadingAPI look: attribute name -> (Sdf value type name, value).

    Shifts and widths follow docs/model.md's "Literature defaults" (Sadeghi et al. 2010, after
    Marschner et al. 2003): alpha_TT = -alpha_R / 2, alpha_TRT = -3 alpha_R / 2,
    beta_TT = beta_R / 2, beta_TRT = 2 beta_R; gamma_TT 10..30 deg, G_angle 30..40 deg,
    glint variation 45 deg as in the paper. Hair color lives in transmission and
    subspecular; the primary highlight stays white.
    """
    a_r, b_r = specular_offset, specular_roughness
    return {
        "hair:model": ("Token", "artist"),
        "hair:specular:color": ("Color3f", (1.0, 1.0, 1.0)),
        "hair:specular:scale": ("Float", specular_scale),
        "hair:specular:roughness": ("Float", b_r),
        "hair:specular:angularOffset": ("Float", a_r),
        "hair:transmission:color": ("Color3f", tuple(tt_color)),
        "hair:transmission:scale": ("Float", 2.0),
        "hair:transmission:roughness": ("Float", b_r / 2.0),
        "hair:transmission:angularOffset": ("Float", -a_r / 2.0),
        "hair:transmission:spread": ("Float", transmission_spread),
        "hair:subspecular:color": ("Color3f", tuple(trt_color)),
        "hair:subspecular:scale": ("Float", 0.05),
        "hair:subspecular:roughness": ("Float", 2.0 * b_r),
        "hair:subspecular:angularOffset": ("Float", -1.5 * a_r),
        "hair:glints:color": ("Color3f", tuple(trt_color)),
        "hair:glints:scale": ("Float", glint_scale),
        "hair:glints:spread": ("Float", 6.0),
        "hair:glints:angle": ("Float", 35.0),
        "hair:glints:variation": ("Float", 45.0),
        "hair:multipleScattering:enable": ("Bool", True),
        "hair:multipleScattering:linked": ("Bool", True),
        "hair:multipleScattering:forwardDensity": ("Float", 0.7),  # Zinke 2008: d_f ~ 0.7
        "hair:multipleScattering:backwardDensity": ("Float", 0.7),  # Zinke 2008: d_b ~ 0.7
        "hair:volumeDiffuse:color": ("Color3f", tuple(volume_diffuse)),
        "hair:volumeDiffuse:scale": ("Float", 1.0),
        "hair:volumeDiffuse:angularOffset": ("Float", 0.0),
        "hair:volumeDiffuse:roughness": ("Float", 1.0),
        "hair:volumeTransmission:color": ("Color3f", (1.0, 1.0, 1.0)),
        "hair:volumeTransmission:scale": ("Float", 1.0),
    }


LOOKS = {
    "brown": _look(tt_color=(0.55, 0.32, 0.16), trt_color=(0.38, 0.21, 0.10)),
    "blond": _look(
        tt_color=(0.95, 0.80, 0.55),
        trt_color=(0.85, 0.66, 0.40),
        specular_offset=-4.0,
        specular_roughness=6.0,
        transmission_spread=25.0,
    ),
    "auburn": _look(
        tt_color=(0.70, 0.26, 0.10),
        trt_color=(0.45, 0.15, 0.07),
        specular_offset=-6.0,
        specular_roughness=9.0,
        glint_scale=0.15,
    ),
    "fur": _look(
        tt_color=(0.80, 0.70, 0.58),
        trt_color=(0.62, 0.52, 0.42),
        specular_offset=-3.0,
        specular_roughness=10.0,
        specular_scale=0.04,
        transmission_spread=30.0,
        glint_scale=0.12,
    ),
}


# --------------------------------------------------------------------------- presets


@dataclass(frozen=True)
class Preset:
    """Everything that distinguishes one groom kind from another."""

    strands: int  # default strand count
    segments: int  # default B-spline segments per strand
    radius: float  # head / ball radius (cm)
    length: tuple[float, float]  # strand length range (cm)
    root_width: float  # cm; thicker than real hair so few strands cover
    tip_width: float
    look: str
    scalp: bool  # roots on the scalp only (else the whole sphere)
    gravity: float  # per-cm pull toward -Y of the drape
    comb: float  # weight of the surface normal against the comb back-down
    turn: float  # degrees about Y, so the camera sees the hair
    wave: tuple[float, float] = (0.0, 1.0)  # amplitude (cm), wavelength (cm)
    curl: tuple[float, float] = (0.0, 1.0)  # radius (cm), pitch (cm)
    frizz: float = 0.0  # random displacement at the tip (cm)
    hug: float = 0.0  # length (cm) combed flat onto the head
    mesh_color: tuple[float, float, float] = (0.55, 0.45, 0.40)


PRESETS = {
    "straight": Preset(
        strands=2000,
        segments=24,
        radius=9.0,
        length=(22.0, 27.0),
        root_width=0.06,
        tip_width=0.025,
        look="brown",
        scalp=True,
        gravity=0.35,
        comb=0.35,
        turn=150.0,
        frizz=0.08,
        hug=9.0,
    ),
    "wavy": Preset(
        strands=2000,
        segments=32,
        radius=9.0,
        length=(22.0, 27.0),
        root_width=0.06,
        tip_width=0.025,
        look="blond",
        scalp=True,
        gravity=0.35,
        comb=0.4,
        turn=200.0,
        wave=(0.9, 5.0),
        frizz=0.1,
        hug=8.0,
    ),
    "curly": Preset(
        strands=1200,
        segments=56,
        radius=9.0,
        length=(15.0, 19.0),
        root_width=0.07,
        tip_width=0.03,
        look="auburn",
        scalp=True,
        gravity=0.3,
        comb=0.6,
        turn=160.0,
        curl=(0.7, 2.4),
        frizz=0.08,
        hug=5.0,
    ),
    "furball": Preset(
        strands=2000,
        segments=6,
        radius=5.0,
        length=(1.2, 1.8),
        root_width=0.1,
        tip_width=0.015,
        look="fur",
        scalp=False,
        gravity=0.12,
        comb=2.5,
        turn=0.0,
        frizz=0.05,
        mesh_color=(0.35, 0.30, 0.25),
    ),
}
KINDS = tuple(PRESETS)


# --------------------------------------------------------------------------- strands


@dataclass
class Strands:
    """B-spline control points and widths, one row per strand."""

    points: np.ndarray  # (N, V, 3) float32
    widths: np.ndarray  # (N, V) float32

    @property
    def count(self) -> int:
        return self.points.shape[0]

    @property
    def vertices_per_strand(self) -> int:
        return self.points.shape[1]


def _normalize(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)


def _sample_roots(rng: np.random.Generator, count: int, scalp: bool) -> np.ndarray:
    """Unit directions of strand roots: uniform over the sphere, or over the scalp.

    The scalp is the cap above a hairline that is high at the forehead (+Z) and low at
    the nape (-Z): y > 0.35 in front, y > -0.35 behind, blended linearly in z.
    """
    if not scalp:
        return _normalize(rng.standard_normal((count, 3)))
    found, total = [], 0
    while total < count:
        # About 40 % of the sphere is scalp; draw in batches until there are enough.
        batch = _normalize(rng.standard_normal((max(3 * (count - total), 64), 3)))
        hairline = -0.35 + 0.7 * (batch[:, 2] + 1.0) / 2.0
        keep = batch[batch[:, 1] > hairline]
        found.append(keep)
        total += len(keep)
    return np.concatenate(found)[:count]


def _push_outside(points: np.ndarray, radius: np.ndarray) -> np.ndarray:
    """Project points inside a sphere of ``radius`` (per strand) onto its surface."""
    r = np.linalg.norm(points, axis=-1, keepdims=True)
    inside = r < radius
    return np.where(inside, points * (radius / np.maximum(r, 1e-9)), points)


def _hug(points: np.ndarray, radius: np.ndarray, slack: float) -> np.ndarray:
    """Keep points within ``slack`` of the sphere surface (hair combed flat onto it)."""
    r = np.linalg.norm(points, axis=-1, keepdims=True)
    return points * (np.minimum(r, radius + slack) / np.maximum(r, 1e-9))


def _drape(
    roots: np.ndarray,
    start_dirs: np.ndarray,
    lengths: np.ndarray,
    segments: int,
    collide_radius: np.ndarray,
    gravity: float,
    hug_length: float = 0.0,
) -> np.ndarray:
    """Follow-the-leader drape: each segment bends toward -Y by ``gravity`` per cm and
    slides along the collision sphere instead of entering it; the first ``hug_length``
    cm stay on the sphere, as combed hair does. Returns (N, S+1, 3)."""
    step = (lengths / segments)[:, None]
    path = np.empty((len(roots), segments + 1, 3))
    path[:, 0] = roots
    direction = start_dirs
    # Gravity pulls down and slightly away from the head, so that no strand can balance
    # pointing straight up (pure -Y pull never bends a vertical strand).
    outward = roots * np.array([1.0, 0.0, 1.0])
    pull = _normalize(DOWN + 0.2 * _normalize(outward))
    for k in range(segments):  # one iteration per segment, vectorized over strands
        direction = _normalize(direction + gravity * step * pull)
        nxt = _push_outside(path[:, k] + step * direction, collide_radius)
        if hug_length > 0.0:
            hugging = (k + 1) * step < hug_length
            nxt = np.where(hugging, _hug(nxt, collide_radius, 0.3), nxt)
        direction = _normalize(nxt - path[:, k])
        path[:, k + 1] = nxt
    return path


def _arc_length(path: np.ndarray) -> np.ndarray:
    seg = np.linalg.norm(np.diff(path, axis=1), axis=-1)
    return np.concatenate([np.zeros((len(path), 1)), np.cumsum(seg, axis=1)], axis=1)


def _side_frame(path: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Tangent and two normals per vertex; the first normal lies across the drape
    (perpendicular to the tangent and to the direction away from the head centre)."""
    tangent = _normalize(np.gradient(path, axis=1))
    radial = _normalize(path)
    # Where the tangent happens to be radial, fall back on a fixed axis.
    across = np.cross(tangent, radial) + 1e-4 * np.cross(tangent, [0.3, 0.5, 0.8])
    b1 = _normalize(across)
    b2 = np.cross(tangent, b1)
    return tangent, b1, b2


def _root_ramp(s: np.ndarray, ramp_length: float) -> np.ndarray:
    """0 at the root rising smoothly to 1 after ``ramp_length`` cm (smoothstep)."""
    x = np.clip(s / ramp_length, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def _phantom_ends(path: np.ndarray) -> np.ndarray:
    """Add reflected end control points so the uniform B-spline interpolates both ends."""
    first = 2.0 * path[:, :1] - path[:, 1:2]
    last = 2.0 * path[:, -1:] - path[:, -2:-1]
    return np.concatenate([first, path, last], axis=1)


def generate_strands(
    kind: str, strands: int | None = None, seed: int = 0, segments: int | None = None
) -> Strands:
    """Control points and widths for ``strands`` strands of ``kind`` (numpy only)."""
    preset = PRESETS[kind]
    count = preset.strands if strands is None else int(strands)
    segments = preset.segments if segments is None else int(segments)
    if count < 1 or segments < 1:
        raise ValueError("strands and segments must be at least 1")
    rng = np.random.default_rng(seed)

    normals = _sample_roots(rng, count, preset.scalp)
    roots = normals * preset.radius
    lengths = rng.uniform(*preset.length, size=count)
    # Hair lies in layers a little above the scalp, which gives the groom volume.
    lift = rng.uniform(0.01, 0.07, size=(count, 1)) if preset.scalp else np.zeros((count, 1))
    collide = preset.radius * (1.0 + lift)
    # Strands leave the scalp at a low angle, combed back and down (the comb's
    # component along the surface), so none shoot upward before gravity turns them.
    comb = BACK + 0.5 * DOWN
    along_surface = comb - np.sum(comb * normals, axis=1, keepdims=True) * normals
    along_surface /= np.maximum(np.linalg.norm(along_surface, axis=1, keepdims=True), 0.3)
    start = _normalize(preset.comb * normals + along_surface + 0.15 * rng.standard_normal((count, 3)))
    path = _drape(roots, start, lengths, segments, collide, preset.gravity, preset.hug)

    s = _arc_length(path)
    _, b1, b2 = _side_frame(path)
    # Neighbouring strands share most of their phase (a smooth function of the root),
    # so waves and curls form locks rather than a random net.
    lock = 2.0 * math.pi * (normals @ np.array([0.6, 0.3, -0.5]))[:, None]
    phase = lock + rng.uniform(-0.3, 0.3, size=(count, 1))
    amplitude, wavelength = preset.wave
    if amplitude > 0.0:
        # Waves mostly across the drape, partly out of it, in a per-strand mix.
        tilt = rng.uniform(-0.6, 0.6, size=(count, 1, 1))
        sideways = _normalize(np.cos(tilt) * b1 + np.sin(tilt) * b2)
        wobble = amplitude * _root_ramp(s, 4.0) * np.sin(2.0 * math.pi * s / wavelength + phase)
        path = path + wobble[..., None] * sideways
    curl_radius, pitch = preset.curl
    if curl_radius > 0.0:
        radius = curl_radius * rng.uniform(0.8, 1.2, size=(count, 1)) * _root_ramp(s, 2.5)
        angle = 2.0 * math.pi * s / pitch + phase
        path = path + (radius * np.cos(angle))[..., None] * b1 + (radius * np.sin(angle))[..., None] * b2
    if preset.frizz > 0.0:
        t = s / np.maximum(s[:, -1:], 1e-9)
        path = path + preset.frizz * t[..., None] ** 2 * rng.standard_normal(path.shape)
    path[:, 0] = roots  # shaping never moves the root
    path[:, 1:] = _push_outside(path[:, 1:], collide[:, None])

    points = _phantom_ends(path)
    t = np.concatenate([[0.0], np.linspace(0.0, 1.0, segments + 1), [1.0]])
    widths = preset.root_width + (preset.tip_width - preset.root_width) * t
    widths = np.broadcast_to(widths, (count, len(t)))
    return Strands(points=points.astype(np.float32), widths=widths.astype(np.float32))


# --------------------------------------------------------------------------- meshes


def sphere_mesh(radius: float, rows: int = 24, cols: int = 48):
    """A UV sphere: (points (P, 3), faceVertexCounts, faceVertexIndices), outward
    counter-clockwise winding (USD's default rightHanded orientation)."""
    theta = np.pi * np.arange(1, rows) / rows  # ring polar angles from +Y
    phi = 2.0 * np.pi * np.arange(cols) / cols
    st, ct = np.sin(theta)[:, None], np.cos(theta)[:, None]
    ring = np.stack(
        [st * np.sin(phi), np.broadcast_to(ct, (rows - 1, cols)), st * np.cos(phi)], axis=-1
    ).reshape(-1, 3)
    points = np.concatenate([[[0.0, 1.0, 0.0]], ring, [[0.0, -1.0, 0.0]]]) * radius
    top, bottom = 0, len(points) - 1

    def ring_index(i, j):
        return 1 + i * cols + (j % cols)

    j = np.arange(cols)
    caps_top = np.stack([np.full(cols, top), ring_index(0, j), ring_index(0, j + 1)], axis=1)
    i, jj = np.meshgrid(np.arange(rows - 2), j, indexing="ij")
    i, jj = i.ravel(), jj.ravel()
    quads = np.stack(
        [ring_index(i, jj), ring_index(i + 1, jj), ring_index(i + 1, jj + 1), ring_index(i, jj + 1)], axis=1
    )
    caps_bottom = np.stack(
        [ring_index(rows - 2, j), np.full(cols, bottom), ring_index(rows - 2, j + 1)], axis=1
    )
    counts = np.concatenate([np.full(cols, 3), np.full(len(quads), 4), np.full(cols, 3)])
    indices = np.concatenate([caps_top.ravel(), quads.ravel(), caps_bottom.ravel()])
    return points.astype(np.float32), counts.astype(np.int32), indices.astype(np.int32)


# --------------------------------------------------------------------------- USD


def _new_stage() -> Usd.Stage:
    stage = Usd.Stage.CreateInMemory()
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, METERS_PER_UNIT)
    world = UsdGeom.Xform.Define(stage, "/World")
    stage.SetDefaultPrim(world.GetPrim())
    return stage


def _frame_matrix(z_axis, position=(0.0, 0.0, 0.0)) -> Gf.Matrix4d:
    """Local-to-world transform whose local +Z points along ``z_axis``."""
    z = _normalize(np.asarray(z_axis, dtype=float))
    up = np.array([0.0, 1.0, 0.0]) if abs(z[1]) < 0.99 else np.array([0.0, 0.0, -1.0])
    x = _normalize(np.cross(up, z))
    y = np.cross(z, x)
    rows = np.array([[*x, 0.0], [*y, 0.0], [*z, 0.0], [*position, 1.0]])
    return Gf.Matrix4d(*rows.ravel().tolist())


def _set_transform(xformable, matrix: Gf.Matrix4d) -> None:
    xformable.ClearXformOpOrder()
    xformable.AddTransformOp().Set(matrix)


def apply_look(prim: Usd.Prim, look: dict[str, tuple[str, object]]) -> None:
    """Apply HairShadingAPI to ``prim`` and author the look's attributes on it."""
    prim.AddAppliedSchema(SCHEMA_API)
    for name, (type_name, value) in look.items():
        attr = prim.CreateAttribute(name, getattr(Sdf.ValueTypeNames, type_name), custom=False)
        attr.Set(Gf.Vec3f(*value) if type_name == "Color3f" else value)


def define_curves(
    stage: Usd.Stage, path: str, strands: Strands, look: dict[str, tuple[str, object]]
) -> UsdGeom.BasisCurves:
    """A cubic B-spline BasisCurves prim holding every strand, authored from bulk arrays."""
    curves = UsdGeom.BasisCurves.Define(stage, path)
    n, v = strands.count, strands.vertices_per_strand
    points = np.round(strands.points.reshape(-1, 3), POINT_DECIMALS).astype(np.float32)
    widths = np.round(strands.widths.reshape(-1), WIDTH_DECIMALS).astype(np.float32)
    vt_points = Vt.Vec3fArray.FromNumpy(points)
    vt_widths = Vt.FloatArray.FromNumpy(widths)
    curves.CreateTypeAttr(UsdGeom.Tokens.cubic)
    curves.CreateBasisAttr(UsdGeom.Tokens.bspline)
    curves.CreateWrapAttr(UsdGeom.Tokens.nonperiodic)
    curves.CreateCurveVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(n, v, dtype=np.int32)))
    curves.CreatePointsAttr(vt_points)
    curves.CreateWidthsAttr(vt_widths)
    curves.SetWidthsInterpolation(UsdGeom.Tokens.vertex)
    curves.CreateExtentAttr(UsdGeom.Curves.ComputeExtent(vt_points, vt_widths))
    base = look["hair:transmission:color"][1]
    curves.CreateDisplayColorAttr(Vt.Vec3fArray([Gf.Vec3f(*base)]))  # for usdview
    apply_look(curves.GetPrim(), look)
    return curves


def define_sphere_mesh(stage: Usd.Stage, path: str, radius: float, color) -> UsdGeom.Mesh:
    mesh = UsdGeom.Mesh.Define(stage, path)
    points, counts, indices = sphere_mesh(radius)
    vt_points = Vt.Vec3fArray.FromNumpy(points)
    mesh.CreatePointsAttr(vt_points)
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(counts))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(indices))
    mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)  # render the facets as they are
    mesh.CreateExtentAttr(UsdGeom.PointBased.ComputeExtent(vt_points))
    mesh.CreateDisplayColorAttr(Vt.Vec3fArray([Gf.Vec3f(*color)]))
    return mesh


def _world_points(root: Usd.Prim) -> np.ndarray:
    """Every point of every point-based prim under ``root``, in world space."""
    chunks = []
    for prim in Usd.PrimRange(root):
        if prim.IsA(UsdGeom.PointBased):
            local = np.asarray(UsdGeom.PointBased(prim).GetPointsAttr().Get(), dtype=float)
            m = np.asarray(UsdGeom.Xformable(prim).ComputeLocalToWorldTransform(Usd.TimeCode.Default()))
            chunks.append(local @ m[:3, :3] + m[3, :3])  # USD matrices act on row vectors
    return np.concatenate(chunks)


def define_camera(
    stage: Usd.Stage,
    path: str,
    subject: Usd.Prim,
    focal_length: float = 50.0,
    aperture: float = 24.0,
    margin: float = 1.08,
) -> UsdGeom.Camera:
    """A camera on +Z looking down -Z, as close as it can be while every point of
    ``subject`` stays inside the frame (with ``margin``)."""
    points = _world_points(subject)
    lo, hi = points.min(axis=0), points.max(axis=0)
    centre = (lo + hi) / 2.0
    # Perspective fit: a point at depth z is in frame when its offset from the axis is
    # at most tan(half fov) times its distance to the camera.
    tan_x = aperture / 2.0 / focal_length / margin
    tan_y = tan_x * RESOLUTION[1] / RESOLUTION[0]
    offset = np.maximum(np.abs(points[:, 0] - centre[0]) / tan_x, np.abs(points[:, 1] - centre[1]) / tan_y)
    eye_z = float(np.max(points[:, 2] + offset))
    camera = UsdGeom.Camera.Define(stage, path)
    camera.CreateProjectionAttr(UsdGeom.Tokens.perspective)
    camera.CreateFocalLengthAttr(focal_length)
    camera.CreateHorizontalApertureAttr(aperture)
    camera.CreateVerticalApertureAttr(aperture * RESOLUTION[1] / RESOLUTION[0])
    near = max(0.1, 0.9 * (eye_z - hi[2]))
    far = 1.1 * (eye_z - lo[2])
    camera.CreateClippingRangeAttr(Gf.Vec2f(near, far))
    eye = (centre[0], centre[1], eye_z)
    _set_transform(camera, _frame_matrix((0.0, 0.0, 1.0), eye))
    return camera


def define_distant_light(
    stage: Usd.Stage, path: str, toward_light, intensity: float, angle: float = 1.0
) -> UsdLux.DistantLight:
    """A distant light shining from ``toward_light`` (a direction from the scene to
    the light); UsdLux lights emit along their local -Z. With ``normalize`` on, the
    intensity is the illuminance it delivers whatever its angle."""
    light = UsdLux.DistantLight.Define(stage, path)
    light.CreateAngleAttr(angle)
    light.CreateIntensityAttr(intensity)
    light.CreateNormalizeAttr(True)
    light.CreateColorAttr(Gf.Vec3f(1.0, 0.97, 0.92))
    _set_transform(light, _frame_matrix(toward_light))
    return light


def define_standard_lights(stage: Usd.Stage, key_direction=(0.6, 0.7, 0.8)) -> None:
    UsdGeom.Xform.Define(stage, "/World/Lights")
    define_distant_light(stage, "/World/Lights/Key", key_direction, intensity=3.0)
    fill = UsdLux.SphereLight.Define(stage, "/World/Lights/Fill")
    fill.CreateRadiusAttr(12.0)
    fill.CreateIntensityAttr(8.0)  # about a fifth of the key's irradiance at the groom
    fill.CreateColorAttr(Gf.Vec3f(0.85, 0.9, 1.0))
    fill_position = Gf.Vec3d(-70.0, 10.0, 40.0)
    _set_transform(fill, Gf.Matrix4d().SetTranslate(fill_position))
    define_dome(stage)


def define_dome(stage: Usd.Stage, color=(0.05, 0.055, 0.065)) -> UsdLux.DomeLight:
    dome = UsdLux.DomeLight.Define(stage, "/World/Lights/Dome")
    dome.CreateIntensityAttr(1.0)
    dome.CreateColorAttr(Gf.Vec3f(*color))
    return dome


def define_render_settings(
    stage: Usd.Stage, camera_path: str, product_name: str, resolution=RESOLUTION
) -> UsdRender.Settings:
    """/Render/Settings (the stage's renderSettingsPrimPath), one product, one var per AOV."""
    settings = UsdRender.Settings.Define(stage, "/Render/Settings")
    settings.CreateResolutionAttr(Gf.Vec2i(*resolution))
    settings.CreatePixelAspectRatioAttr(1.0)
    settings.CreateCameraRel().SetTargets([Sdf.Path(camera_path)])
    product = UsdRender.Product.Define(stage, "/Render/Product")
    product.CreateProductNameAttr(product_name)
    settings.CreateProductsRel().SetTargets([product.GetPath()])
    var_paths = []
    for source in AOV_SOURCES:
        var = UsdRender.Var.Define(stage, f"/Render/Vars/{source}")
        var.CreateSourceNameAttr(source)
        var.CreateSourceTypeAttr(UsdRender.Tokens.raw)
        var.CreateDataTypeAttr("color3f")
        var_paths.append(var.GetPath())
    product.CreateOrderedVarsRel().SetTargets(var_paths)
    stage.SetMetadata("renderSettingsPrimPath", str(settings.GetPath()))
    return settings


def define_subject(stage: Usd.Stage, kind: str, strands: Strands, turn: float | None = None) -> Usd.Prim:
    """/World/Subject: the head or ball and the groom, turned about Y (degrees; the
    kind's default unless ``turn``) to show the camera its best side."""
    preset = PRESETS[kind]
    subject = UsdGeom.Xform.Define(stage, "/World/Subject")
    subject.AddRotateYOp().Set(preset.turn if turn is None else turn)
    name = "Head" if preset.scalp else "Ball"
    define_sphere_mesh(stage, f"/World/Subject/{name}", preset.radius, preset.mesh_color)
    define_curves(stage, "/World/Subject/Hair", strands, LOOKS[preset.look])
    return subject.GetPrim()


def build_groom_stage(
    kind: str, strands: int | None = None, seed: int = 0, segments: int | None = None, name: str | None = None
) -> Usd.Stage:
    """A complete renderable in-memory stage for one groom kind; ``name`` (default: the
    kind) names the render product ``<name>.exr``. Save it with :func:`save_stage`."""
    if kind not in PRESETS:
        raise ValueError(f"unknown groom kind {kind!r}; choose from {', '.join(KINDS)}")
    hair = generate_strands(kind, strands, seed, segments)
    stage = _new_stage()
    subject = define_subject(stage, kind, hair)
    define_camera(stage, "/World/Camera", subject)
    define_standard_lights(stage)
    define_render_settings(stage, "/World/Camera", f"{name or kind}.exr")
    stage.GetRootLayer().documentation = (
        f"usdhair procedural groom: kind={kind} strands={hair.count} seed={seed} "
        f"segments={hair.vertices_per_strand - 3}. Regenerate: python -m usdhair.groom "
        f"--kind {kind} --strands {hair.count} --seed {seed}"
    )
    return stage


# Nine look-dev key directions (from the subject toward the light, camera frame: the
# camera is on +Z, +X is screen right, +Y up).
LOOKDEV_LIGHTS = {
    "front": (0.0, 0.25, 1.0),
    "back": (0.0, 0.25, -1.0),
    "left": (-1.0, 0.25, 0.0),
    "right": (1.0, 0.25, 0.0),
    "top": (0.0, 1.0, 0.0),
    "bottom": (0.0, -1.0, 0.0),
    "frontLeft": (-0.7, 0.35, 0.7),
    "frontRight": (0.7, 0.35, 0.7),
    "rim": (0.5, 0.6, -0.8),
}
LOOKDEV_DEFAULT = "front"


def build_lookdev_stage(
    strands: int | None = 1500, seed: int = 0, segments: int | None = None, kind: str = "straight"
) -> Usd.Stage:
    """One groom under a ``lighting`` variant set on /World/Lights whose nine variants
    place the key DistantLight in nine directions; a dim dome stays in every variant."""
    hair = generate_strands(kind, strands, seed, segments)
    stage = _new_stage()
    subject = define_subject(stage, kind, hair, turn=180.0)  # back of the head to camera
    define_camera(stage, "/World/Camera", subject)
    lights = UsdGeom.Xform.Define(stage, "/World/Lights").GetPrim()
    define_dome(stage, color=(0.03, 0.03, 0.035))
    variants = lights.GetVariantSets().AddVariantSet("lighting")
    for name, direction in LOOKDEV_LIGHTS.items():
        variants.AddVariant(name)
        variants.SetVariantSelection(name)
        with variants.GetVariantEditContext():
            define_distant_light(stage, "/World/Lights/Key", direction, intensity=3.0)
    variants.SetVariantSelection(LOOKDEV_DEFAULT)
    define_render_settings(stage, "/World/Camera", "lookdev_9lights.exr")
    stage.GetRootLayer().documentation = (
        f"usdhair look-dev scene: {kind} groom, strands={hair.count} seed={seed}; "
        f"variant set 'lighting' on /World/Lights: {', '.join(LOOKDEV_LIGHTS)}"
    )
    return stage


def save_stage(stage: Usd.Stage, path: str) -> None:
    """Write ``stage`` to ``path`` (.usda text or .usdc binary, by extension),
    replacing any existing file."""
    if not stage.GetRootLayer().Export(path):
        raise OSError(f"could not write USD stage {path!r}")


EXAMPLES = {f"{kind}.usda": kind for kind in KINDS}
LOOKDEV_FILE = "lookdev_9lights.usda"


def write_examples(directory: str, seed: int = 0) -> list[str]:
    """Write the bundled example stages into ``directory``; returns their paths."""
    os.makedirs(directory, exist_ok=True)
    written = []
    for filename, kind in EXAMPLES.items():
        path = os.path.join(directory, filename)
        save_stage(build_groom_stage(kind, seed=seed), path)
        written.append(path)
    path = os.path.join(directory, LOOKDEV_FILE)
    save_stage(build_lookdev_stage(seed=seed), path)
    written.append(path)
    return written


# --------------------------------------------------------------------------- CLI


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="usdhair groom", description="Write a procedural hair groom as a USD stage."
    )
    parser.add_argument(
        "--kind",
        choices=KINDS + ("lookdev",),
        default="straight",
        help="groom kind; 'lookdev' is the straight groom under nine lights",
    )
    parser.add_argument(
        "--strands", type=int, default=None, help="number of strands (default: per kind, 1200-2000)"
    )
    parser.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    parser.add_argument(
        "--segments", type=int, default=None, help="B-spline segments per strand (default: per kind)"
    )
    parser.add_argument("-o", "--output", help="output stage (.usda text or .usdc binary)")
    parser.add_argument("--all", metavar="DIR", help="write every bundled example into DIR instead")
    return parser


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    if args.all:
        started = time.perf_counter()
        for path in write_examples(args.all, seed=args.seed):
            print(f"wrote {path} ({os.path.getsize(path) / 1e6:.2f} MB)")
        print(f"done in {time.perf_counter() - started:.1f} s")
        return 0
    if not args.output:
        _parser().error("give -o OUTPUT (or --all DIR)")
    if args.strands is not None and args.strands < 1:
        _parser().error("--strands must be at least 1")
    if args.segments is not None and args.segments < 1:
        _parser().error("--segments must be at least 1")
    started = time.perf_counter()
    if args.kind == "lookdev":
        stage = build_lookdev_stage(args.strands or 1500, args.seed, args.segments)
    else:
        name = os.path.splitext(os.path.basename(args.output))[0]
        stage = build_groom_stage(args.kind, args.strands, args.seed, args.segments, name)
    save_stage(stage, args.output)
    print(f"wrote {args.output} in {time.perf_counter() - started:.2f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
