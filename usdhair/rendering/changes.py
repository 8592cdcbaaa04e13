"""Which work a stage edit needs: the dirty bits of ``RenderSession`` (as Hydra's are).

``classify`` turns one path of a ``Usd.Notice.ObjectsChanged`` into the kinds of work it
calls for; ``option_kinds`` does the same for a change of ``RenderOptions``. The session
(``usdhair.rendering.session``) does the work. Kinds:

- ``params``: a ``hair:*`` attribute or its ``primvars:hair:*`` override (re-read the
  parameters, rebuild the shading tables);
- ``camera``: the render camera (re-read it; no geometry, no BVH);
- ``lights``: a UsdLux light (re-read the lights, rebuild the light table and what
  depends on it; no geometry, no BVH);
- ``settings``: RenderSettings, RenderProduct, RenderVar (re-read the settings);
- ``points``: curves, meshes or a transform above them (re-read the scene, keep the
  Embree scene when the topology is the same: ``RenderDelegate.refit``);
- ``time``: another frame (as ``points``: anything may be animated);
- ``prepare``: an option the prepared tables depend on (rebuild them);
- ``geometry``: everything else, anything this module cannot tell (the full sync: the
  stage read again and a new Embree scene).

A prim's kind before an edit comes from what the last sync read (``Known``), after it
from the stage; a removed or deactivated prim nobody read is ``geometry`` (unknown).
"""

from __future__ import annotations

from dataclasses import dataclass, field

GEOMETRY = "geometry"
POINTS = "points"
TIME = "time"
CAMERA = "camera"
LIGHTS = "lights"
SETTINGS = "settings"
PARAMS = "params"
PREPARE = "prepare"

# What each RenderOptions field invalidates; None: read by every render (nothing kept
# depends on it). tests/test_session_incremental.py checks that every field is listed.
OPTION_KINDS = {
    "spp": None,
    "seed": None,
    "resolution": None,
    "aovs": None,
    "progress": None,
    "ms_photons": None,  # the photon map is keyed by its count (integrators/direct.py)
    "ms_map_seed": None,  # ... and by its seed
    "camera": CAMERA,
    "time": TIME,
    "shadows": PREPARE,
    "dual_tables": PREPARE,
    "curve_shape": GEOMETRY,  # round tubes and flat ribbons are other Embree geometries
    "validate": GEOMETRY,  # validation decides which prims are skipped
    "skip_invalid": GEOMETRY,
    "ms": GEOMETRY,  # the tables, and which validation warnings apply
}

# Prim metadata no reader looks at: an info-only change of these alone needs no work.
_INERT_FIELDS = {"kind", "documentation", "comment", "customData", "assetInfo", "displayName", "hidden"}

# Properties that move or hide everything below their prim.
_SUBTREE_PROPERTIES = ("xformOpOrder", "visibility", "purpose")


@dataclass
class Known:
    """The prim paths the last full sync read, by kind (what a removed prim was)."""

    paths: dict = field(default_factory=dict)  # path string -> kind

    @classmethod
    def from_scene(cls, scene) -> Known:
        paths = {}
        for batch in scene.curves:
            paths[batch.prim_path] = POINTS
        for mesh in scene.meshes:
            paths[mesh.prim_path] = POINTS
        for light in scene.lights:
            paths[light.prim_path] = LIGHTS
        if scene.camera is not None:
            paths[scene.camera.prim_path] = CAMERA
        settings = scene.settings
        if settings.settings_path is not None:
            paths[settings.settings_path] = SETTINGS
        for product_path, _name, _vars in settings.products:
            paths[product_path] = SETTINGS
        return cls(paths)

    def under(self, path) -> set:
        """Kinds of the known prims at or below ``path`` (an ``Sdf.Path``)."""
        return {kind for known, kind in self.paths.items() if _has_prefix(known, str(path))}


def _has_prefix(path: str, root: str) -> bool:
    return root == "/" or path == root or path.startswith(root + "/")


def is_shading_property(path) -> bool:
    """A ``hair:*`` attribute or its ``primvars:hair:*`` per-curve override."""
    if not path.IsPropertyPath():
        return False
    name = path.name
    return name.startswith("hair:") or name.startswith("primvars:hair:")


def prim_kind(prim) -> str | None:
    """The work an edit of ``prim`` itself calls for; None for a grouping prim (Xform,
    Scope, untyped) whose edits matter only through its children."""
    from pxr import UsdGeom, UsdLux, UsdRender

    if prim.IsA(UsdGeom.Camera):
        return CAMERA
    if prim.HasAPI(UsdLux.LightAPI):
        return GEOMETRY if prim.IsA(UsdGeom.Gprim) else LIGHTS  # mesh lights are geometry too
    if prim.IsA(UsdRender.SettingsBase) or prim.IsA(UsdRender.Var):
        return SETTINGS
    if prim.IsA(UsdGeom.BasisCurves) or prim.IsA(UsdGeom.Mesh):
        return POINTS
    if prim.GetTypeName() in ("", "Xform", "Scope"):
        return None
    return GEOMETRY


def _subtree_kinds(stage, path, known: Known) -> set:
    """Kinds of everything at or below ``path``, before (``known``) and after the edit."""
    from pxr import Usd

    kinds = known.under(path)
    prim = stage.GetPrimAtPath(path)
    if not prim or not prim.IsActive():
        if not kinds:
            return {GEOMETRY}  # gone, and nobody knows what it was
        return kinds
    for child in Usd.PrimRange(prim, Usd.TraverseInstanceProxies(Usd.PrimDefaultPredicate)):
        if child.IsInstance():
            return {GEOMETRY}
        kind = prim_kind(child)
        if kind is not None:
            kinds.add(kind)
    return kinds


def classify(stage, path, known: Known, fields=None) -> set:
    """The kinds of work the changed ``path`` (an ``Sdf.Path`` from the notice) needs.

    ``fields``: for an info-only change, the fields the notice names
    (``ObjectsChanged.GetChangedFields``); none at all is a spec added without an opinion
    (an empty ``over``), and inert prim metadata (``kind``, ``documentation``...) alone
    changes nothing rendered."""
    if fields is not None and set(fields) <= _INERT_FIELDS:
        return set()
    if is_shading_property(path):
        return {PARAMS}
    prim_path = path.GetPrimPath()
    if prim_path.isEmpty or str(prim_path) == "/":
        return {GEOMETRY}  # stage metadata (renderSettingsPrimPath, upAxis, ...)
    prim = stage.GetPrimAtPath(prim_path)
    if prim and prim.IsInPrototype():
        return {GEOMETRY}  # an instancing prototype: every instance may change
    if not path.IsPropertyPath() or not prim or not prim.IsActive():
        return _subtree_kinds(stage, prim_path, known)
    kind = prim_kind(prim)
    if kind is None or path.name.startswith("xformOp") or path.name in _SUBTREE_PROPERTIES:
        # A transform, visibility or purpose moves or hides everything below; a property
        # of a grouping prim reaches its children too (an inherited constant primvar).
        return _subtree_kinds(stage, prim_path, known)
    return {kind}


def option_kinds(old, new) -> set:
    """The kinds of work going from ``RenderOptions`` ``old`` to ``new`` needs."""
    kinds = set()
    for name, kind in OPTION_KINDS.items():
        if kind is not None and not _same(getattr(old, name), getattr(new, name)):
            kinds.add(kind)
    return kinds


def _same(a, b) -> bool:
    if a is b:
        return True
    try:
        return bool(a == b)
    except (TypeError, ValueError):  # e.g. numpy fields: compare by identity only
        return False
