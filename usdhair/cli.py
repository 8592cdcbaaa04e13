"""The ``usdhair`` command: argument parsing only; the work is in the modules it calls.

Exit codes: 0 success; 1 the stage has validation errors (nothing written) or a render
failed (its files could not be written: a full disk, a size limit); 2 bad input (a file
that will not open, a bad option, an output that cannot be written); 128 + N a signal N
(130: Ctrl-C). Errors are one line on stderr, never a traceback.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import signal
import sys
import time


class UsageError(Exception):
    """A bad combination of options (exit code 2)."""


_MAX_PIXELS = 64_000_000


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
            f"at most {numba.config.NUMBA_NUM_THREADS} on this machine (numba's thread pool), got {value}")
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
    """A one-line progress bar, redrawn after every pass (for a terminal)."""

    def __init__(self, stream):
        self.stream = stream
        self.start = time.perf_counter()

    def __call__(self, done, total):
        if done == 0:  # the first pass starts: time (and the ETA) from here
            self.start = time.perf_counter()
        width = 30
        filled = int(width * done / total)
        elapsed = time.perf_counter() - self.start
        self.stream.write(f"\rrendering [{'#' * filled}{'.' * (width - filled)}] "
                          f"{done}/{total} samples {elapsed:6.1f}s{_eta(elapsed, done, total):<18}")
        if done == total:
            self.stream.write("\n")
        self.stream.flush()


class _ProgressLines:
    """Plain progress lines for a log file or a farm's capture (no terminal): one before
    the first pass, then one every ``period`` seconds at most."""

    def __init__(self, stream, period=10.0):
        self.stream = stream
        self.period = period
        self.start = time.perf_counter()
        self.last = None

    def __call__(self, done, total):
        now = time.perf_counter()
        if done == 0:  # the first pass starts: time (and the ETA) from here
            self.start = now
        if self.last is not None and now - self.last < self.period and done != 0:
            return
        self.last = now
        elapsed = now - self.start
        state = "starting" if done == 0 else f"{elapsed:.1f} s elapsed{_eta(elapsed, done, total)}"
        self.stream.write(f"usdhair: {done}/{total} samples, {state}\n")
        self.stream.flush()


def _eta(elapsed, done, total):
    if done == 0 or done == total:
        return ""
    return f", ETA {elapsed / done * (total - done):.1f} s"


def _progress_for(args):
    """A bar on a terminal, plain periodic lines otherwise; none for -v 0 or --json."""
    if args.json or args.verbose == 0:
        return None
    return _ProgressBar(sys.stderr) if sys.stderr.isatty() else _ProgressLines(sys.stderr)


_FRAME_TOKEN = re.compile(r"\$F([1-9]?)|#+")


def _expand_frame_tokens(name, frame):
    """husk's ``$F``, ``$F2``...``$F9`` and usdrecord's ``####`` in an output name: the
    frame number, zero-padded to the digit or the number of #."""
    if not _FRAME_TOKEN.search(name):
        return name
    if frame is None:
        raise UsageError(f"{name}: the name has a frame token ($F, $F4, ####); give --frame")
    if frame != int(frame):
        raise UsageError(f"{name}: a frame token needs a whole frame number, got --frame {frame:g}")

    def digits(match):
        pad = len(match.group(0)) if match.group(0).startswith("#") else int(match.group(1) or 1)
        return f"{int(frame):0{pad}d}"

    return _FRAME_TOKEN.sub(digits, name)


class _CtrlC:
    """A Ctrl-C that cannot be lost. USD swallows a KeyboardInterrupt raised while its C++
    imports a Python module (``pxr.UsdShade`` as a stage opens: the render then ran on);
    the handler remembers it and :meth:`check` raises it again at the next safe point.
    Disarmed before publishing, whose own guard takes over (rendering/publish.py)."""

    def __init__(self):
        self.caught = False
        self.previous = None

    def arm(self):
        self.caught = False
        try:
            if signal.getsignal(signal.SIGINT) is signal.default_int_handler:  # not ignored
                self.previous = signal.signal(signal.SIGINT, self._handle)
        except ValueError:  # not the main thread
            pass

    def _handle(self, signum, frame):
        self.caught = True
        raise KeyboardInterrupt

    def check(self):
        if self.caught:
            raise KeyboardInterrupt

    def release(self):
        if self.previous is not None:
            signal.signal(signal.SIGINT, self.previous)
            self.previous = None

    def disarm(self):
        self.release()
        self.check()


