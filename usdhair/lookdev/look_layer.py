"""The look layer: every look-dev edit, kept apart from the source stage.

The layer is anonymous while editing and sits as the first sublayer of the stage's
session layer, so its opinions are stronger than anything in the source files and
nothing on disk changes until :meth:`LookLayer.save`. Saving writes a ``.usda`` whose
``subLayers`` is the source stage: rendering that file (``usdhair render look.usda``)
renders the source with the look applied, and the source stays untouched.

Undo / redo record, per edit, the value the look layer held before (or that it held
none); edits carrying the same ``gesture`` (one slider drag) are one undo step.
"""

from __future__ import annotations

import os
import tempfile
from dataclasses import dataclass

import usdhair
from usdhair.errors import OutputError, SceneError
from usdhair.lookdev import controls

_NONE = object()   # "the look layer had no opinion"

# Root layer metadata a saved look carries over, so tools that check stage hygiene
# (usdhair validate) see the same stage the source describes.
_STAGE_METADATA = ("defaultPrim", "upAxis", "metersPerUnit", "startTimeCode", "endTimeCode",
                   "timeCodesPerSecond", "framesPerSecond", "renderSettingsPrimPath")


@dataclass
class _Edit:
    prim: str
    name: str
    before: object
    after: object
    gesture: object


