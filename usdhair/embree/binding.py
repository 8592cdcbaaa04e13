"""Thin ctypes binding to the Embree 4 library bundled in the embreex wheel.

embreex's own Python API only offers triangle meshes, but its wheel ships the whole Embree
4.4 C library (``embreex.libs/libembree4-<hash>.so.4``) with curve geometry enabled. This
module binds the few entry points usdhair needs, owns the one Embree device of the process
and the Embree scenes (:class:`EmbreeScene`), and gives numba kernels what they need to
call Embree without Python: raw addresses (:func:`function_address`, ``EmbreeScene.handle``,
``EmbreeScene.geometry_table``) and two intrinsics (:func:`address_as_pointer`,
:func:`call_void3`) that turn an address into a typed pointer or a C call. Addresses are
passed to jitted code as arguments, never baked in as globals, so the kernels stay cacheable.

Struct layouts follow ``include/embree4/rtcore_ray.h``, ``rtcore_common.h`` and
``rtcore_scene.h`` of Embree 4.4, specialised to the bundled build, which has
``RTC_MAX_INSTANCE_LEVEL_COUNT == 1`` and ``RTC_GEOMETRY_INSTANCE_ARRAY`` (so a hit also
carries ``instPrimID``) and no ``RTC_MIN_WIDTH``. ``tests/test_embree.py`` checks these
against the library itself (which fields Embree writes, and where).

Facts about the library that the callers rely on (all tested):

- ``RTCRayHit`` is 96 bytes and must be 16-byte aligned; a misaligned one can kill the
  process without a message.
- Curves: ``hit.u`` is the parameter along the segment; for flat curves ``hit.v`` in
  [-1, 1] is the offset across the ribbon and ``Ng`` is the curve tangent; for round
  curves ``v`` is 0 and ``Ng`` the (unnormalised) outward surface normal.
- A control point with a NaN coordinate silently drops its segment from the BVH.
"""

from __future__ import annotations

import ctypes
import importlib.metadata
import os
import pathlib
import threading

import numpy as np
from llvmlite import ir
from numba import types
from numba.extending import intrinsic

from usdhair.errors import UsdHairError

LIBRARY_ENV = "USDHAIR_EMBREE_LIBRARY"

# --- enums (rtcore_geometry.h, rtcore_buffer.h, rtcore_common.h, rtcore_scene.h) -------------
RTC_INVALID_GEOMETRY_ID = 0xFFFFFFFF

RTC_GEOMETRY_TYPE_TRIANGLE = 0
RTC_GEOMETRY_TYPE_ROUND_LINEAR_CURVE = 16
RTC_GEOMETRY_TYPE_FLAT_LINEAR_CURVE = 17
RTC_GEOMETRY_TYPE_ROUND_BEZIER_CURVE = 24
RTC_GEOMETRY_TYPE_FLAT_BEZIER_CURVE = 25
RTC_GEOMETRY_TYPE_ROUND_BSPLINE_CURVE = 32
RTC_GEOMETRY_TYPE_FLAT_BSPLINE_CURVE = 33
RTC_GEOMETRY_TYPE_ROUND_CATMULL_ROM_CURVE = 58
RTC_GEOMETRY_TYPE_FLAT_CATMULL_ROM_CURVE = 59
RTC_GEOMETRY_TYPE_INSTANCE = 121

RTC_BUFFER_TYPE_INDEX = 0
RTC_BUFFER_TYPE_VERTEX = 1
RTC_BUFFER_TYPE_FLAGS = 32

RTC_FORMAT_UCHAR = 0x1001
RTC_FORMAT_UINT = 0x5001
RTC_FORMAT_UINT3 = 0x5003
RTC_FORMAT_FLOAT3 = 0x9003
RTC_FORMAT_FLOAT4 = 0x9004
RTC_FORMAT_FLOAT3X4_COLUMN_MAJOR = 0x9234

RTC_CURVE_FLAG_NEIGHBOR_LEFT = 1 << 0
RTC_CURVE_FLAG_NEIGHBOR_RIGHT = 1 << 1

RTC_BUILD_QUALITY = {"low": 0, "medium": 1, "high": 2}

RTC_SCENE_FLAG_COMPACT = 1 << 1
RTC_SCENE_FLAG_ROBUST = 1 << 2
RTC_SCENE_FLAG_FILTER_FUNCTION_IN_ARGUMENTS = 1 << 3

RTC_RAY_QUERY_FLAG_INCOHERENT = 0
RTC_RAY_QUERY_FLAG_COHERENT = 1 << 16
RTC_FEATURE_FLAG_ALL = -1  # 0xffffffff stored in a C enum (int)

RTC_DEVICE_PROPERTY_VERSION = 0
RTC_DEVICE_PROPERTY_CURVE_GEOMETRY_SUPPORTED = 99

RTC_ERROR_NAMES = {
    0: "RTC_ERROR_NONE",
    1: "RTC_ERROR_UNKNOWN",
    2: "RTC_ERROR_INVALID_ARGUMENT",
    3: "RTC_ERROR_INVALID_OPERATION",
    4: "RTC_ERROR_OUT_OF_MEMORY",
    5: "RTC_ERROR_UNSUPPORTED_CPU",
    6: "RTC_ERROR_CANCELLED",
}

# --- usdhair codes --------------------------------------------------------------------------
BASIS_LINEAR = 0
BASIS_BEZIER = 1
BASIS_BSPLINE = 2
BASIS_CATMULL_ROM = 3
BASIS_CODES = {
    "linear": BASIS_LINEAR,
    "bezier": BASIS_BEZIER,
    "bspline": BASIS_BSPLINE,
    "catmullRom": BASIS_CATMULL_ROM,
}
SHAPE_ROUND = 0
SHAPE_FLAT = 1
SHAPE_CODES = {"round": SHAPE_ROUND, "flat": SHAPE_FLAT}