_CTRL_C = _CtrlC()


def _peak_memory_mb():
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # KiB on Linux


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
    from usdhair.rendering import publish

    publish.check_target(args.checkpoint)
    if args.resume and not os.path.exists(args.checkpoint):
        print(f"usdhair: warning: {args.checkpoint}: no checkpoint yet; --resume starts from 0 samples",
              file=sys.stderr)
    elif args.resume:
        from usdhair.errors import StageError
        from usdhair.integrators import checkpoint

        try:
            checkpoint.load_checkpoint(args.checkpoint)
        except checkpoint.CheckpointError as error:  # say so before rendering, keep the file
            raise StageError(f"{error.reason}; cannot resume from it", file=args.checkpoint) from None
    publish.make_directory_for(args.checkpoint)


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


def _check_outputs(out_path, preview, checkpoint):
    """Before rendering: the EXR, its preview and the checkpoint can be published, and
    the checkpoint is none of the images (it would replace one of them)."""
    from usdhair.rendering import publish

    publish.check_target(out_path, suffixes=(".exr",))
    if preview and os.path.isdir(preview):
        raise publish.OutputError(preview, "it is a directory")
    if checkpoint:
        publish.refuse_inputs(checkpoint, [out_path, preview], "checkpoint")


def _check_inputs_kept(stage, scene, targets):
    """No output of this render may be one of its inputs: the stage's layers (root,
    sublayers, references) and the textures its lights read."""
    from usdhair.rendering import publish

    inputs = [layer.realPath for layer in stage.GetUsedLayers() if layer.realPath]
    inputs += [light.texture_file for light in scene.lights if light.texture_file]
    for what, path in targets:
        if path:
            publish.refuse_inputs(path, inputs, what)


def _publish_outputs(out_path, preview, images, metadata):
    """The EXR and its PNG preview, published together (rendering/publish.py): a failure or
    a signal leaves the old pair as it was. Returns publish.Published."""
    from usdhair.rendering import output, publish

    publish.make_directory_for(out_path)
    files = [output.exr_file(out_path, images, metadata)]
    if preview:
        beauty = images["beauty"]
        files.append(output.preview_file(preview, beauty[..., :3], alpha=beauty[..., 3],
                                         source_colorspace=output.working_space()))
    return publish.publish_files(files)


def _default_output(stage_path, scene_settings):
    products = scene_settings.products if scene_settings is not None else []
    for _path, name, _vars in products:
        if name and str(name).lower().endswith(".exr"):
            return str(name)
    base = os.path.splitext(os.path.basename(stage_path))[0]
    return base + ".exr"


def _preview_of(out_path, args):
    return None if args.no_preview else os.path.splitext(out_path)[0] + ".png"


def _settle_options(args):
    """Options that depend on each other: -q / -v, --res / --resolution, --threads,
    frame tokens in -o. Bad combinations are a UsageError before anything is read."""
    if args.quiet and args.verbose not in (None, 0):
        raise UsageError("-q and -v/--verbose disagree; give one of them")
    args.verbose = 0 if args.quiet else (1 if args.verbose is None else args.verbose)
    if args.res is not None:
        if args.resolution is not None:
            raise UsageError("give --resolution WxH or --res W H, not both")
        args.resolution = _res_pair(args.res)
    if args.output:
        args.output = _expand_frame_tokens(args.output, args.frame)
    if args.threads:
        import numba

        numba.set_num_threads(args.threads)


def _print_settings(args, session, out_path):
    scene = session.scene
    width, height = args.resolution or scene.settings.resolution
    print(f"usdhair: rendering {args.stage} to {out_path}: {width}x{height}, {args.spp} spp, "
          f"integrator {args.integrator}, shadows {args.shadows}, seed {args.seed}, "
          f"{args.threads or 'all'} threads", file=sys.stderr)


