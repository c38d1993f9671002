"""Training steps/s of the off-policy algorithms on the recipe's env, bare and with Tempo-Match, in one run.

    python benchmarks/offpolicy_speed.py --json                         # sac, tqc, crossq, crossq-qf256 x bare / run4
    python benchmarks/offpolicy_speed.py --algorithms sac crossq-qf256 --configs run4 --steps 2000
    python benchmarks/offpolicy_speed.py --steps 64 --quick             # for the tests

Each case builds the ``sac`` recipe's env (one wrapped env, observation normalisation, the style
reward scored each step where a configuration is given), collects ``--learning-starts`` steps
and a short warm-up of gradient steps, then times ``--steps`` steps of one gradient step each.
The algorithms (:data:`ALGORITHMS`) are the ``sac``, ``tqc`` and ``crossq`` recipes (CrossQ with
2 x 256 critics, ``crossq-qf256``) and CrossQ with sb3-contrib's default critics of 2 x 1024. Cases
alternate ``--repeats`` times; the best steps/s of each is reported. Per-sample learning is
:mod:`efficacy`'s question (``--algo sac --sac '{"algorithm": ...}'``), not this benchmark's.
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
from typing import Any

#: Name -> (recipe, changes to its off-policy settings).
ALGORITHMS: dict[str, tuple[str, dict[str, Any]]] = {
    "sac": ("sac", {}),
    "tqc": ("tqc", {}),
    "crossq": ("crossq", {"policy_kwargs": {"net_arch": {"pi": [256, 256], "qf": [1024, 1024]}}}),  # sb3-contrib's default critics
    "crossq-qf256": ("crossq", {}),
}


def algorithm_recipe(name: str) -> Any:
    """The recipe a probe trains with."""
    from sb3_tempo.recipes import get_recipe

    recipe_name, changes = ALGORITHMS[name]
    recipe = get_recipe(recipe_name)
    return recipe.replace(name=f"{recipe.name}/{name}", algorithm=changes) if changes else recipe


def train_speed(name: str, config: str, motion: str, steps: int, learning_starts: int, quick: bool, seed: int = 0) -> float:
    """Steps/s of ``steps`` steps after the warm-up (building, collection and warm-up excluded).

    :param config: a configuration name, or ``"bare"`` for the env's own reward.
    """
    from sb3_tempo import TempoCallback
    from sb3_tempo.recipe_env import make_recipe_vec_env
    from sb3_tempo.training.speed import learning_speed

    recipe = algorithm_recipe(name)
    changes: dict[str, Any] = {"learning_starts": learning_starts, "buffer_size": max(10 * (learning_starts + steps), 10_000)}
    if quick:
        changes.update(batch_size=16, net_arch=(16,), policy_kwargs={})
    recipe = recipe.replace(algorithm=changes)
    tempo_config = None
    if config != "bare":
        tempo_config = recipe.tempo_config(config)
        if quick:
            tempo_config = tempo_config.replace(hidden_sizes=(32, 32))
    venv = make_recipe_vec_env(recipe, motion, tempo_config, seed=seed)
    model = recipe.algorithm.algorithm_class()("MlpPolicy", venv, seed=seed, device="cpu", **recipe.model_kwargs())
    callbacks = [] if tempo_config is None else [TempoCallback(venv, seed=seed)]
    speed = learning_speed(model, steps, warm_up=learning_starts + max(steps // 10, 16), callbacks=callbacks)
    venv.close()
    return speed


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--algorithms", nargs="+", default=list(ALGORITHMS), choices=list(ALGORITHMS), help="(default: %(default)s)")
    parser.add_argument("--configs", nargs="+", default=["bare", "run4"], help="'bare' and/or configurations (default: %(default)s)")
    parser.add_argument("--motion", default="walk", help="clip (default: %(default)s)")
    parser.add_argument("--steps", type=int, default=1000, help="timed steps per case (default: %(default)s)")
    parser.add_argument("--learning-starts", type=int, default=1000, help="steps collected before the first gradient step (default: %(default)s)")
    parser.add_argument("--repeats", type=int, default=1, help="trainings per case, alternating (default: %(default)s)")
    parser.add_argument("--threads", type=int, default=1, help="torch threads (default: %(default)s)")
    parser.add_argument("--quick", action="store_true", help="tiny nets (for tests)")
    parser.add_argument("--json", action="store_true", help="print JSON only (the default output is JSON too, with progress on stderr)")
    args = parser.parse_args(argv)
    if args.steps < 16 or args.repeats < 1 or args.learning_starts < 1:
        print("offpolicy_speed.py: --steps must be at least 16, --repeats and --learning-starts at least 1", file=sys.stderr)
        return 2
    import torch

    from sb3_tempo.discriminators import has_native_bfloat16
    from sb3_tempo.runs import machine_info

    torch.set_num_threads(args.threads)
    cases = [(name, config) for name in args.algorithms for config in args.configs]
    runs: dict[str, list[float]] = {"/".join(case): [] for case in cases}
    for _ in range(args.repeats):
        for name, config in cases:
            rate = train_speed(name, config, args.motion, args.steps, args.learning_starts, args.quick)
            runs[f"{name}/{config}"].append(rate)
            if not args.json:
                print(f"{name}/{config}: {rate:.1f} steps/s", file=sys.stderr, flush=True)
    best = {key: max(values) for key, values in runs.items()}
    over_sac = {key: rate / best[f"sac/{key.split('/', 1)[1]}"] for key, rate in best.items() if f"sac/{key.split('/', 1)[1]}" in best}
    result: dict[str, Any] = {
        "command": shlex.join(["python", "benchmarks/offpolicy_speed.py", *(argv if argv is not None else sys.argv[1:])]),
        "motion": args.motion,
        "steps": args.steps,
        "learning_starts": args.learning_starts,
        "torch_threads": args.threads,
        "algorithms": {name: algorithm_recipe(name).algorithm.algorithm for name in args.algorithms},
        "steps_per_s": runs,
        "best_steps_per_s": best,
        "over_sac": over_sac,
        "machine": {**machine_info(), "native_bfloat16": has_native_bfloat16()},
    }
    print(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
