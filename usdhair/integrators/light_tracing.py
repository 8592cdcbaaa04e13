"""Multiple scattering by light tracing (``--ms splat``, docs/multiple_scattering.md).

Every hair vertex of a photon (``photons.trace_photons``) after its first event is
connected to the camera: its radiance toward the camera is the photon's flux times the
vertex's fiber function, splatted into the pixel it projects to when nothing is in
between (light tracing, the adjoint of the path tracer's estimate of the same integral;
Veach 1997, ch. 10). Unbiased against the path tracer, head bounce and every order
included; measured noisier than the final gather over a photon map (``final_gather``),
so it stays a comparison estimator.

Components are filed as the path tracer files them: volumeDiffuse when the photon
scattered backward or off a mesh before the camera vertex, else volumeTransmission; the
camera vertex's curve's Hair Volume Diffuse / Transmission color and scale multiply, and
the Hair Volume Diffuse angular offset sB and roughness wB remap its longitudinal half
angle θh to (θh − sB)/wB (divided by wB: same energy), which moves and widens only the
backscatter.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from usdhair.integrators import final_gather, photons
from usdhair.shading import layout as L
from usdhair.shading.artist import GLINT_SEED, artist_norm_eval, glint_shift
from usdhair.shading.frame import fiber_angles, longitudinal_cos
from usdhair.shading.models import MODELS

DUAL_INDEX = next(i for i, m in enumerate(MODELS) if m.name == "dual")


# --- the camera ---------------------------------------------------------------------------------
class CameraProjection:
    """World point -> pixel and the importance of a fiber element there (a pinhole or an
    orthographic camera, the conventions of ``rendering.camera.CameraModel``)."""

    def __init__(self, camera_model):
        cm = camera_model
        self.rot = np.ascontiguousarray(cm.to_world[:3, :3], np.float64)
        self.inv_rot = np.ascontiguousarray(np.linalg.inv(self.rot), np.float64)
        self.eye = np.ascontiguousarray(cm.to_world[:3, 3], np.float64)
        scale = abs(np.linalg.det(self.rot)) ** (1.0 / 3.0)
        self.params = np.array(
            [
                cm.half_width,
                cm.half_height,
                cm.offset_x,
                cm.offset_y,
                cm.width,
                cm.height,
                1.0 if cm.orthographic else 0.0,
                cm.near,
                cm.far,
                scale,
            ],
            np.float64,
        )
        if cm.window is None:
            self.window = np.array([0, 0, cm.width, cm.height], np.int64)
        else:
            self.window = np.array(cm.window, np.int64)
        self.forward = self.rot @ np.array([0.0, 0.0, -1.0])


@njit(cache=True, fastmath=False, parallel=True)
def _project_kernel(points, eye, inv_rot, forward, params, window, pixel, to_cam, dist, importance):
    """Per point: its pixel (−1: outside the window or clipped), the unit direction and
    distance toward the camera, and the pixel's importance per unit projected fiber area
    (|d|³ / (dist² · A_pix) for a pinhole, 1 / A_pix for an orthographic camera)."""
    hw, hh, ox, oy = params[0], params[1], params[2], params[3]
    width, height = int(params[4]), int(params[5])
    ortho = params[6] > 0.5
    near, far, scale = params[7], params[8], params[9]
    a_pix = (2.0 * hw / width) * (2.0 * hh / height)
    for k in prange(points.shape[0]):
        pixel[k] = -1
        vx, vy, vz = points[k, 0] - eye[0], points[k, 1] - eye[1], points[k, 2] - eye[2]
        lx = inv_rot[0, 0] * vx + inv_rot[0, 1] * vy + inv_rot[0, 2] * vz
        ly = inv_rot[1, 0] * vx + inv_rot[1, 1] * vy + inv_rot[1, 2] * vz
        lz = inv_rot[2, 0] * vx + inv_rot[2, 1] * vy + inv_rot[2, 2] * vz
        depth = -lz
        if not (depth > near and depth < far):
            continue
        if ortho:
            fx, fy = lx, ly
        else:
            fx, fy = lx / depth, ly / depth
        col_f = ((fx - ox) / hw + 1.0) * 0.5 * width
        row_f = (1.0 - (fy - oy) / hh) * 0.5 * height
        if not (col_f >= 0.0 and col_f < width and row_f >= 0.0 and row_f < height):
            continue
        col = min(int(col_f), width - 1)
        row = min(int(row_f), height - 1)
        if col < window[0] or col >= window[2] or row < window[1] or row >= window[3]:
            continue
        if ortho:
            n = math.sqrt(forward[0] ** 2 + forward[1] ** 2 + forward[2] ** 2)
            to_cam[k, 0], to_cam[k, 1], to_cam[k, 2] = -forward[0] / n, -forward[1] / n, -forward[2] / n
            dist[k] = depth * scale
            importance[k] = 1.0 / (a_pix * scale * scale)
        else:
            d = math.sqrt(vx * vx + vy * vy + vz * vz)
            if not d > 0.0:
                continue
            to_cam[k, 0], to_cam[k, 1], to_cam[k, 2] = -vx / d, -vy / d, -vz / d
            dist[k] = d
            m = math.sqrt(fx * fx + fy * fy + 1.0)
            importance[k] = m * m * m / (d * d * a_pix)
        pixel[k] = (row - window[1]) * (window[2] - window[0]) + (col - window[0])  # the film's index


# --- the camera vertex of the dual model's curves -----------------------------------------------
@njit(cache=True, fastmath=False, parallel=True)
def _dual_connect_kernel(set_rows, rho, curve_set, ms, curve, wi, wr, tangent, backward, out):
    """f′s_norm(ωi → ωr) cos θr of each point's set, times its Hair Volume Diffuse or
    Transmission color and scale (with the offset and roughness remap for the diffuse)."""
    for k in prange(wi.shape[0]):
        for c in range(3):
            out[k, c] = 0.0
        s = curve_set[curve[k]]
        if s < 0:
            continue
        p = set_rows[s]
        q = ms[curve[k]]
        theta_i, theta_r, phi = fiber_angles(wi[k], wr[k], tangent[k])
        f = np.empty(3)
        if backward[k]:
            _, theta_r, jacobian = final_gather.backscatter_remap(theta_i, theta_r, q)
            scale = max(float(q[L.VD_SCALE]), 0.0) * jacobian
            color = L.VD_COLOR
        else:
            scale = max(float(q[L.VT_SCALE]), 0.0)
            color = L.VT_COLOR
        if not scale > 0.0:
            continue
        if not artist_norm_eval(
            theta_i, theta_r, phi, p, glint_shift(curve[k], GLINT_SEED, p[L.G_VARIATION]), rho, s, f
        ):
            continue
        cos_r = longitudinal_cos(wr[k], tangent[k])
        for c in range(3):
            out[k, c] = f[c] * cos_r * scale * max(float(q[color + c]), 0.0)


def render_pass(prepared, camera_model, film, sample_index, seed, count, lights, flat=False):
    """Trace ``count`` photons from each light in ``lights`` and splat their multiple
    scattering at the dual model's curves into ``film`` (volumeDiffuse / Transmission)."""
    data = prepared.shading.data[DUAL_INDEX]
    if data is None or not lights or count <= 0:
        return
    projection = CameraProjection(camera_model)
    ms = np.ascontiguousarray(data.ms, np.float64)

    def connect(pv):
        if pv.events < 1:
            return
        rows = np.nonzero(pv.model == DUAL_INDEX)[0]
        if len(rows):
            _connect(prepared, projection, film, pv.vertices, rows, data, ms, pv.flux)

    photons.trace_photons(prepared, lights, count, seed, sample_index, connect, flat=flat)


