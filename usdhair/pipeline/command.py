"""``usdhair render``: frames × RenderProducts through one ``RenderSession`` (or a farm).

The command checks everything it can before rendering (options, frame specs, output names,
RenderVars, that no output is an input: ``pipeline/checks.py``), then renders the frames in
order reusing the session (a new frame re-syncs the stage at that time) and publishes each
frame's files together as soon as it is done (``pipeline/outputs.py``). ``usdhair.cli``
parses the arguments and calls ``run``.
"""

from __future__ import annotations

import os
import sys
import time

from usdhair.errors import UsageError
from usdhair.pipeline import checks, confinement, outputs, sequence
from usdhair.pipeline import frames as frames_mod
from usdhair.pipeline import products as products_mod
from usdhair.pipeline.interrupts import CTRL_C


class Stopped(Exception):
    """A signal arrived while a frame's files were being put in place: they are complete
    (``written``), and the command stops after them with exit code 128 + ``signum``."""

    def __init__(self, signum, written):
        self.signum = signum
        self.written = written
        super().__init__(f"signal {signum}")


def frames_from_args(args):
    """The frames asked for (``-f`` spec, or husk's ``-f START -n COUNT -i INC``) or None."""
    try:
        if args.count is not None or args.increment is not None:
            if args.frame is None:
                raise UsageError("-n/--count and -i/--increment need -f START")
            start = float(args.frame)
            return frames_mod.husk_frames(
                start, args.count or 1, 1.0 if args.increment is None else args.increment
            )
        return None if args.frame is None else frames_mod.parse_frames(args.frame)
    except frames_mod.FrameSpecError as error:
        raise UsageError(f"--frame: {error}") from None
    except ValueError:
        raise UsageError(f"--frame: with -n, -f takes one start frame, got {args.frame!r}") from None


def log(args, message):
    if message and not (args.quiet or args.json):
        print(f"usdhair: {message}", file=sys.stderr)


def open_for_render(args):
    """The stage with --settings and --variant applied in its session layer."""
    from usdhair.pipeline import wedge
    from usdhair.usd.scene import open_stage

    CTRL_C.arm()
    stage = open_stage(args.stage)
    CTRL_C.check()
    checks.check_composition(stage, args.stage)
    for text in getattr(args, "variant", None) or ():
        wedge.apply_variant(stage, wedge.parse_variant(text))
    if getattr(args, "settings", None):
        products_mod.choose_settings(stage, args.settings)
    return stage


def plan_from_args(args, stage, frame_list):
    """The jobs of the command, every output checked: it can be published, and it is none
    of the render's inputs (the stage's layers, its light textures)."""
    products = [] if args.output else products_mod.read_products(stage, frame_list[0])
    products_mod.check_names(stage, products)
    try:
        jobs = sequence.make_plan(
            frame_list, products, output=args.output, stage_path=args.stage, preview=not args.no_preview
        )
    except sequence.PlanError as error:
        raise UsageError(str(error)) from None
    confinement.refuse_outside(outputs_root(args), _plan_targets(args, stage, jobs))
    inputs = checks.input_files(stage, frame_list[0])
    checks.check_inputs_kept(inputs, [("checkpoint", args.checkpoint)])
    for job in jobs:
        for out in job.outputs:
            checks.check_outputs(out.path, out.preview, args.checkpoint)
            checks.check_inputs_kept(inputs, [("output", out.path), ("preview", out.preview)])
    return jobs


def outputs_root(args):
    """The ``confinement.Root`` of --outputs-under / $USDHAIR_OUTPUTS_UNDER, or None."""
    return confinement.root_from(getattr(args, "outputs_under", None))


def _plan_targets(args, stage, jobs):
    """Every file of the plan with the error naming where its path came from."""
    stage_file = stage.GetRootLayer().identifier
    targets = []
    for job in jobs:
        for out in job.outputs:
            if out.product.path:
                error = confinement.product_error(stage_file, out.product)
            elif args.output:
                error = confinement.named(f"-o {args.output!r}")
            else:
                error = confinement.named(
                    f"the default output {out.product.name!r} (no -o, no RenderProduct)"
                )
            targets += [(out.path, error), (out.preview, error)]
    return targets


