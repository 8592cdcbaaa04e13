"""What ``usdhair render`` checks before it spends a render: the AOV names, the checkpoint
options, the stage's composition, every output path of the plan, and that no output is one
of the render's inputs. Each problem is one exception (UsageError, StageError, OutputError)
raised before the first pixel, so a bad option never costs a render nor touches a file.
"""

from __future__ import annotations

import os
import sys

from usdhair.errors import UsageError


def aov_list(values):
    """``--aov`` values (repeated or comma-separated) as one list; None when none given."""
    if not values:
        return None
    out = []
    for value in values:
        out.extend(v.strip() for v in value.split(",") if v.strip())
    return out


def check_aovs(aovs):
    if not aovs:
        return
    from usdhair.rendering import film

    known = film.COMPONENTS + (film.BEAUTY, film.DEPTH, film.ALPHA) + film.BEAUTY_ALIASES
    unknown = [a for a in aovs if a not in known]
    if unknown:
        raise UsageError(
            f"--aov: unknown AOV {unknown[0]!r} (component layers: "
            f"{', '.join(film.COMPONENTS)}; beauty and depth are always written)"
        )


def check_checkpoint(args):
    """Checkpoint options: the path integrator only; a file that can be written; on
    --resume an existing file that loads as a checkpoint (else one line, before rendering)."""
    if args.integrator != "path":
        if args.checkpoint or args.resume or args.checkpoint_every or args.no_mis:
            raise UsageError("--checkpoint, --resume, --checkpoint-every and --no-mis need --integrator path")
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
        print(
            f"usdhair: warning: {args.checkpoint}: no checkpoint yet; --resume starts from 0 samples",
            file=sys.stderr,
        )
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


def check_composition(stage, path):
    """A sublayer or reference that did not load means missing content: refuse to render."""
    from usdhair.errors import StageError

    errors = list(stage.GetCompositionErrors()) if hasattr(stage, "GetCompositionErrors") else []
    errors = [error for error in errors if not _under_inactive_prim(stage, error)]
    if errors:
        first = " ".join(str(errors[0]).split())
        more = f" (and {len(errors) - 1} more)" if len(errors) > 1 else ""
        raise StageError(f"composition error: {first}{more}", file=path)


def check_outputs(out_path, preview, checkpoint):
    """The EXR, its preview and the checkpoint can be published, and the checkpoint is
    none of the images (it would replace one of them)."""
    from usdhair.rendering import publish

    publish.check_target(out_path, suffixes=(".exr",))
    if preview and os.path.isdir(preview):
        raise publish.OutputError(preview, "it is a directory")
    if checkpoint:
        publish.refuse_inputs(checkpoint, [out_path, preview], "checkpoint")


def input_files(stage, time=None):
    """The files a render of ``stage`` reads: its layers (root, sublayers, references) and
    the textures its lights point at (``inputs:texture:file``, resolved)."""
    from pxr import Sdf, Usd, UsdLux

    files = [layer.realPath for layer in stage.GetUsedLayers() if layer.realPath]
    at = Usd.TimeCode.Default() if time is None else Usd.TimeCode(time)
    for prim in stage.Traverse():
        if not prim.HasAPI(UsdLux.LightAPI):
            continue
        attr = prim.GetAttribute("inputs:texture:file")
        value = attr.Get(at) if attr else None
        if isinstance(value, Sdf.AssetPath) and value.resolvedPath:  # unresolved: the sync says so
            files.append(os.path.abspath(value.resolvedPath))
    return files


def check_inputs_kept(inputs, targets):
    """No output may be one of the render's ``inputs``: ``targets`` is ``[(what, path)]``
    (output, preview, checkpoint; a None path is skipped)."""
    from usdhair.rendering import publish

    for what, path in targets:
        if path:
            publish.refuse_inputs(path, inputs, what)


def with_light_context(error, session):
    """A texture the light table could not read names only the image; add the stage, the
    light prim and the attribute that point at it."""
    from usdhair.errors import SceneError

    scene = getattr(session, "scene", None)
    if error.prim or scene is None:
        return error
    for light in scene.lights:
        if light.texture_file and error.file == light.texture_file:
            return SceneError(
                f"{light.texture_file}: {error.message}",
                file=scene.stage_path,
                prim=light.prim_path,
                attribute="inputs:texture:file",
            )
    return error