def _connect(prepared, projection, film, v, rows, data, ms, flux):
    points = v.position[rows]
    n = len(rows)
    pixel = np.empty(n, np.int64)
    to_cam = np.zeros((n, 3))
    dist = np.zeros(n)
    importance = np.zeros(n)
    _project_kernel(
        points,
        projection.eye,
        projection.inv_rot,
        projection.forward,
        projection.params,
        projection.window,
        pixel,
        to_cam,
        dist,
        importance,
    )
    inside = np.nonzero(pixel >= 0)[0]
    if len(inside) == 0:
        return
    rows = rows[inside]
    f = np.zeros((len(rows), 3))
    _dual_connect_kernel(
        data.set_rows,
        data.rho,
        data.curve_set,
        ms,
        v.item[rows],
        v.wr[rows],
        to_cam[inside],
        v.tangent[rows],
        v.backward[rows],
        f,
    )
    value = flux[rows] * f * importance[inside][:, None]
    live = np.nonzero(np.any(value > 0.0, axis=1))[0]
    if len(live) == 0:
        return
    rows, value = rows[live], value[live]
    sel = inside[live]
    seen = photons.unoccluded(prepared, points[sel], v.radius[rows], v.item[rows], to_cam[sel], dist[sel])
    if not seen.any():
        return
    px = pixel[sel][seen]
    value = value[seen]
    bwd = v.backward[rows][seen]
    film.add("volumeDiffuse", px[bwd], value[bwd])
    film.add("volumeTransmission", px[~bwd], value[~bwd])
