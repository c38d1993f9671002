"""Compare learning curves at equal steps across ``benchmarks/efficacy.py`` result folders.

    python benchmarks/efficacy_compare.py benchmarks/results/efficacy/v7-center-{run4,tracking}* --out /tmp/centred-compare
    python benchmarks/efficacy_compare.py FOLDER ... --every 50000 --key pose_error_1s
    python benchmarks/efficacy_compare.py base/ tracking/ "variant/=alive"   # variant's runs as "run4 (alive)"

Reads every ``runs/*.json`` under the given folders (runs of one configuration and seed met
twice: the one with more steps is kept; ``FOLDER=LABEL`` names that folder's configurations
``"CONFIG (LABEL)"``, to compare variants of one configuration) and writes, under ``--out``:

* ``compare.md``: per configuration, the mean over seeds of ``--key`` at every ``--every``
  steps, and each adversarial configuration's ratio to ``tracking`` at equal steps, seed by
  seed where both ran that seed, and the mean of those ratios over the curve (the efficacy issue's "≥ 0.9 × the tracking reward"; ``--yardstick`` picks another);
* ``compare.json``: the same numbers;
* ``compare.png``: the curves, mean over seeds with the seeds' range shaded (with matplotlib).

Runs can come from different commands (one seed here, two there, a longer budget elsewhere):
only evaluations at the same step are compared.
"""

from __future__ import annotations

import argparse
import json
import math
import shlex
import sys
import textwrap
from pathlib import Path
from typing import Any

YARDSTICK = "tracking"


def parse_folder(text: str) -> tuple[Path, str | None]:
    """``FOLDER`` or ``FOLDER=LABEL``."""
    folder, _, label = text.partition("=")
    return Path(folder), (label or None)


def load_runs(folders: list[Path | str]) -> list[dict[str, Any]]:
    """Every run JSON under ``folders/runs/`` (the longest of each configuration x seed).

    :param folders: result folders, each optionally ``"FOLDER=LABEL"`` (its configurations become ``"CONFIG (LABEL)"``).
    :raises ValueError: naming the file, when a JSON is unreadable or not a run.
    """
    runs: dict[tuple[str, int], dict[str, Any]] = {}
    for entry in folders:
        folder, label = parse_folder(str(entry))
        files = sorted((folder / "runs").glob("*.json"))
        if not files:
            raise ValueError(f"{folder}: no runs/*.json (expected a benchmarks/efficacy.py --out folder)")
        for path in files:
            try:
                run = from_probe_format(json.loads(path.read_text()))
                key = (str(run["config"]), int(run["seed"]))
                curve = run["curve"]
            except (json.JSONDecodeError, KeyError, TypeError, ValueError) as exc:
                raise ValueError(f"{path}: not an efficacy run ({type(exc).__name__}: {exc})") from None
            if label:
                run["config"] = f"{run['config']} ({label})"
                key = (run["config"], key[1])
            run["source"] = str(path)
            if key not in runs or curve[-1]["step"] > runs[key]["curve"][-1]["step"]:
                runs[key] = run
    return sorted(runs.values(), key=lambda run: (not run["config"].startswith(YARDSTICK), run["config"], run["seed"]))


#: The curve fields of issue 16's first runs (``benchmarks/efficacy_runs.py``, removed; its ``runs/`` folder is in
#: the git history at commit 9409584) and their ``efficacy.py`` names.
PROBE_FIELDS = {"ep_len_mean_s": "episode_seconds_mean", "ep_len_max_s": "episode_seconds_max", "reward_mean": "train_style_reward"}


def from_probe_format(run: dict[str, Any]) -> dict[str, Any]:
    """A run of the removed ``efficacy_runs.py`` (``name``, ``setting``) in ``efficacy.py``'s form; others unchanged."""
    if "config" in run or "setting" not in run:
        return run
    curve = [{PROBE_FIELDS.get(k, k): v for k, v in row.items()} for row in run["curve"]]
    return {**run, "config": run["name"], "curve": curve}