def cmd_render(args) -> int:
    from usdhair.errors import SceneError, ValidationFailed
    from usdhair.rendering.options import RenderOptions, Stats
    from usdhair.rendering.session import RenderSession
    from usdhair.usd.scene import open_stage

    t0 = time.perf_counter()
    # Everything that can be checked before rendering is: a bad option or output path
    # must not cost a render (and must never touch an existing output).
    _settle_options(args)
    aovs = _aov_list(args.aov)
    _check_aovs(aovs)
    if args.output:
        _check_outputs(args.output, _preview_of(args.output, args), args.checkpoint)
    _check_checkpoint(args)
    _CTRL_C.arm()
    stage = open_stage(args.stage)
    _CTRL_C.check()
    _check_composition(stage, args.stage)
    shown = _progress_for(args)

    def progress(done, total):  # after every pass: a safe point for a swallowed Ctrl-C
        _CTRL_C.check()
        if shown:
            shown(done, total)

    options = RenderOptions(spp=args.spp, seed=args.seed, resolution=args.resolution,
                            camera=args.camera, aovs=aovs, time=args.frame,
                            curve_shape=args.curve_shape, skip_invalid=args.skip_invalid,
                            shadows=args.shadows, ms=args.ms,
                            progress=progress)
    session = RenderSession(stage, options)
    try:
        # Read the scene first: the output may come from the stage's RenderProduct, and
        # no output may replace one of the render's inputs. Checked before rendering.
        early = Stats()
        session.sync(early)
        out_path = args.output or _expand_frame_tokens(_default_output(args.stage, session.scene.settings),
                                                       args.frame)
        preview = _preview_of(out_path, args)
        if not args.output:
            _check_outputs(out_path, preview, args.checkpoint)
        _check_inputs_kept(stage, session.scene, [("output", out_path), ("preview", preview),
                                                  ("checkpoint", args.checkpoint)])
        if args.verbose >= 2:
            _print_settings(args, session, out_path)
        progress(0, args.spp)
        if args.integrator == "path":
            from usdhair.integrators import path as pathtrace

            result = session.render(
                pathtrace.PathIntegrator(pathtrace.PathOptions(max_bounces=args.max_bounces,
                                                               rr_start=args.rr_start, mis=not args.no_mis)),
                spp=args.spp, checkpoint=args.checkpoint, resume=args.resume,
                checkpoint_every=args.checkpoint_every)
        else:
            result = session.render()
    except ValueError as error:  # e.g. a checkpoint made with other options
        raise UsageError(str(error)) from error
    except SceneError as error:
        raise _with_light_context(error, session) from None
    except MemoryError:
        raise UsageError("out of memory (lower --resolution, or render fewer AOVs)") from None
    except ValidationFailed as failure:
        for finding in failure.findings:
            print(finding.format(), file=sys.stderr)
        print(f"usdhair: {failure}", file=sys.stderr)
        return 1
    finally:
        session.close()
    _CTRL_C.disarm()
    for warning in result.stats["warnings"]:
        print(f"usdhair: warning: {warning}", file=sys.stderr)
    stats = result.stats
    # The sync (extraction, BVH, tables) ran before the render's clock: its phases first.
    phases = dict(early.phases)
    for phase, seconds in stats["phases"].items():
        phases[phase] = phases.get(phase, 0.0) + seconds
    stats["phases"] = phases
    metadata = {
        "usdhair:stage": os.path.abspath(args.stage),
        "usdhair:spp": args.spp,
        "usdhair:seed": _header_int(args.seed),
        "usdhair:frame": "default" if args.frame is None else float(args.frame),
        "usdhair:curveShape": args.curve_shape,
        "usdhair:shadows": args.shadows,
        "usdhair:ms": args.ms,
        "usdhair:integrator": args.integrator,
        **({"usdhair:mis": "off" if args.no_mis else "on",
            "usdhair:maxBounces": args.max_bounces} if args.integrator == "path" else {}),
        "usdhair:cameraRays": _header_int(stats["camera_rays"]),
        "usdhair:shadowRays": _header_int(stats["shadow_rays"]),
    }
    for phase, seconds in stats["phases"].items():
        metadata[f"usdhair:time:{phase}"] = round(float(seconds), 4)
    t_out = time.perf_counter()
    published = _publish_outputs(out_path, preview, dict(result), metadata)
    outputs = [os.path.abspath(p) for p in published.targets]
    if published.leftovers:
        print(f"usdhair: warning: could not remove {', '.join(published.leftovers)}", file=sys.stderr)
    if published.signum:
        print(f"usdhair: interrupted; the render had finished and {', '.join(outputs)} were written",
              file=sys.stderr)
        return 128 + published.signum
    stats["phases"]["output"] = time.perf_counter() - t_out
    stats["phases"]["total"] = time.perf_counter() - t0
    summary = {"outputs": outputs, "peak_memory_mb": round(_peak_memory_mb(), 1), **stats}
    if args.json:
        print(json.dumps(summary, indent=2, default=float))
    elif args.verbose >= 1:
        phases = ", ".join(f"{k} {v:.2f}s" for k, v in stats["phases"].items())
        print(f"usdhair: wrote {', '.join(outputs)} ({phases})")
    return 0


