"""``python -m lqr_meta_analysis.cli``: the same as the ``lqr-meta`` console script."""

from __future__ import annotations

import sys

from . import main

if __name__ == "__main__":
    sys.exit(main())
