"""``usdhair render``: frames × RenderProducts through one ``RenderSession`` (or a farm).

The command checks everything it can before rendering (options, frame specs, output names,
RenderVars), then renders the frames in order reusing the session (a new frame re-syncs
the stage at that time) and publishes each frame's files together as soon as it is done.
The helpers that check paths and publish files are the command line's (``usdhair.cli``).
"""

from __future__ import annotations

import os
import sys
import time

from usdhair.pipeline import frames as frames_mod
from usdhair.pipeline import products as products_mod
from usdhair.pipeline import sequence


def frames_from_args(args):
    """The frames asked for (``-f`` spec, or husk's ``-f START -n COUNT -i INC``) or None."""
    from usdhair.cli import UsageError

    try:
        if args.count is not None or args.increment is not None:
            if args.frame is None:
                raise UsageError("-n/--count and -i/--increment need -f START")
            start = float(args.frame)
            return frames_mod.husk_frames(start, args.count or 1,
                                          1.0 if args.increment is None else args.increment)
        return None if args.frame is None else frames_mod.parse_frames(args.frame)
    except frames_mod.FrameSpecError as error:
        raise UsageError(f"--frame: {error}") from None
    except ValueError:
        raise UsageError(f"--frame: with -n, -f takes one start frame, got {args.frame!r}") from None


def _log(args, message):
    if message and not (args.quiet or args.json):
        print(f"usdhair: {message}", file=sys.stderr)


def open_for_render(args):
    """The stage with --settings and --variant applied in its session layer."""
    from usdhair import cli
    from usdhair.pipeline import wedge
    from usdhair.usd.scene import open_stage

    stage = open_stage(args.stage)
    cli._check_composition(stage, args.stage)
    for text in getattr(args, "variant", None) or ():
        wedge.apply_variant(stage, wedge.parse_variant(text))
    if getattr(args, "settings", None):
        products_mod.choose_settings(stage, args.settings)
    return stage


def plan_from_args(args, stage, frame_list):
    from usdhair import cli

    products = [] if args.output else products_mod.read_products(stage, frame_list[0])
    products_mod.check_names(stage, products)
    try:
        jobs = sequence.make_plan(frame_list, products, output=args.output, stage_path=args.stage,
                                  preview=not args.no_preview)
    except sequence.PlanError as error:
        raise cli.UsageError(str(error)) from None
    for job in jobs:
        for out in job.outputs:
            cli._check_output_path(out.path)
    return jobs


def header(args, stats, frame, product):
    """EXR header entries: the command's settings, the frame, the product, ray counts, timings."""
    from usdhair import cli

    metadata = {
        "usdhair:stage": os.path.abspath(args.stage),
        "usdhair:spp": args.spp,
        "usdhair:seed": cli._header_int(args.seed),
        "usdhair:frame": "default" if frame is None else float(frame),
        "usdhair:curveShape": args.curve_shape,
        "usdhair:shadows": args.shadows,
        "usdhair:integrator": args.integrator,
        **({"usdhair:mis": "off" if args.no_mis else "on",
            "usdhair:maxBounces": args.max_bounces} if args.integrator == "path" else {}),
        **({"usdhair:renderProduct": product.path} if product.path else {}),
        "usdhair:cameraRays": cli._header_int(stats["camera_rays"]),
        "usdhair:shadowRays": cli._header_int(stats["shadow_rays"]),
    }
    for phase, seconds in stats["phases"].items():
        metadata[f"usdhair:time:{phase}"] = round(float(seconds), 4)
    return metadata


def render_frame(session, args):
    """One frame of the session with the integrator the options ask for."""
    if args.integrator == "path":
        from usdhair.integrators import path as pathtrace

        return pathtrace.render(
            session, spp=args.spp,
            path_options=pathtrace.PathOptions(max_bounces=args.max_bounces, rr_start=args.rr_start,
                                               mis=not args.no_mis),
            checkpoint=args.checkpoint, resume=args.resume, checkpoint_every=args.checkpoint_every)
    return session.render()


def render_options(args, aovs, progress=None):
    from usdhair.rendering.options import RenderOptions

    return RenderOptions(spp=args.spp, seed=args.seed, resolution=args.resolution,
                         camera=args.camera, aovs=aovs, curve_shape=args.curve_shape,
                         skip_invalid=args.skip_invalid, shadows=args.shadows, progress=progress)