def value_at(run: dict[str, Any], step: int, key: str) -> float | None:
    """The run's ``key`` at the evaluation of exactly ``step`` steps (None when it has none)."""
    for row in run["curve"]:
        if row["step"] == step:
            value = row.get(key)
            return float(value) if value is not None and math.isfinite(value) else None
    return None


def compare(runs: list[dict[str, Any]], key: str, every: int, yardstick_name: str = YARDSTICK) -> dict[str, Any]:
    """Per configuration and step: the mean, min and max over seeds of ``key``, and per other
    configuration the ratio to ``yardstick_name`` at equal steps over the seeds both ran."""
    marks = sorted({row["step"] for run in runs for row in run["curve"] if row["step"] % every == 0})
    configs: dict[str, list[dict[str, Any]]] = {}
    for run in runs:
        configs.setdefault(run["config"], []).append(run)
    table: dict[str, Any] = {"key": key, "yardstick": yardstick_name, "steps": marks, "configs": {}, "ratio_to_yardstick": {}}
    for name, group in configs.items():
        rows = {}
        for step in marks:
            values = [v for v in (value_at(run, step, key) for run in group) if v is not None]
            if values:
                rows[step] = {"mean": sum(values) / len(values), "min": min(values), "max": max(values), "n": len(values)}
        table["configs"][name] = {"seeds": [run["seed"] for run in group], "at": rows}
    yardstick = {run["seed"]: run for run in configs.get(yardstick_name, [])}
    for name, group in configs.items():
        if name == yardstick_name or not yardstick:
            continue
        ratios = {}
        for step in marks:
            pairs = [
                (value_at(run, step, key), value_at(yardstick[run["seed"]], step, key))
                for run in group
                if run["seed"] in yardstick
            ]
            pairs = [(a, b) for a, b in pairs if a is not None and b is not None and b > 0]
            if pairs:
                per_seed = [a / b for a, b in pairs]
                ratios[step] = {"mean": sum(per_seed) / len(per_seed), "min": min(per_seed), "n": len(per_seed)}
        table["ratio_to_yardstick"][name] = ratios
        trained = [r["mean"] for step, r in ratios.items() if step > 0]
        if trained:  # the whole curve at once: the mean of the per-step ratios after step 0
            table.setdefault("ratio_over_curve", {})[name] = {"mean": sum(trained) / len(trained), "steps": len(trained)}
    return table


def markdown(table: dict[str, Any], command: str) -> str:
    """``compare.md``'s text."""
    marks = table["steps"]
    head = "| config | seeds | " + " | ".join(f"{m // 1000}k" for m in marks) + " |"
    rule = "| --- | --- |" + " --- |" * len(marks)
    lines = [f"`{command}`", "", f"Mean over seeds of `{table['key']}` (min–max over seeds):", "", head, rule]
    for name, entry in table["configs"].items():
        cells = []
        for m in marks:
            cell = entry["at"].get(m)
            if cell is None:
                cells.append("")
            elif cell["n"] > 1:
                cells.append(f"{cell['mean']:.2f} ({cell['min']:.2f}–{cell['max']:.2f})")
            else:
                cells.append(f"{cell['mean']:.2f}")
        lines.append(f"| {name} | {','.join(str(s) for s in entry['seeds'])} | " + " | ".join(cells) + " |")
    if table["ratio_to_yardstick"]:
        lines += ["", f"Ratio to `{table['yardstick']}` at equal steps, mean over the seeds both ran (lowest seed; seeds):", "", head, rule]
        for name, ratios in table["ratio_to_yardstick"].items():
            cells = [f"{r['mean']:.2f} ({r['min']:.2f}; {r['n']})" if (r := ratios.get(m)) else "" for m in marks]
            seeds = table["configs"][name]["seeds"]
            lines.append(f"| {name} | {','.join(str(s) for s in seeds)} | " + " | ".join(cells) + " |")
        lines += ["", "Mean of those ratios over every compared step after 0:", ""]
        for name, entry in table.get("ratio_over_curve", {}).items():
            lines.append(f"- {name}: {entry['mean']:.2f} over {entry['steps']} steps")
    return "\n".join(lines) + "\n"