def header(args, stats, frame, product):
    """EXR header entries: the command's settings, the frame, the product, ray counts, timings."""
    metadata = {
        "usdhair:stage": os.path.abspath(args.stage),
        "usdhair:spp": args.spp,
        "usdhair:seed": outputs.header_int(args.seed),
        "usdhair:frame": "default" if frame is None else float(frame),
        "usdhair:curveShape": args.curve_shape,
        "usdhair:shadows": args.shadows,
        "usdhair:integrator": args.integrator,
        "usdhair:ms": args.ms,
        **(
            {"usdhair:mis": "off" if args.no_mis else "on", "usdhair:maxBounces": args.max_bounces}
            if args.integrator == "path"
            else {}
        ),
        **({"usdhair:renderProduct": product.path} if product.path else {}),
        "usdhair:cameraRays": outputs.header_int(stats["camera_rays"]),
        "usdhair:shadowRays": outputs.header_int(stats["shadow_rays"]),
    }
    for phase, seconds in stats["phases"].items():
        metadata[f"usdhair:time:{phase}"] = round(float(seconds), 4)
    return metadata


def render_frame(session, args):
    """One frame of the session with the integrator the options ask for."""
    if args.integrator == "path":
        from usdhair.integrators import path as pathtrace

        integrator = pathtrace.PathIntegrator(
            pathtrace.PathOptions(max_bounces=args.max_bounces, rr_start=args.rr_start, mis=not args.no_mis)
        )
        return session.render(
            integrator,
            spp=args.spp,
            checkpoint=args.checkpoint,
            resume=args.resume,
            checkpoint_every=args.checkpoint_every,
        )
    return session.render()


def render_options(args, aovs, progress=None):
    from usdhair.rendering.options import RenderOptions

    return RenderOptions(
        spp=args.spp,
        seed=args.seed,
        resolution=args.resolution,
        camera=args.camera,
        aovs=aovs,
        curve_shape=args.curve_shape,
        skip_invalid=args.skip_invalid,
        shadows=args.shadows,
        ms=args.ms,
        ms_photons=args.ms_photons,
        progress=progress,
    )


def _print_settings(args, stage, jobs):
    from usdhair.pipeline.farm import image_size

    width, height = image_size(stage, args.resolution)
    more = f" and {len(jobs) - 1} more frame(s)" if len(jobs) > 1 else ""
    print(
        f"usdhair: rendering {args.stage} to {jobs[0].outputs[0].path}{more}: {width}x{height}, "
        f"{args.spp} spp, integrator {args.integrator}, ms {args.ms}, shadows {args.shadows}, "
        f"seed {args.seed}, "
        f"{args.threads or 'all'} threads",
        file=sys.stderr,
    )


def run(args) -> int:
    """``usdhair render`` with parsed (and settled by ``usdhair.cli``) arguments; the
    exit code."""
    t0 = time.perf_counter()
    # Everything that can be checked before rendering is: a bad option or output path
    # must not cost a render (and must never touch an existing output).
    aovs = checks.aov_list(args.aov)
    checks.check_aovs(aovs)
    frame_list = frames_from_args(args)
    farm = bool(args.workers or args.scheduler)
    if farm or args.tiles > 1:
        from usdhair.pipeline import farm as farm_mod

        farm_mod.check_args(args)
    if frame_list is not None and len(frame_list) > 1 and args.checkpoint:
        raise UsageError("--checkpoint holds one frame's film: render one frame with it")
    # Before any check that probes or creates a directory: nothing may touch one outside.
    confinement.refuse_outside(
        outputs_root(args),
        [
            (args.output, confinement.named(f"-o {args.output!r}")),
            (args.checkpoint, confinement.named(f"--checkpoint {args.checkpoint!r}")),
        ],
    )
    if args.output:
        checks.check_outputs(
            args.output, None if args.no_preview else sequence.preview_name(args.output), args.checkpoint
        )
    checks.check_checkpoint(args)
    _use_threads(args)
    stage = open_for_render(args)
    if args.list_cameras:
        cameras = products_mod.list_cameras(stage)
        print("\n".join(cameras) if cameras else f"usdhair: {args.stage}: no cameras", file=sys.stdout)
        return 0
    if frame_list is None:
        start, reason = frames_mod.default_time(stage)
        frame_list = [start]
        log(args, reason)
    jobs = plan_from_args(args, stage, frame_list)
    done = []
    if args.skip_existing:
        jobs, done = sequence.pending(jobs)
        for job in done:
            log(args, f"frame {frames_mod.format_frame(job.frame)}: outputs exist, skipped")
    if jobs and args.verbose >= 2:
        _print_settings(args, stage, jobs)
    if farm or args.tiles > 1:
        return _run_on_farm(args, aovs, jobs, done, t0)
    return _run_local(args, stage, aovs, jobs, done, t0)


