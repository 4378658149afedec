"""Speed of the Monte Carlo cost engine (5.34)-(5.35), how it grows, its memory, d = 1..3.

N_MC = 1000 sampled ARX(10,10) models x 51 thetas x L = 50 steps, the prototype's policy
(5.38), with the per-pair closed-loop stability test. Peers measured in the same run: the
generic step-by-step loop, and python-control's feedback + forced_response per model and
theta (timed on a subset and scaled, reported as such).

    python benchmarks/mc_engine.py [--full]
"""

from __future__ import annotations

import sys

from mixtune.bench import engine
from mixtune.bench.report import print_figures

if __name__ == "__main__":
    print_figures(engine.run("--full" in sys.argv))
