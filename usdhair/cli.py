"""The ``usdhair`` command: argument parsing only; the work is in the modules it calls.

Exit codes: 0 success; 1 the stage has validation errors (nothing written) or a render
failed (its files could not be written: a full disk, a size limit); 2 bad input (a file
that will not open, a bad option, an output that cannot be written); 128 + N a signal N
(130: Ctrl-C). Errors are one line on stderr, never a traceback.
"""

from __future__ import annotations

import argparse
import math
import sys

from usdhair.errors import UsageError

_MAX_PIXELS = 64_000_000


def _add_ms_arguments(parser):
    from usdhair.rendering.options import DEFAULT_MS, MS_METHODS

    parser.add_argument(
        "--ms",
        choices=MS_METHODS,
        default=DEFAULT_MS,
        help="artist multiple-scattering estimator of the default integrator (docs/multiple_scattering.md; "
        f"default {DEFAULT_MS}; dual: dual scattering, the fast preview)",
    )
    parser.add_argument(
        "--ms-photons",
        type=_non_negative_int,
        default=0,
        metavar="N",
        help="photons per light: --ms photons per frame (0: 6 per pixel, 20000-300000), splat per pass "
        "(0: one per pixel)",
    )


def _resolution(text):
    try:
        w, h = text.lower().split("x")
        w, h = int(w), int(h)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT, got {text!r}") from None
    if w < 1 or h < 1 or w * h > _MAX_PIXELS:
        raise argparse.ArgumentTypeError(f"resolution out of range: {text!r}")
    return w, h


def _res_pair(values):
    """``--res W H`` (husk's spelling) as a (W, H) pair, with --resolution's limits."""
    try:
        w, h = int(values[0]), int(values[1])
    except ValueError:
        raise UsageError(f"--res: expected two whole numbers, got {' '.join(values)!r}") from None
    if w < 1 or h < 1 or w * h > _MAX_PIXELS:
        raise UsageError(f"--res: resolution out of range: {w} {h}")
    return w, h


def _threads(text):
    import numba

    value = _positive_int(text)
    if value > numba.config.NUMBA_NUM_THREADS:
        raise argparse.ArgumentTypeError(
            f"at most {numba.config.NUMBA_NUM_THREADS} on this machine (numba's thread pool), got {value}"
        )
    return value


_VERBOSITY = range(0, 3)


def _verbosity(text):
    value = int(text)
    if value not in _VERBOSITY:
        raise argparse.ArgumentTypeError(f"must be 0, 1 or 2, got {value}")
    return value


def _positive_int(text):
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError("must be at least 1")
    return value


def _non_negative_int(text):
    value = int(text)
    if value < 0:
        raise argparse.ArgumentTypeError("must be at least 0")
    return value


_MAX_SEED = 2**63 - 1  # numpy seeds any non-negative int; keep it to one int64


def _seed(text):
    value = int(text)
    if not 0 <= value <= _MAX_SEED:
        raise argparse.ArgumentTypeError(f"must be between 0 and {_MAX_SEED}")
    return value


def _finite_float(text):
    value = float(text)
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"must be a finite number, got {text!r}")
    return value


def _settle_options(args):
    """Options that depend on each other: -q / -v, --res / --resolution. Bad combinations
    are a UsageError before anything is read."""
    if args.quiet and args.verbose not in (None, 0):
        raise UsageError("-q and -v/--verbose disagree; give one of them")
    args.verbose = 0 if args.quiet else (1 if args.verbose is None else args.verbose)
    args.quiet = args.verbose == 0
    if args.res is not None:
        if args.resolution is not None:
            raise UsageError("give --resolution WxH or --res W H, not both")
        args.resolution = _res_pair(args.res)


def cmd_render(args) -> int:
    from usdhair import numba_cache
    from usdhair.pipeline import command

    _settle_options(args)
    if not args.quiet:
        numba_cache.first_run_notice(sys.stderr)
    return command.run(args)


_OUTPUTS_UNDER_HELP = (
    "refuse, before rendering, any output (RenderProduct, -o, --checkpoint, PNG preview) that "
    "would land outside DIR once '..' and symlinks are resolved (default: $USDHAIR_OUTPUTS_UNDER; "
    "the flag wins)"
)


def _add_threads_argument(parser):
    parser.add_argument(
        "-j",
        "--threads",
        type=_threads,
        help="threads for the numba kernels and Embree's BVH builds, here and in every farm task "
        "(default: every core)",
    )


