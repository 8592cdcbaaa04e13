"""Stage extraction: a USD stage becomes a ``Scene`` of plain numpy arrays.

This is the renderer's "sync" phase (docs/architecture.md). pxr objects never leave this module and
``usdhair.usd.params``; everything downstream reads the records below.

Steps of ``extract_scene``:

1. Traverse once with ``Usd.PrimRange`` (active, loaded, defined, non-abstract prims,
   through instance proxies), pruning the subtrees of invisible imageables (visibility
   at the time code, which is what ``ComputeVisibility`` inherits), of ``guide`` /
   ``proxy`` purpose (``ComputePurpose``; ``render`` and ``default`` are kept) and of
   the ``skip`` paths.
2. One adapter per prim type reads its attributes at the time code into a plain record:
   ``CurveBatch`` (BasisCurves), ``MeshBatch`` (Mesh), ``Camera``, ``Light`` (UsdLux).
   World transforms come from one ``UsdGeom.XformCache`` at the time code.
3. Render settings (``UsdRender``), then the camera: the ``camera_path`` argument, else
   the settings' camera, else the first camera found.
4. The per-curve shading parameters (``usdhair.usd.params``), which ``extract_params`` can
   re-read alone after a parameter edit, without touching geometry.

Matrices here use the column-vector convention, ``world = M @ [x, y, z, 1]`` (USD's
``Gf.Matrix4d`` is row-vector; we store its transpose).

Everything is camera-relative: positions and transforms are moved by the render camera's
world position (``Scene.origin``) in float64 before they become float32, so a shot far from
the world origin keeps the precision it has near it (float32 has 1/16 unit at 1e6).

BasisCurves are expanded to what a tracer such as Embree takes natively: per curve, the
control points of a nonperiodic curve of the same basis, so every segment is
``points[segment_index[s] : segment_index[s] + order]`` (order 2 linear, 4 cubic). Rules,
from the UsdGeomBasisCurves documentation ("Segment Indexing"):

- vstep: bezier 3, bspline 1, catmullRom 1 (linear 1);
- periodic: the first ``4 - vstep`` points are appended to each cubic curve (1 for
  linear curves), closing it;
- pinned (bspline and catmullRom only; linear and bezier pinned curves are nonperiodic):
  phantom points ``P[-1] = 2 P[0] - P[1]`` and ``P[n] = 2 P[n-1] - P[n-2]`` are added so
  the curve begins at ``P[0]`` and ends at ``P[n-1]``.

Widths of every interpolation become one radius per expanded point (width / 2, world
scale applied): constant and uniform are broadcast; vertex values follow their points
(appended copies for periodic curves; pinned phantom radii are reflected like the
points, so a bspline's end radius is exactly the authored one, and floored at 0);
varying values (one per segment end) are placed on the points at the segment ends
(bezier: the shared end points, with the two inner points interpolated linearly so the
bezier reproduces the linear ramp exactly; bspline/catmullRom: points 1 .. n-2, the ends
holding the end values; pinned: one per point; periodic: value k on point k+1). The
varying sizes follow the documented table (segments + 1 per nonperiodic or pinned curve,
segments per periodic curve), derived from ``ComputeSegmentCounts``; USD 26.11's
``ComputeVaryingDataSize`` disagrees with that table for pinned cubic and periodic linear
curves, so it is not used for those.
"""

from __future__ import annotations

import contextlib
import math
import os
import re
import sys
from dataclasses import dataclass, field

import numpy as np

from usdhair.errors import SceneError, StageError
from usdhair.usd import guards, topology
from usdhair.usd import params as _params

DEFAULT_RESOLUTION = (640, 480)
FALLBACK_WIDTH = 0.01  # brief/contract: width used when a curves prim authors none
FALLBACK_DISPLAY_COLOR = 0.18  # mid grey, the usual default albedo

CURVE_BASES = ("linear", "bezier", "bspline", "catmullRom")
CURVE_WRAPS = ("nonperiodic", "periodic", "pinned")
MAX_PIXELS = 64_000_000  # the largest image a render accepts (as the --resolution option)
LIGHT_KINDS = ("distant", "sphere", "rect", "disk", "dome")


# --------------------------------------------------------------------------------------
# Records
# --------------------------------------------------------------------------------------
@dataclass
class CurveBatch:
    """The curves of one BasisCurves prim, expanded for a tracer (see the module doc).

    Attributes:
        prim_path: the prim's path.
        basis: ``'linear'`` | ``'bezier'`` | ``'bspline'`` | ``'catmullRom'``.
        points: (N, 3) float32 world-space control points, expanded for the wrap mode.
        radii: (N,) float32 world-space radius (width / 2) at each expanded point.
            Extracted, both are views of one (N, 4) array (x, y, z, r), which Embree
            reads in place (``binding.interleaved_vertices``): do not modify them.
        segment_index: (S,) uint32 index into ``points`` of each segment's first control
            point (the segment uses 2 points for linear, 4 for cubic).
        segment_item: (S,) int32 global curve index (across all batches) of each segment.
        segment_u0, segment_du: (S,) float32 the segment covers the curve parameter
            ``[u0, u0 + du]`` of ``[0, 1]``, root (0) to tip (1), equal steps per segment.
        curve_offset, curve_count: this batch's global curve indices are
            ``curve_offset .. curve_offset + curve_count - 1``.
        curve_point_offset: (curve_count + 1,) int64, expanded points of local curve ``c``
            are ``points[curve_point_offset[c] : curve_point_offset[c + 1]]``.
    """

    prim_path: str
    basis: str
    points: np.ndarray
    radii: np.ndarray
    segment_index: np.ndarray
    segment_item: np.ndarray
    segment_u0: np.ndarray
    segment_du: np.ndarray
    curve_offset: int
    curve_count: int
    curve_point_offset: np.ndarray

    @property
    def order(self) -> int:
        """Control points per segment: 2 for linear, 4 for cubic bases."""
        return 2 if self.basis == "linear" else 4


@dataclass
class MeshBatch:
    """One Mesh prim, triangulated.

    Attributes:
        prim_path: the prim's path.
        vertices: (V, 3) float32 world-space points.
        indices: (T, 3) uint32 triangles, fan-triangulated per face, wound so that the
            right-hand rule gives the authored normal side in world space (leftHanded
            orientation and mirroring transforms are flipped); faces with fewer than 3
            vertices and ``holeIndices`` faces are dropped.
        color: (T, 3) float32 displayColor per triangle (constant/uniform taken as is,
            vertex/varying/faceVarying averaged over the triangle's corners; a constant
            one may be inherited from an ancestor); 0.18 grey when unauthored.
        tri_offset: global index of this batch's first triangle.
    """

    prim_path: str
    vertices: np.ndarray
    indices: np.ndarray
    color: np.ndarray
    tri_offset: int


