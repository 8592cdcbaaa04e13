"""Which time codes a command renders.

Frame specs follow usdrecord and husk: one frame ``12``, an inclusive range ``1-24`` or
``1:24``, a step ``1:24x2`` (or ``1-24x2``), comma lists of any of those (``1,5,10-12``), and
husk's ``-f START -n COUNT -i INC``. Frames may be fractional (USD time codes are floats).

Without a frame, a stage with an authored time range renders its ``startTimeCode`` (as
usdrecord does): a camera or groom animated only by time samples has no value at the
default time, so the default time would render the wrong picture or none.
"""

from __future__ import annotations

import math
import re

# More frames than any shot: a typo such as 1-1000000 fails here rather than after hours.
MAX_FRAMES = 100_000

_NUMBER = r"[-+]?(?:\d+(?:\.\d*)?|\.\d+)"
_ITEM = re.compile(rf"^\s*({_NUMBER})\s*(?:[-:]\s*({_NUMBER})\s*(?:x\s*({_NUMBER}))?)?\s*$")


class FrameSpecError(ValueError):
    """A frame spec that cannot be read; the message says what is wrong with it."""


def _number(text, spec):
    value = float(text)
    if not math.isfinite(value):
        raise FrameSpecError(f"{spec!r}: {text!r} is not a finite frame")
    return value


def _steps(start, end, step, spec):
    if step <= 0:
        raise FrameSpecError(f"{spec!r}: the step must be positive")
    if end < start:
        raise FrameSpecError(f"{spec!r}: the range ends before it starts")
    # Frames are start + k * step (no running sum: 0.1 steps do not drift).
    count = int(math.floor((end - start) / step + 1e-9)) + 1
    if count > MAX_FRAMES:
        raise FrameSpecError(f"{spec!r}: {count} frames is more than {MAX_FRAMES}")
    return [start + k * step for k in range(count)]


def parse_frames(spec: str) -> list[float]:
    """The frames of a spec, in the order written (duplicates removed, first kept)."""
    if not spec or not spec.strip():
        raise FrameSpecError("empty frame spec")
    frames = []
    for item in spec.split(","):
        match = _ITEM.match(item)
        if not match:
            raise FrameSpecError(
                f"{spec!r}: cannot read {item.strip()!r} (expected 12, 1-24, 1:24x2 or a comma list of those)"
            )
        start = _number(match.group(1), spec)
        if match.group(2) is None:
            frames.append(start)
            continue
        end = _number(match.group(2), spec)
        step = _number(match.group(3), spec) if match.group(3) else 1.0
        frames.extend(_steps(start, end, step, spec))
    seen, ordered = set(), []
    for frame in frames:
        if frame not in seen:
            seen.add(frame)
            ordered.append(frame)
    if len(ordered) > MAX_FRAMES:
        raise FrameSpecError(f"{spec!r}: {len(ordered)} frames is more than {MAX_FRAMES}")
    return ordered


def husk_frames(start: float, count: int, increment: float = 1.0) -> list[float]:
    """husk's ``-f START -n COUNT -i INC``: COUNT frames from START, INC apart."""
    if not math.isfinite(start) or not math.isfinite(increment):
        raise FrameSpecError("the start frame and the increment must be finite")
    if count < 1:
        raise FrameSpecError(f"the frame count must be at least 1, got {count}")
    if count > MAX_FRAMES:
        raise FrameSpecError(f"{count} frames is more than {MAX_FRAMES}")
    if increment <= 0:
        raise FrameSpecError(f"the increment must be positive, got {increment:g}")
    return [start + k * increment for k in range(count)]


def default_time(stage):
    """(time, reason) rendered when no frame is given: the stage's ``startTimeCode``
    when it authors a time range, else None (the default time). ``reason`` is a log line
    or None."""
    if stage.HasAuthoredTimeCodeRange():
        start = float(stage.GetStartTimeCode())
        return start, f"no --frame: rendering the stage's startTimeCode {start:g}"
    return None, None


def format_frame(frame) -> str:
    """A frame for messages: ``12``, ``12.5``, or ``default``."""
    return "default" if frame is None else f"{frame:g}"
