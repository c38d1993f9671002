"""Print the learning curves of ``results/efficacy/runs/*.json`` as Markdown tables (issue #16).

    python benchmarks/efficacy_table.py                 # one row per run: length at each eval
    python benchmarks/efficacy_table.py --key pose_error_1s
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

RUNS = Path(__file__).resolve().parent / "results" / "efficacy" / "runs"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--key", default="ep_len_mean_s", help="curve field to tabulate")
    parser.add_argument("--every", type=int, default=50_000, help="show evaluations at multiples of this step")
    parser.add_argument("runs", nargs="*", help="run names (default: all)")
    args = parser.parse_args()
    files = sorted(RUNS.glob("*.json"))
    if args.runs:
        files = [f for f in files if f.stem.rsplit("-seed", 1)[0] in args.runs]
    results = [json.loads(f.read_text()) for f in files]
    marks = sorted({p["step"] for r in results for p in r["curve"] if p["step"] % args.every == 0})
    print(f"| run | steps/s | {' | '.join(f'{m // 1000}k' for m in marks)} | last (step) |")
    print("| --- | --- |" + " --- |" * (len(marks) + 1))
    for result in results:
        by_step = {p["step"]: p for p in result["curve"]}
        cells = [f"{by_step[m][args.key]:.2f}" if m in by_step and args.key in by_step[m] else "" for m in marks]
        last = result["curve"][-1]
        print(
            f"| {result['name']} | {result['train_steps_per_s']:.0f} | {' | '.join(cells)} | "
            f"{last.get(args.key, float('nan')):.2f} ({last['step'] // 1000}k) |"
        )


if __name__ == "__main__":
    main()
