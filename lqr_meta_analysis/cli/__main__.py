"""``python -m lqr_meta_analysis.cli``: the same as the ``lqr-meta`` console script."""

from __future__ import annotations

import sys

from . import main

sys.exit(main())
