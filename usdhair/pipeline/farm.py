"""Frames × wedges × image tiles as ``dask.distributed`` tasks, merged and published by the
client.

Each task renders one tile of one frame of one wedge from the stage file (so a worker needs the
stage's path, on a shared filesystem, and usdhair installed); a worker keeps one open
``RenderSession`` per job, so its next tile or frame reuses the stage and the tables. The
client merges a frame's tiles when all have arrived and publishes the frame's files
together (``pipeline/outputs.py``, ``rendering/publish.py``): a file is never half-written, and a job
killed midway leaves only complete frames, which ``--skip-existing`` then skips.

Tasks are deterministic (``pipeline/tiles.py``): the merged image equals the
single-process render bit for bit. The scheduler re-runs the task of a worker that died
(up to ``RETRIES`` more times per task).

Running on a real cluster: docs/farm.md.
"""

from __future__ import annotations

import hashlib
import json
import os
import sys
from dataclasses import asdict, dataclass, field

RETRIES = 3


@dataclass(frozen=True)
class JobSpec:
    """What a worker needs to open and render the stage as the command asked (picklable)."""

    stage: str  # absolute path
    options: dict  # RenderOptions fields, less time and progress
    settings: str | None = None  # --settings PRIM
    variants: tuple = ()  # ((SET, NAME), ...)
    integrator: str = "dual"
    path_options: dict = field(default_factory=dict)
    threads: int | None = None  # -j N: numba's thread count in each task (None: the worker's)

    def key(self) -> str:
        text = json.dumps(asdict(self), sort_keys=True, default=str)
        return hashlib.sha1(text.encode()).hexdigest()[:12]


def check_args(args) -> None:
    """Farm options that cannot work, as a UsageError before anything starts."""
    from usdhair.errors import UsageError

    if args.workers and args.scheduler:
        raise UsageError("--workers starts a local cluster, --scheduler uses an existing one: pass one")
    if args.scheduler and not (
        args.scheduler.startswith(("tcp://", "tls://", "inproc://", "ucx://"))
        and ":" in args.scheduler.split("://", 1)[1]
    ):
        raise UsageError(f"--scheduler: expected tcp://HOST:PORT, got {args.scheduler!r}")
    if args.tiles > 1 and args.integrator == "path":
        raise UsageError("--tiles: the path integrator renders whole frames only (pass --tiles 1)")
    if args.checkpoint:
        raise UsageError("--checkpoint is for one-process renders, not --workers/--scheduler/--tiles")
    try:
        import distributed  # noqa: F401
    except ImportError:
        raise UsageError("--workers/--scheduler need dask.distributed: pip install 'usdhair[farm]'") from None


# -- worker side ---------------------------------------------------------------------------
_SESSIONS = {}  # JobSpec.key() -> RenderSession, one per job on each worker process
_EDITS = {}  # JobSpec.key() -> the wedge edits authored in that session's session layer


def _session(spec: JobSpec):
    from usdhair.pipeline import products, wedge
    from usdhair.rendering.options import RenderOptions
    from usdhair.rendering.session import RenderSession
    from usdhair.usd.scene import open_stage

    key = spec.key()
    if key not in _SESSIONS:
        for old in _SESSIONS.values():  # a worker serves one job at a time
            old.close()
        _SESSIONS.clear()
        _EDITS.clear()
        stage = open_stage(spec.stage)
        for variant in spec.variants:
            wedge.apply_variant(stage, variant)
        if spec.settings:
            products.choose_settings(stage, spec.settings)
        _SESSIONS[key] = RenderSession(stage, RenderOptions(**spec.options))
    return _SESSIONS[key]


def _apply_edits(spec, session, edits):
    """Author a wedge's ``(prim, attribute, value)`` edits in the session layer, clearing
    the previous wedge's opinions on attributes this one does not set."""
    from pxr import Usd

    stage = session.stage
    previous = _EDITS.get(spec.key(), ())
    if previous == edits:
        return
    with Usd.EditContext(stage, stage.GetSessionLayer()):
        wanted = {(prim, name) for prim, name, _ in edits}
        for prim, name, _ in previous:
            if (prim, name) not in wanted:
                stage.GetPrimAtPath(prim).GetAttribute(name).Clear()
        for prim, name, value in edits:
            stage.GetPrimAtPath(prim).GetAttribute(name).Set(value)
    _EDITS[spec.key()] = edits


