"""Fusion + acquisition time per query of ``auto`` for d = 1 ... 4, beside the thesis's fusion.

See :mod:`mixtune.bench.fusion` for what is timed.

    python benchmarks/fusion_acquisition.py [--full]
"""

from __future__ import annotations

import sys

from mixtune.bench import fusion
from mixtune.bench.report import print_figures

if __name__ == "__main__":
    print_figures(fusion.run("--full" in sys.argv))
