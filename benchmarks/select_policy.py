"""Choose a policy among checkpoints for its gait, by a rule fixed before any test seed is played.

The rule: of the candidates whose mean episode on the selection seeds lasts at least
``--min-seconds``, the one whose stride period (the mean over the episodes that lasted two clip
cycles, as ``sb3-tempo evaluate`` reports it) is closest to the clip's; ties go to the longer
mean episode. Only the chosen candidate is then played on the test seeds, which neither the
training, its evaluations nor the selection used, and its figures there are the ones to report.

Each candidate is a policy or run folder (``model.zip``, ``vecnormalize.pkl``, ``run.json``),
given as ``NAME=FOLDER``. ``--cache DIR`` keeps each candidate's selection figures (keyed by
its model file's sha256 and the seeds), so candidates can be added as a run writes checkpoints
and only the new ones are played.

    python benchmarks/select_policy.py s1-201k=/work/keep/snap/run4/201555 s0-250k=benchmarks/results/efficacy/v11-crossq-run4-seed0/policy --cache /tmp/selection --out selection.json
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import sys
from pathlib import Path
from typing import Any, Sequence

#: The efficacy run's 10 evaluation seeds and the 20 selection seeds ``sb3-tempo export`` was given.
SELECTION = ("10000:10", "500000:20")


def parse_seeds(text: str) -> list[int]:
    """``"FIRST:COUNT"`` as the list of seeds."""
    first, sep, count = text.partition(":")
    try:
        seeds = list(range(int(first), int(first) + int(count)))
    except ValueError:
        seeds = []
    if not sep or not seeds:
        raise ValueError(f"seeds: expected FIRST:COUNT with a positive COUNT, got {text!r}")
    return seeds


def parse_candidate(text: str) -> tuple[str, Path]:
    """``"NAME=FOLDER"`` (or a bare folder, named by itself)."""
    name, sep, folder = text.partition("=")
    return (name, Path(folder)) if sep and name else (text, Path(text))


def choose(rows: Sequence[dict[str, Any]], min_seconds: float) -> str | None:
    """The rule: the name of the eligible row whose stride error is smallest (ties: longer episodes).

    A row is eligible when its ``episode_seconds_mean`` is at least ``min_seconds`` and it has a
    ``stride_error``.
    """
    eligible = [r for r in rows if r["episode_seconds_mean"] >= min_seconds and r.get("stride_error") is not None]
    if not eligible:
        return None
    return min(eligible, key=lambda r: (r["stride_error"], -r["episode_seconds_mean"]))["name"]


def figures(summary: dict[str, Any]) -> dict[str, Any]:
    """What the rule and the report read of ``evaluate_policy``'s summary."""
    keys = ("episodes", "episode_seconds_mean", "episode_seconds_max", "falls", "pose_error_1s", "clip_period",
            "gait_searched_episodes", "stride_period", "stride_episodes", "stride_error", "strides_within_tolerance")  # fmt: skip
    return {key: summary.get(key) for key in keys}


def play(folder: Path, seeds: Sequence[int]) -> dict[str, Any]:
    """Deterministic episodes of the policy in ``folder``, one per seed, on the run's motion."""
    from sb3_tempo.evaluation import evaluate_policy
    from sb3_tempo.runs import load_run

    run = load_run(folder)
    env = run.make_env(run.motion_type or "walk")
    try:
        return figures(evaluate_policy(run.model, env, seeds, observation_normalizer=run.normalizer)["summary"])
    finally:
        env.close()


def model_digest(folder: Path) -> str:
    path = folder / "model.zip"
    if not path.is_file():
        raise FileNotFoundError(f"{folder}: expected a policy folder with model.zip")
    return hashlib.sha256(path.read_bytes()).hexdigest()


def selection_row(name: str, folder: Path, seeds: list[int], cache: Path | None) -> dict[str, Any]:
    """A candidate's figures on the selection seeds, from ``cache`` where it holds them."""
    digest = model_digest(folder)
    cached = cache / f"{digest[:16]}.json" if cache is not None else None
    if cached is not None and cached.is_file():
        stored = json.loads(cached.read_text())
        if stored.get("sha256") == digest and stored.get("seeds") == seeds:
            return {"name": name, "folder": str(folder), **stored["figures"]}
    row = play(folder, seeds)
    if cached is not None:
        cache.mkdir(parents=True, exist_ok=True)
        partial = cached.with_suffix(".tmp")
        partial.write_text(json.dumps({"sha256": digest, "seeds": seeds, "figures": row}))
        partial.replace(cached)
    return {"name": name, "folder": str(folder), **row}