def render_task(spec: JobSpec, frame, window, edits=()):
    """One tile (``window``; None: the whole frame) of ``frame`` with a wedge's ``edits``
    (``((prim, attribute, value), ...)``): (images, stats), or ``Invalid``."""
    from usdhair.errors import ValidationFailed

    threads, warning = use_threads(spec.threads)  # before the session: its sync runs kernels too
    session = _session(spec)
    _apply_edits(spec, session, tuple(edits))
    session.options.time = frame
    try:
        images, stats = _render(spec, session, window)
    except ValidationFailed as failure:  # the findings, which the exception would not carry back
        return Invalid(str(failure), [finding.format() for finding in failure.findings])
    stats["threads"] = threads
    if warning:
        stats["warnings"] = [*stats["warnings"], warning]
    return images, stats


def use_threads(wanted):
    """Set numba's thread count for this task's thread (numba keeps it per thread, and a
    Dask worker runs tasks in its own threads) to ``wanted`` (-j N; None: every thread this
    worker's numba has), at most what it has, and ask Embree's device for as many build
    threads (``pipeline/threads.py``: it counts if this task is the worker's first to build
    a scene); (the count in use, a warning when one could not be had, or None)."""
    import numba

    from usdhair.pipeline import threads

    most = numba.config.NUMBA_NUM_THREADS
    numba.set_num_threads(min(int(wanted or most), most))  # a thread keeps the last task's count
    if not wanted:
        return most, None
    used = min(int(wanted), most)
    warnings = [f"-j {wanted}: a worker's numba has {most} threads; it used {most}"] if wanted > most else []
    warnings += [w for w in [threads.use_embree(used)] if w]
    return used, "; ".join(warnings) or None


@dataclass
class Invalid:
    """A task's answer when the stage failed validation at its frame (exit code 1)."""

    message: str
    findings: list


def _render(spec, session, window):
    from usdhair.pipeline import tiles

    if window is None:
        if spec.integrator == "path":
            from usdhair.integrators import path as pathtrace

            result = session.render(pathtrace.PathIntegrator(pathtrace.PathOptions(**spec.path_options)))
        else:
            result = session.render()
    else:
        result = tiles.render_tile(session, window)
    return dict(result), result.stats


# -- client side ---------------------------------------------------------------------------
class StageInvalid(Exception):
    """Raised in the client when a task found validation errors (``invalid``: its Invalid)."""

    def __init__(self, invalid):
        self.invalid = invalid
        super().__init__(invalid.message)


def report_invalid(error) -> int:
    """Print a StageInvalid's findings and message as a one-process render does; exit code 1."""
    for line in error.invalid.findings:
        print(line, file=sys.stderr)
    print(f"usdhair: {error.invalid.message}", file=sys.stderr)
    return 1


def connect(workers=None, scheduler=None):
    """A ``distributed.Client``: to ``scheduler``, or to a new LocalCluster of ``workers``
    single-threaded worker processes (numba runs its own threads inside a task)."""
    from distributed import Client, LocalCluster

    if scheduler:
        return Client(scheduler, timeout="20s")
    cluster = LocalCluster(
        n_workers=int(workers or 1), threads_per_worker=1, processes=True, dashboard_address=":0"
    )
    return Client(cluster)


def close(client, scheduler=None):
    """Close the client, and the LocalCluster it started (not a scheduler it joined)."""
    cluster = None if scheduler else client.cluster
    client.close()
    if cluster is not None:
        cluster.close()