def build_parser() -> argparse.ArgumentParser:
    from usdhair.rendering.options import MS_METHODS

    parser = argparse.ArgumentParser(prog="usdhair", description="USD-native art-directable hair rendering")
    parser.add_argument("--version", action="version", version=f"usdhair {_version()}")
    sub = parser.add_subparsers(dest="command", required=True)

    r = sub.add_parser("render", help="render a stage to EXR (+ PNG preview)")
    r.add_argument("stage", help="a USD stage (.usda/.usdc/.usdz)")
    r.add_argument("-o", "--output", help="EXR path (default: the render product name, else <stage>.exr); "
                   "$F, $F2...$F9 and #### become the --frame number, zero-padded")
    r.add_argument("--camera", help="camera prim path (default: the render settings camera)")
    r.add_argument("--resolution", type=_resolution, help="WIDTHxHEIGHT (default: render settings)")
    r.add_argument("--res", nargs=2, metavar=("W", "H"), help="the resolution as two numbers (husk's form)")
    r.add_argument("--spp", type=_positive_int, default=4, help="pixel samples (default 4)")
    r.add_argument("--seed", type=_seed, default=0, help="random seed; same seed, same image")
    r.add_argument("--frame", type=_finite_float, help="time code to render (default: the default time)")
    r.add_argument("--aov", action="append", help="component layers to write (repeat or comma-separate)")
    r.add_argument("--curve-shape", choices=("round", "flat"), default="round",
                   help="trace hair as round tubes or flat ray-facing ribbons")
    r.add_argument("--shadows", choices=("ribbons", "exact", "vertex", "voxel"), default="ribbons",
                   help="how shadow paths through hair are computed (docs/shadows.md; default ribbons)")
    r.add_argument("--ms", choices=MS_METHODS, default="dual",
                   help="artist multiple scattering under the default integrator: dual scattering "
                   "(default) or tabulated transport (docs/multiple_scattering.md)")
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
    r.add_argument("-j", "--threads", type=_threads,
                   help="threads for the numba kernels (default: every core numba sees)")
    r.add_argument("-v", "--verbose", type=_verbosity, metavar="LEVEL",
                   help="0: errors and warnings only; 1: also progress (a bar on a terminal, a line "
                   "every 10 s otherwise) and the summary line (default); 2: also the settings first")
    r.add_argument("-q", "--quiet", action="store_true", help="the same as -v 0")
    r.set_defaults(func=cmd_render)

    # Listed for --help; main() hands their arguments to the modules themselves.
    sub.add_parser("validate", help="run the pipeline checks (usdhair validate --help)")
    sub.add_parser("groom", help="write a procedural groom stage (usdhair groom --help)")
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
        # validate and groom own their argument parsing (and --help).
        if argv and argv[0] == "validate":
            from usdhair.usd import validate

            return int(validate.main(argv[1:]) or 0)
        if argv and argv[0] == "groom":
            from usdhair import groom

            return int(groom.main(argv[1:]) or 0)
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
    finally:
        _CTRL_C.release()


if __name__ == "__main__":
    sys.exit(main())
