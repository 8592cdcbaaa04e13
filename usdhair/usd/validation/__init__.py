"""Pipeline validation: UsdValidation validators for hair stages, and the ``validate`` report.

Importing this package registers every usdhair validator with USD's
``UsdValidation.ValidationRegistry`` under the keyword ``usdhair`` (names ``usdhair:*``), so
any USD tooling in the same process can run them::

    import usdhair.usd.validation
    from pxr import UsdValidation
    errors = UsdValidation.ValidationContext(keywords=["usdhair"]).Validate(stage)

The renderer calls :func:`check_stage` on what it is about to render; the command
``usdhair validate`` is :func:`main`. docs/validation.md lists every check.

Modules: ``findings`` (the records and where an opinion lives), ``values`` (the hair
parameters a check reads), ``checks`` (one function per check), ``fixers``, ``registry``
(``CHECKS``, registration, ``check_stage``), ``variants`` (every combination of variant
selections, for ``--all-variants``) and ``cli``.
"""

from usdhair.usd.hair_schema import hair_params
from usdhair.usd.validation.checks import FORWARD_FRACTION_WARN, Check
from usdhair.usd.validation.cli import main
from usdhair.usd.validation.findings import KEYWORD, SEVERITIES, Finding, TimeSelection, findings_from_errors
from usdhair.usd.validation.fixers import CLAMP_FIXER, REMOVE_API_FIXER
from usdhair.usd.validation.registry import (
    CHECKS,
    PLUGIN_NAME,
    AppliedFix,
    apply_fixes,
    check_stage,
    plug_info_validators,
    prims_to_skip,
    summarize,
    usdhair_validators,
)

__all__ = [
    "CHECKS",
    "CLAMP_FIXER",
    "FORWARD_FRACTION_WARN",
    "KEYWORD",
    "PLUGIN_NAME",
    "REMOVE_API_FIXER",
    "SEVERITIES",
    "AppliedFix",
    "Check",
    "Finding",
    "TimeSelection",
    "apply_fixes",
    "check_stage",
    "findings_from_errors",
    "hair_params",
    "main",
    "plug_info_validators",
    "prims_to_skip",
    "summarize",
    "usdhair_validators",
]
