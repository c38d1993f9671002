"""Each character side by side: the env's step and reset time, and how long replaying a clip's
own servo targets keeps it up. Prints one JSON object.

* **step time**: ``HumanoidEnv.step`` (and the bare ``mj_step`` loop of the same control step)
  of each character on its own walk clip, timed in short blocks that alternate between the
  characters, so load from other processes hits both alike; the env's reset;
* **replay**: from ``--episodes`` seeded random starts per clip, the action that targets the
  reference's next hinge pose at every step (:meth:`~sb3_tempo.envs.HumanoidEnv.reference_action`,
  open loop): seconds until the episode ends (mean, min, max; 10 s is the time limit), the
  pose error and its joint part over the first half second, and the falls' causes.

Usage::

    python benchmarks/character_speed.py                     # both characters, walk/jog/run
    python benchmarks/character_speed.py --quick             # fewer steps and episodes (tests)

The machine this runs on may be shared: the JSON records the load average before and after.
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import sys
import time

import mujoco
import numpy as np

from sb3_tempo.character import CHARACTERS
from sb3_tempo.envs import HumanoidEnv


def time_steps(characters: list[str], steps: int, block: int = 30) -> dict[str, dict[str, float]]:
    """Time env.step and the raw substep loop per character, blocks alternating between characters.

    :param characters: character names.
    :param steps: control steps timed per character (env and raw each).
    :param block: control steps per block.
    """
    envs = {name: HumanoidEnv("walk", character=name, min_head_height=None, terminate_on_contact=False, time_limit=None) for name in characters}
    env_seconds = dict.fromkeys(characters, 0.0)
    raw_seconds = dict.fromkeys(characters, 0.0)
    for env in envs.values():
        env.reset(seed=0)
    for first in range(0, steps, block):
        for name, env in envs.items():
            if first % 300 == 0:
                env.reset(seed=first)  # fresh starts: falls do not pile up on the floor
            model, data = env.model, env.data
            actions = [env.reference_action(lookahead=(k + 1) * env.control_dt) for k in range(block)]
            saved = mujoco.MjData(model)
            mujoco.mj_copyData(saved, model, data)
            tic = time.perf_counter()
            for action in actions:
                env.step(action)
            env_seconds[name] += time.perf_counter() - tic
            after = mujoco.MjData(model)
            mujoco.mj_copyData(after, model, data)
            mujoco.mj_copyData(data, model, saved)  # the same block again, bare physics
            tic = time.perf_counter()
            for action in actions:
                data.ctrl[:] = env.servos.action_to_ctrl(action)
                mujoco.mj_step(model, data, env.physics_substeps)
            raw_seconds[name] += time.perf_counter() - tic
            mujoco.mj_copyData(data, model, after)
    out = {}
    for name, env in envs.items():
        tic = time.perf_counter()
        for seed in range(50):
            env.reset(seed=seed)
        reset_ms = 1e3 * (time.perf_counter() - tic) / 50
        out[name] = {
            "env_step_us": 1e6 * env_seconds[name] / steps,
            "raw_step_us": 1e6 * raw_seconds[name] / steps,
            "step_over_raw": env_seconds[name] / raw_seconds[name],
            "reset_ms": reset_ms,
            "physics_substeps": env.physics_substeps,
            "hinges": env.character.num_hinges,
            "mass_kg": float(env.model.body_mass.sum()),
            "observation_size": int(env.observation_space.shape[0]),
        }
    return out


def replay(character: str, motion: str, episodes: int) -> dict[str, object]:
    """Replay the clip's own targets from ``episodes`` seeded random starts; see the module docstring."""
    env = HumanoidEnv(motion, character=character)
    seconds, pose, joints = [], [], []
    causes: collections.Counter[str] = collections.Counter()
    half = int(round(0.5 * env.control_freq))
    for seed in range(episodes):
        env.reset(seed=seed)
        for step in range(1, env.max_episode_steps + 1):
            _, _, terminated, truncated, info = env.step(env.reference_action())
            if step <= half:
                pose.append(info["pose_error"])
                joints.append(info["pose_error/joints"])
            if terminated or truncated:
                break
        seconds.append(step * env.control_dt)
        cause = env.fall_cause() if terminated else "time limit"
        causes[cause.split(":")[0] if cause else "time limit"] += 1
    env.close()
    return {
        "episodes": episodes,
        "seconds_mean": float(np.mean(seconds)),
        "seconds_min": float(np.min(seconds)),
        "seconds_max": float(np.max(seconds)),
        "pose_error_first_0.5s": float(np.mean(pose)),
        "joint_error_first_0.5s_rad": float(np.mean(joints)),
        "ends": dict(causes),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--characters", nargs="+", default=list(CHARACTERS), help="character names (default: all)")
    parser.add_argument("--steps", type=int, default=3000, help="control steps timed per character (default: %(default)s)")
    parser.add_argument("--episodes", type=int, default=20, help="replay episodes per clip (default: %(default)s)")
    parser.add_argument("--quick", action="store_true", help="300 steps, 2 episodes, the walk only")
    args = parser.parse_args(argv)
    unknown = [name for name in args.characters if name not in CHARACTERS]
    if unknown:
        print(f"character_speed.py: --characters: unknown {unknown[0]!r}; expected some of {', '.join(CHARACTERS)}", file=sys.stderr)
        return 2
    steps, episodes = (300, 2) if args.quick else (args.steps, args.episodes)
    motions = ("walk",) if args.quick else ("walk", "jog", "run")
    load_before = os.getloadavg()
    speed = time_steps(args.characters, steps)
    replays = {name: {motion: replay(name, motion, episodes) for motion in motions} for name in args.characters}
    result = {
        "command": " ".join(["python", "benchmarks/character_speed.py", *(argv if argv is not None else sys.argv[1:])]),
        "steps_timed": steps,
        "load_average_before": load_before,
        "load_average_after": os.getloadavg(),
        "cpu_count": os.cpu_count(),
        "characters": {name: {"speed": speed[name], "replay": replays[name]} for name in args.characters},
    }
    print(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
