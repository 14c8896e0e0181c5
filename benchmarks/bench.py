"""Rollout throughput: the naive pydrake way vs the dmp_drake engine, in one run.

    python benchmarks/bench.py [--json] [--workers N] [--naive 8] [--engine 2000] [--rounds 3] [--pairs 15]

Same as ``dmp-drake bench``.
"""

import sys

from dmp_drake.cli import main

if __name__ == "__main__":
    sys.exit(main(["bench", *sys.argv[1:]]))
