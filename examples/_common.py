"""Command-line flags shared by the example scripts (the training code stays in each script)."""

from __future__ import annotations

import argparse
import importlib.util
from pathlib import Path

ENV_IDS = {
    "walk": "sb3_tempo/CMUHumanoid-Walk-v0",
    "jog": "sb3_tempo/CMUHumanoid-Jog-v0",
    "run": "sb3_tempo/CMUHumanoid-Run-v0",
}


def parse_args(description: str, config: str, argv: list[str] | None = None) -> argparse.Namespace:
    """Parse the examples' flags; ``args.out`` becomes a Path and ``args.progress_bar`` a bool."""
    parser = argparse.ArgumentParser(description=description.splitlines()[0])
    parser.add_argument("--motion", choices=sorted(ENV_IDS), default="run", help="reference motion (default: run)")
    parser.add_argument("--steps", type=int, default=10_000, help="environment steps (the paper: 10,000)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--n-envs", type=int, default=1, help="parallel envs (make_vec_env when > 1)")
    parser.add_argument("--subproc", action="store_true", help="one process per env (with --n-envs > 1)")
    parser.add_argument("--n-steps", type=int, default=2048, help="PPO rollout length per env")
    parser.add_argument("--logdir", default=None, help="TensorBoard folder (default: none)")
    parser.add_argument("--out", default=None, help=f"output folder (default: runs/{config}-MOTION-seedSEED)")
    parser.add_argument(
        "--disc-hidden", type=int, nargs="+", default=None, help="discriminator hidden sizes (default: 1024 1024)"
    )
    parser.add_argument("--no-progress-bar", action="store_true")
    args = parser.parse_args(argv)
    args.out = Path(args.out or f"runs/{config}-{args.motion}-seed{args.seed}")
    args.progress_bar = not args.no_progress_bar and progress_bar_available()
    return args


def progress_bar_available() -> bool:
    """SB3's progress bar needs both tqdm and rich (``pip install sb3-tempo[progress]``)."""
    missing = [name for name in ("tqdm", "rich") if importlib.util.find_spec(name) is None]
    if missing:
        print(f"(no progress bar: pip install {' '.join(missing)})")
    return not missing