def _run_local(args, stage, aovs, jobs, done, t0):
    from usdhair.errors import SceneError, ValidationFailed
    from usdhair.pipeline import progress as progress_mod
    from usdhair.rendering.options import Stats
    from usdhair.rendering.session import RenderSession

    shown = progress_mod.for_args(args)

    def progress(done, total):  # after every pass: a safe point for a swallowed Ctrl-C
        CTRL_C.check()
        if shown is not None:
            shown(done, total)

    # Frames re-read the scene (a new time): no pass is shaded twice, nothing to keep.
    session = RenderSession(stage, render_options(args, aovs, progress), reshade_bytes=0)
    summaries, written_all = [], []
    job = None
    try:
        for job in jobs:
            session.options.time = job.frame
            CTRL_C.arm()
            early = Stats()
            try:
                # Read the frame first (a bad stage is one error line, no progress), then
                # start the progress from the first pass.
                with CTRL_C.errors_are_interrupts():
                    session.begin_frame(early)
                    progress(0, args.spp)
                    result = render_frame(session, args)
            except ValueError as error:  # e.g. a checkpoint made with other options
                raise UsageError(str(error)) from error
            except SceneError as error:
                raise checks.with_light_context(error, session) from None
            except MemoryError:
                raise UsageError("out of memory (lower --resolution, or render fewer AOVs)") from None
            except ValidationFailed as failure:
                for finding in failure.findings:
                    print(finding.format(), file=sys.stderr)
                print(f"usdhair: {failure}", file=sys.stderr)
                return 1
            _add_phases(result.stats, early.phases)
            CTRL_C.disarm()
            written = publish(args, job, result)
            written_all += written
            summaries.append({"frame": job.frame, "outputs": written, **result.stats})
            if len(jobs) > 1:
                log(args, f"frame {frames_mod.format_frame(job.frame)}: wrote {', '.join(written)}")
    except Stopped as stop:
        what = (
            "the render had finished"
            if len(jobs) == 1
            else f"frame {frames_mod.format_frame(job.frame)} had finished"
        )
        print(f"usdhair: interrupted; {what} and {', '.join(stop.written)} were written", file=sys.stderr)
        return 128 + stop.signum
    except KeyboardInterrupt as stop:  # Ctrl-C while rendering, or a signal while writing
        if not summaries:
            raise  # nothing written yet: the command line says so
        state = f" ({stop.state})" if getattr(stop, "state", "") else ""
        print(
            f"usdhair: interrupted; frame {frames_mod.format_frame(job.frame)} was not written{state}; "
            f"{len(summaries)} complete frame(s) were written before it",
            file=sys.stderr,
        )
        return getattr(stop, "exit_code", 130)
    finally:
        session.close()
    report(args, summaries, written_all, done, t0)
    return 0


def _run_on_farm(args, aovs, jobs, done, t0) -> int:
    """``usdhair render`` with --workers/--scheduler/--tiles: the plan's jobs on Dask
    (``pipeline/farm.py``), each frame published here as soon as its tiles are in."""
    from distributed import KilledWorker

    from usdhair.errors import UsdHairError
    from usdhair.pipeline import farm
    from usdhair.rendering.options import RenderResult
    from usdhair.usd.scene import open_stage

    if not jobs:
        report(args, [], [], done, t0)
        return 0
    spec = farm.spec_from_args(args, aovs)
    size = farm.image_size(open_stage(args.stage), args.resolution)
    by_frame = {job.frame: job for job in jobs}
    summaries, written_all = [], []

    def publish_frame(frame, images, stats):
        written = publish(args, by_frame[frame], RenderResult(images, stats))
        written_all.extend(written)
        summaries.append({"frame": frame, "outputs": written, **stats})
        log(args, f"frame {frame if frame is None else f'{frame:g}'}: wrote {', '.join(written)}")

    client = None
    try:
        client = farm.connect(args.workers if not args.scheduler else None, args.scheduler)
        farm.render_jobs(client, spec, list(by_frame), size, args.tiles, publish_frame)
    except UsdHairError:
        raise
    except farm.StageInvalid as error:
        return farm.report_invalid(error)
    except Stopped as stop:  # a signal while a frame's files were being renamed
        print(
            f"usdhair: interrupted; {len(summaries) + 1} complete frame(s) were written "
            f"(the last: {', '.join(stop.written)}), no other output was touched",
            file=sys.stderr,
        )
        return 128 + stop.signum
    except KeyboardInterrupt as stop:  # Ctrl-C, or a signal while a frame was being written
        state = f" ({stop.state})" if getattr(stop, "state", "") else ""
        print(
            f"usdhair: interrupted; {len(summaries)} complete frame(s) were written, no other "
            f"output was touched{state}",
            file=sys.stderr,
        )
        return getattr(stop, "exit_code", 130)
    except KilledWorker as error:  # the task killed every worker it was given
        print(
            f"usdhair: error: task {error.args[0] if error.args else '?'} took down every worker "
            f"it ran on (out of memory?); {len(summaries)} frame(s) were written",
            file=sys.stderr,
        )
        return 1
    except OSError as error:  # no scheduler at that address
        raise UsageError(f"--scheduler {args.scheduler}: cannot connect ({error})") from None
    finally:
        if client is not None:
            farm.close(client, args.scheduler)
    report(args, summaries, written_all, done, t0)
    return 0


