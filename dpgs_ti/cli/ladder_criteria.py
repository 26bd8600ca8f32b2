"""Check the ablation ladder's goals on a benchmark's results.json (any version that lists its runs).

    python tools/ladder_criteria.py out/bench/results.json
    python tools/ladder_criteria.py docs/benchmark/results.json --json

Prints the criteria table (dpgs_ti/benchmark/criteria.py: full DP-GS's goal, its margins over
L_normal only and the PGSR-style baseline, each cumulative rung against the one before within the
pooled seed spread); --json prints them as one JSON object instead. Exit status 0 whether or not
they are met (a measurement, not a test); 2 for a file that is not a benchmark's results.json.
"""

import argparse
import json
import sys


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("results", help="results.json written by tools/benchmark.py")
    p.add_argument("--json", action="store_true", help="one JSON object instead of the markdown table")
    args = p.parse_args(argv)

    from dpgs_ti.benchmark.criteria import criteria_markdown, ladder_criteria

    try:
        with open(args.results) as f:
            payload = json.load(f)
        records, scenes = payload["runs"], payload["scenes"]
    except (OSError, ValueError, KeyError, TypeError) as err:
        p.error(f"{args.results}: not a benchmark results.json ({type(err).__name__}: {err})")
    criteria = ladder_criteria(records, scenes)
    print(json.dumps(criteria) if args.json else "\n".join(criteria_markdown(criteria)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
