"""Column layout of the packed per-curve parameter arrays.

Scene extraction (``usdhair.usd.params``) resolves every artist parameter of every curve
into flat ``float32`` arrays, one row per curve; the shading kernels read them by the
column indices below and know nothing of USD. Angles are stored in **radians** here
(the schema authors degrees), colors as three consecutive columns.

Arrays a ``Scene`` carries (``n`` = number of curves in the whole scene):

- ``single``    (n, SINGLE_SIZE)  the single-scattering set that drives f's
- ``ms_single`` (n, SINGLE_SIZE)  the set that feeds multiple scattering (the link
                                  already resolved: equal to ``single`` when linked)
- ``ms``        (n, MS_SIZE)      multiple-scattering switches and artist adjustments
- ``physical``  (n, PHYS_SIZE)    Chiang 2016 parameters, absorption already resolved
- ``kajiya``    (n, KK_SIZE)      Kajiya-Kay parameters
- ``model``     (n,) int32        MODEL_ARTIST | MODEL_PHYSICAL | MODEL_KAJIYA_KAY
"""

MODEL_ARTIST = 0
MODEL_PHYSICAL = 1
MODEL_KAJIYA_KAY = 2
MODEL_NAMES = ("artist", "physical", "kajiyaKay")

# --- single-scattering set (artist pseudo scattering function f's, MODEL.md) -------
# Specular (R)
R_COLOR = 0          # 0,1,2
R_SCALE = 3
R_ROUGHNESS = 4      # beta_R, radians
R_OFFSET = 5         # alpha_R, radians
# Transmission (TT)
TT_COLOR = 6         # 6,7,8
TT_SCALE = 9
TT_ROUGHNESS = 10
TT_OFFSET = 11
TT_SPREAD = 12       # gamma_TT, radians
# Subspecular (TRT)
TRT_COLOR = 13       # 13,14,15
TRT_SCALE = 16
TRT_ROUGHNESS = 17
TRT_OFFSET = 18
# Glints (G)
G_COLOR = 19         # 19,20,21
G_SCALE = 22         # I_g, relative to the subspecular
G_SPREAD = 23        # gamma_g, radians
G_ANGLE = 24         # G_angle, radians (half the angle between the two glints)
G_VARIATION = 25     # v, radians: per-strand shift of G_angle drawn in [-v, v]
SINGLE_SIZE = 26

# Order in which the schema's lobe attributes map onto the columns above:
# (schema lobe name, attribute, column, width)
SINGLE_COLUMNS = (
    ("specular", "color", R_COLOR, 3),
    ("specular", "scale", R_SCALE, 1),
    ("specular", "roughness", R_ROUGHNESS, 1),
    ("specular", "angularOffset", R_OFFSET, 1),
    ("transmission", "color", TT_COLOR, 3),
    ("transmission", "scale", TT_SCALE, 1),
    ("transmission", "roughness", TT_ROUGHNESS, 1),
    ("transmission", "angularOffset", TT_OFFSET, 1),
    ("transmission", "spread", TT_SPREAD, 1),
    ("subspecular", "color", TRT_COLOR, 3),
    ("subspecular", "scale", TRT_SCALE, 1),
    ("subspecular", "roughness", TRT_ROUGHNESS, 1),
    ("subspecular", "angularOffset", TRT_OFFSET, 1),
    ("glints", "color", G_COLOR, 3),
    ("glints", "scale", G_SCALE, 1),
    ("glints", "spread", G_SPREAD, 1),
    ("glints", "angle", G_ANGLE, 1),
    ("glints", "variation", G_VARIATION, 1),
)

# --- multiple scattering (dual scattering adjustments, MODEL.md) --------------------
MS_ENABLE = 0            # 1.0 on, 0.0 off
MS_FORWARD_DENSITY = 1   # d_f
MS_BACKWARD_DENSITY = 2  # d_b
VD_COLOR = 3             # 3,4,5  Hair Volume Diffuse color C_B
VD_SCALE = 6             # I_B
VD_OFFSET = 7            # s_B, radians
VD_ROUGHNESS = 8         # w_B, width multiplier (unitless)
VT_COLOR = 9             # 9,10,11 Hair Volume Transmission color C_F
VT_SCALE = 12            # I_F
MS_SIZE = 13

# --- physical baseline (Chiang et al. 2016, pbrt-v3 HairBSDF) -----------------------
PHYS_IOR = 0             # eta
PHYS_BETA_M = 1          # longitudinal roughness, [0, 1]
PHYS_BETA_N = 2          # azimuthal roughness, [0, 1]
PHYS_ALPHA = 3           # cuticle tilt, radians
PHYS_SIGMA_A = 4         # 4,5,6 absorption coefficient (resolved from melanin/color)
PHYS_SIZE = 7

# --- ad hoc baseline (Kajiya-Kay diffuse + specular) --------------------------------
KK_DIFFUSE_COLOR = 0     # 0,1,2
KK_DIFFUSE_SCALE = 3
KK_SPECULAR_COLOR = 4    # 4,5,6
KK_SPECULAR_SCALE = 7
KK_SPECULAR_ROUGHNESS = 8  # radians; mapped to a cosine exponent by the shader
KK_SPECULAR_OFFSET = 9     # shift of the highlight along the tangent, radians
KK_SIZE = 10

ROUGHNESS_FLOOR = 0.5 * 3.141592653589793 / 180.0  # MODEL.md: widths below 0.5 deg act as 0.5 deg
