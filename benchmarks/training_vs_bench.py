"""Training throughput against the bare engine on the same rollouts, in one run.

    python benchmarks/training_vs_bench.py [--json] [--workers N] [--updates 3] [--protocol paper]

Same as ``dmp-drake bench --training``: the engine at the bench's rollout length (T) and at the
training's (T + 1 s hold), then, per stage (f1, f2) and per training loop (``barrier``: the loop
before issue 12.5, one engine.run and one checkpoint per update; ``overlap``: today's), a short
real training and the very batches it ran replayed through the engine on the same warm workers.
"""

import sys

from dmp_drake.cli import main

if __name__ == "__main__":
    sys.exit(main(["bench", "--training", *sys.argv[1:]]))