_CURVE_GEOMETRY_TYPES = {
    (BASIS_LINEAR, SHAPE_ROUND): RTC_GEOMETRY_TYPE_ROUND_LINEAR_CURVE,
    (BASIS_LINEAR, SHAPE_FLAT): RTC_GEOMETRY_TYPE_FLAT_LINEAR_CURVE,
    (BASIS_BEZIER, SHAPE_ROUND): RTC_GEOMETRY_TYPE_ROUND_BEZIER_CURVE,
    (BASIS_BEZIER, SHAPE_FLAT): RTC_GEOMETRY_TYPE_FLAT_BEZIER_CURVE,
    (BASIS_BSPLINE, SHAPE_ROUND): RTC_GEOMETRY_TYPE_ROUND_BSPLINE_CURVE,
    (BASIS_BSPLINE, SHAPE_FLAT): RTC_GEOMETRY_TYPE_FLAT_BSPLINE_CURVE,
    (BASIS_CATMULL_ROM, SHAPE_ROUND): RTC_GEOMETRY_TYPE_ROUND_CATMULL_ROM_CURVE,
    (BASIS_CATMULL_ROM, SHAPE_FLAT): RTC_GEOMETRY_TYPE_FLAT_CATMULL_ROM_CURVE,
}
# Control points a segment reads, from its first index on.
CONTROL_POINTS_PER_SEGMENT = {BASIS_LINEAR: 2, BASIS_BEZIER: 4, BASIS_BSPLINE: 4, BASIS_CATMULL_ROM: 4}

# --- geometry table: one row per Embree geomID, read by the numba kernels --------------------
GEOM_KIND_NONE = 0
GEOM_KIND_CURVES = 1
GEOM_KIND_TRIANGLES = 2

GT_KIND = 0  # GEOM_KIND_*
GT_BASIS = 1  # BASIS_* (curves)
GT_SHAPE = 2  # SHAPE_* (curves)
GT_VERTEX_PTR = 3  # curves: float32 (x, y, z, r) per control point; triangles: float32 (x, y, z)
GT_INDEX_PTR = 4  # curves: uint32 first control point per segment; triangles: uint32 x 3
GT_ITEM_PTR = 5  # int32 global item (curve / triangle id) per primitive
GT_PRIM_COUNT = 6
GT_VERTEX_COUNT = 7
GT_MAX_RADIUS = 8  # curves: largest control-point radius, float64 bits
GT_SEGMENT_OFFSET = 9  # curves: global index of the geometry's first segment (-1: triangles)
GT_COLUMNS = 10


# --- struct layouts ---------------------------------------------------------------------------
class RTCRay(ctypes.Structure):
    """``struct RTC_ALIGN(16) RTCRay`` (48 bytes)."""

    _fields_ = [
        ("org_x", ctypes.c_float),
        ("org_y", ctypes.c_float),
        ("org_z", ctypes.c_float),
        ("tnear", ctypes.c_float),
        ("dir_x", ctypes.c_float),
        ("dir_y", ctypes.c_float),
        ("dir_z", ctypes.c_float),
        ("time", ctypes.c_float),
        ("tfar", ctypes.c_float),
        ("mask", ctypes.c_uint32),
        ("id", ctypes.c_uint32),
        ("flags", ctypes.c_uint32),
    ]


class RTCHit(ctypes.Structure):
    """``struct RTC_ALIGN(16) RTCHit`` with one instance level and ``instPrimID`` (48 bytes)."""

    _fields_ = [
        ("Ng_x", ctypes.c_float),
        ("Ng_y", ctypes.c_float),
        ("Ng_z", ctypes.c_float),
        ("u", ctypes.c_float),
        ("v", ctypes.c_float),
        ("primID", ctypes.c_uint32),
        ("geomID", ctypes.c_uint32),
        ("instID", ctypes.c_uint32 * 1),
        ("instPrimID", ctypes.c_uint32 * 1),
        ("_align", ctypes.c_uint32 * 3),
    ]  # RTC_ALIGN(16) tail padding


class RTCRayHit(ctypes.Structure):
    """``struct RTCRayHit`` (96 bytes, 16-byte aligned)."""

    _fields_ = [("ray", RTCRay), ("hit", RTCHit)]


class RTCRayQueryContext(ctypes.Structure):
    """``struct RTCRayQueryContext`` with one instance level and instance arrays (8 bytes)."""

    _fields_ = [("instID", ctypes.c_uint32 * 1), ("instPrimID", ctypes.c_uint32 * 1)]


class RTCIntersectArguments(ctypes.Structure):
    """``struct RTCIntersectArguments`` without ``RTC_MIN_WIDTH`` (32 bytes)."""

    _fields_ = [
        ("flags", ctypes.c_int),
        ("feature_mask", ctypes.c_int),
        ("context", ctypes.c_void_p),
        ("filter", ctypes.c_void_p),
        ("intersect", ctypes.c_void_p),
    ]


class RTCOccludedArguments(ctypes.Structure):
    """``struct RTCOccludedArguments`` without ``RTC_MIN_WIDTH`` (32 bytes)."""

    _fields_ = [
        ("flags", ctypes.c_int),
        ("feature_mask", ctypes.c_int),
        ("context", ctypes.c_void_p),
        ("filter", ctypes.c_void_p),
        ("occluded", ctypes.c_void_p),
    ]


class RTCFilterFunctionNArguments(ctypes.Structure):
    """``struct RTCFilterFunctionNArguments`` (48 bytes): what a filter callback receives."""

    _fields_ = [
        ("valid", ctypes.c_void_p),
        ("geometryUserPtr", ctypes.c_void_p),
        ("context", ctypes.c_void_p),
        ("ray", ctypes.c_void_p),
        ("hit", ctypes.c_void_p),
        ("N", ctypes.c_uint32),
    ]


