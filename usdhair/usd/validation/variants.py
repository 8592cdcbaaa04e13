"""Every combination of a stage's variant selections, for ``usdhair validate --all-variants``.

A variant can hide a bad value that the authored selection never shows, so each
combination is composed in turn and validated. Selections are authored in the stage's
session layer (never saved: the files on disk are untouched), and the session layer is put
back as it was afterwards. Variant sets on any prim count, nested ones too: a set that
appears only under another set's variant is enumerated under that variant. The number of
combinations is capped (``MAX_COMBINATIONS`` by default), and ``Combinations.capped`` says
whether the cap cut the walk short.
"""

from __future__ import annotations

from collections.abc import Iterator

from pxr import Usd

MAX_COMBINATIONS = 64

Selection = tuple  # ((prim path, variant set, variant name), ...) in traversal order


class Combinations:
    """Iterating composes the stage with each combination in turn and yields its
    ``Selection``; at most ``limit`` of them (``capped`` is then True if there were more)."""

    def __init__(self, stage: Usd.Stage, limit: int = MAX_COMBINATIONS):
        self.stage = stage
        self.limit = limit
        self.count = 0
        self.capped = False

    def __iter__(self) -> Iterator[Selection]:
        session = self.stage.GetSessionLayer()
        saved = session.ExportToString()
        self.count, self.capped = 0, False
        try:
            yield from self._walk(())
        finally:
            session.ImportFromString(saved)

    def visible_total(self) -> int:
        """The combinations of the variant sets visible with the current selections (nested
        sets under other variants come on top of it)."""
        total = 1
        for _, _, names in variant_sets(self.stage):
            total *= len(names)
        return total

    def _walk(self, chosen: Selection) -> Iterator[Selection]:
        pending = _next_unchosen(self.stage, chosen)
        if pending is None:
            if self.count >= self.limit:
                self.capped = True
                return
            self.count += 1
            yield chosen
            return
        prim_path, set_name, names = pending
        for name in names:
            if self.capped:
                return
            _select(self.stage, prim_path, set_name, name)
            yield from self._walk((*chosen, (prim_path, set_name, name)))
        _select(self.stage, prim_path, set_name, None)  # as before this set was walked


def variant_sets(stage: Usd.Stage) -> list[tuple[str, str, list[str]]]:
    """``(prim path, set name, variant names)`` of every variant set with variants on the
    composed stage, in traversal order."""
    found = []
    for prim in stage.Traverse():
        sets = prim.GetVariantSets()
        for set_name in sets.GetNames():
            names = list(sets.GetVariantSet(set_name).GetVariantNames())
            if names:
                found.append((str(prim.GetPath()), set_name, names))
    return found


def _next_unchosen(stage, chosen):
    done = {(path, set_name) for path, set_name, _ in chosen}
    return next((item for item in variant_sets(stage) if item[:2] not in done), None)


def _select(stage, prim_path, set_name, name):
    """Author ``name`` as the selection in the session layer (None: clear it there)."""
    with Usd.EditContext(stage, stage.GetSessionLayer()):
        prim = stage.GetPrimAtPath(prim_path)
        if not prim:  # a prim only a previous branch's variant made
            return
        vset = prim.GetVariantSets().GetVariantSet(set_name)
        if name is None:
            vset.ClearVariantSelection()
        else:
            vset.SetVariantSelection(name)


def label(selection: Selection) -> str:
    """``[look=red shape=long]``; a set name on more than one prim is written with its
    prim (``/World/a:look=red``)."""
    sets = [set_name for _, set_name, _ in selection]
    parts = [
        f"{path}:{set_name}={name}" if sets.count(set_name) > 1 else f"{set_name}={name}"
        for path, set_name, name in selection
    ]
    return "[" + " ".join(parts) + "]"
