"""Wall time of the prototype sweep in process, on 2 Dask workers, and on a LocalCluster passed by address.

The same sweep (same seed) three times; prints the wall times, the speed-ups and whether the
results are identical. Quick: 24 runs; --full: the README's 200 runs.

    python benchmarks/sweep_workers.py [--full]
"""

from __future__ import annotations

import sys

from mixtune.bench import sweep
from mixtune.bench.report import print_figures

if __name__ == "__main__":
    print_figures(sweep.run("--full" in sys.argv))