def _add_pipeline_arguments(r):
    r.add_argument("-n", "--count", type=_positive_int, help="husk form: render COUNT frames from -f START")
    r.add_argument("-i", "--increment", type=_finite_float, help="husk form: frame step (default 1)")
    r.add_argument(
        "--skip-existing", action="store_true", help="skip frames whose outputs exist and are complete EXRs"
    )
    r.add_argument("-s", "--settings", metavar="PRIM", help="the RenderSettings prim to render")
    r.add_argument("--list-cameras", action="store_true", help="print the stage's cameras and exit")
    r.add_argument(
        "--variant",
        action="append",
        metavar="SET=NAME",
        help="select a variant on every prim with that variant set (repeatable)",
    )
    r.add_argument("--outputs-under", metavar="DIR", help=_OUTPUTS_UNDER_HELP)
    r.add_argument(
        "--workers",
        type=_positive_int,
        help="render on a local Dask cluster of N worker processes (docs/farm.md)",
    )
    r.add_argument(
        "--scheduler",
        metavar="tcp://HOST:PORT",
        help="render on the Dask cluster of this scheduler (docs/farm.md)",
    )
    r.add_argument(
        "--tiles",
        type=_positive_int,
        default=1,
        help="split each frame into about N tiles, one farm task each (default 1)",
    )


def wedge_parser():
    """``usdhair wedge``'s arguments (``pipeline.command.wedge_main`` runs it)."""
    p = argparse.ArgumentParser(
        prog="usdhair wedge",
        description="render a stage once per combination of attribute "
        "values (through a session layer; the files are not edited), "
        "one EXR each and a labelled contact sheet",
    )
    p.add_argument("stage", help="a USD stage")
    p.add_argument(
        "--set",
        action="append",
        required=True,
        metavar="ATTR=v1,v2",
        help="attribute values to wedge (repeatable; vectors as 'r g b')",
    )
    p.add_argument("--prim", help="the prim ATTR names belong to (default: every prim that has it)")
    p.add_argument("--zip", action="store_true", help="pair the k-th values instead of all combinations")
    p.add_argument("--variant", action="append", metavar="SET=NAME", help="select a variant first")
    p.add_argument("-s", "--settings", metavar="PRIM", help="the RenderSettings prim to render")
    p.add_argument(
        "-o", "--output-dir", help="directory of the wedge EXRs and contact.png (default: <stage>_wedge)"
    )
    p.add_argument("--camera")
    p.add_argument("--resolution", type=_resolution)
    p.add_argument("--spp", type=_positive_int, default=4)
    p.add_argument("--seed", type=_seed, default=0)
    p.add_argument("-f", "--frame", type=_finite_float, help="one time code (default: startTimeCode)")
    p.add_argument("--shadows", choices=("ribbons", "exact", "vertex", "voxel"), default="ribbons")
    _add_ms_arguments(p)
    p.add_argument("--curve-shape", choices=("round", "flat"), default="round")
    p.add_argument("--skip-invalid", action="store_true")
    p.add_argument("--workers", type=_positive_int, help="render on a local Dask cluster (docs/farm.md)")
    p.add_argument(
        "--scheduler", metavar="tcp://HOST:PORT", help="render on this Dask cluster (docs/farm.md)"
    )
    p.add_argument("--tiles", type=_positive_int, default=1, help="split each wedge into about N tiles")
    _add_threads_argument(p)
    p.add_argument(
        "--outputs-under",
        metavar="DIR",
        help="refuse to write outside DIR (default: $USDHAIR_OUTPUTS_UNDER; the flag wins)",
    )
    p.add_argument("-q", "--quiet", action="store_true")
    return p


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="usdhair", description="USD-native art-directable hair rendering")
    parser.add_argument("--version", action="version", version=f"usdhair {_version()}")
    sub = parser.add_subparsers(dest="command", required=True)

    r = sub.add_parser("render", help="render a stage to EXR (+ PNG preview)")
    r.add_argument("stage", help="a USD stage (.usda/.usdc/.usdz)")
    r.add_argument(
        "-o",
        "--output",
        help="EXR path (default: each RenderProduct's productName, a relative one under the "
        "stage's folder; else <stage>.exr); "
        "$F, $F2...$F9 and #### become the --frame number, zero-padded",
    )
    r.add_argument("--camera", help="camera prim path (default: the render settings camera)")
    r.add_argument("--resolution", type=_resolution, help="WIDTHxHEIGHT (default: render settings)")
    r.add_argument("--res", nargs=2, metavar=("W", "H"), help="the resolution as two numbers (husk's form)")
    r.add_argument("--spp", type=_positive_int, default=4, help="pixel samples (default 4)")
    r.add_argument("--seed", type=_seed, default=0, help="random seed; same seed, same image")
    r.add_argument(
        "-f",
        "--frame",
        metavar="FRAMES",
        help="frames to render: 12, 1-24, 1:24x2, 1,5,10 (default: the stage's "
        "startTimeCode, else the default time); -o/productName then need $F4 or ####",
    )
    r.add_argument("--aov", action="append", help="component layers to write (repeat or comma-separate)")
    r.add_argument(
        "--curve-shape",
        choices=("round", "flat"),
        default="round",
        help="trace hair as round tubes or flat ray-facing ribbons",
    )
    r.add_argument(
        "--shadows",
        choices=("ribbons", "exact", "vertex", "voxel"),
        default="ribbons",
        help="how shadow paths through hair are computed (docs/shadows.md; default ribbons)",
    )
    _add_ms_arguments(r)
    r.add_argument(
        "--integrator",
        choices=("dual", "path"),
        default="dual",
        help=(
            "dual: the default integrator (direct light traced, multiple scattering by --ms); "
            "path: the path-traced reference"
        ),
    )
    r.add_argument(
        "--max-bounces",
        type=_positive_int,
        default=16,
        help="path integrator: scattering events per path (default 16)",
    )
    r.add_argument(
        "--rr-start",
        type=_positive_int,
        default=3,
        help="path integrator: events before Russian roulette starts (default 3)",
    )
    r.add_argument(
        "--no-mis",
        action="store_true",
        help="path integrator: light sampling only, no multiple importance sampling "
        "with the scattering function (MIS is on by default; docs/rendering.md)",
    )
    r.add_argument("--checkpoint", help="path integrator: .npz film checkpoint to write (and resume from)")
    r.add_argument(
        "--resume",
        action="store_true",
        help="path integrator: continue from --checkpoint up to --spp samples",
    )
    r.add_argument(
        "--checkpoint-every",
        type=_non_negative_int,
        default=0,
        help="path integrator: also write the checkpoint every N samples",
    )
    r.add_argument(
        "--skip-invalid",
        action="store_true",
        help="render a stage with validation errors: skip invalid prims, clamp values",
    )
    r.add_argument("--no-preview", action="store_true", help="do not write the PNG preview")
    r.add_argument("--json", action="store_true", help="print a machine-readable summary")
    _add_threads_argument(r)
    r.add_argument(
        "-v",
        "--verbose",
        type=_verbosity,
        metavar="LEVEL",
        help="0: errors and warnings only; 1: also progress (a bar on a terminal, a line "
        "every 10 s otherwise) and the summary line (default); 2: also the settings first",
    )
    r.add_argument("-q", "--quiet", action="store_true", help="the same as -v 0")
    _add_pipeline_arguments(r)
    r.set_defaults(func=cmd_render)

    # Listed for --help; main() hands their arguments to the modules themselves.
    sub.add_parser("validate", help="run the pipeline checks (usdhair validate --help)")
    sub.add_parser("groom", help="write a procedural groom stage (usdhair groom --help)")
    sub.add_parser("wedge", help="render attribute/variant wedges and a contact sheet (usdhair wedge --help)")
    sub.add_parser("lookdev", help="look-dev a stage in the browser (usdhair lookdev --help)")
    sub.add_parser("turntable", help="render a 360-degree turntable (usdhair turntable --help)")
    return parser


