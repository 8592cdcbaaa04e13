"""``usdhair validate``: argument parsing and the report; the checks live in the registry."""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from collections.abc import Sequence

from usdhair.errors import StageError
from usdhair.usd.scene import open_stage, quiet_usd_stderr, tf_error_reason
from usdhair.usd.validation import variants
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
    from usdhair.rendering.options import DEFAULT_MS, MS_METHODS

    parser.add_argument(
        "--ms",
        choices=MS_METHODS,
        default=DEFAULT_MS,
        help=f"the multiple-scattering estimator the renders will use (default {DEFAULT_MS}); "
        "dual adds dual scattering's forward-fraction warning",
    )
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
    parser.add_argument(
        "--all-variants",
        action="store_true",
        help="validate every combination of the stage's variant selections (each through "
        "the session layer; the files are not edited), at most --max-combinations of them",
    )
    parser.add_argument(
        "--max-combinations",
        type=_positive_int,
        default=variants.MAX_COMBINATIONS,
        metavar="N",
        help=f"with --all-variants: validate at most N combinations (default {variants.MAX_COMBINATIONS})",
    )
    return parser


def _positive_int(text):
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError("must be at least 1")
    return value


def main(argv: Sequence[str] | None = None) -> int:
    """``usdhair validate stage.usda [--json] [--fix] [--frame F] [--outside-assets LEVEL]
    [--all-variants [--max-combinations N]]``.

    Exit status: 0 no errors (warnings allowed), 1 errors, 2 the stage cannot be opened.
    """
    try:
        args = _parser().parse_args(argv)
    except SystemExit as exit_:
        return int(exit_.code or 0)
    if args.all_variants and args.fix:
        print(
            "error: --fix saves the root layer; it cannot fix every variant: give one of them",
            file=sys.stderr,
        )
        return 2
    try:
        stage = open_stage(args.stage, exit_code=2)
    except StageError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if args.all_variants:
        return _all_variants(args, stage)
    fixed = []
    try:
        # USD's C++ warnings (e.g. unresolved assets) go to stderr; they are findings here.
        with quiet_usd_stderr():
            if args.fix:
                fixed = apply_fixes(stage, args.frame)
            findings = check_stage(
                stage, time=args.frame, asset_severity=args.outside_assets, ms_estimator=args.ms
            )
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
        _note_stock_errors(findings)
        print(
            f"{args.stage}: {summary['errors']} error(s), {summary['warnings']} "
            f"warning(s), {summary['info']} info" + (f", {len(fixed)} fixed" if args.fix else "")
        )
    return 1 if summary["errors"] else 0


def _note_stock_errors(findings) -> None:
    stock_errors = sum(f.severity == "error" and not f.validator.startswith(KEYWORD + ":") for f in findings)
    if stock_errors:
        print(
            f"note: {stock_errors} error(s) come from USD's own validators, which usdhair "
            'render does not run (docs/validation.md, "What a render checks")'
        )


def _all_variants(args, stage) -> int:
    """``--all-variants``: the checks once per variant combination, each finding prefixed
    with its combination (``[look=red shape=long]``); exit 1 if any combination has errors."""
    combinations = variants.Combinations(stage, args.max_combinations)
    results = []
    try:
        with quiet_usd_stderr():
            for selection in combinations:
                findings = check_stage(
                    stage, time=args.frame, asset_severity=args.outside_assets, ms_estimator=args.ms
                )
                results.append((selection, findings))
    except Tf.ErrorException as exc:
        print(f"error: {args.stage}: {tf_error_reason(exc)}", file=sys.stderr)
        return 2
    every = [finding for _, findings in results for finding in findings]
    summary = summarize(every)
    failing = sum(any(f.severity == "error" for f in findings) for _, findings in results)
    if args.json:
        report = {
            "stage": args.stage,
            "combinations": [
                {
                    "variants": [{"prim": p, "set": s, "variant": v} for p, s, v in selection],
                    "label": variants.label(selection),
                    "findings": [f.to_dict() for f in findings],
                    "summary": summarize(findings),
                }
                for selection, findings in results
            ],
            "summary": {**summary, "combinations": len(results), "failing": failing},
            "capped": combinations.capped,
            "limit": args.max_combinations,
        }
        print(json.dumps(report, indent=2))
        return 1 if summary["errors"] else 0
    for selection, findings in results:
        prefix = variants.label(selection)
        for finding in findings:
            print(f"{prefix} {finding.format()}")
        counts = summarize(findings)
        print(f"{prefix} {counts['errors']} error(s), {counts['warnings']} warning(s), {counts['info']} info")
    _note_stock_errors(every)
    if len(results) == 1 and not results[0][0]:
        print(f"note: {args.stage} has no variant sets; validated its one composition")
    if combinations.capped:
        at_least = max(combinations.visible_total(), len(results) + 1)
        print(
            f"note: validated the first {len(results)} variant combinations only (--max-combinations "
            f"{args.max_combinations}); the stage has at least {at_least}"
        )
    print(
        f"{args.stage}: {len(results)} variant combination(s), {failing} with errors: "
        f"{summary['errors']} error(s), {summary['warnings']} warning(s), {summary['info']} info"
    )
    return 1 if summary["errors"] else 0