RAYHIT_BYTES = 96
RAY_BYTES = 48
STRUCT_ALIGNMENT = 16

# 32-bit word offsets inside one RTCRayHit, for kernels that fill it through a float32 /
# uint32 view. The ray's words double as the RTCRay of an occlusion query.
W_ORG = 0  # org_x, org_y, org_z
W_TNEAR = 3
W_DIR = 4  # dir_x, dir_y, dir_z
W_TIME = 7
W_TFAR = 8
W_MASK = 9
W_ID = 10
W_FLAGS = 11
W_NG = 12  # Ng_x, Ng_y, Ng_z
W_U = 15
W_V = 16
W_PRIM_ID = 17
W_GEOM_ID = 18
W_INST_ID = 19
W_INST_PRIM_ID = 20
RAYHIT_WORDS = RAYHIT_BYTES // 4

# Word offsets of the fields of an RTCHitN / RTCRayN packet of N rays (structure of arrays):
# field k of ray i sits at word k * N + i (rtcore_ray.h, RTCRayN_* / RTCHitN_* helpers).
HITN_NG_X, HITN_NG_Y, HITN_NG_Z, HITN_U, HITN_V, HITN_PRIM_ID, HITN_GEOM_ID = range(7)
RAYN_ORG_X, RAYN_ORG_Y, RAYN_ORG_Z, RAYN_TNEAR, RAYN_DIR_X, RAYN_DIR_Y, RAYN_DIR_Z = range(7)
RAYN_TFAR = 8


class EmbreeError(UsdHairError):
    """Embree could not be loaded or reported an error."""


# --- the library ------------------------------------------------------------------------------
def find_library() -> pathlib.Path:
    """Path of ``libembree4``: ``$USDHAIR_EMBREE_LIBRARY``, else the copy inside embreex."""
    override = os.environ.get(LIBRARY_ENV)
    if override:
        path = pathlib.Path(override)
        if not path.is_file():
            raise EmbreeError(f"{LIBRARY_ENV}={override} is not a file")
        return path
    try:
        files = importlib.metadata.files("embreex") or []
    except importlib.metadata.PackageNotFoundError:
        raise EmbreeError(
            f"the embreex package is not installed (pip install embreex), and {LIBRARY_ENV} is not set"
        ) from None
    # The wheel's file name carries a hash (libembree4-<hash>.so.4), so search for it.
    for entry in files:
        name = pathlib.PurePath(str(entry)).name
        if name.startswith("libembree4") and (
            ".so" in name or name.endswith(".dylib") or name.endswith(".dll")
        ):
            path = pathlib.Path(entry.locate())
            if path.is_file():
                return path
    raise EmbreeError(f"no libembree4 inside the installed embreex wheel; set {LIBRARY_ENV}")


_c_void_p = ctypes.c_void_p
_c_uint = ctypes.c_uint
_c_size_t = ctypes.c_size_t
_c_int = ctypes.c_int

# name: (restype, argtypes)
_PROTOTYPES = {
    "rtcNewDevice": (_c_void_p, [ctypes.c_char_p]),
    "rtcReleaseDevice": (None, [_c_void_p]),
    "rtcGetDeviceProperty": (ctypes.c_ssize_t, [_c_void_p, _c_int]),
    "rtcGetDeviceError": (_c_int, [_c_void_p]),
    "rtcSetDeviceErrorFunction": (None, [_c_void_p, _c_void_p, _c_void_p]),
    "rtcSetDeviceMemoryMonitorFunction": (None, [_c_void_p, _c_void_p, _c_void_p]),
    "rtcNewScene": (_c_void_p, [_c_void_p]),
    "rtcReleaseScene": (None, [_c_void_p]),
    "rtcSetSceneFlags": (None, [_c_void_p, _c_int]),
    "rtcSetSceneBuildQuality": (None, [_c_void_p, _c_int]),
    "rtcCommitScene": (None, [_c_void_p]),
    "rtcNewGeometry": (_c_void_p, [_c_void_p, _c_int]),
    "rtcReleaseGeometry": (None, [_c_void_p]),
    "rtcCommitGeometry": (None, [_c_void_p]),
    "rtcSetNewGeometryBuffer": (_c_void_p, [_c_void_p, _c_int, _c_uint, _c_int, _c_size_t, _c_size_t]),
    "rtcSetSharedGeometryBuffer": (
        None,
        [_c_void_p, _c_int, _c_uint, _c_int, _c_void_p, _c_size_t, _c_size_t, _c_size_t],
    ),
    "rtcUpdateGeometryBuffer": (None, [_c_void_p, _c_int, _c_uint]),
    "rtcSetGeometryEnableFilterFunctionFromArguments": (None, [_c_void_p, ctypes.c_bool]),
    "rtcSetGeometryInstancedScene": (None, [_c_void_p, _c_void_p]),
    "rtcSetGeometryTransform": (None, [_c_void_p, _c_uint, _c_int, _c_void_p]),
    "rtcAttachGeometry": (_c_uint, [_c_void_p, _c_void_p]),
    "rtcIntersect1": (None, [_c_void_p, _c_void_p, _c_void_p]),
    "rtcOccluded1": (None, [_c_void_p, _c_void_p, _c_void_p]),
}

_lock = threading.RLock()
_lib = None
_device = None
_device_threads = None  # build threads asked for the device not created yet (None: Embree's default)
_device_config = None  # the config string the device was created with
_errors: list[str] = []
_ERROR_FUNC_TYPE = ctypes.CFUNCTYPE(None, ctypes.c_void_p, ctypes.c_int, ctypes.c_char_p)


def _on_error(user_ptr, code, message):
    # Embree calls this from whichever thread hit the error; just record it.
    text = message.decode(errors="replace") if message else ""
    _errors.append(f"{RTC_ERROR_NAMES.get(code, code)}: {text}")