def _version():
    from usdhair import __version__

    return __version__


def main(argv=None) -> int:
    from usdhair.errors import UsdHairError
    from usdhair.rendering.publish import Interrupted, WriteFailed

    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    try:
        # validate, groom, wedge, lookdev and turntable own their argument parsing (and --help).
        if argv and argv[0] == "validate":
            from usdhair.usd import validation

            return int(validation.main(argv[1:]) or 0)
        if argv and argv[0] == "groom":
            from usdhair import groom

            return int(groom.main(argv[1:]) or 0)
        if argv and argv[0] == "wedge":
            from usdhair.pipeline import command

            return int(command.wedge_main(wedge_parser().parse_args(argv[1:])) or 0)
        if argv and argv[0] in ("lookdev", "turntable"):
            from usdhair.lookdev import commands

            run = commands.lookdev_main if argv[0] == "lookdev" else commands.turntable_main
            return int(run(argv[1:]) or 0)
        args = parser.parse_args(argv)
        return int(args.func(args) or 0)
    except WriteFailed as error:  # the render finished; writing it failed (full disk...)
        print(f"usdhair: error: {error}", file=sys.stderr)
        return 1
    except (UsdHairError, UsageError) as error:
        print(f"usdhair: error: {error}", file=sys.stderr)
        return 2
    except Interrupted as interrupted:  # a signal while a file was being written
        print(f"usdhair: interrupted; no image was written; {interrupted.state}", file=sys.stderr)
        return interrupted.exit_code
    except KeyboardInterrupt:
        print("usdhair: interrupted; no image was written (existing outputs are untouched)", file=sys.stderr)
        return 130
    except Exception:
        from usdhair.pipeline.interrupts import CTRL_C

        if not CTRL_C.caught:
            raise
        # A library turned the Ctrl-C into another error (see pipeline/interrupts.py).
        print("usdhair: interrupted; no image was written (existing outputs are untouched)", file=sys.stderr)
        return 130
    finally:
        from usdhair.pipeline.interrupts import CTRL_C

        CTRL_C.release()  # a library caller gets Python's own SIGINT handler back
        CTRL_C.forget()


if __name__ == "__main__":
    sys.exit(main())
