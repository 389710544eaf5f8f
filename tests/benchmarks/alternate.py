# Charter: before/after comparisons on a machine whose speed moves by tens of percent from
# one minute to the next: a benchmark run in a checkout of an older commit and in this
# tree by turns, the same minutes, and a figure from each output summarised per side.
"""Run a benchmark alternately in a checkout of REF and in this tree.

    python -m tests.benchmarks.alternate REF [--runs N] [--figure REGEX ...] -- BENCH [ARGS...]

``BENCH`` is a module of ``tests.benchmarks`` (``bench_montecarlo batch 10000 1``, say); it
must exist at ``REF`` too. REF's checkout is a temporary ``git worktree`` (removed at the
end) run with this tree's virtual environment, each side with its own code on
``PYTHONPATH``. Each run's last output line is printed as it comes; with ``--figure`` (as
often as there are figures), the number matched by REGEX's group in each output (e.g.
``'in ([0-9.]+) s CPU'``) is summarised per side: lowest, median and highest. This is how
docs/performance.md's "alternated" figures were measured (sessions 11-17).
"""

from __future__ import annotations

import argparse
import os
import re
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

from tests.helpers import ROOT


def _run(tree: Path, bench: list[str]) -> str:
    env = dict(os.environ, PYTHONPATH=str(tree))
    out = subprocess.run([sys.executable, "-m", f"tests.benchmarks.{bench[0]}", *bench[1:]],
                         cwd=tree, env=env, capture_output=True, text=True, check=False)
    if out.returncode != 0:
        raise SystemExit(f"{bench[0]} failed in {tree}: {out.stderr.strip()[-500:]}")
    return out.stdout


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m tests.benchmarks.alternate",
                                description=__doc__.split("\n\n")[0])
    p.add_argument("ref", help="the commit to compare this tree with")
    p.add_argument("--runs", type=int, default=5, help="runs on each side (default 5)")
    p.add_argument("--figure", action="append", default=[],
                   help="a regular expression with one group: a figure (repeatable)")
    argv = sys.argv[1:] if argv is None else argv
    if "--" not in argv or argv.index("--") == len(argv) - 1:
        p.error("name a benchmark after --: ... -- BENCH [ARGS...]")
    cut = argv.index("--")
    args, bench = p.parse_args(argv[:cut]), argv[cut + 1:]
    figures = [re.compile(f) for f in args.figure]
    got: dict[tuple[int, str], list[float]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        old = Path(tmp) / "ref"
        subprocess.run(["git", "worktree", "add", "--detach", "-q", str(old), args.ref],
                       cwd=ROOT, check=True)
        try:
            for i in range(args.runs):
                for side, tree in (("ref", old), ("tree", ROOT)):
                    out = _run(tree, bench)
                    last = out.strip().splitlines()[-1] if out.strip() else ""
                    print(f"{i + 1} {side}: {last}", flush=True)
                    for k, figure in enumerate(figures):
                        if m := figure.search(out):
                            got.setdefault((k, side), []).append(float(m.group(1)))
        finally:
            subprocess.run(["git", "worktree", "remove", "--force", str(old)], cwd=ROOT,
                           check=False)
    for (k, side), values in sorted(got.items()):
        print(f"{args.figure[k]!r} {side} ({args.ref if side == 'ref' else 'this tree'}): "
              f"lowest {min(values):g}, median {statistics.median(values):g}, highest "
              f"{max(values):g} over {len(values)} runs")
    return 0


if __name__ == "__main__":
    sys.exit(main())
