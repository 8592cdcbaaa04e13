"""``usdhair lookdev`` and ``usdhair turntable``: argument parsing and the two commands."""

from __future__ import annotations

import argparse
import os
import re
import secrets
import sys

from usdhair.errors import OutputError, UsdHairError

DEFAULT_HOST = "127.0.0.1"


def _positive_int(text):
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"{text!r} must be at least 1")
    return value


def _port(text):
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a port number") from None
    if not 0 <= value <= 65535:
        raise argparse.ArgumentTypeError(f"{text!r} is not a port number (0-65535)")
    return value


def default_look_path(stage_path: str) -> str:
    """``<stage>.look.usda`` beside the stage."""
    return os.path.splitext(os.path.abspath(stage_path))[0] + ".look.usda"


# --------------------------------------------------------------------------- lookdev
def lookdev_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="usdhair lookdev",
        description="Open a stage in the browser look-dev app (edits go to a separate look layer).",
    )
    parser.add_argument("stage", help="USD stage to look-dev")
    parser.add_argument("--port", type=_port, default=0, help="port to listen on (default: any free port)")
    parser.add_argument(
        "--host", default=DEFAULT_HOST, help="address to bind (default 127.0.0.1: only this machine)"
    )
    parser.add_argument("--look", help="look layer to load and save (default: <stage>.look.usda)")
    parser.add_argument(
        "--spp", type=_positive_int, default=16, help="samples the view refines to (default 16)"
    )
    parser.add_argument("--width", type=_positive_int, default=512, help="view width in pixels (default 512)")
    parser.add_argument("--no-browser", action="store_true", help="print the URL, do not open a browser")
    from usdhair.rendering.options import DEFAULT_MS, MS_METHODS

    parser.add_argument(
        "--ms",
        choices=MS_METHODS,
        default=DEFAULT_MS,
        help=f"multiple-scattering estimator (default {DEFAULT_MS}, as usdhair render; dual: the instant "
        "preview, no photon map rebuilt per edit)",
    )
    return parser


def lookdev_main(argv) -> int:
    args = lookdev_parser().parse_args(argv)
    import uvicorn

    from usdhair.lookdev.app import build_app
    from usdhair.lookdev.live import LiveView
    from usdhair.lookdev.server import listen
    from usdhair.usd.scene import open_stage

    stage = open_stage(args.stage)
    look_path = args.look or default_look_path(args.stage)
    if not os.path.isdir(os.path.dirname(os.path.abspath(look_path))):
        raise OutputError("the look layer's directory does not exist", file=look_path)
    view = LiveView(stage, look_path=look_path, spp=args.spp, width=args.width, ms=args.ms)
    token = secrets.token_urlsafe(24)
    app, _ = build_app(view, look_path, token)
    sock = listen(args.host, args.port)
    host, port = sock.getsockname()[:2]
    shown = f"[{host}]" if ":" in host else host
    url = f"http://{shown}:{port}/?token={token}"
    if args.host != DEFAULT_HOST:
        print(
            f"usdhair lookdev: warning: listening on {args.host}, reachable from other machines; "
            "anyone with the URL can edit this look",
            file=sys.stderr,
        )
    print(url, flush=True)
    print(f"look layer: {look_path} (saved from the page); Ctrl-C to stop", file=sys.stderr, flush=True)
    if not args.no_browser:
        import webbrowser

        webbrowser.open(url)
    server = uvicorn.Server(uvicorn.Config(app, log_level="warning", ws="websockets-sansio"))
    try:
        server.run(sockets=[sock])
    finally:
        view.close()
    return 0


# --------------------------------------------------------------------------- turntable
def turntable_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="usdhair turntable",
        description="Render the groom turning through 360 degrees (one PNG per frame).",
    )
    parser.add_argument("stage", help="USD stage (or a look layer saved by usdhair lookdev)")
    parser.add_argument("--frames", type=_positive_int, default=36, help="frames in the turn (default 36)")
    parser.add_argument(
        "-o",
        "--output",
        default="turntable.####.png",
        help="frame path; a run of # is replaced by the zero-padded frame number "
        "(default turntable.####.png)",
    )
    parser.add_argument("--look", help="look layer to apply on top of the stage")
    parser.add_argument(
        "--rig", default="stage", help="light rig: stage (default), lookdev:<direction>, three-point or dome"
    )
    parser.add_argument("--spp", type=_positive_int, default=16, help="samples per pixel (default 16)")
    parser.add_argument("--width", type=_positive_int, default=512, help="image width (default 512)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--outputs-under",
        metavar="DIR",
        help="refuse frames that would land outside DIR (default: $USDHAIR_OUTPUTS_UNDER; the flag wins)",
    )
    parser.add_argument("-q", "--quiet", action="store_true")
    return parser


def frame_path(pattern: str, index: int) -> str:
    """``pattern`` with its run of ``#`` replaced by ``index`` zero-padded to its length
    (``-####`` appended before the extension when there is none)."""
    if "#" not in pattern:
        stem, ext = os.path.splitext(pattern)
        pattern = f"{stem}.####{ext or '.png'}"
    return re.sub(r"#+", lambda m: f"{index:0{len(m.group(0))}d}", pattern, count=1)


def turntable_main(argv) -> int:
    args = turntable_parser().parse_args(argv)
    from usdhair.lookdev import staging as staging_mod
    from usdhair.lookdev.live import view_resolution
    from usdhair.lookdev.look_layer import LookLayer
    from usdhair.pipeline.confinement import named, refuse_outside, root_from
    from usdhair.rendering import output
    from usdhair.rendering.options import RenderOptions
    from usdhair.rendering.output import working_space
    from usdhair.rendering.session import RenderSession
    from usdhair.usd.scene import open_stage

    if args.rig not in staging_mod.rig_names():
        raise UsdHairError(
            f"unknown light rig {args.rig!r}; choose from {', '.join(staging_mod.rig_names())}"
        )
    if not args.output.lower().endswith(".png"):
        raise OutputError("turntable frames are PNG: end the path with .png", file=args.output)
    frames = [frame_path(args.output, index + 1) for index in range(args.frames)]
    refuse_outside(root_from(args.outputs_under), [(path, named(f"-o {args.output!r}")) for path in frames])
    directory = os.path.dirname(os.path.abspath(args.output))
    if not os.path.isdir(directory):
        raise OutputError("directory does not exist", file=directory)
    stage = open_stage(args.stage)
    if args.look:
        if not os.path.exists(args.look):
            raise UsdHairError("no such file", file=args.look)
        LookLayer(stage, args.look)
    stage_rig = staging_mod.Staging(stage)
    stage_rig.set_rig(args.rig)
    options = RenderOptions(
        spp=args.spp,
        seed=args.seed,
        resolution=view_resolution(stage, args.width),
        camera=staging_mod.CAMERA,
        skip_invalid=True,
    )
    yaw0, pitch, distance = stage_rig.home
    with RenderSession(stage, options) as session:
        for index in range(args.frames):
            stage_rig.set_view(yaw0 + 360.0 * index / args.frames, pitch, distance)
            beauty = session.render()["beauty"]
            path = frames[index]
            output.write_preview(
                path, beauty[..., :3], alpha=beauty[..., 3], source_colorspace=working_space()
            )
            if not args.quiet:
                print(f"{path} ({index + 1}/{args.frames})", file=sys.stderr, flush=True)
    return 0
