"""Print the coverage of tarp report's 95% intervals on simulated seeds as a markdown table (docs/results.md,
"Intervals at 3-10 seeds"): Student-t for a mean over seeds, a t interval on the log-ratio for a ratio of
two groups' means. The simulation is tarp_core/report/coverage.py's; tests/test_intervals.py asserts
the same numbers' bounds.

    python scripts/interval_coverage.py [--trials 4000] [--seed 0]
"""

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout without installing

from tarp_core.report.coverage import DEFAULT_SEED, DEFAULT_TRIALS, coverage_markdown, coverage_table  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=DEFAULT_TRIALS, help="simulated studies per case")
    parser.add_argument("--seed", type=int, default=DEFAULT_SEED)
    args = parser.parse_args()
    if args.trials < 1:
        parser.error(f"--trials must be at least 1, got {args.trials}")
    print(coverage_markdown(coverage_table(trials=args.trials, seed=args.seed)), end="")


if __name__ == "__main__":
    main()