def image_size(stage, resolution):
    """(width, height) rendered: --resolution, else the RenderSettings', else the default."""
    from usdhair.pipeline import products
    from usdhair.usd.scene import DEFAULT_RESOLUTION

    if resolution:
        return tuple(resolution)
    settings = products.settings_prim(stage)
    value = settings.GetResolutionAttr().Get() if settings else None
    return (int(value[0]), int(value[1])) if value is not None else tuple(DEFAULT_RESOLUTION)


def render_jobs(client, spec, frames, size, n_tiles, on_frame, on_tile=None):
    """Submit every (frame, tile), and call ``on_frame(frame, images, stats)`` with a frame's
    merged images as soon as all its tiles are in (frames in completion order).
    ``on_tile(frame, k)`` is told of each tile that arrives (progress, tests)."""
    items = [(frame, frame, ()) for frame in frames]
    render_items(client, spec, items, size, n_tiles, on_frame, on_tile)


def render_items(client, spec, items, size, n_tiles, on_done, on_tile=None):
    """``render_jobs`` over ``items``, ``(name, frame, edits)`` each (a wedge's frame):
    ``on_done(name, images, stats)`` when all the tiles of an item are in."""
    from distributed import as_completed

    from usdhair.pipeline import tiles

    width, height = size
    windows = tiles.split(width, height, n_tiles) if n_tiles > 1 else [None]
    job = spec.key()
    futures = {}
    for index, (_name, frame, edits) in enumerate(items):
        for k, window in enumerate(windows):
            # The key names the work (a scheduler hands back a result it still holds for a
            # key), so it covers everything the task depends on.
            what = hashlib.sha1(repr((job, index, frame, window, tuple(edits))).encode()).hexdigest()[:16]
            future = client.submit(
                render_task,
                spec,
                frame,
                window,
                tuple(edits),
                retries=RETRIES,
                pure=False,
                key=f"usdhair-{what}",
            )
            futures[future] = (index, k)
    arrived = {index: {} for index in range(len(items))}
    for future in as_completed(list(futures)):
        index, k = futures.pop(future)
        answer = future.result()  # a task's error is raised here, in the client
        future.release()
        if isinstance(answer, Invalid):
            for other in futures:
                other.cancel()
            raise StageInvalid(answer)
        arrived[index][k] = answer
        if on_tile is not None:
            on_tile(items[index][0], k)
        if len(arrived[index]) == len(windows):
            pieces = arrived.pop(index)
            if windows == [None]:
                images, stats = pieces[0]
            else:
                images = tiles.merge(width, height, [(windows[i], pieces[i][0]) for i in range(len(windows))])
                stats = _merged_stats([pieces[i][1] for i in range(len(windows))], size)
            on_done(items[index][0], images, stats)


def _merged_stats(parts, size):
    stats = dict(parts[0])
    stats["phases"] = {}
    for part in parts:
        for phase, seconds in part["phases"].items():
            stats["phases"][phase] = stats["phases"].get(phase, 0.0) + seconds
    stats["camera_rays"] = sum(p["camera_rays"] for p in parts)
    stats["shadow_rays"] = sum(p["shadow_rays"] for p in parts)
    stats["resolution"] = list(size)
    stats["warnings"] = list(dict.fromkeys(w for p in parts for w in p["warnings"]))
    stats["tiles"] = len(parts)
    return stats


def spec_from_args(args, aovs) -> JobSpec:
    from usdhair.pipeline import wedge

    options = {
        "spp": args.spp,
        "seed": args.seed,
        "resolution": tuple(args.resolution) if args.resolution else None,
        "camera": args.camera,
        "aovs": aovs,
        "curve_shape": args.curve_shape,
        "skip_invalid": args.skip_invalid,
        "shadows": args.shadows,
        "ms": args.ms,
        "ms_photons": args.ms_photons,
    }
    path_options = (
        {"max_bounces": args.max_bounces, "rr_start": args.rr_start, "mis": not args.no_mis}
        if args.integrator == "path"
        else {}
    )
    return JobSpec(
        os.path.abspath(args.stage),
        options,
        args.settings,
        tuple(wedge.parse_variant(v) for v in args.variant or ()),
        args.integrator,
        path_options,
        getattr(args, "threads", None),
    )