def run(args) -> int:
    from usdhair import cli

    t0 = time.perf_counter()
    aovs = cli._aov_list(args.aov)
    cli._check_aovs(aovs)
    frame_list = frames_from_args(args)
    farm = bool(args.workers or args.scheduler)
    if farm or args.tiles > 1:
        from usdhair.pipeline import farm as farm_mod

        farm_mod.check_args(args)
    if frame_list is not None and len(frame_list) > 1 and args.checkpoint:
        raise cli.UsageError("--checkpoint holds one frame's film: render one frame with it")
    if args.output:
        cli._check_output_path(args.output)
    cli._check_checkpoint(args)
    stage = open_for_render(args)
    if args.list_cameras:
        cameras = products_mod.list_cameras(stage)
        print("\n".join(cameras) if cameras else f"usdhair: {args.stage}: no cameras", file=sys.stdout)
        return 0
    if frame_list is None:
        start, reason = frames_mod.default_time(stage)
        frame_list = [start]
        _log(args, reason)
    jobs = plan_from_args(args, stage, frame_list)
    done = []
    if args.skip_existing:
        jobs, done = sequence.pending(jobs)
        for job in done:
            _log(args, f"frame {frames_mod.format_frame(job.frame)}: outputs exist, skipped")
    if farm or args.tiles > 1:
        from usdhair.pipeline import farm as farm_mod

        return farm_mod.run_command(args, aovs, jobs, done, t0)
    return _run_local(args, stage, aovs, jobs, done, t0)


def _run_local(args, stage, aovs, jobs, done, t0):
    from usdhair import cli
    from usdhair.errors import SceneError, ValidationFailed
    from usdhair.rendering.session import RenderSession

    progress = (cli._ProgressBar(sys.stderr)
                if (sys.stderr.isatty() and not args.json and not args.quiet) else None)
    session = RenderSession(stage, render_options(args, aovs, progress))
    summaries, outputs = [], []
    try:
        for job in jobs:
            session.options.time = job.frame
            if progress is not None:
                progress.start = time.perf_counter()
            try:
                result = render_frame(session, args)
            except ValueError as error:  # e.g. a checkpoint made with other options
                raise cli.UsageError(str(error)) from error
            except SceneError as error:
                raise cli._with_light_context(error, session) from None
            except MemoryError:
                raise cli.UsageError("out of memory (lower --resolution, or render fewer AOVs)") from None
            except ValidationFailed as failure:
                for finding in failure.findings:
                    print(finding.format(), file=sys.stderr)
                print(f"usdhair: {failure}", file=sys.stderr)
                return 1
            interrupted, written = publish(args, job, result)
            outputs += written
            summaries.append({"frame": job.frame, "outputs": written, **result.stats})
            if interrupted:
                print(f"usdhair: interrupted; frame {frames_mod.format_frame(job.frame)} had finished "
                      f"and {', '.join(written)} were written", file=sys.stderr)
                return 130
            if len(jobs) > 1:
                _log(args, f"frame {frames_mod.format_frame(job.frame)}: wrote {', '.join(written)}")
    finally:
        session.close()
    report(args, summaries, outputs, done, t0)
    return 0


def publish(args, job, result):
    """Write the frame's files (each product its own layers); (interrupted, paths written)."""
    from usdhair import cli

    for warning in result.stats["warnings"]:
        print(f"usdhair: warning: {warning}", file=sys.stderr)
    t_out = time.perf_counter()
    interrupted, written = False, []
    for out in job.outputs:
        images = products_mod.images_for(dict(result), out.product, out.all_layers)
        metadata = header(args, result.stats, job.frame, out.product)
        interrupted |= cli._write_outputs(out.path, out.preview, images, metadata)
        written += [os.path.abspath(p) for p in (out.path, out.preview) if p]
    result.stats["phases"]["output"] = time.perf_counter() - t_out
    return interrupted, written


def report(args, summaries, outputs, done, t0):
    from usdhair import cli
    import json

    if len(summaries) == 1 and not done:
        stats = summaries[0]
        stats["phases"]["total"] = time.perf_counter() - t0
        summary = {"outputs": outputs, "peak_memory_mb": round(cli._peak_memory_mb(), 1),
                   **{k: v for k, v in stats.items() if k not in ("frame", "outputs")}}
    else:
        summary = {"outputs": outputs, "frames": summaries,
                   "skipped": [job.frame for job in done],
                   "total_seconds": time.perf_counter() - t0,
                   "peak_memory_mb": round(cli._peak_memory_mb(), 1)}
    if args.json:
        print(json.dumps(summary, indent=2, default=float))
    elif not args.quiet:
        if len(summaries) == 1 and not done:
            phases = ", ".join(f"{k} {v:.2f}s" for k, v in summary["phases"].items())
            print(f"usdhair: wrote {', '.join(outputs)} ({phases})")
        else:
            print(f"usdhair: {len(summaries)} frame(s) rendered, {len(done)} skipped "
                  f"in {summary['total_seconds']:.1f}s")


