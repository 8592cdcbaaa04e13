"""Film checkpoints: a film's float64 sums and sample count on disk, so a render can be
stopped and continued (``RenderSession.render(checkpoint=...)``); N passes in one go and
k passes, a checkpoint, then N − k passes give bit-identical films."""

from __future__ import annotations

import json
import os
import zipfile

import numpy as np

from usdhair.rendering import film as film_mod

CHECKPOINT_VERSION = 1


def save_checkpoint(path, film, **meta):
    """Write the film's sums and sample count, with ``meta`` (JSON-able: seed, options...), to .npz.

    Published like the images (rendering/publish.py): a verified temporary renamed over
    ``path``, so a failed or interrupted save never leaves a broken checkpoint behind."""
    from usdhair.rendering import publish

    arrays = {f"component_{name}": buf for name, buf in film.components.items()}
    info = {
        "version": CHECKPOINT_VERSION,
        "width": film.width,
        "height": film.height,
        "samples": film.samples,
        "meta": meta,
    }
    publish.write_file(
        os.fspath(path),
        lambda tmp: np.savez(
            tmp, coverage=film.coverage, depth=film.depth, info=np.array(json.dumps(info)), **arrays
        ),
        suffix=".npz",
        verify=publish.verify_npz,
    )


def save_checkpoint_or_warn(warnings, path, film, meta):
    """A checkpoint that cannot be written (full disk) must not cost the render: append a
    warning once per reason to ``warnings`` and go on; the previous checkpoint stays as it was."""
    from usdhair.rendering import publish

    try:
        save_checkpoint(path, film, **meta)
    except publish.OutputError as error:
        warning = f"{error} (the render went on; the previous checkpoint, if any, is untouched)"
        if warning not in warnings:
            warnings.append(warning)


class CheckpointError(ValueError):
    """A file ``load_checkpoint`` cannot continue from; ``reason`` says why."""

    def __init__(self, path, reason):
        self.path, self.reason = os.fspath(path), reason
        super().__init__(f"{self.path}: {reason}")


def load_checkpoint(path):
    """(film, meta) from a ``save_checkpoint`` file; the film continues where it stopped.

    A file that is not one (empty, truncated, foreign, another version) raises
    CheckpointError naming it."""
    try:
        return _read_checkpoint(path)
    except CheckpointError:
        raise
    except (OSError, EOFError, ValueError, KeyError, TypeError, zipfile.BadZipFile) as error:
        raise CheckpointError(
            path, f"not a usdhair checkpoint ({type(error).__name__}: {' '.join(str(error).split())})"
        ) from None


def _read_checkpoint(path):
    with np.load(os.fspath(path), allow_pickle=False) as data:
        info = json.loads(str(data["info"]))
        if info.get("version") != CHECKPOINT_VERSION:
            raise CheckpointError(
                path, f"checkpoint version {info.get('version')} is not {CHECKPOINT_VERSION}"
            )
        film = film_mod.Film(info["width"], info["height"])
        film.samples = int(info["samples"])
        film.coverage[:] = data["coverage"]
        film.depth[:] = data["depth"]
        for name in film.components:
            key = f"component_{name}"
            if key in data:
                film.components[name][:] = data[key]
    return film, info["meta"]


def check_compatible(path, saved, expected, defaults=None):
    """Raise ValueError naming the first entry of ``expected`` that a loaded checkpoint's
    meta ``saved`` differs in; ``defaults`` stand for entries older checkpoints lack."""
    defaults = defaults or {}
    for name, value in expected.items():
        if saved.get(name, defaults.get(name)) != value:
            raise ValueError(
                f"{os.fspath(path)}: checkpoint {name} {saved.get(name)!r} differs from {value!r}"
            )
