"""``usdhair validate``: argument parsing and the report; the checks live in the registry."""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from collections.abc import Sequence

from usdhair.errors import StageError
from usdhair.usd.scene import open_stage, quiet_usd_stderr, tf_error_reason
from usdhair.usd.validation.findings import KEYWORD, SEVERITIES
from usdhair.usd.validation.registry import apply_fixes, check_stage, summarize

from pxr import Tf


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="usdhair validate",
        description="Check a stage for problems that would stop usdhair rendering it or make "
        "it render wrong: usdhair's validators plus every stock USD validator.",
    )
    parser.add_argument("stage", help="USD file to check")
    parser.add_argument(
        "--json", action="store_true", help="print a JSON object {findings, summary[, fixed]}"
    )
    parser.add_argument(
        "--fix",
        action="store_true",
        help="apply the unambiguous fixes (clamp to hard limits, remove "
        "HairShadingAPI from non-curves) and save the root layer",
    )
    parser.add_argument(
        "--frame",
        type=float,
        default=None,
        help="check values at this frame only (default: every time sample)",
    )
    parser.add_argument(
        "--outside-assets",
        choices=SEVERITIES,
        default="warning",
        help="severity of sublayers, references and payloads that leave the "
        "stage's folder tree (default: warning)",
    )
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """``usdhair validate stage.usda [--json] [--fix] [--frame F] [--outside-assets LEVEL]``.

    Exit status: 0 no errors (warnings allowed), 1 errors, 2 the stage cannot be opened.
    """
    try:
        args = _parser().parse_args(argv)
    except SystemExit as exit_:
        return int(exit_.code or 0)
    try:
        stage = open_stage(args.stage, exit_code=2)
    except StageError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    fixed = []
    try:
        # USD's C++ warnings (e.g. unresolved assets) go to stderr; they are findings here.
        with quiet_usd_stderr():
            if args.fix:
                fixed = apply_fixes(stage, args.frame)
            findings = check_stage(stage, time=args.frame, asset_severity=args.outside_assets)
    except Tf.ErrorException as exc:  # e.g. the fixed layer could not be saved
        print(f"error: {args.stage}: {tf_error_reason(exc)}", file=sys.stderr)
        return 2
    summary = summarize(findings)
    if args.json:
        report = {"stage": args.stage, "findings": [f.to_dict() for f in findings], "summary": summary}
        if args.fix:
            report["fixed"] = [dataclasses.asdict(fix) for fix in fixed]
        print(json.dumps(report, indent=2))
    else:
        for fix in fixed:
            print(fix.format())
        for finding in findings:
            print(finding.format())
        stock_errors = sum(
            f.severity == "error" and not f.validator.startswith(KEYWORD + ":") for f in findings
        )
        if stock_errors:
            print(
                f"note: {stock_errors} error(s) come from USD's own validators, which usdhair "
                'render does not run (docs/validation.md, "What a render checks")'
            )
        print(
            f"{args.stage}: {summary['errors']} error(s), {summary['warnings']} "
            f"warning(s), {summary['info']} info" + (f", {len(fixed)} fixed" if args.fix else "")
        )
    return 1 if summary["errors"] else 0
