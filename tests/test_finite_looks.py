"""Every look validation accepts shades finite and non-negative (issue 13, overflow).

Looks are drawn over the whole range ``usdhair validate`` accepts (every hard limit is finite
now: colors up to 100, scales up to 1000, ...; widths above 0), authored on a BasisCurves
prim, checked by usdhair:ParameterLimits, read by the renderer's reader, and shaded by each
model's kernels (single scattering, dual scattering, Kajiya-Kay, physical) for random
directions. Extreme values sit at the limits themselves, so a limit raised past what float32
kernels hold fails here.
"""

import math

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import usdhair
from usdhair.shading import artist, dual, kajiya, physical
from usdhair.usd import hair_schema, params
from usdhair.usd.validation import CHECKS, TimeSelection

from pxr import Gf, Usd, UsdGeom

N_CURVES = 2
LIMIT_CHECK = next(check for check in CHECKS if check.name == "usdhair:ParameterLimits")


def test_every_numeric_parameter_has_finite_hard_limits():
    for param in hair_schema.hair_params().values():
        if param.kind in ("float", "color"):
            assert param.has_hard_min and param.has_hard_max, param.name


@st.composite
def values(draw, param):
    """One value inside the hard limits, often exactly at one; widths stay above 0."""
    out = []
    for low, high in zip(param.hard_min, param.hard_max):
        inside = st.floats(
            float(low),
            float(high),
            exclude_min=bool(param.is_width and low == 0.0),
            allow_nan=False,
            width=32,
        )
        edges = [float(high)] if param.is_width and low == 0.0 else [float(low), float(high)]
        out.append(draw(st.one_of(st.sampled_from(edges), inside)))
    return Gf.Vec3f(*out) if param.kind == "color" else float(out[0])


@st.composite
def looks(draw):
    look = {}
    for name, param in hair_schema.hair_params().items():
        if param.kind in ("float", "color") and draw(st.booleans()):
            look[name] = draw(values(param))
        elif param.kind == "bool" and draw(st.booleans()):
            look[name] = draw(st.booleans())
    look["hair:model"] = draw(st.sampled_from(hair_schema.hair_params()["hair:model"].tokens))
    look["hair:physical:colorMode"] = draw(
        st.sampled_from(hair_schema.hair_params()["hair:physical:colorMode"].tokens)
    )
    return look


unit = st.tuples(*[st.floats(-1, 1, allow_nan=False)] * 3).filter(
    lambda v: 1e-3 < math.sqrt(sum(c * c for c in v))
)


def curves_with(look):
    stage = Usd.Stage.CreateInMemory()
    curves = UsdGeom.BasisCurves.Define(stage, "/hair")
    curves.CreateTypeAttr("linear")
    curves.CreateCurveVertexCountsAttr([2] * N_CURVES)
    curves.CreatePointsAttr([(i, 0, 0) for i in range(N_CURVES)] + [(i, 1, 0) for i in range(N_CURVES)])
    prim = curves.GetPrim()
    prim.ApplyAPI(usdhair.SCHEMA_NAME)
    for name, value in look.items():
        prim.GetAttribute(name).Set(value)
    return stage, prim


def finite_non_negative(a, what):
    a = np.asarray(a, np.float64)
    assert np.isfinite(a).all(), f"{what}: non-finite values"
    assert (a >= 0).all(), f"{what}: negative values (min {a.min()})"


@settings(
    max_examples=25,
    deadline=None,
    derandomize=True,
    database=None,
    suppress_health_check=[HealthCheck.too_slow],
)
@given(looks(), st.lists(st.tuples(unit, unit, unit), min_size=4, max_size=4), st.integers(0, 2**31))
def test_looks_validation_accepts_shade_finite_and_non_negative(look, directions, seed):
    stage, prim = curves_with(look)
    limit_errors = LIMIT_CHECK.run(LIMIT_CHECK, prim, TimeSelection())
    assert not limit_errors, [f.format() for f in limit_errors]
    p = params.read_curve_params(prim, None, N_CURVES)

    wi, wr, tangent = (np.array([d[k] for d in directions], np.float32) for k in range(3))
    row = (np.arange(len(directions)) % N_CURVES).astype(np.int32)
    finite_non_negative(
        artist.shade(wi, wr, tangent, row, p.single.astype(np.float64), seed), "artist single scattering"
    )
    finite_non_negative(kajiya.shade(wi, wr, tangent, row, p.kajiya.astype(np.float64), 0), "Kajiya-Kay")
    derived = physical.derive(p.physical.astype(np.float64))
    h = np.linspace(-0.9, 0.9, len(directions))
    finite_non_negative(physical.shade(wi, wr, tangent, h, row, derived), "physical")

    single, ms_single, ms = (a.astype(np.float64) for a in (p.single, p.ms_single, p.ms))
    sets, db, curve_set = dual.assign_sets(ms_single, ms)
    tables = dual.build_tables(sets, db, n_theta=9)  # coarse: finiteness, not accuracy, is tested
    k = len(directions)
    for log_tf, sigma2, direct in ((0.0, 0.0, 1.0), (-5.0, 0.3, 0.0), (-50.0, 5.0, 0.5)):
        f = dual.shade(
            wi,
            wr,
            tangent,
            row,
            single,
            ms_single,
            ms,
            curve_set,
            tables,
            np.full((k, 3), log_tf),
            np.full((k, 3), sigma2),
            np.full(k, direct),
            seed,
        )
        finite_non_negative(f, "dual scattering")