@dataclass
class Camera:
    """A UsdGeom camera.

    Attributes:
        prim_path: the prim's path.
        to_world: (4, 4) float64 camera-to-world, column-vector convention; the camera
            looks down its -Z, +Y up (UsdGeom).
        projection: ``'perspective'`` | ``'orthographic'``.
        focal_length, horizontal_aperture, vertical_aperture, horizontal_aperture_offset,
        vertical_aperture_offset: as authored (UsdGeomCamera units: tenths of a scene unit,
            i.e. millimetres for a centimetre scene).
        clipping_range: (near, far) in scene units.
    """

    prim_path: str
    to_world: np.ndarray
    projection: str
    focal_length: float
    horizontal_aperture: float
    vertical_aperture: float
    horizontal_aperture_offset: float
    vertical_aperture_offset: float
    clipping_range: tuple


@dataclass
class Light:
    """A UsdLux light (UsdLux 26.11 ``inputs:*`` attributes).

    Attributes:
        prim_path: the prim's path.
        kind: ``'distant'`` | ``'sphere'`` | ``'rect'`` | ``'disk'`` | ``'dome'``.
        to_world: (4, 4) float64 light-to-world, column-vector convention (rect/disk
            lights emit toward their -Z; a distant light shines along its -Z).
        radiance: (3,) float32 ``intensity * 2**exposure * color``, times
            ``UsdLux.BlackbodyTemperatureAsRgb(colorTemperature)`` when
            ``enableColorTemperature`` is on.
        intensity, exposure: as authored.
        color: (3,) float32 as authored.
        normalize: ``inputs:normalize`` (divide by area in the renderer when on).
        angle: angular diameter in degrees (distant; 0 otherwise).
        radius: sphere / disk radius in scene units (0 otherwise).
        width, height: rect size in scene units (0 otherwise).
        texture_file: resolved absolute path of ``inputs:texture:file`` (dome, rect) or None.
        texture_format: dome ``inputs:texture:format`` token (``'automatic'``,
            ``'latlong'``, ...) or None for other kinds.
    """

    prim_path: str
    kind: str
    to_world: np.ndarray
    radiance: np.ndarray
    intensity: float
    exposure: float
    color: np.ndarray
    normalize: bool
    angle: float = 0.0
    radius: float = 0.0
    width: float = 0.0
    height: float = 0.0
    texture_file: str | None = None
    texture_format: str | None = None


@dataclass
class RenderSettings:
    """What to render (UsdRender), or the defaults when the stage has no settings.

    Attributes:
        settings_path: the RenderSettings prim used (the stage's ``renderSettingsPrimPath``
            metadata, else the first RenderSettings prim under ``/Render``) or None.
        resolution: (width, height) in pixels; (640, 480) without settings.
        camera_path: the settings' camera relationship target or None.
        aovs: RenderVar ``sourceName`` values over all products' ``orderedVars``, in order,
            each once (e.g. ``['color', 'specular']``).
        products: ``(product_path, productName, [var sourceNames])`` per RenderProduct.
        pixel_aspect_ratio: as authored (1.0 without settings).
    """

    settings_path: str | None = None
    resolution: tuple = DEFAULT_RESOLUTION
    camera_path: str | None = None
    aovs: list = field(default_factory=list)
    products: list = field(default_factory=list)
    pixel_aspect_ratio: float = 1.0


@dataclass
class Scene:
    """Everything the renderer needs from a stage, as plain Python and numpy values.

    Attributes:
        stage_path: the root layer's file path (or identifier for in-memory stages).
        time: the time code extracted, a float, or None for the default time.
        curves: one ``CurveBatch`` per visible BasisCurves prim, in traversal order.
        meshes: one ``MeshBatch`` per visible Mesh prim.
        camera: the render camera or None.
        lights: visible, supported lights.
        settings: the render settings.
        params: the resolved per-curve parameters (``usdhair.usd.params.CurveParams``), one row
            per global curve index; ``params.prim_index`` is the batch index.
        n_curves, n_triangles: totals over the batches.
        meters_per_unit, up_axis: stage metadata (``'Y'`` or ``'Z'``).
        origin: (3,) float64 world position of the scene's origin: every position and
            transform here is camera-relative (world = scene + origin; the camera sits at 0).
        warnings: one-line messages about input that was fixed up or ignored (clamped
            parameters, unsupported light types).
    """

    stage_path: str
    time: float | None
    curves: list
    meshes: list
    camera: Camera | None
    lights: list
    settings: RenderSettings
    params: _params.CurveParams
    n_curves: int
    n_triangles: int
    meters_per_unit: float
    up_axis: str
    warnings: list = field(default_factory=list)
    origin: np.ndarray = field(default_factory=lambda: np.zeros(3))


# --------------------------------------------------------------------------------------
# Opening
# --------------------------------------------------------------------------------------
def open_stage(path, *, limits=None, exit_code=1):
    """Open ``path`` as a ``Usd.Stage``; ``StageError`` (one line) if it is missing, not
    USD, fails to open, or needs more memory than the read guard allows.

    ``limits`` (``usdhair.usd.guards.Limits``, default from the environment) bounds the
    memory and time the opening may take; running out of time ends the process with
    ``exit_code`` after one line (usdhair.usd.guards).
    """
    from pxr import Sdf, Tf, Usd

    path = os.fspath(path)
    if not os.path.exists(path):
        raise StageError("no such file", file=path)
    if os.path.isdir(path):
        raise StageError("is a directory, not a USD file", file=path)
    if Sdf.FileFormat.FindByExtension(os.path.splitext(path)[1].lstrip(".")) is None:
        raise StageError("not a USD file (unknown extension; use .usd, .usda, .usdc or .usdz)", file=path)
    try:
        with guards.guarded(path, "opening the stage", limits, exit_code=exit_code):
            try:
                with quiet_usd_stderr():
                    stage = Usd.Stage.Open(path)
            except Tf.ErrorException as error:
                raise StageError(f"cannot open: {tf_error_reason(error)}", file=path) from None
    except guards.GuardTripped as error:
        raise StageError(error.message, file=path) from None
    if stage is None:
        raise StageError("cannot open as a USD stage", file=path)
    return stage


