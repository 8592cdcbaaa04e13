"""Compatibility name of :mod:`usdhair.usd.validation` (the validators moved into that package).

``from usdhair.usd import validate`` keeps working for callers written before the split;
new code imports ``usdhair.usd.validation``.
"""

import sys

from usdhair.usd.validation import *  # noqa: F401,F403  (the public API, re-exported)
from usdhair.usd.validation import __all__, main  # noqa: F401

if __name__ == "__main__":
    sys.exit(main())