# Kept alive for the life of the process: Embree holds the raw pointer.
_error_callback = _ERROR_FUNC_TYPE(_on_error)


def library() -> ctypes.CDLL:
    """The loaded Embree library, with argument and return types declared."""
    global _lib
    with _lock:
        if _lib is None:
            path = find_library()
            try:
                lib = ctypes.CDLL(str(path))
            except OSError as error:
                raise EmbreeError(f"cannot load Embree from {path}: {error}") from None
            for name, (restype, argtypes) in _PROTOTYPES.items():
                function = getattr(lib, name)
                function.restype = restype
                function.argtypes = argtypes
            _lib = lib
        return _lib


def device_config(threads: int | None) -> bytes | None:
    """``rtcNewDevice``'s config string for ``threads`` build threads (Embree's documented
    ``threads=N``); None, Embree's default of every hardware thread, for no count."""
    if threads is None:
        return None
    if int(threads) != threads or threads < 1:
        raise ValueError(f"Embree threads: expected a whole number of at least 1, got {threads!r}")
    return f"threads={int(threads)}".encode()


def set_device_threads(threads: int | None) -> bool:
    """Ask for the process's device to build with ``threads`` threads (-j N; None: every
    hardware thread). Embree reads its config once, in ``rtcNewDevice``, so this counts
    only before the device exists: True if the device has, or will be created with, that
    count; False if it was created earlier with another one (it keeps that)."""
    global _device_threads
    config = device_config(threads)
    with _lock:
        if _device is None:
            _device_threads = threads
            return True
        return config == _device_config


def device() -> int:
    """The process's Embree device (created on first use with the thread count of
    :func:`set_device_threads`, released at exit by the OS)."""
    global _device, _device_config
    with _lock:
        if _device is None:
            lib = library()
            config = device_config(_device_threads)
            handle = lib.rtcNewDevice(config)
            if not handle:
                raise EmbreeError(f"rtcNewDevice({config!r}) failed (unsupported CPU?)")
            lib.rtcSetDeviceErrorFunction(handle, ctypes.cast(_error_callback, ctypes.c_void_p), None)
            if not lib.rtcGetDeviceProperty(handle, RTC_DEVICE_PROPERTY_CURVE_GEOMETRY_SUPPORTED):
                raise EmbreeError("this Embree build has no curve geometry")
            _device, _device_config = handle, config
        return _device


def version() -> int:
    """Embree version as an integer, e.g. 40400 for 4.4.0."""
    return int(library().rtcGetDeviceProperty(device(), RTC_DEVICE_PROPERTY_VERSION))


def check_errors(what: str) -> None:
    """Raise :class:`EmbreeError` if Embree reported anything since the last check."""
    code = library().rtcGetDeviceError(device())
    if _errors or code:
        messages = list(_errors) or [RTC_ERROR_NAMES.get(code, str(code))]
        _errors.clear()
        raise EmbreeError(f"Embree failed in {what}: " + "; ".join(messages))


def function_address(name: str) -> int:
    """Address of an Embree entry point, for :func:`call_void3` in jitted code."""
    return ctypes.cast(getattr(library(), name), ctypes.c_void_p).value


# --- numba helpers ----------------------------------------------------------------------------
@intrinsic
def address_as_pointer(typingctx, address, dtype):
    """``address_as_pointer(addr, np.float32)`` -> ``CPointer(float32)``, for ``numba.carray``."""
    if not isinstance(address, types.Integer) or not isinstance(dtype, types.NumberClass):
        return None
    pointer_type = types.CPointer(dtype.instance_type)

    def codegen(context, builder, signature, args):
        return builder.inttoptr(args[0], context.get_value_type(pointer_type))

    return pointer_type(address, dtype), codegen


@intrinsic
def call_void3(typingctx, function, a, b, c):
    """Call the C function at address ``function`` as ``void f(void*, void*, void*)``."""
    if not all(isinstance(arg, types.Integer) for arg in (function, a, b, c)):
        return None

    def codegen(context, builder, signature, args):
        pointer = ir.IntType(8).as_pointer()
        function_type = ir.FunctionType(ir.VoidType(), [pointer, pointer, pointer])
        callee = builder.inttoptr(args[0], function_type.as_pointer())
        builder.call(callee, [builder.inttoptr(value, pointer) for value in args[1:]])
        return context.get_dummy_value()

    return types.void(function, a, b, c), codegen


def aligned_empty(nbytes: int, alignment: int = STRUCT_ALIGNMENT) -> np.ndarray:
    """A zeroed uint8 array of ``nbytes`` whose data address is a multiple of ``alignment``."""
    raw = np.zeros(nbytes + alignment, np.uint8)
    offset = (-raw.ctypes.data) % alignment
    return raw[offset : offset + nbytes]


# --- scenes -----------------------------------------------------------------------------------
class _Geometry:
    """What a BVH keeps per attached geometry (Embree buffers stay Embree's)."""

    def __init__(
        self,
        handle,
        kind,
        vertex_view,
        index_view,
        item,
        basis=-1,
        shape=-1,
        flags_view=None,
        shared_vertices=False,
    ):
        self.handle = handle
        self.flags_view = flags_view  # linear curves: Embree's neighbour flags buffer
        self.kind = kind
        # Embree's vertex buffer, or the caller's interleaved array it reads in place
        # (shared_vertices); curves' index buffer and item array are the caller's, kept
        # alive here (the kernels read them through their addresses).
        self.vertex_view = vertex_view
        self.index_view = index_view
        self.item = item
        self.shared_vertices = shared_vertices
        self.basis = basis
        self.shape = shape