@contextlib.contextmanager
def quiet_usd_stderr():
    """Silence USD's C++ diagnostics on stderr (file descriptor 2) for the block: the
    caller reports what matters as one line or as findings."""
    sys.stderr.flush()
    saved = os.dup(2)
    try:
        with open(os.devnull, "w") as devnull:
            os.dup2(devnull.fileno(), 2)
        yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)


def tf_error_reason(error) -> str:
    """The message of the first error in a (multi-line) ``Tf.ErrorException``, on one line."""
    text = str(error)
    for chunk in re.split(r"\s*Error in ", text):
        head, sep, message = chunk.partition(" : '")
        if sep:
            return " ".join(message.rstrip().removesuffix("'").split())
    return " ".join(text.split())


# --------------------------------------------------------------------------------------
# Extraction
# --------------------------------------------------------------------------------------
def extract_scene(
    stage, time=None, *, camera_path=None, prims=None, skip=(), warnings=None, light_warnings=None
) -> Scene:
    """Read everything the renderer needs from ``stage`` at ``time``.

    Args:
        stage: a ``Usd.Stage`` (see ``open_stage``).
        time: ``Usd.TimeCode``, a number, or None for ``Usd.TimeCode.Default()``.
        camera_path: render through this camera (else the settings' camera, else the
            first camera found; None if the stage has none).
        prims: optional prim paths; only curves and meshes at or below them are read
            (lights, cameras and settings still come from the whole stage).
        skip: prim paths left out with their subtrees (e.g. prims that failed validation).
        warnings: optional list; warnings are appended to it as well as to ``Scene.warnings``.
        light_warnings: optional list the lights' warnings go to instead (a session
            re-reads the lights alone and replaces them: ``extract_lights``).

    Raises:
        SceneError: input the renderer cannot use, naming file, prim and attribute.
    """
    from pxr import UsdGeom

    time = _params.time_code(time)
    collected = [] if warnings is None else warnings
    found = _traverse(stage, time, prims, skip)
    xforms = UsdGeom.XformCache(time)
    file = _stage_file(stage)

    settings = _read_render_settings(stage, time, file)
    camera_prim = _choose_camera(stage, camera_path, settings, found.cameras, file)
    camera = _read_camera(camera_prim, time, xforms, file) if camera_prim is not None else None
    # The camera-relative frame: everything is moved by -origin in float64 before it becomes
    # float32, so a shot far from the world origin keeps its precision.
    origin = camera.to_world[:3, 3].copy() if camera is not None else np.zeros(3)
    if camera is not None:
        camera.to_world[:3, 3] = 0.0

    curves, curve_offset = [], 0
    curve_prims = []
    for prim in found.curves:
        batch = _read_curves(prim, time, xforms, curve_offset, file, origin)
        if batch is None:
            continue
        curves.append(batch)
        curve_prims.append((prim, batch.curve_count))
        curve_offset += batch.curve_count

    meshes, tri_offset = [], 0
    for prim in found.meshes:
        batch = _read_mesh(prim, time, xforms, tri_offset, file, origin)
        meshes.append(batch)
        tri_offset += batch.indices.shape[0]

    lights_collected = collected if light_warnings is None else light_warnings
    lights = _read_lights(found.lights, time, xforms, file, lights_collected, origin)

    params = _params.read_params_bulk(curve_prims, time, warnings=collected)
    return Scene(
        stage_path=file,
        time=None if time.IsDefault() else float(time.GetValue()),
        curves=curves,
        meshes=meshes,
        camera=camera,
        lights=lights,
        settings=settings,
        params=params,
        n_curves=curve_offset,
        n_triangles=tri_offset,
        origin=origin,
        meters_per_unit=float(UsdGeom.GetStageMetersPerUnit(stage)),
        up_axis=str(UsdGeom.GetStageUpAxis(stage)),
        warnings=collected,
    )


def extract_params(stage, scene: Scene, time=None, *, warnings=None) -> _params.CurveParams:
    """Re-read only the shading parameters of ``scene``'s curves (look-dev re-render).

    Geometry is not touched: the batches' prim paths and curve counts are reused, so the
    rows line up with ``scene.params``. ``time`` defaults to ``scene.time``.
    """
    if time is None:
        time = scene.time
    pairs = []
    for batch in scene.curves:
        prim = stage.GetPrimAtPath(batch.prim_path)
        if not prim:
            raise SceneError(
                "prim no longer exists; extract the scene again",
                file=_stage_file(stage),
                prim=batch.prim_path,
            )
        pairs.append((prim, batch.curve_count))
    return _params.read_params_bulk(pairs, time, warnings=warnings)


def extract_camera(stage, time=None, *, origin, camera_path=None, settings=None, skip=()) -> Camera | None:
    """Re-read only the render camera (a camera edit), in the frame of a scene extracted
    before: its position is relative to that scene's ``origin``, so the curves, meshes and
    the BVH built from them stay valid. ``settings`` (default: read again) name the
    settings' camera; ``camera_path`` and ``skip`` as in ``extract_scene``."""
    from pxr import UsdGeom

    time = _params.time_code(time)
    file = _stage_file(stage)
    if settings is None:
        settings = _read_render_settings(stage, time, file)
    found = _traverse(stage, time, None, skip)
    prim = _choose_camera(stage, camera_path, settings, found.cameras, file)
    if prim is None:
        return None
    camera = _read_camera(prim, time, UsdGeom.XformCache(time), file)
    camera.to_world[:3, 3] -= np.asarray(origin, np.float64)
    return camera


def extract_lights(stage, time=None, *, origin, skip=(), warnings=None) -> list:
    """Re-read only the lights (a light edit), relative to an earlier scene's ``origin``;
    their warnings (unsupported types) go to ``warnings``."""
    from pxr import UsdGeom

    time = _params.time_code(time)
    found = _traverse(stage, time, None, skip)
    collected = [] if warnings is None else warnings
    xforms = UsdGeom.XformCache(time)
    return _read_lights(found.lights, time, xforms, _stage_file(stage), collected, origin)


def extract_settings(stage, time=None) -> RenderSettings:
    """Re-read only the render settings (a RenderSettings / Product / Var edit)."""
    return _read_render_settings(stage, _params.time_code(time), _stage_file(stage))


def _read_lights(prims, time, xforms, file, warnings, origin) -> list:
    lights = []
    for prim in prims:
        light = _read_light(prim, time, xforms, file, warnings)
        if light is not None:
            light.to_world[:3, 3] -= origin
            lights.append(light)
    return lights


def _stage_file(stage) -> str:
    layer = stage.GetRootLayer()
    return layer.realPath or layer.identifier


@dataclass
class _Found:
    curves: list = field(default_factory=list)
    meshes: list = field(default_factory=list)
    lights: list = field(default_factory=list)
    cameras: list = field(default_factory=list)


