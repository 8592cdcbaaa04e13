"""Frame tokens in output names: husk's ``$F`` / ``$F2``..``$F9`` and usdrecord's ``#`` runs.

``$F`` is the frame number, ``$F4`` the frame zero-padded to 4 digits, ``####`` the frame
padded to the length of the run. A fractional frame keeps its fraction after the padded
integer part (``$F4`` at 12.5 gives ``0012.5``), so no two frames share a name.
"""

from __future__ import annotations

import math
import re

_TOKEN = re.compile(r"\$F([2-9])?(?![0-9A-Za-z])|#+")  # $F2_v1 is a token, $FOO is not


def has_frame_token(name: str) -> bool:
    return bool(_TOKEN.search(name))


def _frame_text(frame: float, width: int) -> str:
    whole = math.trunc(frame)
    fraction = abs(frame - whole)
    text = f"{int(whole):0{width}d}"  # printf's %04d: a minus sign takes a digit's place
    if fraction:
        text += f"{fraction:.6f}".rstrip("0")[1:]  # ".5"
    return text


def expand(name: str, frame: float | None) -> str:
    """``name`` with its frame tokens replaced by ``frame`` (None: returned unchanged)."""
    if frame is None:
        return name

    def replace(match):
        text = match.group(0)
        width = len(text) if text.startswith("#") else int(match.group(1) or 1)
        return _frame_text(frame, width)

    return _TOKEN.sub(replace, name)
