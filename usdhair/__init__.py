"""usdhair: USD-native, art-directable hair shading and rendering.

Importing the package registers the ``HairShadingAPI`` schema plugin with USD. Registration
only takes effect if it happens before anything touches the schema registry (a typed prim
defined, a stage opened, ``Usd.SchemaRegistry()`` called); a late registration is silently
ignored by USD, so we check the result and fail loudly instead.

The same plugInfo.json declares the ``usdhair:*`` validators for UsdValidation in a
``"Type": "python"`` plugin named ``usdhair``: a tool with usdhair/schema on
PXR_PLUGINPATH_NAME sees their metadata without importing anything of ours, and USD imports
this package the first time it needs one. So importing the package registers their
implementations too (by importing :mod:`usdhair.usd.validation`), whoever imports it first.
"""

from __future__ import annotations

import os
import pathlib
import signal
import sys


def _quiet_interrupt_while_importing() -> None:
    """For the ``usdhair`` command: a Ctrl-C while the package imports (pxr, numpy, the
    validators: about half a second) ends it with one line and exit 130, as during a render,
    not a traceback. The end of this module gives Python its KeyboardInterrupt back."""
    if os.path.basename(sys.argv[0] if sys.argv else "") != "usdhair":
        return

    def interrupted(*_):
        sys.stderr.write("usdhair: interrupted while starting; nothing was written\n")
        os._exit(130)

    global _import_interrupt_handler
    try:
        if signal.getsignal(signal.SIGINT) is signal.default_int_handler:  # not ignored
            signal.signal(signal.SIGINT, interrupted)
            _import_interrupt_handler = interrupted
    except ValueError:  # not the main thread
        pass


_import_interrupt_handler = None


_quiet_interrupt_while_importing()

from usdhair import numba_cache as _numba_cache  # noqa: E402

_numba_cache.configure()  # before any module compiles a kernel (see numba_cache.py)

__version__ = "0.1.0"

SCHEMA_NAME = "HairShadingAPI"
SCHEMA_TYPE_NAME = "UsdHairHairShadingAPI"
_SCHEMA_DIR = pathlib.Path(__file__).resolve().parent / "schema"


class SchemaRegistrationError(RuntimeError):
    """The usdHair schema plugin could not be registered (or was registered too late)."""


def _register_schema() -> None:
    from pxr import Plug, Usd

    Plug.Registry().RegisterPlugins(str(_SCHEMA_DIR))
    if Usd.SchemaRegistry().FindAppliedAPIPrimDefinition(SCHEMA_NAME) is None:
        raise SchemaRegistrationError(
            f"usdhair: the {SCHEMA_NAME} schema from {_SCHEMA_DIR} did not register. USD ignores "
            "schema plugins registered after its schema registry was first used: import usdhair "
            "before opening stages or touching Usd.SchemaRegistry()."
        )


_register_schema()


def render(stage_or_path, **options):
    """Render a stage (a ``Usd.Stage`` or a path) and return the film: ``{aov: array}``.

    See :func:`usdhair.render` for the options.
    """
    from usdhair.rendering import session as _session

    return _session.render(stage_or_path, **options)


def _register_validators() -> None:
    # USD loads the "usdhair" validator plugin with a plain `import usdhair`, a no-op once
    # the package is imported, so the registration cannot wait for a later import.
    from usdhair.usd import validation  # noqa: F401  (registers the validators on import)


_register_validators()


def _end_quiet_interrupt() -> None:
    # Only the import is covered: afterwards Ctrl-C is Python's KeyboardInterrupt again,
    # whatever script imported us (a wrapper named usdhair keeps its own except/finally).
    if _import_interrupt_handler is not None and signal.getsignal(signal.SIGINT) is _import_interrupt_handler:
        signal.signal(signal.SIGINT, signal.default_int_handler)


_end_quiet_interrupt()
