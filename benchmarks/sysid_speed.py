"""Speed of the kernel-based fits: TC and DC FIR (n = 100) and ARX(10,10) TC on N = 10 000 samples.

Peers measured in the same run: an independent textbook implementation of the same TC
estimator (QR once, Chen & Ljung's square-root likelihood, Nelder-Mead), and, for one
likelihood evaluation, the naive form that re-solves the N x n system each time.

    python benchmarks/sysid_speed.py [--full]
"""

from __future__ import annotations

import sys

from mixtune.bench import sysid
from mixtune.bench.report import print_figures

if __name__ == "__main__":
    print_figures(sysid.speed("--full" in sys.argv))
