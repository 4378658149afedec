"""The study's answer time: from `tell` to the next `ask` on the prototype (the default study, `auto`).

    python benchmarks/study_answer_time.py [--full]
"""

from __future__ import annotations

import sys

from mixtune.bench import study
from mixtune.bench.report import print_figures

if __name__ == "__main__":
    print_figures(study.run("--full" in sys.argv))