class LookLayer:
    def __init__(self, stage, look_path: str | None = None):
        from pxr import Sdf

        self.stage = stage
        self.layer = Sdf.Layer.CreateAnonymous("usdhair-look.usda")
        # An empty 'over' per curves prim up front: a prim spec appearing later is a
        # resync, which the render session counts as a geometry change.
        from pxr import UsdGeom

        for prim in stage.Traverse():
            if prim.IsA(UsdGeom.BasisCurves):
                Sdf.CreatePrimInLayer(self.layer, prim.GetPath())
        session = stage.GetSessionLayer()
        session.subLayerPaths.insert(0, self.layer.identifier)
        self._undo: list[_Edit] = []
        self._redo: list[_Edit] = []
        self.saved_state = {}
        if look_path and os.path.exists(look_path):
            self._load(look_path)

    # -- reading ------------------------------------------------------------------------
    def _load(self, path: str) -> None:
        """Take the opinions of a look saved earlier (its sublayers are the source, not
        part of the look)."""
        from pxr import Sdf, Tf

        try:
            saved = Sdf.Layer.FindOrOpen(path)
        except Tf.ErrorException as error:
            from usdhair.usd.scene import tf_error_reason

            raise SceneError(f"cannot read the look layer: {tf_error_reason(error)}", file=path) from None
        if saved is None:
            raise SceneError("cannot read the look layer", file=path)
        for prim_path, name, value in _authored(saved):
            self._author(prim_path, name, value)
        self.saved_state = self.state()

    def state(self) -> dict:
        """``{(prim path, attribute): value}`` of every hair attribute the look sets."""
        return {(p, n): v for p, n, v in _authored(self.layer)}

    @property
    def modified(self) -> bool:
        return self.state() != self.saved_state

    def value(self, prim_path: str, name: str):
        """The value the stage resolves now (JSON for the page), the look included."""
        prim = self.stage.GetPrimAtPath(prim_path)
        attribute = prim.GetAttribute(name) if prim else None
        value = attribute.Get() if attribute and prim.HasAPI(usdhair.SCHEMA_NAME) else None
        return controls.from_usd(name, value)

    # -- editing ------------------------------------------------------------------------
    def _spec_value(self, prim_path: str, name: str):
        from pxr import Sdf

        spec = self.layer.GetAttributeAtPath(Sdf.Path(prim_path).AppendProperty(name))
        if spec is None or not spec.HasDefaultValue():
            return _NONE
        return controls.from_usd(name, spec.default)

    def _author(self, prim_path: str, name: str, value) -> None:
        from pxr import Usd

        prim = self.stage.GetPrimAtPath(prim_path)
        if not prim:
            raise controls.EditError(f"no prim at {prim_path}")
        with Usd.EditContext(self.stage, self.layer):
            if value is _NONE:
                prim.GetAttribute(name).Clear()
                return
            if not prim.HasAPI(usdhair.SCHEMA_NAME):
                # The reader honours hair: attributes only on prims with the API.
                prim.ApplyAPI(usdhair.SCHEMA_NAME)
            prim.GetAttribute(name).Set(controls.to_usd(name, value))

    def set(self, prim_path: str, name: str, value, gesture=None) -> object:
        """Check ``value`` against the schema and author it; returns the checked value.
        Raises ``controls.EditError`` (nothing authored) when the schema refuses it."""
        value = controls.check_edit(name, value)
        top = self._undo[-1] if self._undo else None
        before = self._spec_value(prim_path, name)
        self._author(prim_path, name, value)
        if gesture is not None and top and top.gesture == gesture and (top.prim, top.name) == (prim_path, name):
            top.after = value
        else:
            self._undo.append(_Edit(prim_path, name, before, value, gesture))
        self._redo.clear()
        return value

    def undo(self) -> _Edit | None:
        if not self._undo:
            return None
        edit = self._undo.pop()
        self._author(edit.prim, edit.name, edit.before)
        self._redo.append(edit)
        return edit

    def redo(self) -> _Edit | None:
        if not self._redo:
            return None
        edit = self._redo.pop()
        self._author(edit.prim, edit.name, edit.after)
        self._undo.append(edit)
        return edit

    def restore(self, state: dict) -> None:
        """Make the look hold exactly ``state`` (from :meth:`state`), one undo step per
        changed attribute; used to switch between the A and B looks."""
        current = self.state()
        for key in sorted(set(current) | set(state)):
            if current.get(key, _NONE) != state.get(key, _NONE):
                before = current.get(key, _NONE)
                after = state.get(key, _NONE)
                self._author(*key, after)
                self._undo.append(_Edit(key[0], key[1], before, after, None))
        self._redo.clear()

    @property
    def can_undo(self) -> bool:
        return bool(self._undo)

    @property
    def can_redo(self) -> bool:
        return bool(self._redo)

    # -- saving -------------------------------------------------------------------------
    def export_text(self, path: str) -> str:
        """The ``.usda`` text of the look as saved at ``path``: the overrides, with the
        source stage as its sublayer (a relative path when one exists)."""
        from pxr import Sdf

        source = self.stage.GetRootLayer()
        out = Sdf.Layer.CreateAnonymous("usdhair-look-export.usda")
        out.TransferContent(self.layer)
        out.RemoveInertSceneDescription()     # the empty overs of prims never edited
        source_path = source.realPath or source.identifier
        try:
            reference = os.path.relpath(source_path, os.path.dirname(os.path.abspath(path)))
        except ValueError:   # another drive (Windows)
            reference = source_path
        out.subLayerPaths = [reference]
        for key in _STAGE_METADATA:
            if source.pseudoRoot.HasInfo(key):
                out.pseudoRoot.SetInfo(key, source.pseudoRoot.GetInfo(key))
        out.documentation = (f"usdhair look layer over {os.path.basename(source_path)} "
                             "(written by usdhair lookdev)")
        return out.ExportToString()

    def save(self, path: str) -> str:
        """Write the look atomically to ``path`` (temporary file beside it, flushed,
        then renamed), so a failed save leaves any earlier file as it was."""
        path = os.path.abspath(path)
        text = self.export_text(path)
        directory = os.path.dirname(path)
        try:
            fd, tmp = tempfile.mkstemp(prefix=f".{os.path.basename(path)}.", suffix=".tmp",
                                       dir=directory)
        except OSError as error:
            raise OutputError(f"cannot save the look: {error.strerror}", file=path) from None
        try:
            with os.fdopen(fd, "w", encoding="utf-8") as stream:
                stream.write(text)
                stream.flush()
                os.fsync(stream.fileno())
            mask = os.umask(0)
            os.umask(mask)
            os.chmod(tmp, 0o666 & ~mask)
            os.replace(tmp, path)
        except OSError as error:
            if os.path.exists(tmp):
                os.unlink(tmp)
            raise OutputError(f"cannot save the look: {error.strerror or error}", file=path) from None
        self.saved_state = self.state()
        return path


def _authored(layer):
    """``(prim path, attribute, value)`` of every authored hair attribute default."""
    found = []

    def visit(path):
        if path.IsPropertyPath():
            name = path.name
            if name in controls.controls():
                spec = layer.GetAttributeAtPath(path)
                if spec is not None and spec.HasDefaultValue():
                    found.append((str(path.GetPrimPath()), name, controls.from_usd(name, spec.default)))

    layer.Traverse(layer.pseudoRoot.path, visit)
    return sorted(found)