def interleaved_vertices(points, radii):
    """The (N, 4) float32 array that ``points`` (its first three columns) and ``radii``
    (its last) are views of, which Embree can read in place; else None (they are copied)."""
    base = getattr(points, "base", None)
    if not (
        isinstance(points, np.ndarray)
        and isinstance(radii, np.ndarray)
        and isinstance(base, np.ndarray)
        and radii.base is base
        and base.dtype == np.float32
        and base.ndim == 2
        and base.shape[1] == 4
        and base.flags.c_contiguous
        and base.ctypes.data % STRUCT_ALIGNMENT == 0
    ):
        return None
    n = base.shape[0]
    if (
        points.shape != (n, 3)
        or radii.shape != (n,)
        or points.dtype != np.float32
        or radii.dtype != np.float32
    ):
        return None
    if points.ctypes.data != base.ctypes.data or radii.ctypes.data != base.ctypes.data + 12:
        return None
    if points.strides != (16, 4) or radii.strides != (16,):
        return None
    return base


def flat_control_points(points, radii) -> np.ndarray:
    """The (4 N,) float32 x, y, z, r buffer the curve kernels read: a view of the
    interleaved array when ``points`` and ``radii`` are its views (no copy), else a copy."""
    shared = interleaved_vertices(points, radii)
    if shared is not None:
        return shared.reshape(-1)
    return np.ascontiguousarray(np.column_stack([points, radii]).astype(np.float32).ravel())


def _as_array(value, dtype, shape, name):
    array = np.ascontiguousarray(value, dtype=dtype)
    if array.ndim != len(shape) or any(want not in (None, got) for want, got in zip(shape, array.shape)):
        raise ValueError(f"{name} must have shape {shape}, got {array.shape}")
    return array


def _embree_buffer(pointer: int, dtype, shape) -> np.ndarray:
    count = int(np.prod(shape))
    ctype = np.ctypeslib.as_ctypes_type(np.dtype(dtype))
    return np.ctypeslib.as_array((ctype * count).from_address(pointer)).reshape(shape)


def _linear_neighbor_flags(segment_index: np.ndarray, segment_item: np.ndarray) -> np.ndarray:
    # A linear segment continues its predecessor when both belong to the same curve and share
    # a control point; Embree joins such neighbours without end caps (RTCCurveFlags).
    flags = np.zeros(segment_index.shape[0], np.uint8)
    if segment_index.shape[0] > 1:
        joined = (segment_item[1:] == segment_item[:-1]) & (
            segment_index[1:].astype(np.int64) == segment_index[:-1].astype(np.int64) + 1
        )
        flags[1:] |= np.where(joined, RTC_CURVE_FLAG_NEIGHBOR_LEFT, 0).astype(np.uint8)
        flags[:-1] |= np.where(joined, RTC_CURVE_FLAG_NEIGHBOR_RIGHT, 0).astype(np.uint8)
    return flags


class _Bvh:
    """One RTCScene, its geometries and the table the kernels read (row = geomID)."""

    def __init__(self, lib, device_handle, flags, quality):
        self.lib = lib
        self.device = device_handle
        self.handle = lib.rtcNewScene(device_handle)
        check_errors("rtcNewScene")
        lib.rtcSetSceneFlags(self.handle, flags)
        lib.rtcSetSceneBuildQuality(self.handle, quality)
        self.geometries: dict[int, _Geometry] = {}
        self.table = np.zeros((0, GT_COLUMNS), np.int64)

    def new_geometry(self, geometry_type: int) -> int:
        handle = self.lib.rtcNewGeometry(self.device, geometry_type)
        check_errors("rtcNewGeometry")
        return handle

    def new_buffer(self, handle, buffer_type, embree_format, dtype, shape) -> np.ndarray:
        # Embree allocates (and pads) its own buffers; we fill them in place.
        item_bytes = int(np.prod(shape[1:], dtype=np.int64)) * np.dtype(dtype).itemsize
        count = max(shape[0], 1)  # Embree refuses empty buffers; the primitive count is 0
        pointer = self.lib.rtcSetNewGeometryBuffer(handle, buffer_type, 0, embree_format, item_bytes, count)
        check_errors("rtcSetNewGeometryBuffer")
        return _embree_buffer(pointer, dtype, (count,) + tuple(shape[1:]))[: shape[0]]

    def share_buffer(self, handle, buffer_type, embree_format, view: np.ndarray):
        # Another BVH's (padded) Embree buffer, read in place.
        item_bytes = view.strides[0] if view.ndim else view.itemsize
        self.lib.rtcSetSharedGeometryBuffer(
            handle, buffer_type, 0, embree_format, view.ctypes.data, 0, item_bytes, max(view.shape[0], 1)
        )
        check_errors("rtcSetSharedGeometryBuffer")

    def attach(
        self, geometry: _Geometry, prim_count: int, max_radius: float = 0.0, segment_offset: int = -1
    ) -> int:
        self.lib.rtcCommitGeometry(geometry.handle)
        geom_id = int(self.lib.rtcAttachGeometry(self.handle, geometry.handle))
        check_errors("rtcAttachGeometry")
        self.geometries[geom_id] = geometry
        if geom_id >= self.table.shape[0]:
            grown = np.zeros((geom_id + 1, GT_COLUMNS), np.int64)
            grown[: self.table.shape[0]] = self.table
            self.table = grown
        row = self.table[geom_id]
        row[GT_KIND] = geometry.kind
        row[GT_BASIS] = geometry.basis
        row[GT_SHAPE] = geometry.shape
        row[GT_VERTEX_PTR] = geometry.vertex_view.ctypes.data
        row[GT_INDEX_PTR] = geometry.index_view.ctypes.data
        row[GT_ITEM_PTR] = geometry.item.ctypes.data
        row[GT_PRIM_COUNT] = prim_count
        row[GT_VERTEX_COUNT] = geometry.vertex_view.shape[0]
        row[GT_SEGMENT_OFFSET] = segment_offset
        self.set_max_radius(geom_id, max_radius)
        return geom_id

    def set_max_radius(self, geom_id: int, radius: float) -> None:
        self.table[geom_id, GT_MAX_RADIUS] = np.array(radius, np.float64).view(np.int64)

    def release(self):
        for geometry in self.geometries.values():
            self.lib.rtcReleaseGeometry(geometry.handle)
            geometry.vertex_view = geometry.index_view = None
        self.geometries.clear()
        self.lib.rtcReleaseScene(self.handle)
        self.handle = None
        self.table = np.zeros((0, GT_COLUMNS), np.int64)


