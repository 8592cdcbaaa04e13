"""The BasisCurves validity table: which vertex counts a curve of each type, basis and wrap may have.

One table for the reader (``usdhair.usd.scene`` refuses such curves) and the validator
(``usdhair:CurveTopology`` reports them), so the two cannot disagree about a stage.
"""

from __future__ import annotations

import numpy as np


def valid_vertex_counts(counts: np.ndarray, curve_type: str, basis: str, wrap: str):
    """(mask of valid vertex counts, the rule in words), per UsdGeomBasisCurves' docs.

    Its validity table, with its '>' read as '>=' (its own example counts need that):
    linear nonperiodic n >= 2, linear periodic n >= 3; cubic nonperiodic
    (n - 4) % vstep == 0 with n >= 4; cubic periodic n % vstep == 0; pinned bspline and
    catmullRom n >= 2 (pinned bezier is nonperiodic); vstep is 3 for bezier, 1 otherwise.
    Every curve also needs n >= 2, one segment at least. The mask is None for a curve type
    this table does not know (the reader refuses the type itself).
    """
    counts = np.asarray(counts)
    if curve_type == "linear":
        if wrap == "periodic":
            return counts >= 3, "linear periodic curves need at least 3 vertices"
        return counts >= 2, "linear curves need at least 2 vertices"
    if curve_type != "cubic":
        return None, ""
    vstep = 3 if basis == "bezier" else 1
    if wrap == "periodic":
        rule = "a multiple of 3 vertices" if vstep == 3 else "at least 2 vertices"
        return (counts >= 2) & (counts % vstep == 0), f"periodic {basis} curves need {rule}"
    if wrap == "pinned" and vstep == 1:
        return counts >= 2, f"pinned {basis} curves need at least 2 vertices"
    if vstep == 3:
        return (
            (counts >= 4) & ((counts - 4) % 3 == 0),
            "nonperiodic bezier curves need 4 + 3k vertices (4, 7, 10, ...)",
        )
    return counts >= 4, f"nonperiodic {basis} curves need at least 4 vertices"
