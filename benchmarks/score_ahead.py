"""Scoring each rollout during the rollout against scoring it at its end, alternating rollouts in one training.

    python benchmarks/score_ahead.py --json                  # the practical recipe, run4 on walk, 40 rollouts
    python benchmarks/score_ahead.py --rollouts 2 --quick --n-steps 8    # for the tests

This host's speed drifts by more than the choice changes (separate runs of one case differ by
up to 18 %), so both ways are timed in ONE training on the recipe's batched env: before each
rollout a callback turns the rollout recorder's ``scores_ahead``
(:meth:`~sb3_tempo.training.device_rollout.DeviceRolloutRecorder.score_ahead`) on or off, in
turn, and times the rollout's period up to the next rollout's start (its steps, its scoring,
PPO's update; the discriminator's updates run beside them in their thread). The first two
rollouts (before the replay buffer is warm) are left out. Reported: the mean period of each
way, the steps/s it means, and the ratio.
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import sys
import time
from typing import Any


def alternating_periods(
    config: str, motion: str, rollouts: int, hidden: tuple[int, ...] | None, n_steps: int | None = None, seed: int = 0
) -> dict[str, list[float]]:
    """Train ``rollouts`` rollouts with scoring ahead on and off in turn; return each way's rollout periods (s).

    :param n_steps: steps per env per rollout (default: the recipe's).
    """
    from stable_baselines3.common.callbacks import BaseCallback

    from sb3_tempo import TempoCallback, TempoPPO
    from sb3_tempo.recipe_env import make_recipe_vec_env
    from sb3_tempo.recipes import get_recipe
    from sb3_tempo.training.device_rollout import DeviceRolloutRecorder

    recipe = get_recipe("practical")
    tempo_config = recipe.tempo_config(config)
    if hidden:
        tempo_config = tempo_config.replace(hidden_sizes=hidden)
    venv = make_recipe_vec_env(recipe, motion, tempo_config, seed=seed)
    kwargs = recipe.ppo_kwargs()
    if n_steps:
        kwargs["n_steps"] = n_steps
        kwargs["batch_size"] = min(kwargs["batch_size"], n_steps * venv.num_envs)
    model = TempoPPO("MlpPolicy", venv, seed=seed, device="cpu", **kwargs)
    tempo = TempoCallback(venv, seed=seed)
    periods: dict[str, list[float]] = {"ahead": [], "at_end": []}

    class Alternate(BaseCallback):
        def __init__(self) -> None:
            super().__init__()
            self.started = 0.0
            self.way = "at_end"
            self.count = 0

        def _on_rollout_start(self) -> None:
            now = time.perf_counter()
            if self.count > 2:  # the period of rollout ``count`` (from 1) ends
                periods[self.way].append(now - self.started)
            self.started, self.count = now, self.count + 1
            self.way = "ahead" if self.way == "at_end" else "at_end"
            if not isinstance(tempo.recorder, DeviceRolloutRecorder):
                raise RuntimeError(f"the recipe's env did not take the batched path (recorder: {type(tempo.recorder).__name__})")
            tempo.recorder.scores_ahead = self.way == "ahead"

        def _on_step(self) -> bool:
            return True

    steps = (rollouts + 3) * model.n_steps * model.n_envs  # two untimed, and one more start closes the last period
    model.learn(steps, callback=[tempo, Alternate()])
    tempo.finish_training()
    venv.close()
    return periods


def main(argv: list[str] | None = None) -> int:
    from sb3_tempo.training.speed import add_allocator_argument, apply_allocator

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--config", default="run4", help="configuration (default: %(default)s)")
    parser.add_argument("--motion", default="walk", help="clip (default: %(default)s)")
    parser.add_argument("--rollouts", type=int, default=40, help="timed rollouts, half of each way (default: %(default)s)")
    parser.add_argument("--n-steps", type=int, default=None, help="steps per env per rollout (default: the recipe's)")
    parser.add_argument("--threads", type=int, default=1, help="torch threads (default: %(default)s)")
    parser.add_argument("--quick", action="store_true", help="tiny discriminator nets (for tests)")
    add_allocator_argument(parser)
    parser.add_argument("--json", action="store_true", help="print JSON only (the default output is JSON too)")
    args = parser.parse_args(argv)
    if args.rollouts < 2 or (args.n_steps is not None and args.n_steps < 1):
        print("score_ahead.py: --rollouts must be at least 2 and --n-steps positive", file=sys.stderr)
        return 2
    import numpy as np
    import torch

    from sb3_tempo.recipes import get_recipe
    from sb3_tempo.runs import machine_info

    allocator_kept = apply_allocator(args.allocator)
    torch.set_num_threads(args.threads)
    periods = alternating_periods(args.config, args.motion, args.rollouts, (32, 32) if args.quick else None, args.n_steps)
    ppo = get_recipe("practical").ppo
    rollout_steps = (args.n_steps or ppo.n_steps) * ppo.n_envs
    mean = {way: float(np.mean(values)) for way, values in periods.items() if values}
    result: dict[str, Any] = {
        "command": shlex.join(["python", "benchmarks/score_ahead.py", *(argv if argv is not None else sys.argv[1:])]),
        "config": args.config,
        "motion": args.motion,
        "rollout_steps": rollout_steps,
        "torch_threads": args.threads,
        "mean_period_s": mean,
        "steps_per_s": {way: rollout_steps / value for way, value in mean.items()},
        "ahead_over_at_end": mean["at_end"] / mean["ahead"] if len(mean) == 2 else None,
        "periods_s": periods,
        "allocator_kept": allocator_kept,
        "machine": {"cpus": os.cpu_count(), **machine_info()},
    }
    print(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
