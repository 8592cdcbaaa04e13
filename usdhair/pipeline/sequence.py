"""The frames × products plan of one render command, and the frames loop.

A plan is a list of ``Job``: one frame and the files it writes (one per RenderProduct, or
the single ``-o`` file). Everything that can be wrong with the plan is found before the
first pixel: a frame range whose names have no frame token, two outputs with one name,
an output that cannot be written.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field

from usdhair.pipeline import tokens
from usdhair.pipeline.products import Product


class PlanError(ValueError):
    """A plan that would overwrite or mis-name outputs (a usage error)."""


@dataclass
class Output:
    product: Product
    path: str  # the EXR, tokens expanded
    preview: str | None  # the PNG beside it, or None
    all_layers: bool = False  # -o: every layer rendered goes in this file


@dataclass
class Job:
    frame: float | None
    outputs: list = field(default_factory=list)


def default_name(stage_path: str) -> str:
    return os.path.splitext(os.path.basename(stage_path))[0] + ".exr"


def preview_name(exr_path: str) -> str:
    """The PNG preview written beside an EXR."""
    return os.path.splitext(exr_path)[0] + ".png"


def make_plan(frames, products, *, output=None, stage_path="", preview=True) -> list[Job]:
    """Jobs for ``frames`` writing ``products`` (``output``, the -o name, replaces them with
    one file of every layer). PlanError when names would collide."""
    if output:
        targets = [(Product("", output, None), True)]
    elif products:
        targets = [(product, False) for product in products]
    else:
        targets = [(Product("", default_name(stage_path), None), True)]
    if frames == [None]:  # the default time: no frame number to put in a name
        for product, _ in targets:
            if tokens.has_frame_token(product.name):
                raise PlanError(f"{product.name}: the name has a frame token ($F, $F4, ####); give --frame")
    if len(frames) > 1:
        for product, _ in targets:
            if not tokens.has_frame_token(product.name):
                where = f"{product.path}.productName " if product.path else "-o "
                raise PlanError(
                    f"{where}{product.name!r} has no frame token ($F, $F4 or ####): "
                    f"{len(frames)} frames would write one file"
                )
    jobs, seen = [], {}
    for frame in frames:
        job = Job(frame)
        for product, all_layers in targets:
            path = product.target(tokens.expand(product.name, frame))
            key = os.path.abspath(path)
            if key in seen:
                raise PlanError(f"{path!r} would be written twice ({seen[key]} and {product.path or '-o'})")
            seen[key] = product.path or "-o"
            job.outputs.append(Output(product, path, preview_name(path) if preview else None, all_layers))
        jobs.append(job)
    return jobs


def is_complete_exr(path: str) -> bool:
    """True if ``path`` is an EXR whose every pixel reads back (not truncated or empty)."""
    if not os.path.isfile(path) or os.path.getsize(path) == 0:
        return False
    import OpenImageIO as oiio

    # ImageInput, not ImageBuf: the image cache would answer for a file since replaced.
    image = oiio.ImageInput.open(os.fspath(path))
    if image is None:
        oiio.geterror()  # a truncated file's message is our answer, not a warning at exit
        return False
    try:
        return image.spec().width > 0 and image.read_image(oiio.FLOAT) is not None
    finally:
        image.geterror()
        image.close()


def pending(jobs) -> tuple[list, list]:
    """(jobs with an output missing or incomplete, jobs already done)."""
    todo, done = [], []
    for job in jobs:
        (done if all(is_complete_exr(out.path) for out in job.outputs) else todo).append(job)
    return todo, done
