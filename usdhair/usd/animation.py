"""Attributes that only time samples give a value: what a render at the default time
gets wrong.

A camera, points or a light animated only by time samples has no value at the default
time; without an authored time range (``startTimeCode``/``endTimeCode``) ``usdhair
render`` renders the default time, so the camera sits at the origin or the groom has no
points. ``usdhair validate`` warns about each such attribute (``time_sampled_only``)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass
class SampledOnly:
    prim: str  # the camera, curves or light the attribute moves
    owner: str  # the prim holding the attribute (the prim itself or an ancestor)
    attribute: str
    samples: int

    def message(self) -> str:
        moved = "" if self.owner == self.prim else f" (moves {self.prim})"
        return (
            f"has {self.samples} time sample(s) and no default value{moved}, and the stage "
            "authors no startTimeCode/endTimeCode: a render without --frame uses the "
            "default time, where it has no value"
        )


def _renderable(prim) -> bool:
    from pxr import UsdGeom, UsdLux

    return (
        prim.IsA(UsdGeom.Camera)
        or prim.IsA(UsdGeom.BasisCurves)
        or prim.IsA(UsdGeom.Mesh)
        or prim.HasAPI(UsdLux.LightAPI)
    )


def _sampled_only(attr) -> int:
    from pxr import Usd

    samples = attr.GetNumTimeSamples()
    if samples and attr.Get(Usd.TimeCode.Default()) is None:
        return samples
    return 0


def time_sampled_only(stage) -> list[SampledOnly]:
    """Attributes of cameras, curves, meshes and lights (and their ancestors' transforms)
    with time samples but no default value, when the stage authors no time range; each
    attribute once, named for the first prim it moves."""
    from pxr import Usd

    if stage.HasAuthoredTimeCodeRange():
        return []
    found, seen = [], set()
    for prim in stage.Traverse(Usd.TraverseInstanceProxies()):
        if not _renderable(prim):
            continue
        owner = prim
        while owner and not owner.IsPseudoRoot():
            own = owner == prim
            for attr in owner.GetAuthoredAttributes():
                name = attr.GetName()
                if not own and not name.startswith("xformOp"):
                    continue  # only an ancestor's transform moves this prim
                key = (str(owner.GetPath()), name)
                if key in seen:
                    continue
                samples = _sampled_only(attr)
                if samples:
                    seen.add(key)
                    found.append(SampledOnly(str(prim.GetPath()), key[0], name, samples))
            owner = owner.GetParent()
    return found
