"""Regenerate the figures of docs/physical.md (needs the [test] extra: Mitsuba 3).

    .venv/bin/python docs/figures/make_physical_figures.py

Writes docs/figures/physical_*.png. Plots are drawn with OpenImageIO (a runtime
dependency already), so no plotting library is needed.
"""

import math
import pathlib
import sys

import mitsuba as mi
import numpy as np
import OpenImageIO as oiio

ROOT = pathlib.Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

from usdhair.shading import physical as P  # noqa: E402

mi.set_variant("scalar_rgb")
OUT = pathlib.Path(__file__).resolve().parent
COLORS = [(0.12, 0.35, 0.75), (0.85, 0.35, 0.1), (0.15, 0.6, 0.2), (0.6, 0.2, 0.6), (0.3, 0.3, 0.3)]


# --- a minimal plotting helper on OpenImageIO ------------------------------------------
class Plot:
    def __init__(self, width, height, xlim, ylim, title, xlabel, ylabel, margin=(80, 30, 40, 55)):
        self.buf = oiio.ImageBuf(np.ones((height, width, 3), np.float32))
        self.w, self.h = width, height
        self.left, self.right, self.top, self.bottom = margin
        self.xlim, self.ylim = xlim, ylim
        box = (self.left, self.top, width - self.right, height - self.bottom)
        oiio.ImageBufAlgo.render_box(self.buf, *box, (0, 0, 0))
        self.text(width // 2, 22, title, 16, align="center")
        self.text(width // 2, height - 12, xlabel, 14, align="center")
        self.text(8, self.top - 10, ylabel, 14)

    def px(self, x, y):
        fx = (x - self.xlim[0]) / (self.xlim[1] - self.xlim[0])
        fy = (y - self.ylim[0]) / (self.ylim[1] - self.ylim[0])
        return (
            self.left + fx * (self.w - self.left - self.right),
            self.h - self.bottom - fy * (self.h - self.top - self.bottom),
        )

    def text(self, x, y, s, size=13, color=(0, 0, 0), align="left"):
        oiio.ImageBufAlgo.render_text(self.buf, int(x), int(y), s, size, "", color, align)

    def ticks(self, xs, ys, fmt_x="{:g}", fmt_y="{:g}"):
        for x in xs:
            px, py = self.px(x, self.ylim[0])
            oiio.ImageBufAlgo.render_line(self.buf, int(px), int(py), int(px), int(py) - 5, (0, 0, 0))
            self.text(px, py + 18, fmt_x.format(x), 12, align="center")
        for y in ys:
            px, py = self.px(self.xlim[0], y)
            oiio.ImageBufAlgo.render_line(self.buf, int(px), int(py), int(px) + 5, int(py), (0, 0, 0))
            self.text(px - 6, py + 4, fmt_y.format(y), 12, align="right")

    def hline(self, y, color=(0.7, 0.7, 0.7)):
        a = self.px(self.xlim[0], y)
        b = self.px(self.xlim[1], y)
        oiio.ImageBufAlgo.render_line(self.buf, int(a[0]), int(a[1]), int(b[0]), int(b[1]), color)

    def line(self, x, y, color, label=None, slot=0, thick=2, legend=(0.7, 0.05)):
        pts = [self.px(a, b) for a, b in zip(x, y) if np.isfinite(b)]
        for d in range(thick):
            for (x0, y0), (x1, y1) in zip(pts[:-1], pts[1:]):
                oiio.ImageBufAlgo.render_line(self.buf, int(x0), int(y0) + d, int(x1), int(y1) + d, color)
        if label:
            lx = int(self.left + legend[0] * (self.w - self.left - self.right))
            ly = int(self.top + 20 + legend[1] * (self.h - self.top - self.bottom)) + 18 * slot
            oiio.ImageBufAlgo.render_line(self.buf, lx, ly - 4, lx + 25, ly - 4, color)
            oiio.ImageBufAlgo.render_line(self.buf, lx, ly - 3, lx + 25, ly - 3, color)
            self.text(lx + 32, ly, label, 12)

    def save(self, name):
        self.buf.write(str(OUT / name))
        print("wrote", OUT / name)


def mitsuba_bsdf(ior, beta_m, beta_n, alpha_deg, sigma_a):
    return mi.load_dict(
        {
            "type": "hair",
            "int_ior": ior,
            "ext_ior": 1.0,
            "longitudinal_roughness": beta_m,
            "azimuthal_roughness": beta_n,
            "scale_tilt": alpha_deg,
            "sigma_a": {"type": "rgb", "value": [float(v) for v in sigma_a]},
        }
    )


def local_dir(theta, dphi):
    return np.stack([np.sin(theta), -np.cos(theta) * np.sin(dphi), np.cos(theta) * np.cos(dphi)], axis=-1)


def both_s(ior, beta_m, beta_n, alpha_deg, sigma_a, theta_o, h, wi):
    """S = f cos θi, ours and Mitsuba's, for directions wi (K, 3) in the frame tangent = x."""
    k = wi.shape[0]
    d = P.derive(P.physical_rows(ior, beta_m, beta_n, math.radians(alpha_deg), sigma_a))
    wo = np.array([math.sin(theta_o), 0.0, math.cos(theta_o)])
    tan = np.array([1.0, 0.0, 0.0])
    ours = (
        P.shade(
            wi,
            np.broadcast_to(wo, (k, 3)),
            np.broadcast_to(tan, (k, 3)),
            np.full(k, h),
            np.zeros(k, np.int32),
            d,
        )
        .astype(np.float64)
        .sum(axis=1)
        * np.sqrt(1 - wi[:, 0] ** 2)[:, None]
    )
    # Mitsuba's frame (s, t, n) = (t × n, tangent, n), n = h y + √(1−h²) z (tests/test_physical_mitsuba.py).
    n = np.array([0.0, h, math.sqrt(1 - h * h)])
    s = np.cross(tan, n)
    bsdf = mitsuba_bsdf(ior, beta_m, beta_n, alpha_deg, sigma_a)
    ctx = mi.BSDFContext()
    si = mi.SurfaceInteraction3f()
    si.wi = mi.Vector3f(float(wo @ s), float(wo @ tan), float(wo @ n))
    loc = np.stack([wi @ s, wi @ tan, wi @ n], axis=1)
    theirs = np.array([np.array(bsdf.eval(ctx, si, mi.Vector3f(*map(float, v)))) for v in loc])
    return ours, theirs


# --- figure 1: Mitsuba's M_p against the exact d'Eon M_p ---------------------------------
def figure_longitudinal():
    # At the lobe's peak θi = −θo, as a function of the concentration 1/v.
    log_kappa = np.linspace(0.0, 3.0, 301)
    plot = Plot(
        760,
        420,
        (0, 3),
        (-0.7, 0.1),
        "Mitsuba 3 M_p / exact M_p - 1, at the peak theta_i = -theta_o",
        "log10(1/v)   (v = 0.1 at 1; TT of beta_m = 0.3 is v = 0.021, log10(1/v) = 1.7)",
        "%",
    )
    plot.hline(0.0)
    plot.ticks([0, 0.5, 1, 1.5, 2, 2.5, 3], [-0.6, -0.4, -0.2, 0.0])
    up = mi.Vector3f(0.0, 1.0, 0.0)
    for slot, theta_deg in enumerate([0, 40, 70]):
        t = math.radians(theta_deg)
        so, co = math.sin(t), math.cos(t)
        rel = []
        for lk in log_kappa:
            v = 10.0**-lk
            norm = math.log(v) + 1 / v + math.log1p(-math.exp(-2 / v))
            ours = P.longitudinal_m(-so, co, so, co, 1 / v, norm)
            theirs = (
                2
                * math.pi
                * mi.warp.square_to_rough_fiber_pdf(
                    mi.Vector3f(co, so, 0), mi.Vector3f(co, -so, 0), up, 1 / v
                )
            )
            rel.append(100 * (theirs / ours - 1))
        plot.line(log_kappa, rel, COLORS[slot], f"theta_o = {theta_deg} deg", slot, legend=(0.02, 0.55))
    plot.save("physical_mp_mitsuba.png")


# --- figure 2: white furnace, ours and Mitsuba's ------------------------------------------
def figure_furnace():
    n_t, n_p = 180, 180
    th = (np.arange(n_t) + 0.5) * math.pi / n_t - math.pi / 2
    ph = (np.arange(n_p) + 0.5) * 2 * math.pi / n_p - math.pi
    tt, pp = np.meshgrid(th, ph, indexing="ij")
    wi = local_dir(tt.ravel(), pp.ravel())
    d_omega = np.cos(tt.ravel()) * (math.pi / n_t) * (2 * math.pi / n_p)
    thetas = np.radians([-75, -50, -25, 0, 25, 50, 75])
    plot = Plot(
        760,
        420,
        (-90, 90),
        (0.994, 1.002),
        "White furnace: integral of f cos(theta_i) (sigma_a = 0, h = 0.5)",
        "theta_o (degrees)",
        "albedo",
    )
    plot.hline(1.0)
    plot.ticks(range(-90, 91, 30), [0.994, 0.996, 0.998, 1.0, 1.002], fmt_y="{:.3f}")
    for slot, beta_m in enumerate([0.1, 0.2, 0.4]):
        ours_a, theirs_a = [], []
        for theta_o in thetas:
            ours, theirs = both_s(1.55, beta_m, 0.3, 2.0, (0, 0, 0), theta_o, 0.5, wi)
            ours_a.append((ours[:, 1] * d_omega).sum())
            theirs_a.append((theirs[:, 1] * d_omega).sum())
        x = np.degrees(thetas)
        plot.line(x, ours_a, COLORS[slot], f"ours, beta_m = {beta_m}", 2 * slot, legend=(0.35, 0.45))
        plot.line(
            x,
            theirs_a,
            COLORS[slot],
            f"Mitsuba, beta_m = {beta_m} (thin)",
            2 * slot + 1,
            thick=1,
            legend=(0.35, 0.45),
        )
        print("furnace beta_m", beta_m, "ours", np.round(ours_a, 4), "mitsuba", np.round(theirs_a, 4))
    plot.save("physical_furnace.png")


# --- figure 3: lobe maps and their relative difference -----------------------------------
def colormap_log(v, lo, hi):
    t = np.clip((np.log10(np.maximum(v, 1e-30)) - lo) / (hi - lo), 0, 1)
    return np.stack([t**0.5, t**1.5, 0.3 + 0.5 * t * (1 - t)], axis=-1)


def colormap_diverging(v, limit):
    t = np.clip(v / limit, -1, 1)
    return np.stack([1 - np.maximum(-t, 0), 1 - np.abs(t), 1 - np.maximum(t, 0)], axis=-1)


def figure_lobes():
    n_t, n_p = 120, 240
    th = (np.arange(n_t) + 0.5) * math.pi / n_t - math.pi / 2
    ph = (np.arange(n_p) + 0.5) * 2 * math.pi / n_p - math.pi
    tt, pp = np.meshgrid(th, ph, indexing="ij")
    wi = local_dir(tt.ravel(), pp.ravel())
    sigma_a = P.sigma_a_from_melanin(1.3, 0.2)
    ours, theirs = both_s(1.55, 0.3, 0.3, 2.0, sigma_a, math.radians(30), 0.3, wi)
    ours = ours[:, 1].reshape(n_t, n_p)[::-1]  # θi up
    theirs = theirs[:, 1].reshape(n_t, n_p)[::-1]
    hi = math.log10(ours.max())
    rel = np.where(ours > 1e-4 * ours.max(), (theirs - ours) / ours, 0.0)
    panels = [
        colormap_log(ours, hi - 4, hi),
        colormap_log(theirs, hi - 4, hi),
        colormap_diverging(rel, 0.006),
    ]
    scale = 2
    pw, ph_ = n_p * scale, n_t * scale
    canvas = np.ones((ph_ + 90, 3 * pw + 80, 3), np.float32)
    for i, img in enumerate(panels):
        big = np.repeat(np.repeat(img, scale, axis=0), scale, axis=1)
        x0 = 20 + i * (pw + 20)
        canvas[50 : 50 + ph_, x0 : x0 + pw] = big
    buf = oiio.ImageBuf(canvas)
    labels = [
        "ours: S = f cos(theta_i), log10, 4 decades",
        "Mitsuba 3 hair eval, same scale",
        "(Mitsuba - ours) / ours, blue -0.6% .. red +0.6%",
    ]
    for i, s in enumerate(labels):
        oiio.ImageBufAlgo.render_text(buf, 20 + i * (pw + 20), 40, s, 13, "", (0, 0, 0))
    oiio.ImageBufAlgo.render_text(
        buf,
        20,
        ph_ + 75,
        "brown (eumelanin 1.3, pheomelanin 0.2), beta_m = beta_n = 0.3, alpha = 2 deg, "
        "theta_o = 30 deg, h = 0.3; x: delta phi -180..180 deg, y: theta_i -90..90 deg (up)",
        13,
        "",
        (0, 0, 0),
    )
    buf.write(str(OUT / "physical_lobes.png"))
    print("wrote", OUT / "physical_lobes.png", "max |rel| where S > 1e-4 max:", np.abs(rel).max())


# --- figure 4: color inversion round trip through a hair volume ---------------------------
def figure_round_trip():
    from test_physical import _hair_volume_albedo

    targets = [
        (0.9, 0.8, 0.6),
        (0.7, 0.45, 0.2),
        (0.5, 0.5, 0.5),
        (0.45, 0.2, 0.1),
        (0.3, 0.2, 0.1),
        (0.1, 0.08, 0.06),
    ]
    sw = 90
    canvas = np.ones((3 * sw + 80, len(targets) * (sw + 10) + 140, 3), np.float32)
    rows = []
    for beta_n in (0.3, 0.8):
        row = []
        for c in targets:
            sa = P.sigma_a_from_color(np.array(c), beta_n)
            d = P.derive(P.physical_rows(1.55, 0.3, beta_n, math.radians(2), sa))[0]
            row.append(_hair_volume_albedo(d, 6000, 3))
        rows.append(row)
        print("beta_n", beta_n, "measured", np.round(row, 3).tolist())
    for j, c in enumerate(targets):
        x0 = 130 + j * (sw + 10)
        canvas[30 : 30 + sw, x0 : x0 + sw] = c
        for r, row in enumerate(rows):
            canvas[40 + (r + 1) * sw : 40 + (r + 2) * sw - 5, x0 : x0 + sw] = np.clip(row[j], 0, 1)
    # The swatches are linear reflectances shown as-is (no display transform).
    buf = oiio.ImageBuf(canvas)
    for r, s in enumerate(["target c", "beta_n = 0.3", "beta_n = 0.8"]):
        oiio.ImageBufAlgo.render_text(
            buf, 8, 30 + r * (sw + 5) + sw // 2 + 10 * (r > 0), s, 13, "", (0, 0, 0)
        )
    caption = "hair-volume albedo with sigma_a = sigma_a_from_color(c, beta_n), beta_m = 0.3 (linear values)"
    oiio.ImageBufAlgo.render_text(buf, 8, 3 * sw + 70, caption, 13, "", (0, 0, 0))
    buf.write(str(OUT / "physical_color_round_trip.png"))
    print("wrote", OUT / "physical_color_round_trip.png")


if __name__ == "__main__":
    figure_longitudinal()
    figure_furnace()
    figure_lobes()
    figure_round_trip()
