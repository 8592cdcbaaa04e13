"""The ``usdhair`` command: argument parsing only; the work is in the modules it calls.

Exit codes: 0 success; 1 the stage has validation errors (nothing written) or a render
failed; 2 bad input (a file that will not open, a bad option). Errors are one line on
stderr, never a traceback.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import signal
import sys
import tempfile
import time


class UsageError(Exception):
    """A bad combination of options (exit code 2)."""


def _resolution(text):
    try:
        w, h = text.lower().split("x")
        w, h = int(w), int(h)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT, got {text!r}")
    if w < 1 or h < 1 or w * h > 64_000_000:
        raise argparse.ArgumentTypeError(f"resolution out of range: {text!r}")
    return w, h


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


def _header_int(value):
    """EXR header ints are 32-bit: larger values (a big seed) go in as text."""
    return value if -2**31 <= value < 2**31 else str(value)


def _aov_list(values):
    if not values:
        return None
    out = []
    for value in values:
        out.extend(v.strip() for v in value.split(",") if v.strip())
    return out


class _ProgressBar:
    """A one-line progress bar on a terminal; silent otherwise."""

    def __init__(self, stream):
        self.stream = stream
        self.start = time.perf_counter()

    def __call__(self, done, total):
        width = 30
        filled = int(width * done / total)
        elapsed = time.perf_counter() - self.start
        self.stream.write(f"\rrendering [{'#' * filled}{'.' * (width - filled)}] "
                          f"{done}/{total} samples {elapsed:6.1f}s")
        if done == total:
            self.stream.write("\n")
        self.stream.flush()


def _peak_memory_mb():
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # KiB on Linux


# The renderer's working space: USD colors are linear Rec.709 by convention. Names in
# OCIO's built-in configs first; a user $OCIO config without any falls back to its
# scene_linear role.
_WORKING_SPACES = ("Linear Rec.709 (sRGB)", "lin_rec709_scene", "lin_rec709", "Utility - Linear - sRGB")


def _working_space():
    from usdhair.rendering import output

    config = output.load_ocio_config()
    for name in _WORKING_SPACES:
        if config.getColorSpace(name) is not None:
            return name
    return None


def _known_aovs():
    from usdhair.rendering import film

    return film.COMPONENTS + (film.BEAUTY, film.DEPTH, film.ALPHA) + film.BEAUTY_ALIASES


def _check_aovs(aovs):
    if not aovs:
        return
    from usdhair.rendering import film

    known = _known_aovs()
    unknown = [a for a in aovs if a not in known]
    if unknown:
        raise UsageError(f"--aov: unknown AOV {unknown[0]!r} (component layers: {', '.join(film.COMPONENTS)}; "
                         "beauty and depth are always written)")


def _check_output_path(path, what="output"):
    """Fail before rendering when ``path`` cannot be written: not .exr, a directory, or a
    directory that cannot be created or written to."""
    from usdhair.errors import OutputError

    if what == "output" and os.path.splitext(path)[1].lower() != ".exr":
        raise OutputError("the output must be an .exr file (the PNG preview is written beside it)", file=path)
    if os.path.isdir(path):
        raise OutputError("is a directory", file=path)
    parent = os.path.dirname(os.path.abspath(path))
    while not os.path.exists(parent):  # the nearest ancestor that exists must take new files
        parent = os.path.dirname(parent)
    if not os.path.isdir(parent):
        raise OutputError(f"cannot create its directory: {parent!r} is a file", file=path)
    if not os.access(parent, os.W_OK | os.X_OK):
        raise OutputError(f"directory {parent!r} is not writable", file=path)


def _make_directory_for(path):
    from usdhair.errors import OutputError

    directory = os.path.dirname(os.path.abspath(path))
    try:
        os.makedirs(directory, exist_ok=True)
    except OSError as error:
        raise OutputError(f"cannot create directory {directory!r}: {error.strerror}", file=path) from None


def _check_checkpoint(args):
    """Checkpoint options: the path integrator only; a file that can be written; on
    --resume an existing file that loads as a checkpoint (else one line, before rendering)."""
    if args.integrator != "path":
        if args.checkpoint or args.resume or args.checkpoint_every or args.no_mis:
            raise UsageError("--checkpoint, --resume, --checkpoint-every and --no-mis need "
                             "--integrator path")
        return
    if args.resume and not args.checkpoint:
        raise UsageError("--resume needs --checkpoint PATH")
    if args.checkpoint_every and not args.checkpoint:
        raise UsageError("--checkpoint-every needs --checkpoint PATH")
    if not args.checkpoint:
        return
    _check_output_path(args.checkpoint, "checkpoint")
    if args.resume and not os.path.exists(args.checkpoint):
        print(f"usdhair: warning: {args.checkpoint}: no checkpoint yet; --resume starts from 0 samples",
              file=sys.stderr)
    elif args.resume:
        from usdhair.integrators import path as pathtrace
        from usdhair.errors import StageError

        try:
            pathtrace.load_checkpoint(args.checkpoint)
        except pathtrace.CheckpointError as error:  # say so before rendering, keep the file
            raise StageError(f"{error.reason}; cannot resume from it", file=args.checkpoint) from None
    _make_directory_for(args.checkpoint)


def _under_inactive_prim(stage, error) -> bool:
    """Deactivating a prim is how a missing asset is switched off: its arcs do not count."""
    try:
        path = error.rootSite.path.GetPrimPath()
    except AttributeError:
        return False
    while not path.isEmpty and path != path.absoluteRootPath:
        prim = stage.GetPrimAtPath(path)
        if prim and not prim.IsActive():
            return True
        path = path.GetParentPath()
    return False


def _check_composition(stage, path):
    """A sublayer or reference that did not load means missing content: refuse to render."""
    from usdhair.errors import StageError

    errors = list(stage.GetCompositionErrors()) if hasattr(stage, "GetCompositionErrors") else []
    errors = [error for error in errors if not _under_inactive_prim(stage, error)]
    if errors:
        first = " ".join(str(errors[0]).split())
        more = f" (and {len(errors) - 1} more)" if len(errors) > 1 else ""
        raise StageError(f"composition error: {first}{more}", file=path)


def _with_light_context(error, session):
    """A texture the light table could not read names only the image; add the stage, the
    light prim and the attribute that point at it."""
    from usdhair.errors import SceneError

    scene = getattr(session, "scene", None)
    if error.prim or scene is None:
        return error
    for light in scene.lights:
        if light.texture_file and error.file == light.texture_file:
            return SceneError(f"{light.texture_file}: {error.message}", file=scene.stage_path,
                              prim=light.prim_path, attribute="inputs:texture:file")
    return error


@contextlib.contextmanager
def _sigint_deferred():
    """Hold Ctrl-C for the block (the renames that publish the outputs); ``caught`` is
    true afterwards if one arrived."""
    caught = []
    if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:  # nohup, `&`: stays ignored
        yield caught
        return
    try:
        previous = signal.signal(signal.SIGINT, lambda *_: caught.append(True))
    except ValueError:  # not the main thread: nothing to defer
        yield caught
        return
    try:
        yield caught
    finally:
        signal.signal(signal.SIGINT, previous)


def _temporary_beside(path, suffix):
    fd, tmp = tempfile.mkstemp(prefix=f".{os.path.basename(path)}.", suffix=f".part{suffix}",
                               dir=os.path.dirname(os.path.abspath(path)))
    os.close(fd)
    return tmp


def _publish(pairs):
    """Rename each temporary over its target, all or none: the old targets are hard-linked
    aside first, and if a later rename fails the earlier ones are rolled back (an EXR
    never stays published beside the old PNG)."""
    from usdhair.errors import OutputError

    saved = []   # per target: (existed, hard-linked copy of the old file or None)
    try:
        for _tmp, target in pairs:
            backup = None
            existed = os.path.exists(target)
            if existed:
                backup = _temporary_beside(target, ".bak")
                os.remove(backup)
                try:
                    os.link(target, backup)
                except OSError:
                    backup = None   # no hard links here: this one cannot be rolled back
            saved.append((existed, backup))
        for k, (tmp, target) in enumerate(pairs):
            try:
                os.replace(tmp, target)
            except OSError as error:
                kept = True
                for (_, earlier), (existed, backup) in zip(pairs[:k], saved[:k]):
                    try:
                        if backup:
                            os.replace(backup, earlier)
                        elif not existed:
                            os.remove(earlier)
                        else:
                            kept = False
                    except OSError:
                        kept = False
                state = "nothing was published" if kept else "some files were already replaced"
                raise OutputError(f"cannot replace: {error.strerror} ({state})", file=target) from None
    finally:
        for _existed, backup in saved:
            if backup and os.path.exists(backup):
                os.remove(backup)


def _write_outputs(out_path, preview_path, images, metadata):
    """Write the EXR (and PNG preview) to temporaries, then rename them over the targets
    together with Ctrl-C held: a failure or an interrupt leaves the old files as they were.
    Returns True if a Ctrl-C arrived while the files were being published."""
    from usdhair.rendering import output
    from usdhair.errors import OutputError

    _make_directory_for(out_path)
    temporaries = []
    try:
        try:
            tmp_exr = _temporary_beside(out_path, ".exr")
            temporaries.append(tmp_exr)
            if preview_path:
                tmp_png = _temporary_beside(preview_path, ".png")
                temporaries.append(tmp_png)
        except OSError as error:
            raise OutputError(f"cannot create a file beside it: {error.strerror}", file=out_path) from None
        try:
            output.write_exr(tmp_exr, images, metadata)
        except output.OutputError as error:  # name the target, not the temporary
            raise OutputError(f"cannot write: {error.reason}", file=out_path) from None
        if preview_path:
            beauty = images["beauty"]
            try:
                output.write_preview(tmp_png, beauty[..., :3], alpha=beauty[..., 3],
                                     source_colorspace=_working_space())
            except output.OutputError as error:
                raise OutputError(f"cannot write: {error.reason}", file=preview_path) from None
        pairs = [(tmp_exr, out_path)] + ([(tmp_png, preview_path)] if preview_path else [])
        for _tmp, target in pairs:
            if os.path.isdir(target):
                raise OutputError("is a directory", file=target)
        with _sigint_deferred() as caught:
            _publish(pairs)
        return bool(caught)
    finally:
        for tmp in temporaries:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(tmp)


# -- pipeline (issue 11): frames, products, wedges and farms live in usdhair/pipeline --------
def cmd_render(args) -> int:
    from usdhair.pipeline import command

    return command.run(args)


def _add_pipeline_arguments(r):
    r.add_argument("-n", "--count", type=_positive_int,
                   help="husk form: render COUNT frames from -f START")
    r.add_argument("-i", "--increment", type=_finite_float, help="husk form: frame step (default 1)")
    r.add_argument("--skip-existing", action="store_true",
                   help="skip frames whose outputs exist and are complete EXRs")
    r.add_argument("-s", "--settings", metavar="PRIM", help="the RenderSettings prim to render")
    r.add_argument("--list-cameras", action="store_true", help="print the stage's cameras and exit")
    r.add_argument("--variant", action="append", metavar="SET=NAME",
                   help="select a variant on every prim with that variant set (repeatable)")
    r.add_argument("--workers", type=_positive_int,
                   help="render on a local Dask cluster of N worker processes (docs/farm.md)")
    r.add_argument("--scheduler", metavar="tcp://HOST:PORT",
                   help="render on the Dask cluster of this scheduler (docs/farm.md)")
    r.add_argument("--tiles", type=_positive_int, default=1,
                   help="split each frame into about N tiles, one farm task each (default 1)")
# -- end pipeline ------------------------------------------------------------------------------


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="usdhair", description="USD-native art-directable hair rendering")
    sub = parser.add_subparsers(dest="command", required=True)

    r = sub.add_parser("render", help="render a stage to EXR (+ PNG preview)")
    r.add_argument("stage", help="a USD stage (.usda/.usdc/.usdz)")
    r.add_argument("-o", "--output", help="EXR path (default: the render product name, else <stage>.exr)")
    r.add_argument("--camera", help="camera prim path (default: the render settings camera)")
    r.add_argument("--resolution", type=_resolution, help="WIDTHxHEIGHT (default: render settings)")
    r.add_argument("--spp", type=_positive_int, default=4, help="pixel samples (default 4)")
    r.add_argument("--seed", type=_seed, default=0, help="random seed; same seed, same image")
    r.add_argument("-f", "--frame", metavar="FRAMES",
                   help="frames to render: 12, 1-24, 1:24x2, 1,5,10 (default: the stage's "
                   "startTimeCode, else the default time); -o/productName then need $F4 or ####")
    r.add_argument("--aov", action="append", help="component layers to write (repeat or comma-separate)")
    r.add_argument("--curve-shape", choices=("round", "flat"), default="round",
                   help="trace hair as round tubes or flat ray-facing ribbons")
    r.add_argument("--shadows", choices=("ribbons", "exact", "vertex", "voxel"), default="ribbons",
                   help="how shadow paths through hair are computed (docs/shadows.md; default ribbons)")
    r.add_argument("--integrator", choices=("dual", "path"), default="dual",
                   help="dual: dual scattering (default); path: the path-traced reference")
    r.add_argument("--max-bounces", type=_positive_int, default=16,
                   help="path integrator: scattering events per path (default 16)")
    r.add_argument("--rr-start", type=_positive_int, default=3,
                   help="path integrator: events before Russian roulette starts (default 3)")
    r.add_argument("--no-mis", action="store_true",
                   help="path integrator: light sampling only, no multiple importance sampling "
                   "with the scattering function (MIS is on by default; docs/rendering.md)")
    r.add_argument("--checkpoint", help="path integrator: .npz film checkpoint to write (and resume from)")
    r.add_argument("--resume", action="store_true",
                   help="path integrator: continue from --checkpoint up to --spp samples")
    r.add_argument("--checkpoint-every", type=_non_negative_int, default=0,
                   help="path integrator: also write the checkpoint every N samples")
    r.add_argument("--skip-invalid", action="store_true",
                   help="render a stage with validation errors: skip invalid prims, clamp values")
    r.add_argument("--no-preview", action="store_true", help="do not write the PNG preview")
    r.add_argument("--json", action="store_true", help="print a machine-readable summary")
    r.add_argument("-q", "--quiet", action="store_true")
    _add_pipeline_arguments(r)
    r.set_defaults(func=cmd_render)

    # Listed for --help; main() hands their arguments to the modules themselves.
    sub.add_parser("validate", help="run the pipeline checks (usdhair validate --help)")
    sub.add_parser("groom", help="write a procedural groom stage (usdhair groom --help)")
    sub.add_parser("wedge", help="render attribute/variant wedges and a contact sheet (usdhair wedge --help)")
    return parser


def main(argv=None) -> int:
    from usdhair.errors import UsdHairError

    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    try:
        # validate and groom own their argument parsing (and --help).
        if argv and argv[0] == "validate":
            from usdhair.usd import validate

            return int(validate.main(argv[1:]) or 0)
        if argv and argv[0] == "groom":
            from usdhair import groom

            return int(groom.main(argv[1:]) or 0)
        if argv and argv[0] == "wedge":
            from usdhair.pipeline import command

            return int(command.wedge_main(argv[1:]) or 0)
        args = parser.parse_args(argv)
        return int(args.func(args) or 0)
    except (UsdHairError, UsageError) as error:
        print(f"usdhair: error: {error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("usdhair: interrupted; no image was written (existing outputs are untouched)", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