def select(candidates: Sequence[tuple[str, Path]], selection: list[int], min_seconds: float, test: list[int], cache: Path | None = None) -> dict[str, Any]:
    """Apply the rule to ``candidates`` on the ``selection`` seeds, then play the chosen one on ``test``."""
    names = [name for name, _ in candidates]
    if len(set(names)) != len(names):
        raise ValueError(f"candidates: expected distinct names, got {names}")
    overlap = sorted(set(selection) & set(test))
    if overlap:
        raise ValueError(f"--test: seeds {overlap[:3]}... are selection seeds too; the test must use unseen seeds")
    rows = [selection_row(name, folder, selection, cache) for name, folder in candidates]
    chosen = choose(rows, min_seconds)
    report: dict[str, Any] = {
        "rule": f"of the candidates with a mean episode of at least {min_seconds:g} s on the selection seeds, "
                "the stride period closest to the clip's (ties: the longer mean episode)",  # fmt: skip
        "min_seconds": min_seconds,
        "selection_seeds": _ranges(selection),
        "candidates": rows,
        "chosen": chosen,
        "test": None,
    }
    if chosen is not None and test:
        folder = dict(candidates)[chosen]
        report["test"] = {"seeds": _ranges(test), "folder": str(folder), **play(folder, test)}
    return report


def _ranges(seeds: Sequence[int]) -> list[list[int]]:
    """Consecutive seeds as ``[first, last]`` pairs."""
    out: list[list[int]] = []
    for seed in seeds:
        if out and seed == out[-1][1] + 1:
            out[-1][1] = seed
        else:
            out.append([seed, seed])
    return out


def table(report: dict[str, Any]) -> str:
    """The candidates and the test as a Markdown table."""
    def cell(value: Any, digits: int = 2) -> str:
        return "–" if value is None or (isinstance(value, float) and math.isnan(value)) else f"{value:.{digits}f}"

    lines = ["| candidate | mean episode (s) | two-cycle episodes | stride period (s) | error | within 10 % |", "| --- | --- | --- | --- | --- | --- |"]
    rows = report["candidates"] + ([{"name": f"{report['chosen']} on the test seeds", **report["test"]}] if report["test"] else [])
    for row in rows:
        error = row.get("stride_error")
        sign = "" if error is None or row["stride_period"] is None else ("−" if row["stride_period"] < row["clip_period"] else "+")
        name = f"**{row['name']}**" if row["name"] == report["chosen"] else row["name"]
        lines.append(f"| {name} | {cell(row['episode_seconds_mean'])} | {row['gait_searched_episodes']} | {cell(row['stride_period'])} | "
                     f"{sign}{cell(None if error is None else 100 * error, 0)} % | {row.get('strides_within_tolerance') or 0} |")  # fmt: skip
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("candidates", nargs="+", help="NAME=FOLDER of each candidate policy")
    parser.add_argument("--selection", action="append", help=f"FIRST:COUNT selection seeds, repeatable (default: {' '.join(SELECTION)})")
    parser.add_argument("--min-seconds", type=float, default=3.0, help="the shortest mean episode a candidate may have (default: %(default)s)")
    parser.add_argument("--test", default="950000:30", help="FIRST:COUNT test seeds for the chosen policy; 'none' to skip (default: %(default)s)")
    parser.add_argument("--cache", type=Path, help="a folder keeping each candidate's selection figures")
    parser.add_argument("--out", type=Path, help="also write the report as JSON here")
    parser.add_argument("--markdown", action="store_true", help="print a Markdown table instead of JSON")
    args = parser.parse_args(argv)
    try:
        selection = sorted({seed for text in (args.selection or SELECTION) for seed in parse_seeds(text)})
        test = [] if args.test == "none" else parse_seeds(args.test)
        report = select([parse_candidate(text) for text in args.candidates], selection, args.min_seconds, test, args.cache)
    except (FileNotFoundError, ValueError) as exc:
        print(f"select_policy.py: error: {exc}", file=sys.stderr)
        return 2
    if args.out is not None:
        args.out.write_text(json.dumps(report, indent=2) + "\n")
    print(table(report) if args.markdown else json.dumps(report, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