def _use_threads(args):
    """-j N before the stage is read: numba's threads and Embree's device's."""
    from usdhair.pipeline import threads

    warning = threads.use_here(getattr(args, "threads", None))
    if warning:
        print(f"usdhair: warning: {warning}", file=sys.stderr)


def _add_phases(stats, early):
    """The phases of the sync that ran before the render's clock, first."""
    phases = dict(early)
    for phase, seconds in stats["phases"].items():
        phases[phase] = phases.get(phase, 0.0) + seconds
    stats["phases"] = phases


def publish(args, job, result):
    """Publish the frame's files (each product its own layers, each EXR with its preview,
    together); the absolute paths written. Raises Stopped after the files of a product if
    a signal arrived while they were being put in place."""
    for warning in result.stats["warnings"]:
        print(f"usdhair: warning: {warning}", file=sys.stderr)
    t_out = time.perf_counter()
    written = []
    for out in job.outputs:
        images = products_mod.images_for(dict(result), out.product, out.all_layers)
        metadata = header(args, result.stats, job.frame, out.product)
        published = outputs.publish_pair(out.path, out.preview, images, metadata)
        if published.leftovers:
            print(f"usdhair: warning: could not remove {', '.join(published.leftovers)}", file=sys.stderr)
        written += outputs.published_paths(published)
        if published.signum:
            raise Stopped(published.signum, written)
    result.stats["phases"]["output"] = time.perf_counter() - t_out
    return written


def _peak_memory_mb():
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # KiB on Linux


def report(args, summaries, written, done, t0):
    """The summary: on stdout one line (or --json), for one frame its phases' timings."""
    import json

    if len(summaries) == 1 and not done:
        stats = summaries[0]
        stats["phases"]["total"] = time.perf_counter() - t0
        summary = {
            "outputs": written,
            "peak_memory_mb": round(_peak_memory_mb(), 1),
            **{k: v for k, v in stats.items() if k not in ("frame", "outputs")},
        }
    else:
        summary = {
            "outputs": written,
            "frames": summaries,
            "skipped": [job.frame for job in done],
            "total_seconds": time.perf_counter() - t0,
            "peak_memory_mb": round(_peak_memory_mb(), 1),
        }
    if args.json:
        print(json.dumps(summary, indent=2, default=float))
    elif not args.quiet:
        if len(summaries) == 1 and not done:
            phases = ", ".join(f"{k} {v:.2f}s" for k, v in summary["phases"].items())
            print(f"usdhair: wrote {', '.join(written)} ({phases})")
        else:
            print(
                f"usdhair: {len(summaries)} frame(s) rendered, {len(done)} skipped "
                f"in {summary['total_seconds']:.1f}s"
            )


