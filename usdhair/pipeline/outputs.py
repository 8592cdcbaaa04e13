"""A rendered frame's files: the EXR header entries, and the EXR with its PNG preview
published together through ``usdhair.rendering.publish`` (verified temporaries, a lock,
all or none: a failure or a signal leaves the old pair as it was)."""

from __future__ import annotations

import os


def header_int(value):
    """EXR header ints are 32-bit: larger values (a big seed) go in as text."""
    return value if -(2**31) <= value < 2**31 else str(value)


def publish_pair(out_path, preview, images, metadata):
    """Publish the EXR (every layer of ``images``) and, unless ``preview`` is None, its
    PNG preview of the beauty, together. Returns ``publish.Published``."""
    from usdhair.rendering import output, publish

    publish.make_directory_for(out_path)
    files = [output.exr_file(out_path, images, metadata)]
    if preview:
        beauty = images["beauty"]
        files.append(
            output.preview_file(
                preview, beauty[..., :3], alpha=beauty[..., 3], source_colorspace=output.working_space()
            )
        )
    return publish.publish_files(files)


def published_paths(published):
    return [os.path.abspath(p) for p in published.targets]
