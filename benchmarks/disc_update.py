"""What one rollout's discriminator updates cost, and what they learn, under each cheaper update.

    python benchmarks/disc_update.py --json                # run4 under the practical recipe, walk
    python benchmarks/disc_update.py --quick --json        # tiny nets, for the tests

Each variant sets the discriminator's batch, updates per rollout, ``disc_train_dtype`` and
``grad_penalty_every`` on the practical recipe's other settings and trains a fresh run4 discriminator for
``--rollouts`` rollouts' worth of updates on reference windows of the clip against "policy"
windows of the same clip played ``--tempo`` times as fast with noise (what Tempo-Match's global
level is there to tell apart). It reports the updates' time per rollout and per env step (a
rollout is the recipe's ``n_steps x n_envs`` steps) and, on held-out batches, the separation
``D(ref) - D(policy)`` of the combined D and of each level, and the accuracy.
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
import time
from typing import Any

#: Each variant's discriminator settings; "today" is the update before the cheaper one (the
#: practical recipe's own settings are "bf16+lazy_gp4" where the CPU has bfloat16).
TODAY: dict[str, Any] = {"disc_train_dtype": "float32", "grad_penalty_every": 1, "disc_batch_size": 32, "disc_updates": 10}
VARIANTS: dict[str, dict[str, Any]] = {
    "today": TODAY,
    "64x5": {**TODAY, "disc_batch_size": 64, "disc_updates": 5},
    "lazy_gp4": {**TODAY, "grad_penalty_every": 4},
    "lazy_gp4+64x5": {**TODAY, "grad_penalty_every": 4, "disc_batch_size": 64, "disc_updates": 5},
    "lazy_gp4+32x5": {**TODAY, "grad_penalty_every": 4, "disc_updates": 5},  # half the samples per env step
    "bf16": {**TODAY, "disc_train_dtype": "bfloat16"},
    "bf16+lazy_gp4": {**TODAY, "disc_train_dtype": "bfloat16", "grad_penalty_every": 4},
    "bf16+lazy_gp4+64x5": {**TODAY, "disc_train_dtype": "bfloat16", "grad_penalty_every": 4, "disc_batch_size": 64, "disc_updates": 5},
}


def measure(name: str, changes: dict[str, Any], args: argparse.Namespace) -> dict[str, Any]:
    """Train one variant; return its cost and separation."""
    import numpy as np
    import torch

    from sb3_tempo.discriminators import build_discriminator
    from sb3_tempo.motion import MotionLibrary, load_motion
    from sb3_tempo.recipes import get_recipe
    from sb3_tempo.training import DiscriminatorTrainer

    recipe = get_recipe(args.recipe)
    base = {"hidden_sizes": (64, 64)} if args.quick else {}
    config = recipe.tempo_config(args.config).replace(**base, **{**args.base, **changes})
    clip = load_motion(args.motion)
    library = MotionLibrary([clip])
    dt = 1.0 / 30.0
    torch.manual_seed(args.seed)
    discriminator = build_discriminator(config, [clip], 30.0)
    trainer = DiscriminatorTrainer(discriminator, library, config, dt, recipe.ppo.n_envs, seed=args.seed)
    window = discriminator.max_window
    rng = np.random.default_rng(args.seed)

    def batch(size: int):
        ref_clips, ref = library.sample_windows(size, window, dt, rng)
        pol_clips, pol = library.sample_windows(size, window, dt * args.tempo, rng)
        pol = pol + rng.normal(0.0, args.noise, pol.shape).astype(np.float32)
        return torch.as_tensor(ref), torch.as_tensor(pol), ref_clips.astype(np.int64), pol_clips.astype(np.int64)

    held_out = [batch(256) for _ in range(4)]
    rollouts = [[batch(config.disc_batch_size) for _ in range(config.disc_updates)] for _ in range(args.rollouts + 1)]
    trainer.train_batches(rollouts[0])  # warm-up: allocations, oneDNN kernels
    started = time.perf_counter()
    for updates in rollouts[1:]:
        trainer.train_batches(updates)
    wall = time.perf_counter() - started
    trainer.discriminator.eval()
    stats: dict[str, list[float]] = {}
    with torch.no_grad():
        for ref, pol, ref_c, pol_c in held_out:
            _, batch_stats = trainer.discriminator.loss(ref, pol)
            for key, value in batch_stats.items():
                if key == "accuracy" or key.startswith("d_"):  # D of each side, combined and per level
                    stats.setdefault(key, []).append(value)
    mean = {key: float(np.mean(values)) for key, values in stats.items()}
    rollout_steps = recipe.ppo.n_steps * recipe.ppo.n_envs
    per_rollout = wall / args.rollouts
    return {
        "variant": name,
        "changes": changes,
        "train_dtype": trainer.train_dtype,
        "samples_per_rollout": config.disc_batch_size * config.disc_updates,
        "s_per_rollout": per_rollout,
        "ms_per_env_step": 1000.0 * per_rollout / rollout_steps,
        "separation": mean["d_ref"] - mean["d_policy"],
        "separation_by_level": {level: mean[f"d_{level}_ref"] - mean[f"d_{level}_policy"] for level in trainer.discriminator.level_names},
        "accuracy": mean["accuracy"],
    }


def main(argv: list[str] | None = None) -> int:
    from sb3_tempo.training.speed import add_allocator_argument, apply_allocator

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--recipe", default="practical", help="recipe whose discriminator settings are the base (default: %(default)s)")
    parser.add_argument("--config", default="run4", help="configuration (default: %(default)s)")
    parser.add_argument("--motion", default="walk", help="clip (default: %(default)s)")
    parser.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS), help="variants (default: all)")
    parser.add_argument(
        "--base", type=json.loads, default={}, help="TempoConfig fields every variant starts from, JSON (default: the recipe's settings)"
    )
    parser.add_argument("--rollouts", type=int, default=8, help="rollouts' worth of updates each variant trains (default: %(default)s)")
    parser.add_argument("--tempo", type=float, default=0.8, help="the policy windows' speed relative to the clip (default: %(default)s)")
    parser.add_argument("--noise", type=float, default=0.02, help="std of the noise on the policy windows (default: %(default)s)")
    parser.add_argument("--threads", type=int, default=1, help="torch threads (default: %(default)s)")
    parser.add_argument("--seed", type=int, default=0, help="seed (default: %(default)s)")
    parser.add_argument("--quick", action="store_true", help="tiny nets, 2 rollouts (for the tests)")
    add_allocator_argument(parser)
    parser.add_argument("--json", action="store_true", help="print JSON only")
    args = parser.parse_args(argv)
    if args.quick:
        args.rollouts = min(args.rollouts, 2)
    import torch

    from sb3_tempo.discriminators import has_native_bfloat16
    from sb3_tempo.runs import machine_info

    allocator_kept = apply_allocator(args.allocator)
    torch.set_num_threads(args.threads)
    rows = [measure(name, VARIANTS[name], args) for name in args.variants]
    baseline = next((row for row in rows if row["variant"] == "today"), rows[0])
    for row in rows:
        row["speedup_vs_" + baseline["variant"]] = baseline["s_per_rollout"] / row["s_per_rollout"]
    result = {
        "command": "python " + " ".join(shlex.quote(a) for a in [sys.argv[0], *(argv if argv is not None else sys.argv[1:])]),
        "allocator_kept": allocator_kept,
        "machine": {**machine_info(), "native_bfloat16": has_native_bfloat16("cpu")},
        "recipe": args.recipe,
        "config": args.config,
        "threads": args.threads,
        "rollouts": args.rollouts,
        "variants": rows,
    }
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        for row in rows:
            print(
                f"{row['variant']:>22}: {row['s_per_rollout'] * 1000:7.0f} ms/rollout ({row['ms_per_env_step']:.3f} ms/step, "
                f"x{row['speedup_vs_' + baseline['variant']]:.2f}), separation {row['separation']:.3f}, accuracy {row['accuracy']:.2f}"
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
