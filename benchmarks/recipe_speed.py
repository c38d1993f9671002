"""Training steps/s of a recipe on each env path, bare PPO and Tempo-Match side by side in one run.

    python benchmarks/recipe_speed.py --json                       # practical: today / dummy / batched x bare / run4
    python benchmarks/recipe_speed.py --recipes paper practical --paths recipe --configs run4
    python benchmarks/recipe_speed.py --steps 512 --quick          # for the tests

Each case trains ``--steps`` steps of PPO (after a warm-up rollout that is not timed) under a
recipe's settings, on one env path, with one discriminator configuration (``bare``: none, the
env's own reward). The paths:

- ``today``: the recipe as it was before the batched env and the cheaper discriminator update: a
  user's ``DummyVecEnv`` of 8 wrapped :class:`~sb3_tempo.envs.CMUHumanoidEnv` (rollouts of
  8 x 256), the updates in float32 with the gradient penalty on every update;
- ``dummy``: wrapped envs in a ``DummyVecEnv`` with the recipe's envs and discriminator settings;
- ``batched``: :class:`~sb3_tempo.envs.CMUHumanoidVecEnv` (physics in threads, Tempo-Match in batch);
- ``recipe``: whatever the recipe names.

Cases alternate ``--repeats`` times; the best steps/s of each is reported, with the ratios of the
targets (batched over today, run4 over bare on the same path).
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import sys
from typing import Any

PATHS = ("today", "dummy", "batched", "recipe")
#: The practical recipe's vectorisation before the batched env: 8 wrapped envs in a DummyVecEnv, rollouts of 8 x 256.
TODAY_PPO = {"batched_env": False, "n_envs": 8, "n_steps": 256}


def path_recipe(recipe_name: str, path: str) -> Any:
    """The recipe a path trains with (see the module docstring)."""
    from sb3_tempo.recipes import get_recipe

    recipe = get_recipe(recipe_name)
    changes: dict[str, dict[str, Any]] = {
        "today": {"ppo": TODAY_PPO, "tempo": {"disc_train_dtype": "float32", "grad_penalty_every": 1}},
        "dummy": {"ppo": {"batched_env": False}},
        "batched": {"ppo": {"batched_env": True}},
        "recipe": {},
    }[path]
    return recipe.replace(name=f"{recipe.name}/{path}", **changes) if changes else recipe


def train_speed(recipe_name: str, path: str, config: str, motion: str, steps: int, hidden: tuple[int, ...] | None, seed: int = 0) -> float:
    """Steps/s of one training of ``steps`` steps (building and the first rollout excluded).

    :param config: a configuration name, or ``"bare"`` for PPO on the env's own reward.
    """
    from sb3_tempo import TempoCallback, TempoPPO
    from sb3_tempo.recipe_env import make_recipe_vec_env
    from sb3_tempo.training.speed import learning_speed

    recipe = path_recipe(recipe_name, path)
    tempo_config = None
    if config != "bare":
        tempo_config = recipe.tempo_config(config)
        if hidden:
            tempo_config = tempo_config.replace(hidden_sizes=hidden)
    venv = make_recipe_vec_env(recipe, motion, tempo_config, seed=seed)
    n_envs = venv.num_envs
    kwargs = recipe.ppo_kwargs()
    kwargs["n_steps"] = min(kwargs["n_steps"], max(steps // n_envs, 64))
    kwargs["batch_size"] = min(kwargs["batch_size"], kwargs["n_steps"] * n_envs)
    model = TempoPPO("MlpPolicy", venv, seed=seed, device="cpu", **kwargs)
    callbacks = [] if tempo_config is None else [TempoCallback(venv, seed=seed)]
    speed = learning_speed(model, steps, warm_up=kwargs["n_steps"] * n_envs, callbacks=callbacks)  # one rollout's warm-up
    venv.close()
    return speed


def ratios(best: dict[str, float], recipe: str) -> dict[str, float]:
    """The ratios the speed targets name, where both cases ran."""
    pairs = {
        "run4_batched_over_today": ("batched/run4", "today/run4"),
        "run4_batched_over_dummy": ("batched/run4", "dummy/run4"),
        "run4_dummy_over_today": ("dummy/run4", "today/run4"),
        "bare_batched_over_dummy": ("batched/bare", "dummy/bare"),
        "run4_over_bare_batched": ("batched/run4", "batched/bare"),
        "run4_over_bare_dummy": ("dummy/run4", "dummy/bare"),
        "run4_over_bare_today": ("today/run4", "today/bare"),
    }
    out = {}
    for name, (top, bottom) in pairs.items():
        a, b = best.get(f"{recipe}/{top}"), best.get(f"{recipe}/{bottom}")
        if a is not None and b is not None:
            out[f"{recipe}:{name}"] = a / b
    return out


def main(argv: list[str] | None = None) -> int:
    from sb3_tempo.training.speed import add_allocator_argument, apply_allocator

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--recipes", nargs="+", default=["practical"], help="recipes (default: %(default)s)")
    parser.add_argument("--paths", nargs="+", default=["today", "dummy", "batched"], choices=PATHS, help="env paths (default: %(default)s)")
    parser.add_argument("--configs", nargs="+", default=["bare", "run4"], help="'bare' and/or configurations (default: %(default)s)")
    parser.add_argument("--motion", default="walk", help="clip (default: %(default)s)")
    parser.add_argument("--steps", type=int, default=20_480, help="timed steps per training (default: %(default)s)")
    parser.add_argument("--repeats", type=int, default=1, help="trainings per case, alternating (default: %(default)s)")
    parser.add_argument("--threads", type=int, default=1, help="torch threads (default: %(default)s)")
    parser.add_argument("--quick", action="store_true", help="tiny discriminator nets (for tests)")
    add_allocator_argument(parser)
    parser.add_argument("--json", action="store_true", help="print JSON only (the default output is JSON too, with progress on stderr)")
    args = parser.parse_args(argv)
    if args.steps < 64 or args.repeats < 1:
        print("recipe_speed.py: --steps must be at least 64 and --repeats at least 1", file=sys.stderr)
        return 2
    import torch

    from sb3_tempo.discriminators import has_native_bfloat16
    from sb3_tempo.runs import machine_info

    allocator_kept = apply_allocator(args.allocator)
    torch.set_num_threads(args.threads)
    hidden = (32, 32) if args.quick else None
    cases = [(recipe, path, config) for recipe in args.recipes for path in args.paths for config in args.configs]
    runs: dict[str, list[float]] = {"/".join(case): [] for case in cases}
    for _ in range(args.repeats):
        for recipe, path, config in cases:
            rate = train_speed(recipe, path, config, args.motion, args.steps, hidden)
            runs[f"{recipe}/{path}/{config}"].append(rate)
            if not args.json:
                print(f"{recipe}/{path}/{config}: {rate:.0f} steps/s", file=sys.stderr, flush=True)
    best = {key: max(values) for key, values in runs.items()}
    result: dict[str, Any] = {
        "command": shlex.join(["python", "benchmarks/recipe_speed.py", *(argv if argv is not None else sys.argv[1:])]),
        "motion": args.motion,
        "steps": args.steps,
        "torch_threads": args.threads,
        "steps_per_s": runs,
        "best_steps_per_s": best,
        "ratios": {key: value for recipe in args.recipes for key, value in ratios(best, recipe).items()},
        "allocator_kept": allocator_kept,
        "machine": {"cpus": os.cpu_count(), **machine_info(), "native_bfloat16": has_native_bfloat16("cpu")},
    }
    print(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