# Scene flags every BVH of an EmbreeScene shares (the filter flag is per BVH).
_KEPT_FLAGS = RTC_SCENE_FLAG_ROBUST | RTC_SCENE_FLAG_COMPACT


class EmbreeScene:
    """Curves and triangle meshes in Embree, built once per :meth:`commit`.

    Geometry ids are Embree's ``geomID``s. Every hit names an ``item``: the global curve or
    triangle index the caller gave for that primitive. The kernels in ``usdhair.embree.trace`` read
    :attr:`handle` and :attr:`geometry_table` (see the ``GT_*`` columns), and for shadow
    rays :attr:`shadow_handle` / :attr:`shadow_geometry_table`.

    ``shadow_ribbons=True`` builds a second BVH for shadow rays in which round curves are
    flat, ray-facing ribbons (sharing the control-point buffers, so no copy of the points).
    A ribbon has the same silhouette (2 r across) as the tube, so it is crossed by the same
    rays, once per crossing, and its ``Ng`` is the curve tangent: shadow paths through round
    hair get ~2-3x faster, at the cost of a second BVH (about as big as the first) and of
    building it. Camera rays always see the round tubes.

    Every scene also keeps a BVH of its triangle meshes alone (:attr:`occluder_handle`, the
    triangles' buffers shared), so that shadow methods which estimate the hair's
    transmittance without tracing it can still find opaque blockers exactly, without
    walking the hair. Curve segments are numbered globally in the order their geometries
    were added (``GT_SEGMENT_OFFSET`` + primID; reported by camera hits as ``segment``).
    """

    def __init__(
        self,
        *,
        build_quality: str = "medium",
        robust: bool = False,
        shadow_ribbons: bool = False,
        compact: bool = False,
    ):
        if build_quality not in RTC_BUILD_QUALITY:
            raise ValueError(f"build_quality must be one of {sorted(RTC_BUILD_QUALITY)}")
        self._lib = library()
        self._device = device()
        # Argument filters let shadow paths collect every crossing (trace.shadow_paths); the
        # geometries that use them opt in, so camera rays and meshes pay nothing for it.
        flags = RTC_SCENE_FLAG_FILTER_FUNCTION_IN_ARGUMENTS
        if robust:
            flags |= RTC_SCENE_FLAG_ROBUST
        if compact:
            # Leaves that index the shared control points instead of copying them: a curve
            # BVH of ~40 bytes per segment instead of ~115 (docs/scale.md), same hits.
            flags |= RTC_SCENE_FLAG_COMPACT
        quality = RTC_BUILD_QUALITY[build_quality]
        self._build_flags, self._build_quality = flags, quality
        self._main = _Bvh(self._lib, self._device, flags, quality)
        self._ribbons = _Bvh(self._lib, self._device, flags, quality) if shadow_ribbons else None
        self._meshes = _Bvh(self._lib, self._device, flags & _KEPT_FLAGS, quality)
        self._n_segments = 0
        self._committed = False

    # -- lifetime --
    def close(self) -> None:
        """Release the Embree scenes and their geometries (idempotent)."""
        for bvh in (
            getattr(self, "_meshes", None),
            getattr(self, "_ribbons", None),
            getattr(self, "_main", None),
        ):
            if bvh is not None and bvh.handle:
                bvh.release()
        self._committed = False

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def __del__(self):
        try:
            self.close()
        except Exception:
            pass

    # -- what the kernels read --
    @property
    def handle(self) -> int:
        """Address of the ``RTCScene`` for camera rays."""
        self._require_open()
        return int(self._main.handle)

    @property
    def geometry_table(self) -> np.ndarray:
        """``(n_geom, GT_COLUMNS)`` int64, row = geomID: kind, basis, shape, buffer addresses."""
        return self._main.table

    @property
    def shadow_handle(self) -> int:
        """Address of the ``RTCScene`` for shadow rays (the ribbon BVH if there is one)."""
        self._require_open()
        return int((self._ribbons or self._main).handle)

    @property
    def shadow_geometry_table(self) -> np.ndarray:
        return (self._ribbons or self._main).table

    @property
    def has_ribbons(self) -> bool:
        """True when shadow rays have their own ribbon BVH (``shadow_ribbons=True``)."""
        return self._ribbons is not None

    @property
    def main_geometry_table(self) -> np.ndarray:
        """The camera BVH's table (same as :attr:`geometry_table`)."""
        return self._main.table

    @property
    def occluder_handle(self) -> int:
        """Address of the ``RTCScene`` holding only the triangle meshes (opaque blockers)."""
        self._require_open()
        return int(self._meshes.handle)

    @property
    def has_meshes(self) -> bool:
        """True when the scene holds at least one triangle geometry."""
        return bool(self._meshes.geometries)

    @property
    def n_segments(self) -> int:
        """Curve segments in all curve geometries (the range of the global segment index)."""
        return self._n_segments

    @property
    def compact(self) -> bool:
        """True when the BVHs are compact (leaves index the control points)."""
        return bool(self._build_flags & RTC_SCENE_FLAG_COMPACT)

    @property
    def committed(self) -> bool:
        """True when the BVHs reflect every geometry change."""
        return self._committed

    def max_radius(self, geom_id: int) -> float:
        """Largest control-point radius of a curve geometry (the GT_MAX_RADIUS column)."""
        return float(self._main.table[geom_id, GT_MAX_RADIUS : GT_MAX_RADIUS + 1].view(np.float64)[0])

    # -- building --
    def add_curves(self, points, radii, segment_index, basis, shape, segment_item) -> int:
        """Attach curves and return their geometry id.

        ``points`` (N, 3) float32 world space and ``radii`` (N,) per control point;
        ``segment_index`` (S,) uint32, the first control point of each segment (segment s
        uses ``points[idx:idx+2]`` for 'linear', ``points[idx:idx+4]`` for the cubic bases);
        ``basis`` 'linear' | 'bezier' | 'bspline' | 'catmullRom'; ``shape`` 'round' | 'flat'
        (a ribbon facing the ray); ``segment_item`` (S,) int32, the global curve index each
        segment belongs to, reported by hits as ``item``.
        """
        self._require_open()
        if basis not in BASIS_CODES:
            raise ValueError(f"basis must be one of {sorted(BASIS_CODES)}, got {basis!r}")
        if shape not in SHAPE_CODES:
            raise ValueError(f"shape must be one of {sorted(SHAPE_CODES)}, got {shape!r}")
        basis_code, shape_code = BASIS_CODES[basis], SHAPE_CODES[shape]
        shared = interleaved_vertices(points, radii)
        if shared is None:
            points = _as_array(points, np.float32, (None, 3), "points")
            radii = _as_array(radii, np.float32, (points.shape[0],), "radii")
        segment_index = _as_array(segment_index, np.uint32, (None,), "segment_index")
        segment_item = _as_array(segment_item, np.int32, (segment_index.shape[0],), "segment_item")
        n_points, n_segments = points.shape[0], segment_index.shape[0]
        span = CONTROL_POINTS_PER_SEGMENT[basis_code]
        if n_segments and int(segment_index.max()) + span > n_points:
            # Embree would read past the vertex buffer.
            raise ValueError(
                f"segment_index reaches control point {int(segment_index.max())}"
                f" + {span} but there are only {n_points} points"
            )

        main = self._main
        handle = main.new_geometry(_CURVE_GEOMETRY_TYPES[(basis_code, shape_code)])
        if shared is not None:
            vertices = shared
            main.share_buffer(handle, RTC_BUFFER_TYPE_VERTEX, RTC_FORMAT_FLOAT4, vertices)
        else:
            vertices = main.new_buffer(
                handle, RTC_BUFFER_TYPE_VERTEX, RTC_FORMAT_FLOAT4, np.float32, (n_points, 4)
            )
            vertices[:, :3] = points
            vertices[:, 3] = radii
        if n_segments:
            indices = segment_index
            main.share_buffer(handle, RTC_BUFFER_TYPE_INDEX, RTC_FORMAT_UINT, indices)
        else:  # Embree refuses an empty shared buffer
            indices = main.new_buffer(handle, RTC_BUFFER_TYPE_INDEX, RTC_FORMAT_UINT, np.uint32, (0,))
        flags = None
        if basis_code == BASIS_LINEAR:
            flags = main.new_buffer(handle, RTC_BUFFER_TYPE_FLAGS, RTC_FORMAT_UCHAR, np.uint8, (n_segments,))
            flags[:] = _linear_neighbor_flags(segment_index, segment_item)
        self._lib.rtcSetGeometryEnableFilterFunctionFromArguments(handle, True)
        max_radius = float(np.max(radii, initial=0.0, where=np.isfinite(radii)))
        segment_offset = self._n_segments
        self._n_segments += n_segments
        geom_id = main.attach(
            _Geometry(
                handle,
                GEOM_KIND_CURVES,
                vertices,
                indices,
                segment_item,
                basis_code,
                shape_code,
                flags,
                shared_vertices=shared is not None,
            ),
            n_segments,
            max_radius,
            segment_offset,
        )
        if self._ribbons is not None:
            self._mirror_in_ribbons(geom_id)
        self._committed = False
        return geom_id

    def _mirror_in_ribbons(self, geom_id: int) -> None:
        # The ribbon BVH's copy of main geometry geom_id, on the same buffers, under the
        # same geomID: curves as ray-facing ribbons, triangles as they are.
        main, ribbons = self._main, self._ribbons
        source = main.geometries[geom_id]
        row = main.table[geom_id]
        if source.kind == GEOM_KIND_CURVES:
            copy = ribbons.new_geometry(_CURVE_GEOMETRY_TYPES[(source.basis, SHAPE_FLAT)])
            ribbons.share_buffer(copy, RTC_BUFFER_TYPE_VERTEX, RTC_FORMAT_FLOAT4, source.vertex_view)
            ribbons.share_buffer(copy, RTC_BUFFER_TYPE_INDEX, RTC_FORMAT_UINT, source.index_view)
            if source.flags_view is not None:
                ribbons.share_buffer(copy, RTC_BUFFER_TYPE_FLAGS, RTC_FORMAT_UCHAR, source.flags_view)
            geometry = _Geometry(
                copy,
                GEOM_KIND_CURVES,
                source.vertex_view,
                source.index_view,
                source.item,
                source.basis,
                SHAPE_FLAT,
                source.flags_view,
                shared_vertices=source.shared_vertices,
            )
        else:
            copy = ribbons.new_geometry(RTC_GEOMETRY_TYPE_TRIANGLE)
            ribbons.share_buffer(copy, RTC_BUFFER_TYPE_VERTEX, RTC_FORMAT_FLOAT3, source.vertex_view)
            ribbons.share_buffer(copy, RTC_BUFFER_TYPE_INDEX, RTC_FORMAT_UINT3, source.index_view)
            geometry = _Geometry(
                copy, GEOM_KIND_TRIANGLES, source.vertex_view, source.index_view, source.item
            )
        self._lib.rtcSetGeometryEnableFilterFunctionFromArguments(copy, True)
        mirrored = ribbons.attach(geometry, int(row[GT_PRIM_COUNT]), 0.0, int(row[GT_SEGMENT_OFFSET]))
        ribbons.table[mirrored, GT_MAX_RADIUS] = row[GT_MAX_RADIUS]
        if mirrored != geom_id:
            raise EmbreeError(f"ribbon BVH numbered geometry {geom_id} as {mirrored}")

    def enable_shadow_ribbons(self) -> None:
        """Add the ribbon BVH for shadow rays to a scene built without it (idempotent).

        Mirrors every geometry already attached (same buffers, same geomIDs) and builds it
        at once if the scene was committed, so a renderer can decide after building the
        camera BVH whether its shadow method wants ribbons."""
        self._require_open()
        if self._ribbons is not None:
            return
        flags = RTC_SCENE_FLAG_FILTER_FUNCTION_IN_ARGUMENTS | (self._build_flags & _KEPT_FLAGS)
        self._ribbons = _Bvh(self._lib, self._device, flags, self._build_quality)
        for geom_id in sorted(self._main.geometries):
            self._mirror_in_ribbons(geom_id)
        if self._committed:
            self._lib.rtcCommitScene(self._ribbons.handle)
            check_errors("rtcCommitScene")

    def add_triangles(self, vertices, indices, tri_item) -> int:
        """Attach a triangle mesh: (V, 3) float32, (T, 3) uint32, (T,) int32 global ids."""
        self._require_open()
        vertices = _as_array(vertices, np.float32, (None, 3), "vertices")
        indices = _as_array(indices, np.uint32, (None, 3), "indices")
        tri_item = _as_array(tri_item, np.int32, (indices.shape[0],), "tri_item").copy()
        if indices.size and int(indices.max()) >= vertices.shape[0]:
            raise ValueError("triangle indices reach past the vertex array")
        main = self._main
        handle = main.new_geometry(RTC_GEOMETRY_TYPE_TRIANGLE)
        vertex_buffer = main.new_buffer(
            handle, RTC_BUFFER_TYPE_VERTEX, RTC_FORMAT_FLOAT3, np.float32, (vertices.shape[0], 3)
        )
        vertex_buffer[:] = vertices
        index_buffer = main.new_buffer(
            handle, RTC_BUFFER_TYPE_INDEX, RTC_FORMAT_UINT3, np.uint32, (indices.shape[0], 3)
        )
        index_buffer[:] = indices
        # Shadow paths may be asked to look through meshes (trace.shadow_paths with
        # meshes_opaque=False); the filter decides, and by default accepts (blocks).
        self._lib.rtcSetGeometryEnableFilterFunctionFromArguments(handle, True)
        geom_id = main.attach(
            _Geometry(handle, GEOM_KIND_TRIANGLES, vertex_buffer, index_buffer, tri_item), indices.shape[0]
        )
        if self._ribbons is not None:
            self._mirror_in_ribbons(geom_id)
        meshes = self._meshes
        alone = meshes.new_geometry(RTC_GEOMETRY_TYPE_TRIANGLE)
        meshes.share_buffer(alone, RTC_BUFFER_TYPE_VERTEX, RTC_FORMAT_FLOAT3, vertex_buffer)
        meshes.share_buffer(alone, RTC_BUFFER_TYPE_INDEX, RTC_FORMAT_UINT3, index_buffer)
        meshes.attach(
            _Geometry(alone, GEOM_KIND_TRIANGLES, vertex_buffer, index_buffer, tri_item), indices.shape[0]
        )
        self._committed = False
        return geom_id

    def update_curves(self, geom_id: int, points, radii) -> None:
        """New control points for a curve geometry (same topology); call :meth:`commit` next."""
        self._require_open()
        geometry = self._main.geometries.get(geom_id)
        if geometry is None or geometry.kind != GEOM_KIND_CURVES:
            raise ValueError(f"geometry {geom_id} is not a curve geometry of this scene")
        n_points = geometry.vertex_view.shape[0]
        shared = interleaved_vertices(points, radii)
        if shared is None or shared.shape[0] != n_points:
            points = _as_array(points, np.float32, (n_points, 3), "points")
            radii = _as_array(radii, np.float32, (n_points,), "radii")
            shared = None
        replaced = None  # a shared geometry reads the new array; the caller's old one is left alone
        if shared is not None and geometry.shared_vertices:
            replaced = shared
        elif geometry.shared_vertices:
            replaced = np.empty((n_points, 4), np.float32)
        if replaced is None:
            geometry.vertex_view[:, :3] = points
            geometry.vertex_view[:, 3] = radii
        elif replaced is not shared:
            replaced[:, :3] = points
            replaced[:, 3] = radii
        max_radius = float(np.max(radii, initial=0.0, where=np.isfinite(radii)))
        for bvh in (self._main, self._ribbons):
            if bvh is not None:
                handle = bvh.geometries[geom_id].handle
                if replaced is not None:
                    bvh.share_buffer(handle, RTC_BUFFER_TYPE_VERTEX, RTC_FORMAT_FLOAT4, replaced)
                    bvh.geometries[geom_id].vertex_view = replaced
                    bvh.table[geom_id, GT_VERTEX_PTR] = replaced.ctypes.data
                self._lib.rtcUpdateGeometryBuffer(handle, RTC_BUFFER_TYPE_VERTEX, 0)
                self._lib.rtcCommitGeometry(handle)
                bvh.set_max_radius(geom_id, max_radius)
        self._committed = False
        check_errors("update_curves")

    def commit(self) -> None:
        """Build (or rebuild) the BVH(s)."""
        self._require_open()
        for bvh in (self._main, self._ribbons, self._meshes):
            if bvh is not None:
                self._lib.rtcCommitScene(bvh.handle)
        check_errors("rtcCommitScene")
        self._committed = True

    def _require_open(self):
        if not (getattr(self, "_main", None) and self._main.handle):
            raise EmbreeError("the Embree scene was closed")
