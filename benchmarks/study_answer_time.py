"""The study's answer time on the prototype (the default study, `auto`): in process, from `tell`
to the next `ask`; and through the CLI, every command a new process, on a 1-D and a 2-D study.

    python benchmarks/study_answer_time.py [--full] [--cli-only]
"""

from __future__ import annotations

import sys

from mixtune.bench import study
from mixtune.bench.report import print_figures

if __name__ == "__main__":
    figures = [] if "--cli-only" in sys.argv else study.run("--full" in sys.argv)
    print_figures(figures + study.cli("--full" in sys.argv))
