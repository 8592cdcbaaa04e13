"""Light sampling for UsdLux lights (Distant, Sphere, Rect, Disk, Dome).

Every light turns into one row of flat arrays (``LightTable``) that a numba kernel samples:
for a shading point it returns a direction toward the light ``wi``, the distance to the
sampled point (``inf`` for distant and dome lights) and the sample weight
``Li(wi) / pdf(wi)`` in solid-angle measure, so that the estimate of
``∫ f Li cos θi dωi`` is ``f · weight · cos θi``.

Units follow UsdLux: the emitted radiance is ``intensity · 2^exposure · color`` (times the
blackbody color when color temperature is on), already computed by scene extraction.
``normalize`` divides area lights by their world-space area (power independent of size);
a normalized DistantLight delivers ``intensity`` as irradiance at normal incidence, an
unnormalized one has that radiance over its disk of ``angle`` degrees (so the fallback
50000 with 0.53° gives an irradiance of about 3.4). A DistantLight with angle 0 is a delta
light of irradiance ``radiance``. Lat-long dome textures follow the OpenEXR convention
UsdLux adopts: +Y up, longitude 0 toward +Z and +π/2 toward +X, image column 0 at
longitude +π; they are sampled texel by texel ∝ luminance · sin(polar angle), uniformly in
(u, v) inside the texel.

``intersect_light`` / ``pdf_light`` / ``light_emission`` are the other side of sampling, for
multiple importance sampling: for a ray from a point, the light's radiance along it, its
distance, and the solid-angle density with which the sampler would have picked that
direction (0 for delta lights).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numba import njit, prange

DISTANT = 0
SPHERE = 1
RECT = 2
DISK = 3
DOME = 4
_KIND_CODES = {"distant": DISTANT, "sphere": SPHERE, "rect": RECT, "disk": DISK, "dome": DOME}
INFINITE = np.float32(1e30)


@dataclass
class LightTable:
    kinds: np.ndarray  # (L,) int32
    radiance: np.ndarray  # (L, 3) float32, emitted radiance after normalization
    frames: np.ndarray  # (L, 4, 3) float32: position, world X, Y, Z axes (with scale)
    sizes: np.ndarray  # (L, 3) float32: distant (cos half angle, solid angle, delta?),
    #                        sphere (radius,), rect (width, height), disk (radius,)
    tex_index: np.ndarray  # (L,) int32 row into the texture atlas, -1 without texture
    tex_pixels: np.ndarray  # (sum of texels, 3) float32, every dome texture concatenated
    tex_offsets: np.ndarray  # (T, 3) int64: first texel, width, height
    tex_cdf_rows: np.ndarray  # (sum of rows,) float64 marginal CDF over rows, per texture
    tex_cdf_cols: np.ndarray  # (sum of texels,) float64 conditional CDF over columns
    tex_row_offsets: np.ndarray  # (T,) int64 first row of each texture in tex_cdf_rows
    tex_total: np.ndarray  # (T,) float64 integral of the sampling density's luminance
    paths: list

    def __len__(self):
        return len(self.kinds)


class OneLight(NamedTuple):
    """One light of a LightTable as the numba samplers read it (``sample_one``, ``hit_one``)."""

    kind: int
    radiance: np.ndarray  # (3,) float32
    frame: np.ndarray  # (4, 3) float32
    size: np.ndarray  # (3,) float32
    tex: int  # row into the texture atlas, -1 without texture
    tex_pixels: np.ndarray  # the table's whole atlas (every light shares it)
    tex_offsets: np.ndarray
    cdf_rows: np.ndarray
    cdf_cols: np.ndarray
    row_offsets: np.ndarray
    totals: np.ndarray


def one_light(table: LightTable, index: int) -> OneLight:
    """Light ``index`` of ``table`` for a numba kernel."""
    return OneLight(
        int(table.kinds[index]),
        table.radiance[index],
        table.frames[index],
        table.sizes[index],
        int(table.tex_index[index]),
        table.tex_pixels,
        table.tex_offsets,
        table.tex_cdf_rows,
        table.tex_cdf_cols,
        table.tex_row_offsets,
        table.tex_total,
    )


def _luminance(rgb):
    # Rec. 709 luminance weights (ITU-R BT.709).
    return 0.2126 * rgb[..., 0] + 0.7152 * rgb[..., 1] + 0.0722 * rgb[..., 2]


def load_texture(path: str) -> np.ndarray:
    """Read a lat-long environment as (H, W, 3) float32 linear, read-only (usdhair.usd.textures:
    at the resolution a render needs, under the read guards, non-finite texels as 0)."""
    from usdhair.usd import textures

    return textures.read_latlong(path).pixels


def build_light_table(lights, textures=None) -> LightTable:
    """Pack ``scene.Light`` records into a ``LightTable``.

    ``textures`` optionally maps a texture path to an already loaded (H, W, 3) array (tests
    and look-dev sessions reuse them)."""
    textures = dict(textures or {})
    n = len(lights)
    kinds = np.zeros(n, np.int32)
    radiance = np.zeros((n, 3), np.float32)
    frames = np.zeros((n, 4, 3), np.float32)
    sizes = np.zeros((n, 3), np.float32)
    tex_index = np.full(n, -1, np.int32)
    atlas, offsets, cdf_rows, cdf_cols, row_offsets, totals = [], [], [], [], [], []
    texel_base = 0
    row_base = 0
    for i, light in enumerate(lights):
        kind = _KIND_CODES[light.kind]
        m = np.asarray(light.to_world, dtype=np.float64)
        frames[i, 0] = m[:3, 3]
        frames[i, 1:] = m[:3, :3].T  # rows: world images of the local X, Y, Z axes
        if kind == DOME:
            # A dome is a direction map: only its rotation (and mirroring) counts. A sheared
            # or non-uniformly scaled frame would warp directions without the Jacobian in
            # the sampling pdf (NEE and MIS then disagree; found in review), so keep the
            # nearest orthonormal frame (polar decomposition).
            u, _, vt = np.linalg.svd(m[:3, :3])
            frames[i, 1:] = (u @ vt).T
        ax, ay, az = (np.linalg.norm(m[:3, k]) for k in range(3))
        rad = np.asarray(light.radiance, dtype=np.float64)
        kinds[i] = kind
        if kind == DISTANT:
            half = math.radians(max(float(light.angle), 0.0)) * 0.5
            solid = 2.0 * math.pi * (1.0 - math.cos(half))
            if half < 1e-6:
                sizes[i] = (1.0, 0.0, 1.0)  # delta light: radiance is the irradiance
            else:
                sizes[i] = (math.cos(half), solid, 0.0)
                if light.normalize:
                    rad = rad / solid
        elif kind == SPHERE:
            radius = float(light.radius) * ax
            sizes[i, 0] = radius
            if light.normalize and radius > 0:
                rad = rad / (4.0 * math.pi * radius * radius)
        elif kind == RECT:
            sizes[i, :2] = (float(light.width), float(light.height))
            if light.normalize:
                rad = rad / max(float(light.width) * ax * float(light.height) * ay, 1e-12)
        elif kind == DISK:
            sizes[i, 0] = float(light.radius)
            if light.normalize:
                rad = rad / max(math.pi * float(light.radius) ** 2 * ax * ay, 1e-12)
        elif kind == DOME and light.texture_file:
            pixels = textures.get(light.texture_file)
            if pixels is None:
                pixels = load_texture(light.texture_file)
            h, w = pixels.shape[:2]
            tex_index[i] = len(offsets)
            offsets.append((texel_base, w, h))
            row_offsets.append(row_base)
            # Sampling density ∝ luminance · sin(polar angle) (lat-long area element).
            sin_polar = np.sin(math.pi * (np.arange(h) + 0.5) / h)
            density = np.maximum(_luminance(pixels.astype(np.float64)), 0.0) * sin_polar[:, None]
            density = density + 1e-8 * density.max(initial=0.0) + 1e-30  # keep every texel sampleable
            row_sum = density.sum(axis=1)
            cdf_cols.append((np.cumsum(density, axis=1) / row_sum[:, None]).ravel())
            cdf_rows.append(np.cumsum(row_sum) / row_sum.sum())
            totals.append(row_sum.sum())
            atlas.append(pixels.reshape(-1, 3))
            texel_base += w * h
            row_base += h
        radiance[i] = rad

    def cat(parts, dtype, width=None):
        if parts:
            return np.ascontiguousarray(np.concatenate(parts), dtype=dtype)
        shape = (0,) if width is None else (0, width)
        return np.zeros(shape, dtype)

    return LightTable(
        kinds=kinds,
        radiance=radiance,
        frames=frames,
        sizes=sizes,
        tex_index=tex_index,
        tex_pixels=cat(atlas, np.float32, 3),
        tex_offsets=np.array(offsets, np.int64).reshape(-1, 3),
        tex_cdf_rows=cat(cdf_rows, np.float64),
        tex_cdf_cols=cat(cdf_cols, np.float64),
        tex_row_offsets=np.array(row_offsets, np.int64),
        tex_total=np.array(totals, np.float64),
        paths=[light.prim_path for light in lights],
    )


@njit(cache=True)
def _normalize(x, y, z):
    n = math.sqrt(x * x + y * y + z * z)
    if n <= 0.0:
        return 0.0, 0.0, 0.0, 0.0
    return x / n, y / n, z / n, n


@njit(cache=True)
def _cone_direction(ax, ay, az, cos_max, u0, u1):
    """Uniform direction in the cone of half-angle acos(cos_max) around unit axis a."""
    cos_t = 1.0 - u0 * (1.0 - cos_max)
    sin_t = math.sqrt(max(0.0, 1.0 - cos_t * cos_t))
    phi = 2.0 * math.pi * u1
    # Orthonormal basis around a (Duff et al. 2017, "Building an orthonormal basis, revisited").
    sign = 1.0 if az >= 0.0 else -1.0
    a = -1.0 / (sign + az)
    b = ax * ay * a
    bx, by, bz = 1.0 + sign * ax * ax * a, sign * b, -sign * ax
    tx, ty, tz = b, sign + ay * ay * a, -ay
    c, s = math.cos(phi) * sin_t, math.sin(phi) * sin_t
    return (bx * c + tx * s + ax * cos_t, by * c + ty * s + ay * cos_t, bz * c + tz * s + az * cos_t)


@njit(cache=True)
def _search(cdf, start, count, u):
    """First index i in cdf[start:start+count] with cdf[i] >= u (binary search)."""
    lo, hi = 0, count - 1
    while lo < hi:
        mid = (lo + hi) // 2
        if cdf[start + mid] < u:
            lo = mid + 1
        else:
            hi = mid
    return lo


@njit(cache=True)
def _texel_pdf(p_row, p_col, w, h, lat):
    """Solid-angle density of a direction at latitude ``lat`` inside a texel of probability
    p_row · p_col, uniform in (u, v) there: dω = (2π/w)(π/h) cos(lat) per texel area."""
    cos_lat = math.cos(lat)
    if not cos_lat > 1e-12:
        return 0.0
    return p_row * p_col / ((2.0 * math.pi / w) * (math.pi / h) * cos_lat)


@njit(cache=True)
def sample_one(light, px, py, pz, u0, u1, out_w, out_weight):
    """Sample ``light`` (a ``OneLight``) from point p: writes ωi and the weight Li/pdf,
    returns the distance (INFINITE for distant/dome)."""
    kind, rad, frame, size, tex, tex_pixels, tex_offsets, cdf_rows, cdf_cols, row_offsets, totals = light
    for c in range(3):
        out_weight[c] = 0.0
    out_w[0] = 0.0
    out_w[1] = 0.0
    out_w[2] = 0.0
    if kind == DISTANT:
        zx, zy, zz, _ = _normalize(frame[3, 0], frame[3, 1], frame[3, 2])  # toward the light: +Z
        if size[2] > 0.5:
            out_w[0], out_w[1], out_w[2] = zx, zy, zz
            scale = 1.0
        else:
            out_w[0], out_w[1], out_w[2] = _cone_direction(zx, zy, zz, size[0], u0, u1)
            scale = size[1]  # weight = L · solid angle (uniform cone pdf)
        for c in range(3):
            out_weight[c] = rad[c] * scale
        return 1e30
    if kind == SPHERE:
        dx, dy, dz = frame[0, 0] - px, frame[0, 1] - py, frame[0, 2] - pz
        ux, uy, uz, d = _normalize(dx, dy, dz)
        r = size[0]
        if d <= 0.0:
            return 0.0
        if r <= 1e-7 * d:
            # Too small for the cone sampler: the sphere's small-angle limit, radiance times
            # its solid angle π r²/d², so the light does not jump at the threshold (review);
            # radius 0 exactly is a point light of intensity rad.
            scale = 1.0 / (d * d) if r <= 0.0 else math.pi * r * r / (d * d)
            for c in range(3):
                out_weight[c] = rad[c] * scale
            out_w[0], out_w[1], out_w[2] = ux, uy, uz
            return d
        if d <= r:
            return 0.0  # inside the light: no defined direction
        sin2 = (r * r) / (d * d)
        cos_max = math.sqrt(max(0.0, 1.0 - sin2))
        wx, wy, wz = _cone_direction(ux, uy, uz, cos_max, u0, u1)
        solid = 2.0 * math.pi * (1.0 - cos_max)
        # Distance to the sphere along w (nearest root).
        b = wx * dx + wy * dy + wz * dz
        disc = b * b - (d * d - r * r)
        t = b - math.sqrt(max(disc, 0.0))
        out_w[0], out_w[1], out_w[2] = wx, wy, wz
        for c in range(3):
            out_weight[c] = rad[c] * solid
        return max(t, 0.0)
    if kind == RECT or kind == DISK:
        if kind == RECT:
            sx = (u0 - 0.5) * size[0]
            sy = (u1 - 0.5) * size[1]
            area_local = size[0] * size[1]
        else:
            rr = size[0] * math.sqrt(u0)
            sx = rr * math.cos(2.0 * math.pi * u1)
            sy = rr * math.sin(2.0 * math.pi * u1)
            area_local = math.pi * size[0] * size[0]
        qx = frame[0, 0] + sx * frame[1, 0] + sy * frame[2, 0]
        qy = frame[0, 1] + sx * frame[1, 1] + sy * frame[2, 1]
        qz = frame[0, 2] + sx * frame[1, 2] + sy * frame[2, 2]
        # World-space area scale of the local X, Y axes.
        cx = frame[1, 1] * frame[2, 2] - frame[1, 2] * frame[2, 1]
        cy = frame[1, 2] * frame[2, 0] - frame[1, 0] * frame[2, 2]
        cz = frame[1, 0] * frame[2, 1] - frame[1, 1] * frame[2, 0]
        area_scale = math.sqrt(cx * cx + cy * cy + cz * cz)
        zx, zy, zz, _ = _normalize(frame[3, 0], frame[3, 1], frame[3, 2])
        wx, wy, wz, d = _normalize(qx - px, qy - py, qz - pz)
        if d <= 0.0:
            return 0.0
        # The light leaves q along its −Z; it reaches p when (−w)·(−Z) = w·Z > 0.
        cos_emit = wx * zx + wy * zy + wz * zz
        if cos_emit <= 0.0:
            return d
        area = area_local * area_scale
        geo = area * cos_emit / (d * d)
        out_w[0], out_w[1], out_w[2] = wx, wy, wz
        for c in range(3):
            out_weight[c] = rad[c] * geo
        return d
    # DOME
    if tex < 0:
        z = 1.0 - 2.0 * u0
        rxy = math.sqrt(max(0.0, 1.0 - z * z))
        phi = 2.0 * math.pi * u1
        lx, ly, lz = rxy * math.cos(phi), rxy * math.sin(phi), z
        pdf = 1.0 / (4.0 * math.pi)
        tr, tg, tb = 1.0, 1.0, 1.0
    else:
        base, w, h = tex_offsets[tex, 0], tex_offsets[tex, 1], tex_offsets[tex, 2]
        row0 = row_offsets[tex]
        row = _search(cdf_rows, row0, h, u0)
        col = _search(cdf_cols, base + row * w, w, u1)
        prev_r = cdf_rows[row0 + row - 1] if row > 0 else 0.0
        prev_c = cdf_cols[base + row * w + col - 1] if col > 0 else 0.0
        p_row = cdf_rows[row0 + row] - prev_r
        p_col = cdf_cols[base + row * w + col] - prev_c
        # Uniform in (u, v) inside the chosen texel: what is left of u0 and u1 past the
        # chosen row and column is again uniform in [0, 1).
        ju = min(max((u1 - prev_c) / p_col, 0.0), 1.0) if p_col > 0.0 else 0.5
        jv = min(max((u0 - prev_r) / p_row, 0.0), 1.0) if p_row > 0.0 else 0.5
        fu = (col + ju) / w
        fv = (row + jv) / h
        lon = math.pi * (1.0 - 2.0 * fu)
        lat = math.pi * (0.5 - fv)
        lx = math.cos(lat) * math.sin(lon)
        ly = math.sin(lat)
        lz = math.cos(lat) * math.cos(lon)
        pdf = _texel_pdf(p_row, p_col, w, h, lat)
        if not pdf > 0.0:
            return 1e30  # a pole: zero solid angle, nothing to weigh
        texel = base + row * w + col
        tr, tg, tb = tex_pixels[texel, 0], tex_pixels[texel, 1], tex_pixels[texel, 2]
    # Local dome direction to world (rotation part of the frame).
    wx = lx * frame[1, 0] + ly * frame[2, 0] + lz * frame[3, 0]
    wy = lx * frame[1, 1] + ly * frame[2, 1] + lz * frame[3, 1]
    wz = lx * frame[1, 2] + ly * frame[2, 2] + lz * frame[3, 2]
    wx, wy, wz, _ = _normalize(wx, wy, wz)
    out_w[0], out_w[1], out_w[2] = wx, wy, wz
    out_weight[0] = rad[0] * tr / pdf
    out_weight[1] = rad[1] * tg / pdf
    out_weight[2] = rad[2] * tb / pdf
    return 1e30


@njit(cache=True)
def hit_one(light, px, py, pz, wx, wy, wz, out_le):
    """What a ray from p along unit w sees of ``light`` (a ``OneLight``), and how likely
    ``sample_one`` is to pick w: returns (distance, pdf) and writes the emitted radiance
    into ``out_le``.

    pdf is per unit solid angle at p, 0 where the sampler cannot produce w (off the light,
    its back side, inside a sphere light, delta lights: point spheres and distant lights
    of angle 0); then ``out_le`` is 0 and the distance −1. Distant and dome lights are at
    distance INFINITE. Lights are not geometry: no light hides another."""
    kind, rad, frame, size, tex, tex_pixels, tex_offsets, cdf_rows, cdf_cols, row_offsets, _ = light
    for c in range(3):
        out_le[c] = 0.0
    if kind == DISTANT:
        if size[2] > 0.5:
            return -1.0, 0.0
        zx, zy, zz, _ = _normalize(frame[3, 0], frame[3, 1], frame[3, 2])
        if wx * zx + wy * zy + wz * zz < size[0] or not size[1] > 0.0:
            return -1.0, 0.0
        for c in range(3):
            out_le[c] = rad[c]
        return 1e30, 1.0 / size[1]
    if kind == SPHERE:
        dx, dy, dz = frame[0, 0] - px, frame[0, 1] - py, frame[0, 2] - pz
        ux, uy, uz, d = _normalize(dx, dy, dz)
        r = size[0]
        if d <= 0.0 or r <= 1e-7 * d or d <= r:
            return -1.0, 0.0
        cos_max = math.sqrt(max(0.0, 1.0 - (r * r) / (d * d)))
        if wx * ux + wy * uy + wz * uz < cos_max:
            return -1.0, 0.0
        b = wx * dx + wy * dy + wz * dz
        disc = b * b - (d * d - r * r)
        t = max(b - math.sqrt(max(disc, 0.0)), 0.0)
        for c in range(3):
            out_le[c] = rad[c]
        return t, 1.0 / (2.0 * math.pi * (1.0 - cos_max))
    if kind == RECT or kind == DISK:
        # Plane through the light's origin spanned by its (scaled) local X and Y.
        ax, ay, az = frame[1, 0], frame[1, 1], frame[1, 2]
        bx, by, bz = frame[2, 0], frame[2, 1], frame[2, 2]
        nx, ny, nz = ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx
        area_scale = math.sqrt(nx * nx + ny * ny + nz * nz)
        zx, zy, zz, _ = _normalize(frame[3, 0], frame[3, 1], frame[3, 2])
        cos_emit = wx * zx + wy * zy + wz * zz  # as in sample_one: w·Z > 0 faces the light
        denom = wx * nx + wy * ny + wz * nz
        if not cos_emit > 0.0 or denom == 0.0:
            return -1.0, 0.0
        ox, oy, oz = frame[0, 0] - px, frame[0, 1] - py, frame[0, 2] - pz
        t = (ox * nx + oy * ny + oz * nz) / denom
        if not t > 0.0:
            return -1.0, 0.0
        qx, qy, qz = px + t * wx - frame[0, 0], py + t * wy - frame[0, 1], pz + t * wz - frame[0, 2]
        sx = (qx * ax + qy * ay + qz * az) / max(ax * ax + ay * ay + az * az, 1e-300)
        sy = (qx * bx + qy * by + qz * bz) / max(bx * bx + by * by + bz * bz, 1e-300)
        if kind == RECT:
            if abs(sx) > 0.5 * size[0] or abs(sy) > 0.5 * size[1]:
                return -1.0, 0.0
            area_local = size[0] * size[1]
        else:
            if sx * sx + sy * sy > size[0] * size[0]:
                return -1.0, 0.0
            area_local = math.pi * size[0] * size[0]
        area = area_local * area_scale
        if not area > 0.0:
            return -1.0, 0.0
        for c in range(3):
            out_le[c] = rad[c]
        return t, t * t / (area * cos_emit)
    # DOME: world direction to the dome's local frame (inverse of sample_one's mapping
    # for orthogonal axes).
    lx = ly = lz = 0.0
    for c in range(3):
        wc = wx if c == 0 else (wy if c == 1 else wz)
        lx += wc * frame[1, c]
        ly += wc * frame[2, c]
        lz += wc * frame[3, c]
    lx /= max(frame[1, 0] ** 2 + frame[1, 1] ** 2 + frame[1, 2] ** 2, 1e-300)
    ly /= max(frame[2, 0] ** 2 + frame[2, 1] ** 2 + frame[2, 2] ** 2, 1e-300)
    lz /= max(frame[3, 0] ** 2 + frame[3, 1] ** 2 + frame[3, 2] ** 2, 1e-300)
    lx, ly, lz, n = _normalize(lx, ly, lz)
    if not n > 0.0:
        return -1.0, 0.0
    if tex < 0:
        for c in range(3):
            out_le[c] = rad[c]
        return 1e30, 1.0 / (4.0 * math.pi)
    base, w, h = tex_offsets[tex, 0], tex_offsets[tex, 1], tex_offsets[tex, 2]
    row0 = row_offsets[tex]
    lat = math.asin(min(max(ly, -1.0), 1.0))
    lon = math.atan2(lx, lz)
    fu = 0.5 * (1.0 - lon / math.pi)
    fv = 0.5 - lat / math.pi
    col = min(max(int(fu * w), 0), w - 1)
    row = min(max(int(fv * h), 0), h - 1)
    prev_r = cdf_rows[row0 + row - 1] if row > 0 else 0.0
    prev_c = cdf_cols[base + row * w + col - 1] if col > 0 else 0.0
    pdf = _texel_pdf(cdf_rows[row0 + row] - prev_r, cdf_cols[base + row * w + col] - prev_c, w, h, lat)
    if not pdf > 0.0:
        return -1.0, 0.0
    texel = base + row * w + col
    for c in range(3):
        out_le[c] = rad[c] * tex_pixels[texel, c]
    return 1e30, pdf


@njit(cache=True, parallel=True)
def _hit_batch(light, points, directions, le, dist, pdf):
    for k in prange(points.shape[0]):
        dist[k], pdf[k] = hit_one(
            light,
            points[k, 0],
            points[k, 1],
            points[k, 2],
            directions[k, 0],
            directions[k, 1],
            directions[k, 2],
            le[k],
        )


def intersect_light(table: LightTable, index: int, points: np.ndarray, directions: np.ndarray):
    """Rays from ``points`` along unit ``directions`` against light ``index``.

    Returns (radiance (K,3), dist (K,), pdf (K,)) float64: the emitted radiance seen along
    each ray, the distance to the light (INFINITE for distant and dome lights, −1 on a
    miss) and ``pdf_light`` of the direction."""
    k = len(points)
    le = np.zeros((k, 3))
    dist = np.zeros(k)
    pdf = np.zeros(k)
    if k:
        _hit_batch(
            one_light(table, index),
            np.ascontiguousarray(points, np.float64),
            np.ascontiguousarray(directions, np.float64),
            le,
            dist,
            pdf,
        )
    return le, dist, pdf


def pdf_light(table: LightTable, index: int, points: np.ndarray, directions: np.ndarray) -> np.ndarray:
    """Solid-angle density (K,) with which ``sample_light`` picks each direction from each point."""
    return intersect_light(table, index, points, directions)[2]


def light_emission(table: LightTable, index: int, points: np.ndarray, directions: np.ndarray) -> np.ndarray:
    """Radiance (K, 3) that light ``index`` sends back along each ray (dome textures looked up)."""
    return intersect_light(table, index, points, directions)[0]


# Distant lights smaller than this solid angle (sr; a disk of about 2.05° across) are
# sampled by NEE only: their light-sampling density (> 1000 /sr) is far above any hair or
# Lambert sampling density, so a BSDF-sampled ray would almost never land in them and
# weigh next to nothing when it did.
MIS_MIN_DISTANT_SOLID_ANGLE = 1e-3


def mis_eligible(table: LightTable, index: int) -> bool:
    """Whether light ``index`` takes part in MIS (BSDF-sampled rays may pick up its
    emission): every light except delta lights and distant lights below
    ``MIS_MIN_DISTANT_SOLID_ANGLE``. Point-like spheres (radius ≤ 1e-7 · distance) have a
    light pdf of 0 at every point and so stay NEE-only there."""
    kind = int(table.kinds[index])
    if kind == DISTANT:
        return table.sizes[index, 2] < 0.5 and float(table.sizes[index, 1]) >= MIS_MIN_DISTANT_SOLID_ANGLE
    if kind == SPHERE:
        return float(table.sizes[index, 0]) > 0.0
    return True


@njit(cache=True, parallel=True)
def _sample_batch(light, points, u, wi, dist, weight):
    for k in prange(points.shape[0]):
        dist[k] = sample_one(
            light, points[k, 0], points[k, 1], points[k, 2], u[k, 0], u[k, 1], wi[k], weight[k]
        )


def sample_light(table: LightTable, index: int, points: np.ndarray, u: np.ndarray):
    """Sample light ``index`` from every point: returns wi (K,3) f32, dist (K,) f32, weight (K,3) f32."""
    k = len(points)
    wi = np.zeros((k, 3), np.float32)
    dist = np.zeros(k, np.float32)
    weight = np.zeros((k, 3), np.float32)
    if k:
        _sample_batch(
            one_light(table, index),
            np.ascontiguousarray(points, np.float32),
            np.ascontiguousarray(u, np.float64),
            wi,
            dist,
            weight,
        )
    return wi, dist, weight
