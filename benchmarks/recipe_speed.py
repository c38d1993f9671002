"""Training steps/s of each recipe, side by side in one run (PPO + Tempo-Match, same config and clip).

    python benchmarks/recipe_speed.py --json                  # paper vs practical, run4 on walk
    python benchmarks/recipe_speed.py --steps 4096 --quick    # for the tests

Each recipe trains ``--steps`` steps with its own PPO settings, envs and normalisation (the
vectorisation each recipe names), alternating recipes ``--repeats``
times; the best steps/s of each is reported with the ratio practical / paper.
"""

from __future__ import annotations

import argparse
import json
import platform
import shlex
import sys
import time
from typing import Any


def train_speed(recipe_name: str, config: str, motion: str, steps: int, hidden: tuple[int, ...] | None, seed: int = 0) -> float:
    """Steps/s of one training of ``steps`` steps under ``recipe_name`` (building excluded)."""
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import VecNormalize

    from sb3_tempo import TempoCallback, TempoPPO, TempoRewardWrapper
    from sb3_tempo.envs import CMUHumanoidEnv
    from sb3_tempo.recipes import get_recipe

    recipe = get_recipe(recipe_name)
    tempo_config = recipe.tempo_config(config)
    if hidden:
        tempo_config = tempo_config.replace(hidden_sizes=hidden)
    n_envs = recipe.ppo.n_envs
    venv = make_vec_env(
        CMUHumanoidEnv,
        n_envs=n_envs,
        seed=seed,
        env_kwargs={"motion": motion, **recipe.env_kwargs},
        wrapper_class=TempoRewardWrapper,
        wrapper_kwargs={"config": tempo_config},
        vec_env_cls=recipe.ppo.vec_env_class(),
    )
    if recipe.ppo.normalize_observations:
        venv = VecNormalize(venv, norm_obs=True, norm_reward=False)
    kwargs = recipe.ppo_kwargs()
    kwargs["n_steps"] = min(kwargs["n_steps"], max(steps // n_envs, 64))
    kwargs["batch_size"] = min(kwargs["batch_size"], kwargs["n_steps"] * n_envs)
    model = TempoPPO("MlpPolicy", venv, seed=seed, device="cpu", **kwargs)
    callback = TempoCallback(venv, seed=seed)
    started = time.perf_counter()
    model.learn(steps, callback=callback)
    wall = time.perf_counter() - started
    venv.close()
    return model.num_timesteps / wall


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--recipes", nargs="+", default=["paper", "practical"], help="recipes to compare (default: %(default)s)")
    parser.add_argument("--config", default="run4", help="discriminator configuration (default: %(default)s)")
    parser.add_argument("--motion", default="walk", help="clip (default: %(default)s)")
    parser.add_argument("--steps", type=int, default=20_480, help="steps per training (default: %(default)s)")
    parser.add_argument("--repeats", type=int, default=1, help="trainings per recipe, alternating (default: %(default)s)")
    parser.add_argument("--quick", action="store_true", help="tiny discriminator nets (for tests)")
    parser.add_argument("--json", action="store_true", help="print JSON only")
    args = parser.parse_args(argv)
    if args.steps < 64 or args.repeats < 1:
        print("recipe_speed.py: --steps must be at least 64 and --repeats at least 1", file=sys.stderr)
        return 2
    import torch

    torch.set_num_threads(1)
    hidden = (32, 32) if args.quick else None
    best: dict[str, float] = {}
    runs: dict[str, list[float]] = {name: [] for name in args.recipes}
    for _ in range(args.repeats):
        for name in args.recipes:
            rate = train_speed(name, args.config, args.motion, args.steps, hidden)
            runs[name].append(rate)
            best[name] = max(best.get(name, 0.0), rate)
    result: dict[str, Any] = {
        "command": shlex.join(["python", "benchmarks/recipe_speed.py", *(argv if argv is not None else sys.argv[1:])]),
        "config": args.config,
        "motion": args.motion,
        "steps": args.steps,
        "steps_per_s": runs,
        "best_steps_per_s": best,
        "machine": {"cpus": __import__("os").cpu_count(), "processor": platform.processor() or platform.machine()},
    }
    if "paper" in best and "practical" in best:
        result["practical_over_paper"] = best["practical"] / best["paper"]
    print(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