def _traverse(stage, time, prims, skip) -> _Found:
    """One pass over the stage, pruning what cannot be seen (see the module doc)."""
    from pxr import Sdf, Usd, UsdGeom, UsdLux

    file = _stage_file(stage)
    skip_paths = {Sdf.Path(str(p)) for p in skip}
    roots = None
    if prims is not None:
        roots = [Sdf.Path(str(p)) for p in prims]
        for root in roots:
            if not stage.GetPrimAtPath(root):
                raise SceneError("no prim at this path (given in prims)", file=file, prim=str(root))

    found = _Found()
    predicate = Usd.TraverseInstanceProxies(Usd.PrimDefaultPredicate)
    iterator = iter(Usd.PrimRange(stage.GetPseudoRoot(), predicate))
    for prim in iterator:
        path = prim.GetPath()
        if path in skip_paths:
            iterator.PruneChildren()
            continue
        if not prim.IsA(UsdGeom.Imageable):
            continue
        imageable = UsdGeom.Imageable(prim)
        if imageable.GetVisibilityAttr().Get(time) == UsdGeom.Tokens.invisible:
            iterator.PruneChildren()
            continue
        if imageable.ComputePurpose() in (UsdGeom.Tokens.guide, UsdGeom.Tokens.proxy):
            iterator.PruneChildren()
            continue
        if prim.HasAPI(UsdLux.LightAPI):  # mesh lights are also geometry (and unsupported lights)
            found.lights.append(prim)
        if prim.IsA(UsdGeom.Camera):
            found.cameras.append(prim)
        elif roots is not None and not any(path.HasPrefix(root) for root in roots):
            continue
        elif prim.IsA(UsdGeom.BasisCurves):
            found.curves.append(prim)
        elif prim.IsA(UsdGeom.Mesh):
            found.meshes.append(prim)
    return found


def _matrix(xforms, prim) -> np.ndarray:
    """Local-to-world as a column-vector (4, 4) float64 matrix."""
    return np.array(xforms.GetLocalToWorldTransform(prim), dtype=np.float64).T


# Points transformed per chunk: the float64 temporaries of a chunk stay small (a groom of
# 59 M control points would otherwise hold three 1.4 GB float64 copies at once).
WORLD_CHUNK = 1 << 16


