"""Where a stage's relative paths point: its folder, and whether a path leaves that tree.

One rule for ``usdhair validate`` and ``usdhair render``: a relative ``productName``
resolves against the folder of the stage's root layer (not the working directory), so a
stage renders to the same place wherever it is rendered from, and validate's warning about
products that leave the stage's folder describes the files the render really writes.
"""

from __future__ import annotations

import os


def stage_folder(stage) -> str | None:
    """The absolute folder of the stage's root layer; None for a stage not on disk."""
    path = stage.GetRootLayer().realPath
    return os.path.dirname(os.path.abspath(path)) if path else None


def outside(folder: str, path: str) -> bool:
    """Whether ``path`` (absolute) lies outside the directory tree ``folder`` (lexically)."""
    path, folder = os.path.normpath(path), os.path.normpath(folder)
    return os.path.commonpath([path, folder]) != folder