def seed_label(group: list[dict[str, Any]], key: str = "episode_seconds_mean") -> str:
    """How many seeds a curve averages, and up to which step: ``"3 seeds"`` when they all end
    together, else e.g. ``"3 seeds to 475k, 1 to 2000k"`` (a mean past a seed's end is fewer seeds)."""
    ends = sorted(max((row["step"] for row in run["curve"] if row.get(key) is not None), default=0) for run in group)
    if len(set(ends)) == 1:
        return f"{len(group)} seed{'s' if len(group) > 1 else ''}"
    parts = []
    for end in sorted(set(ends)):
        remaining = sum(e >= end for e in ends)
        parts.append(f"{remaining} seed{'s' if remaining > 1 else ''} to {end // 1000}k" if not parts else f"{remaining} to {end // 1000}k")
    return ", ".join(parts)


def plot(runs: list[dict[str, Any]], key: str, path: Path, title: str) -> bool:
    """``compare.png``: ``key`` against steps per configuration. False without matplotlib."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return False
    fig, ax = plt.subplots(figsize=(7, 4))
    configs: dict[str, list[dict[str, Any]]] = {}
    for run in runs:
        configs.setdefault(run["config"], []).append(run)
    for name, group in configs.items():
        steps = sorted({row["step"] for run in group for row in run["curve"]})
        columns = [[v for v in (value_at(run, s, key) for run in group) if v is not None] for s in steps]
        kept = [(s, c) for s, c in zip(steps, columns) if c]
        xs = [s for s, _ in kept]
        line = ax.plot(xs, [sum(c) / len(c) for _, c in kept], label=f"{name} ({seed_label(group, key)})")[0]
        if len(group) > 1:
            ax.fill_between(xs, [min(c) for _, c in kept], [max(c) for _, c in kept], color=line.get_color(), alpha=0.2)
    ax.set_xlabel("environment steps")
    ax.set_ylabel(key)
    ax.legend(fontsize=8)
    ax.set_title(textwrap.fill(title, 120), fontsize=7)  # a long command wraps instead of running off the figure
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return True


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("folders", nargs="+", help="benchmarks/efficacy.py --out folders, each optionally FOLDER=LABEL")
    parser.add_argument("--key", default="episode_seconds_mean", help="curve field to compare (default: %(default)s)")
    parser.add_argument("--every", type=int, default=50_000, help="compare evaluations at multiples of this step (default: %(default)s)")
    parser.add_argument("--yardstick", default=YARDSTICK, help="the configuration the others are divided by (default: %(default)s)")
    parser.add_argument("--out", type=Path, default=None, help="where compare.md/.json/.png go (default: print only)")
    args = parser.parse_args(argv)
    if args.every < 1:
        print(f"efficacy_compare.py: --every: expected a positive number, got {args.every}", file=sys.stderr)
        return 2
    try:
        runs = load_runs(args.folders)
    except ValueError as exc:
        print(f"efficacy_compare.py: {exc}", file=sys.stderr)
        return 2
    command = shlex.join(["python", "benchmarks/efficacy_compare.py", *(argv if argv is not None else sys.argv[1:])])
    table = compare(runs, args.key, args.every, args.yardstick)
    text = markdown(table, command)
    print(text)
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "compare.md").write_text(text)
        sources = {f"{run['config']}-seed{run['seed']}": run["source"] for run in runs}
        (args.out / "compare.json").write_text(json.dumps({"command": command, "runs": sources, **table}, indent=1) + "\n")
        plot(runs, args.key, args.out / "compare.png", command)
    return 0


if __name__ == "__main__":
    sys.exit(main())