def _to_world(points: np.ndarray, matrix: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """``points`` through ``matrix`` in float64, rounded to float32 (into ``out``), chunk by chunk."""
    out = np.empty(points.shape, np.float32) if out is None else out
    linear, offset = matrix[:3, :3].T, matrix[:3, 3]
    for start in range(0, points.shape[0], WORLD_CHUNK):
        chunk = slice(start, start + WORLD_CHUNK)
        out[chunk] = points[chunk].astype(np.float64) @ linear + offset
    return out


def _length_scale(matrix: np.ndarray) -> float:
    """How the transform scales lengths: |det|^(1/3), exact for uniform scales (a
    non-uniform scale would make tubes elliptic; this keeps their cross-section area)."""
    return float(abs(np.linalg.det(matrix[:3, :3])) ** (1.0 / 3.0))


def _where(prim, attribute_name, file):
    return {"file": file, "prim": str(prim.GetPath()), "attribute": attribute_name}


def _points_array(value, prim, attribute_name, file) -> np.ndarray:
    """(N, 3) float32 points; ``SceneError`` if they are not 3-vectors or not finite."""
    try:
        points = np.array(value if value is not None else [], np.float32)
        if points.size == 0:
            points = points.reshape(0, 3)
        if points.ndim != 2 or points.shape[1] != 3:
            raise ValueError
    except (TypeError, ValueError):
        raise SceneError(
            f"value of type {type(value).__name__} is not an array of 3-vectors",
            **_where(prim, attribute_name, file),
        ) from None
    bad = ~np.isfinite(points).all(axis=1)
    if bad.any():
        raise SceneError(
            f"{int(bad.sum())} of {points.shape[0]} points are NaN or infinite "
            f"(first: point {int(np.flatnonzero(bad)[0])})",
            **_where(prim, attribute_name, file),
        )
    return points


def _number(prim, attribute, time, file, *, minimum=None, maximum=None, positive=False, finite=True) -> float:
    """An authored (or fallback) scalar as a float, checked; ``SceneError`` naming the attribute."""
    value = attribute.Get(time)
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise SceneError(
            f"value {value!r} of type {type(value).__name__} is not a number",
            **_where(prim, attribute.GetName(), file),
        ) from None
    if finite and not math.isfinite(number):
        raise SceneError(f"is {number}, not a finite number", **_where(prim, attribute.GetName(), file))
    if positive and not number > 0:
        raise SceneError(f"is {number:g}, must be greater than 0", **_where(prim, attribute.GetName(), file))
    if minimum is not None and not number >= minimum:
        raise SceneError(
            f"is {number:g}, must be at least {minimum:g}", **_where(prim, attribute.GetName(), file)
        )
    if maximum is not None and not number <= maximum:
        raise SceneError(
            f"is {number:g}, must be at most {maximum:g}", **_where(prim, attribute.GetName(), file)
        )
    return number


def _vector(prim, attribute, time, file, size, *, minimum=None) -> np.ndarray:
    """An authored (or fallback) ``size``-vector as float64, finite and >= ``minimum``."""
    value = attribute.Get(time)
    try:
        vector = np.array(value, np.float64).reshape(size)
    except (TypeError, ValueError):
        raise SceneError(
            f"value {value!r} of type {type(value).__name__} is not a {size}-vector",
            **_where(prim, attribute.GetName(), file),
        ) from None
    if not np.isfinite(vector).all():
        raise SceneError(
            f"is {tuple(vector.tolist())}, not finite", **_where(prim, attribute.GetName(), file)
        )
    if minimum is not None and (vector < minimum).any():
        raise SceneError(
            f"is {tuple(vector.tolist())}, components must be at least {minimum:g}",
            **_where(prim, attribute.GetName(), file),
        )
    return vector


def _finite_matrix(xforms, prim, file, time=None) -> np.ndarray:
    """The world matrix; ``SceneError`` naming the prim and op that make it non-finite."""
    matrix = _matrix(xforms, prim)
    if not np.isfinite(matrix).all():
        culprit, attribute = _non_finite_op(prim, time)
        raise SceneError(
            "the world transform is not finite (NaN or infinite xformOp values)",
            **_where(culprit, attribute, file),
        )
    return matrix


def _non_finite_op(prim, time):
    """(prim, op attribute) of the first non-finite xformOp on ``prim`` or an ancestor."""
    from pxr import Usd, UsdGeom

    time = Usd.TimeCode.Default() if time is None else time
    node = prim
    while node and not node.IsPseudoRoot():
        if node.IsA(UsdGeom.Xformable):
            for op in UsdGeom.Xformable(node).GetOrderedXformOps():
                if not np.isfinite(np.array(op.GetOpTransform(time), np.float64)).all():
                    return node, op.GetAttr().GetName()
        node = node.GetParent()
    return prim, "xformOpOrder"


def _relative(matrix: np.ndarray, origin: np.ndarray) -> np.ndarray:
    """``matrix`` in the camera-relative frame (float64, before any float32 rounding)."""
    moved = matrix.copy()
    moved[:3, 3] -= origin
    return moved


# --------------------------------------------------------------------------------------
# BasisCurves
# --------------------------------------------------------------------------------------
@dataclass
class _CurveLayout:
    """Index arithmetic of one prim's curves: expansion and segments (module doc).

    An expanded point ``e`` is ``P[a[e]] + w[e] * (P[a[e]] - P[b[e]])`` (w = 1 only for
    pinned phantom points, a reflection), with ``a``/``b`` indices into the authored points.
    """

    order: int
    vstep: int
    periodic: bool
    pinned: bool
    counts: np.ndarray  # authored points per curve
    segments: np.ndarray  # segments per curve
    a: np.ndarray
    b: np.ndarray
    w: np.ndarray
    point_offset: np.ndarray  # (n + 1,) expanded points per curve, cumulative
    authored_offset: np.ndarray  # (n,) first authored point of each curve

    def expand(self, values: np.ndarray) -> np.ndarray:
        base = values[self.a]  # a fresh array (fancy indexing), safe to write into
        reflect = self.w != 0
        if reflect.any():
            w = self.w[reflect].reshape((-1,) + (1,) * (values.ndim - 1))
            base[reflect] += w * (values[self.a[reflect]] - values[self.b[reflect]])
        return base


def _curve_layout(counts: np.ndarray, basis: str, wrap: str) -> _CurveLayout:
    order, vstep = (2, 1) if basis == "linear" else (4, 3 if basis == "bezier" else 1)
    periodic = wrap == "periodic"
    pinned = wrap == "pinned" and basis in ("bspline", "catmullRom")
    # Periodic: 4 - vstep points repeated (cubic), one for linear; pinned: two phantoms.
    extra = (order - vstep) if periodic else (2 if pinned else 0)
    expanded = counts + extra
    segments = np.where(expanded >= order, (expanded - order) // vstep + 1, 0)

    n = counts.shape[0]
    point_offset = np.zeros(n + 1, np.int64)
    np.cumsum(expanded, out=point_offset[1:])
    authored_offset = np.zeros(n, np.int64)
    np.cumsum(counts[:-1], out=authored_offset[1:])
    if periodic:
        a, b, w = _periodic_indices(counts, point_offset, authored_offset)
    else:
        # Built in place, without per-point temporaries: a groom's layout is the peak of
        # its extraction (the periodic form holds six int64 arrays per point).
        a, b, w = _open_indices(counts, pinned, point_offset, authored_offset)
    return _CurveLayout(
        order=order,
        vstep=vstep,
        periodic=periodic,
        pinned=pinned,
        counts=counts,
        segments=segments,
        a=a,
        b=b,
        w=w,
        point_offset=point_offset,
        authored_offset=authored_offset,
    )


def _periodic_indices(counts, point_offset, authored_offset):
    """``a``, ``b``, ``w`` of periodic curves: local point k % count, the first points
    repeated after the last."""
    n = counts.shape[0]
    curve = np.repeat(np.arange(n), np.diff(point_offset))
    k = np.arange(point_offset[-1]) - point_offset[curve]
    a = authored_offset[curve] + k % counts[curve]
    return a, a, np.zeros(a.shape[0], np.float32)


def _open_indices(counts, pinned, point_offset, authored_offset):
    """``a``, ``b``, ``w`` of non-periodic curves: the authored points in order; pinned,
    with a phantom before and after each curve, reflecting its first (last) point about
    the second (second to last): local point ``clip(k - 1, 0, count - 1)``."""
    total = int(point_offset[-1])
    w = np.zeros(total, np.float32)
    if not pinned:
        a = np.arange(total, dtype=np.int64)  # expanded == authored
        return a, a, w
    a = np.arange(total, dtype=np.int64)
    a -= np.repeat(point_offset[:-1] - authored_offset + 1, counts + 2)
    front, back = point_offset[:-1], point_offset[1:] - 1
    a[front] = authored_offset
    a[back] = authored_offset + counts - 1
    b = a.copy()
    b[front] = authored_offset + 1
    b[back] = authored_offset + counts - 2
    w[front] = 1.0
    w[back] = 1.0
    return a, b, w


def _varying_to_points(layout: _CurveLayout, basis: str, values: np.ndarray) -> np.ndarray:
    """Per-segment-end (varying) values placed on the authored points (module doc)."""
    counts = layout.counts
    per_curve = layout.segments if layout.periodic else layout.segments + 1
    varying_offset = np.zeros(counts.shape[0], np.int64)
    np.cumsum(per_curve[:-1], out=varying_offset[1:])
    curve = np.repeat(np.arange(counts.shape[0]), counts)
    p = np.arange(curve.shape[0]) - layout.authored_offset[curve]
    n_var = per_curve[curve]
    fraction = np.zeros(p.shape[0])
    if basis == "linear" or layout.pinned:
        first = second = p
    elif basis == "bezier":
        first, fraction = p // 3, (p % 3) / 3.0
        second = (first + 1) % n_var if layout.periodic else np.minimum(first + 1, n_var - 1)
    elif layout.periodic:
        first = second = (p - 1) % counts[curve]
    else:
        first = second = np.clip(p - 1, 0, n_var - 1)
    base = varying_offset[curve]
    return (1.0 - fraction) * values[base + first] + fraction * values[base + second]


def _read_curves(prim, time, xforms, curve_offset, file, origin) -> CurveBatch | None:
    from pxr import UsdGeom

    curves = UsdGeom.BasisCurves(prim)
    curve_type = str(curves.GetTypeAttr().Get(time))
    if curve_type not in ("linear", "cubic"):
        raise SceneError(f"unsupported type '{curve_type}' (linear or cubic)", **_where(prim, "type", file))
    basis = "linear" if curve_type == "linear" else str(curves.GetBasisAttr().Get(time))
    wrap = str(curves.GetWrapAttr().Get(time))
    if wrap not in CURVE_WRAPS:
        raise SceneError(
            f"unsupported wrap '{wrap}' ({', '.join(CURVE_WRAPS)})", **_where(prim, "wrap", file)
        )
    if basis not in CURVE_BASES:
        raise SceneError(
            f"unsupported basis '{basis}' (bezier, bspline or catmullRom)", **_where(prim, "basis", file)
        )
    counts_value = curves.GetCurveVertexCountsAttr().Get(time)
    counts = np.array(counts_value if counts_value is not None else [], np.int64)
    points_value = curves.GetPointsAttr().Get(time)
    if points_value is None and counts.shape[0]:
        when = "the default time" if time.IsDefault() else f"time {time.GetValue():g}"
        raise SceneError(
            f"no points at {when} (time-sampled only? render a frame)", **_where(prim, "points", file)
        )
    points = _points_array(points_value, prim, "points", file)
    del points_value, counts_value  # USD's copies: a large groom's arrays are freed as read
    if counts.shape[0] == 0 and points.shape[0] == 0:
        return None
    if np.any(counts < 1):
        first = int(np.flatnonzero(counts < 1)[0])
        raise SceneError(
            f"curve {first} has {int(counts[first])} points", **_where(prim, "curveVertexCounts", file)
        )
    if counts.shape[0] == 0 or int(counts.sum()) != points.shape[0]:
        raise SceneError(
            f"curveVertexCounts sums to {int(counts.sum())} but there are {points.shape[0]} points",
            **_where(prim, "curveVertexCounts", file),
        )

    layout = _curve_layout(counts, basis, wrap)
    valid, rule = topology.valid_vertex_counts(counts, curve_type, basis, wrap)
    # The expansion must give the segments USD counts (a guard on _curve_layout itself).
    bad = np.flatnonzero(
        ~valid
        | (layout.segments < 1)
        | (layout.segments != np.array(curves.ComputeSegmentCounts(time), np.int64))
    )
    if bad.size:
        first = int(bad[0])
        raise SceneError(
            f"curve {first} has {int(counts[first])} points: {rule} ({bad.size} invalid curve(s))",
            **_where(prim, "curveVertexCounts", file),
        )

    matrix = _relative(_finite_matrix(xforms, prim, file, time), origin)
    # In place and freeing as it goes: the peak of a large groom's extraction is here.
    # Points and radii are views of one (N, 4) array, the layout Embree reads in place.
    radii = layout.expand(_read_widths(curves, prim, time, layout, basis, file))
    radii *= 0.5 * _length_scale(matrix)
    vertices = np.empty((radii.shape[0], 4), np.float32)
    vertices[:, 3] = np.maximum(radii, 0.0, out=radii)
    del radii
    _to_world(layout.expand(points), matrix, out=vertices[:, :3])
    del points
    segments, point_offset, vstep = layout.segments, layout.point_offset, layout.vstep
    del layout  # its per-point indices
    segment_index, segment_item, segment_u0, segment_du = _segment_arrays(
        segments, point_offset, vstep, curve_offset
    )
    return CurveBatch(
        prim_path=str(prim.GetPath()),
        basis=basis,
        points=vertices[:, :3],
        radii=vertices[:, 3],
        segment_index=segment_index,
        segment_item=segment_item,
        segment_u0=segment_u0,
        segment_du=segment_du,
        curve_offset=curve_offset,
        curve_count=counts.shape[0],
        curve_point_offset=point_offset,
    )


def _segment_arrays(segments, point_offset, vstep, curve_offset):
    """Per segment: its first expanded point (uint32), curve (int32, global), and the
    curve parameter range it covers (u0, du; float32)."""
    n = segments.shape[0]
    segment_curve = np.repeat(np.arange(n), segments)
    segment_offset = np.zeros(n, np.int64)
    np.cumsum(segments[:-1], out=segment_offset[1:])
    local = np.arange(segment_curve.shape[0])
    local -= segment_offset[segment_curve]
    first = point_offset[segment_curve]
    first += local * vstep
    segment_index = first.astype(np.uint32)
    del first
    per_curve = segments[segment_curve]
    segment_u0 = (local / per_curve).astype(np.float32)
    del local
    segment_du = (1.0 / per_curve).astype(np.float32)
    del per_curve
    segment_curve += curve_offset
    return segment_index, segment_curve.astype(np.int32), segment_u0, segment_du


def _read_widths(curves, prim, time, layout: _CurveLayout, basis, file) -> np.ndarray:
    """Widths per authored point, float64, whatever their interpolation.

    ``primvars:widths`` wins over ``widths`` (as in UsdImaging). An authored
    interpolation must match the number of values; without one, the interpolation is
    inferred from the size (``ComputeInterpolationForSize``; a lone width is constant).
    """
    from pxr import UsdGeom

    primvar = UsdGeom.PrimvarsAPI(prim).GetPrimvar("widths")
    if primvar and primvar.HasAuthoredValue():
        values, attribute = primvar.ComputeFlattened(time), primvar.GetAttr()
        interpolation, authored = str(primvar.GetInterpolation()), primvar.HasAuthoredInterpolation()
    else:
        attribute = curves.GetWidthsAttr()
        values, interpolation = attribute.Get(time), str(curves.GetWidthsInterpolation())
        authored = attribute.HasMetadata("interpolation")
    n_points = int(layout.counts.sum())
    if values is None or len(values) == 0:
        return np.full(n_points, FALLBACK_WIDTH)
    values = np.array(values, np.float64).reshape(-1)
    sizes = {
        "constant": 1,
        "uniform": curves.ComputeUniformDataSize(time),
        "vertex": curves.ComputeVertexDataSize(time),
        "varying": int((layout.segments if layout.periodic else layout.segments + 1).sum()),
    }
    if sizes.get(interpolation) != values.shape[0]:
        guessed = "" if authored else str(curves.ComputeInterpolationForSize(values.shape[0], time))
        if guessed not in sizes or sizes[guessed] != values.shape[0]:
            expected = ", ".join(f"{k} {v}" for k, v in sizes.items())
            raise SceneError(
                f"{values.shape[0]} widths do not fit the '{interpolation}' interpolation "
                f"(sizes: {expected})",
                **_where(prim, attribute.GetName(), file),
            )
        interpolation = guessed
    if interpolation == "constant":
        return np.full(n_points, values[0])
    if interpolation == "uniform":
        return np.repeat(values, layout.counts)
    if interpolation == "vertex":
        return values
    return _varying_to_points(layout, basis, values)


# --------------------------------------------------------------------------------------
# Meshes
# --------------------------------------------------------------------------------------
def _read_mesh(prim, time, xforms, tri_offset, file, origin) -> MeshBatch:
    from pxr import UsdGeom

    mesh = UsdGeom.Mesh(prim)
    points = _points_array(mesh.GetPointsAttr().Get(time), prim, "points", file)
    counts = np.array(mesh.GetFaceVertexCountsAttr().Get(time) or [], np.int64)
    indices = np.array(mesh.GetFaceVertexIndicesAttr().Get(time) or [], np.int64)
    if int(counts.sum()) != indices.shape[0]:
        raise SceneError(
            f"faceVertexCounts sums to {int(counts.sum())} but there are "
            f"{indices.shape[0]} faceVertexIndices",
            **_where(prim, "faceVertexCounts", file),
        )
    if indices.size and (indices.min() < 0 or indices.max() >= points.shape[0]):
        raise SceneError(
            f"faceVertexIndices reach {int(indices.max())} but there are {points.shape[0]} points",
            **_where(prim, "faceVertexIndices", file),
        )

    keep = counts >= 3
    holes = np.array(mesh.GetHoleIndicesAttr().Get(time) or [], np.int64)
    keep[holes[(holes >= 0) & (holes < counts.shape[0])]] = False
    n_tris = np.where(keep, counts - 2, 0)
    face_start = np.zeros(counts.shape[0], np.int64)
    np.cumsum(counts[:-1], out=face_start[1:])
    face = np.repeat(np.arange(counts.shape[0]), n_tris)
    tri_start = np.zeros(counts.shape[0], np.int64)
    np.cumsum(n_tris[:-1], out=tri_start[1:])
    k = np.arange(face.shape[0]) - tri_start[face] + 1
    # Fan (v0, vk, vk+1): corners as face-vertex positions, so faceVarying data can follow.
    corners = np.stack([face_start[face], face_start[face] + k, face_start[face] + k + 1], axis=1)

    matrix = _relative(_finite_matrix(xforms, prim, file, time), origin)
    left_handed = str(mesh.GetOrientationAttr().Get(time)) == UsdGeom.Tokens.leftHanded
    mirrored = np.linalg.det(matrix[:3, :3]) < 0
    if left_handed != mirrored:
        corners = corners[:, [0, 2, 1]]
    triangles = indices[corners] if corners.size else np.zeros((0, 3), np.int64)
    color = _triangle_colors(prim, time, face, corners, triangles, counts, points.shape[0], file)
    return MeshBatch(
        prim_path=str(prim.GetPath()),
        vertices=_to_world(points, matrix),
        indices=triangles.astype(np.uint32).reshape(-1, 3),
        color=color,
        tri_offset=tri_offset,
    )


def _triangle_colors(prim, time, face, corners, triangles, counts, n_points, file) -> np.ndarray:
    from pxr import UsdGeom

    n_tris = face.shape[0]
    primvar = UsdGeom.PrimvarsAPI(prim).FindPrimvarWithInheritance("displayColor")  # may be an ancestor's
    value = primvar.ComputeFlattened(time) if primvar and primvar.HasAuthoredValue() else None
    if value is None or len(value) == 0:
        return np.full((n_tris, 3), FALLBACK_DISPLAY_COLOR, np.float32)
    colors = np.array(value, np.float32).reshape(-1, 3)
    interpolation = str(primvar.GetInterpolation())
    expected = {
        "constant": 1,
        "uniform": counts.shape[0],
        "vertex": n_points,
        "varying": n_points,
        "faceVarying": int(counts.sum()),
    }
    if expected.get(interpolation) != colors.shape[0]:
        raise SceneError(
            f"{colors.shape[0]} colors for '{interpolation}' interpolation, expected "
            f"{expected.get(interpolation)}",
            **_where(prim, primvar.GetName(), file),
        )
    if interpolation == "constant":
        return np.repeat(colors, n_tris, axis=0)
    if interpolation == "uniform":
        return colors[face]
    if interpolation in ("vertex", "varying"):
        return colors[triangles].mean(axis=1).astype(np.float32)
    return colors[corners].mean(axis=1).astype(np.float32)


# --------------------------------------------------------------------------------------
# Camera, lights, settings
# --------------------------------------------------------------------------------------
def _choose_camera(stage, camera_path, settings, cameras, file):
    from pxr import Sdf, UsdGeom

    for path, origin in ((camera_path, "camera_path"), (settings.camera_path, "render settings camera")):
        if path is None:
            continue
        if not Sdf.Path.IsValidPathString(str(path)) or not Sdf.Path(str(path)).IsAbsolutePath():
            raise SceneError(f"not an absolute prim path ({origin})", file=file, prim=str(path))
        prim = stage.GetPrimAtPath(str(path))
        if not prim or not prim.IsA(UsdGeom.Camera):
            raise SceneError(f"no camera at this path ({origin})", file=file, prim=str(path))
        return prim
    return cameras[0] if cameras else None


def _read_camera(prim, time, xforms, file=None) -> Camera:
    from pxr import UsdGeom

    camera = UsdGeom.Camera(prim)
    file = file if file is not None else _stage_file(prim.GetStage())
    projection = str(camera.GetProjectionAttr().Get(time))
    if projection not in ("perspective", "orthographic"):
        raise SceneError(
            f"unsupported projection '{projection}' (perspective or orthographic)",
            **_where(prim, "projection", file),
        )
    clipping = camera.GetClippingRangeAttr()
    value = clipping.Get(time)
    try:
        near, far = (float(v) for v in value)
    except (TypeError, ValueError):
        raise SceneError(
            f"value {value!r} is not a clipping range", **_where(prim, clipping.GetName(), file)
        ) from None
    # 0 ≤ near < far; far may be +inf (a ray tracer has no depth buffer to protect).
    if not (math.isfinite(near) and 0 <= near < far) or math.isnan(far):
        raise SceneError(
            f"({near:g}, {far:g}) is not a clipping range (need 0 <= near < far)",
            **_where(prim, clipping.GetName(), file),
        )
    to_world = _finite_matrix(xforms, prim, file, time)
    singular = np.linalg.svd(to_world[:3, :3], compute_uv=False)
    if singular[-1] <= 1e-12 * max(singular[0], 1e-300):
        raise SceneError(
            "the camera's world transform is singular (a scale of 0?): it has no view",
            **_where(prim, "xformOpOrder", file),
        )
    return Camera(
        prim_path=str(prim.GetPath()),
        to_world=to_world,
        projection=projection,
        focal_length=_number(
            prim, camera.GetFocalLengthAttr(), time, file, positive=projection == "perspective"
        ),
        horizontal_aperture=_number(prim, camera.GetHorizontalApertureAttr(), time, file, positive=True),
        vertical_aperture=_number(prim, camera.GetVerticalApertureAttr(), time, file, positive=True),
        horizontal_aperture_offset=_number(prim, camera.GetHorizontalApertureOffsetAttr(), time, file),
        vertical_aperture_offset=_number(prim, camera.GetVerticalApertureOffsetAttr(), time, file),
        clipping_range=(float(near), float(far)),
    )


def _light_kind(prim):
    from pxr import UsdLux

    for schema, kind in (
        (UsdLux.DistantLight, "distant"),
        (UsdLux.SphereLight, "sphere"),
        (UsdLux.RectLight, "rect"),
        (UsdLux.DiskLight, "disk"),
        (UsdLux.DomeLight, "dome"),
        (UsdLux.DomeLight_1, "dome"),
    ):
        if prim.IsA(schema):
            return kind, schema(prim)
    return None, None


def _read_light(prim, time, xforms, file, warnings) -> Light | None:
    from pxr import UsdLux

    kind, light = _light_kind(prim)
    if kind is None:
        warnings.append(
            SceneError(
                f"light type {prim.GetTypeName() or '(API only)'} is not supported; ignored",
                file=file,
                prim=str(prim.GetPath()),
            ).format()
        )
        return None
    api = UsdLux.LightAPI(prim)
    # Negative or non-finite emission would turn the image negative or NaN: refuse it.
    intensity = _number(prim, api.GetIntensityAttr(), time, file, minimum=0.0)
    exposure = _number(prim, api.GetExposureAttr(), time, file)
    color = _vector(prim, api.GetColorAttr(), time, file, 3, minimum=0.0).astype(np.float32)
    with np.errstate(over="ignore", invalid="ignore"):
        radiance = intensity * 2.0**exposure * color.astype(np.float64)
        if api.GetEnableColorTemperatureAttr().Get(time):
            temperature = _number(prim, api.GetColorTemperatureAttr(), time, file, positive=True)
            radiance = radiance * np.array(UsdLux.BlackbodyTemperatureAsRgb(temperature), np.float64)
    if not (np.abs(radiance) <= np.finfo(np.float32).max).all():  # also false for NaN
        raise SceneError(
            f"intensity {intensity:g} with exposure {exposure:g} overflows (radiance is not a finite float)",
            **_where(prim, api.GetExposureAttr().GetName(), file),
        )
    record = Light(
        prim_path=str(prim.GetPath()),
        kind=kind,
        to_world=_finite_matrix(xforms, prim, file, time),
        radiance=radiance.astype(np.float32),
        intensity=intensity,
        exposure=exposure,
        color=color,
        normalize=bool(api.GetNormalizeAttr().Get(time)),
    )
    if kind == "distant":
        record.angle = _number(prim, light.GetAngleAttr(), time, file, minimum=0.0, maximum=180.0)
    elif kind in ("sphere", "disk"):
        record.radius = _number(prim, light.GetRadiusAttr(), time, file, minimum=0.0)
    elif kind == "rect":
        record.width = _number(prim, light.GetWidthAttr(), time, file, minimum=0.0)
        record.height = _number(prim, light.GetHeightAttr(), time, file, minimum=0.0)
    if kind in ("rect", "dome"):
        record.texture_file = _resolved_asset(prim, light.GetTextureFileAttr(), time, file)
    if kind == "dome":
        record.texture_format = str(light.GetTextureFormatAttr().Get(time))
    return record


def _resolved_asset(prim, attribute, time, file) -> str | None:
    asset = attribute.Get(time)
    if asset is None or not asset.path:
        return None
    if not asset.resolvedPath:
        raise SceneError(f"file '{asset.path}' not found", **_where(prim, attribute.GetName(), file))
    resolved = os.path.abspath(asset.resolvedPath)
    reason = _unreadable_image(resolved)
    if reason:
        raise SceneError(
            f"file '{asset.path}' ({resolved}) {reason}", **_where(prim, attribute.GetName(), file)
        )
    return resolved


def _unreadable_image(path) -> str | None:
    """Why ``path`` cannot be a texture file at all (None if it may be). The pixels (and so
    the format) are read when the light table is built."""
    if os.path.isdir(path):
        return "is a directory, not an image"
    if not os.access(path, os.R_OK):
        return "is not readable (permission denied)"
    return None


def _read_render_settings(stage, time, file) -> RenderSettings:
    from pxr import Usd, UsdRender

    settings = UsdRender.Settings.GetStageRenderSettings(stage)
    if not settings:
        render_scope = stage.GetPrimAtPath("/Render")
        if render_scope:
            first = next((p for p in Usd.PrimRange(render_scope) if p.IsA(UsdRender.Settings)), None)
            settings = UsdRender.Settings(first) if first else None
    if not settings:
        return RenderSettings()

    camera_targets = settings.GetCameraRel().GetForwardedTargets()
    products, aovs = [], []
    for product_path in settings.GetProductsRel().GetForwardedTargets():
        product = UsdRender.Product(stage.GetPrimAtPath(product_path))
        if not product:
            raise SceneError(
                "products target is not a RenderProduct",
                file=file,
                prim=str(settings.GetPath()),
                attribute="products",
            )
        names = []
        for var_path in product.GetOrderedVarsRel().GetForwardedTargets():
            var = UsdRender.Var(stage.GetPrimAtPath(var_path))
            if not var:
                raise SceneError(
                    "orderedVars target is not a RenderVar",
                    file=file,
                    prim=str(product_path),
                    attribute="orderedVars",
                )
            names.append(str(var.GetSourceNameAttr().Get(time)))
        products.append((str(product_path), str(product.GetProductNameAttr().Get(time)), names))
        aovs += [name for name in names if name not in aovs]
    prim = settings.GetPrim()
    width, height = (int(v) for v in _vector(prim, settings.GetResolutionAttr(), time, file, 2))
    if width < 1 or height < 1:
        raise SceneError(
            f"({width}, {height}) is not a usable resolution (each at least 1)",
            **_where(prim, "resolution", file),
        )
    # Too many pixels is refused only when this resolution is the one rendered
    # (session.begin_frame): a --resolution preview of an 8K final is fine.
    return RenderSettings(
        settings_path=str(settings.GetPath()),
        resolution=(width, height),
        camera_path=str(camera_targets[0]) if camera_targets else None,
        aovs=aovs,
        products=products,
        pixel_aspect_ratio=_number(prim, settings.GetPixelAspectRatioAttr(), time, file, positive=True),
    )
