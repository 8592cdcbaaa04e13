"""``--outputs-under DIR`` (or ``USDHAIR_OUTPUTS_UNDER`` for farms): every file a command
writes must land inside DIR.

A stage is untrusted input: its ``productName`` can be absolute, climb out with ``..`` or
pass through a symlink. With a root set, each output (RenderProduct files and their PNG
previews, ``-o``, ``--checkpoint``, wedge and turntable files) is resolved the way the file system will
resolve it (``os.path.realpath``: ``..`` and every symlink, the file's own included) and
refused when it falls outside the root, before anything is written (before
``rendering.publish.check_target`` probes a directory too). ``usdhair render`` (one
process or a farm, whose outputs the client publishes), ``usdhair wedge`` and ``usdhair
turntable`` all go through ``refuse_outside``. The flag wins over the variable; an empty variable is unset.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

ENV = "USDHAIR_OUTPUTS_UNDER"


@dataclass(frozen=True)
class Root:
    """The directory outputs must stay under (resolved), and how it was given."""

    path: str
    given_as: str  # "--outputs-under x (/abs/x)" or "USDHAIR_OUTPUTS_UNDER=/x", for messages


def root_from(flag: str | None, environ=None) -> Root | None:
    """The root the command runs under: ``flag``, else ``$USDHAIR_OUTPUTS_UNDER``, else
    None. UsageError when it is not an existing directory."""
    from usdhair.errors import UsageError

    environ = os.environ if environ is None else environ
    if flag is not None:
        text, given_as = flag, f"--outputs-under {flag}"
    elif environ.get(ENV):
        text = environ[ENV]
        given_as = f"{ENV}={text}"
    else:
        return None
    if not text or not os.path.isdir(text):
        raise UsageError(f"{given_as}: not an existing directory")
    real = os.path.realpath(text)
    return Root(real, given_as if real == os.path.abspath(text) else f"{given_as} ({real})")


def lands_inside(root: Root, path: str) -> bool:
    """Whether writing ``path`` would put the file inside ``root`` (``..`` and symlinks
    resolved; a path that does not exist yet is resolved as far as it exists)."""
    real = os.path.realpath(path)
    return os.path.commonpath([real, root.path]) == root.path


def refuse_outside(root: Root | None, targets) -> None:
    """Raise before anything is written when one of ``targets`` lands outside ``root``.

    ``targets``: ``(path, error)`` pairs; ``error(message)`` builds the exception that names
    where the path came from (the RenderProduct prim and its productName, or the flag). A
    None path is skipped; with no root, nothing is checked.
    """
    if root is None:
        return
    for path, error in targets:
        if path and not lands_inside(root, path):
            raise error(f"writes {os.path.realpath(path)}, outside {root.given_as}")


def named(label: str):
    """An ``error`` for ``refuse_outside`` that starts with ``label`` (``-o 'x.exr'``)."""
    from usdhair.errors import UsageError

    return lambda message: UsageError(f"{label} {message}")


def product_error(stage_file: str, product):
    """An ``error`` for ``refuse_outside`` naming the RenderProduct prim and its productName."""
    from usdhair.errors import SceneError

    return lambda message: SceneError(
        f"{product.name!r} {message}", file=stage_file, prim=product.path, attribute="productName"
    )