# -- usdhair wedge -------------------------------------------------------------------------
def wedge_main(args) -> int:
    """``usdhair wedge`` with arguments parsed by ``cli.wedge_parser``; the exit code."""
    from usdhair.pipeline import wedge
    from usdhair.rendering import output

    args.json, args.integrator, args.checkpoint, args.aov = False, "dual", None, None
    farm = bool(args.workers or args.scheduler)
    if farm or args.tiles > 1:
        from usdhair.pipeline import farm as farm_mod

        farm_mod.check_args(args)
    out_dir = args.output_dir or os.path.splitext(args.stage)[0] + "_wedge"
    root = outputs_root(args)
    where = confinement.named(f"-o {out_dir!r}" if args.output_dir else f"the wedge directory {out_dir!r}")
    confinement.refuse_outside(root, [(out_dir, where)])  # before check_outputs probes it
    if os.path.exists(out_dir) and not os.path.isdir(out_dir):
        raise UsageError(f"{out_dir}: -o must be a directory, this is a file")
    checks.check_outputs(os.path.join(out_dir, "wedge.exr"), None, None)
    settings = [wedge.parse_set(text, args.prim) for text in args.set]
    _use_threads(args)
    stage = open_for_render(args)
    wedges = wedge.plan(stage, settings, args.zip)
    files = [os.path.join(out_dir, f"wedge_{k:03d}.exr") for k in range(len(wedges))]
    confinement.refuse_outside(
        root, [(path, where) for path in [*files, os.path.join(out_dir, "contact.png")]]
    )
    frame = args.frame
    if frame is None:
        frame, reason = frames_mod.default_time(stage)
        log(args, reason)
    tiles, labels, written = [None] * len(wedges), [wedge.label(w) for w in wedges], []

    def publish(k, images, stats):
        for warning in stats["warnings"]:
            print(f"usdhair: warning: {warning}", file=sys.stderr)
        path = files[k]
        metadata = {
            "usdhair:stage": os.path.abspath(args.stage),
            "usdhair:wedge": labels[k],
            "usdhair:spp": args.spp,
            "usdhair:seed": outputs.header_int(args.seed),
            "usdhair:frame": "default" if frame is None else float(frame),
        }
        published = outputs.publish_pair(path, None, dict(images), metadata)
        written.append(os.path.abspath(path))
        if published.signum:
            raise Stopped(published.signum, written)
        tiles[k] = output.display_transform(
            images["beauty"][..., :3], source_colorspace=output.working_space()
        )
        log(args, f"wedge {k}: {labels[k]} -> {path}")

    try:
        if farm or args.tiles > 1:
            code = _wedges_on_farm(args, stage, wedges, frame, publish)
        else:
            code = _wedges_here(args, stage, wedges, frame, publish)
    except Stopped as stop:
        print(
            f"usdhair: interrupted; {len(stop.written)} wedge(s) were written, the contact sheet was not",
            file=sys.stderr,
        )
        return 128 + stop.signum
    if code:
        return code
    sheet = os.path.join(out_dir, "contact.png")
    warning = wedge.contact_sheet(sheet, tiles, labels)
    if warning:
        print(f"usdhair: warning: {warning}", file=sys.stderr)
    if not args.quiet:
        print(f"usdhair: wrote {len(written)} wedge(s) and {os.path.abspath(sheet)}")
    return 0


def _wedges_here(args, stage, wedges, frame, publish) -> int:
    from usdhair.errors import SceneError, ValidationFailed
    from usdhair.pipeline import wedge
    from usdhair.rendering.session import RenderSession

    options = render_options(args, None)
    options.time = frame
    with RenderSession(stage, options) as session:
        for k, edits in enumerate(wedges):
            wedge.apply(stage, edits)
            try:
                result = session.render()
            except SceneError as error:
                raise checks.with_light_context(error, session) from None
            except ValidationFailed as failure:
                for finding in failure.findings:
                    print(finding.format(), file=sys.stderr)
                print(f"usdhair: wedge {wedge.label(edits)}: {failure}", file=sys.stderr)
                return 1
            publish(k, dict(result), result.stats)
    return 0


def _wedges_on_farm(args, stage, wedges, frame, publish) -> int:
    from usdhair.pipeline import farm

    edits = [
        tuple((str(attr.GetPrim().GetPath()), attr.GetName(), value) for attr, value, _ in w) for w in wedges
    ]
    args.aov = None
    spec = farm.spec_from_args(args, None)
    items = [(k, frame, e) for k, e in enumerate(edits)]
    size = farm.image_size(stage, args.resolution)
    client = farm.connect(args.workers if not args.scheduler else None, args.scheduler)
    try:
        farm.render_items(client, spec, items, size, args.tiles, publish)
    except farm.StageInvalid as error:
        return farm.report_invalid(error)
    finally:
        farm.close(client, args.scheduler)
    return 0