# -- usdhair wedge -------------------------------------------------------------------------
def wedge_parser():
    import argparse

    from usdhair import cli

    p = argparse.ArgumentParser(prog="usdhair wedge",
                                description="render a stage once per combination of attribute "
                                "values (through a session layer; the files are not edited), "
                                "one EXR each and a labelled contact sheet")
    p.add_argument("stage", help="a USD stage")
    p.add_argument("--set", action="append", required=True, metavar="ATTR=v1,v2",
                   help="attribute values to wedge (repeatable; vectors as 'r g b')")
    p.add_argument("--prim", help="the prim ATTR names belong to (default: every prim that has it)")
    p.add_argument("--zip", action="store_true", help="pair the k-th values instead of all combinations")
    p.add_argument("--variant", action="append", metavar="SET=NAME", help="select a variant first")
    p.add_argument("-s", "--settings", metavar="PRIM", help="the RenderSettings prim to render")
    p.add_argument("-o", "--output-dir", help="directory of the wedge EXRs and contact.png "
                   "(default: <stage>_wedge)")
    p.add_argument("--camera")
    p.add_argument("--resolution", type=cli._resolution)
    p.add_argument("--spp", type=cli._positive_int, default=4)
    p.add_argument("--seed", type=cli._seed, default=0)
    p.add_argument("-f", "--frame", type=cli._finite_float, help="one time code (default: startTimeCode)")
    p.add_argument("--shadows", choices=("ribbons", "exact", "vertex", "voxel"), default="ribbons")
    p.add_argument("--curve-shape", choices=("round", "flat"), default="round")
    p.add_argument("--skip-invalid", action="store_true")
    p.add_argument("--workers", type=cli._positive_int, help="render on a local Dask cluster (docs/farm.md)")
    p.add_argument("--scheduler", metavar="tcp://HOST:PORT", help="render on this Dask cluster (docs/farm.md)")
    p.add_argument("--tiles", type=cli._positive_int, default=1, help="split each wedge into about N tiles")
    p.add_argument("-q", "--quiet", action="store_true")
    return p


def wedge_main(argv) -> int:
    from usdhair import cli
    from usdhair.pipeline import wedge
    from usdhair.rendering import output

    args = wedge_parser().parse_args(argv)
    args.json, args.integrator, args.checkpoint, args.aov = False, "dual", None, None
    farm = bool(args.workers or args.scheduler)
    if farm or args.tiles > 1:
        from usdhair.pipeline import farm as farm_mod

        farm_mod.check_args(args)
    out_dir = args.output_dir or os.path.splitext(args.stage)[0] + "_wedge"
    if os.path.exists(out_dir) and not os.path.isdir(out_dir):
        raise cli.UsageError(f"{out_dir}: -o must be a directory, this is a file")
    cli._check_output_path(os.path.join(out_dir, "wedge.exr"))
    settings = [wedge.parse_set(text, args.prim) for text in args.set]
    stage = open_for_render(args)
    wedges = wedge.plan(stage, settings, args.zip)
    frame = args.frame
    if frame is None:
        frame, reason = frames_mod.default_time(stage)
        _log(args, reason)
    tiles, labels, written = [None] * len(wedges), [wedge.label(w) for w in wedges], []

    def publish(k, images, stats):
        for warning in stats["warnings"]:
            print(f"usdhair: warning: {warning}", file=sys.stderr)
        path = os.path.join(out_dir, f"wedge_{k:03d}.exr")
        metadata = {"usdhair:stage": os.path.abspath(args.stage), "usdhair:wedge": labels[k],
                    "usdhair:spp": args.spp, "usdhair:seed": cli._header_int(args.seed),
                    "usdhair:frame": "default" if frame is None else float(frame)}
        cli._write_outputs(path, None, dict(images), metadata)
        written.append(os.path.abspath(path))
        tiles[k] = output.display_transform(images["beauty"][..., :3], source_colorspace=cli._working_space())
        _log(args, f"wedge {k}: {labels[k]} -> {path}")

    if farm or args.tiles > 1:
        code = _wedges_on_farm(args, stage, wedges, frame, publish)
    else:
        code = _wedges_here(args, stage, wedges, frame, publish)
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
    from usdhair import cli
    from usdhair.errors import SceneError, ValidationFailed
    from usdhair.pipeline import wedge
    from usdhair.rendering.options import RenderOptions
    from usdhair.rendering.session import RenderSession

    options = RenderOptions(spp=args.spp, seed=args.seed, resolution=args.resolution,
                            camera=args.camera, time=frame, curve_shape=args.curve_shape,
                            skip_invalid=args.skip_invalid, shadows=args.shadows)
    with RenderSession(stage, options) as session:
        for k, edits in enumerate(wedges):
            wedge.apply(stage, edits)
            try:
                result = session.render()
            except SceneError as error:
                raise cli._with_light_context(error, session) from None
            except ValidationFailed as failure:
                for finding in failure.findings:
                    print(finding.format(), file=sys.stderr)
                print(f"usdhair: wedge {wedge.label(edits)}: {failure}", file=sys.stderr)
                return 1
            publish(k, dict(result), result.stats)
    return 0


def _wedges_on_farm(args, stage, wedges, frame, publish) -> int:
    from usdhair.pipeline import farm

    edits = [tuple((str(attr.GetPrim().GetPath()), attr.GetName(), value) for attr, value, _ in w)
             for w in wedges]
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
