"""How fast is CMUHumanoidEnv? Side by side, in one run, on the same machine:

* ``raw``: the bare ``mujoco.mj_step`` loop of one control step (same model, same
  substeps, same actions, same start states) vs this env's ``step``;
* this env's ``reset`` and ``step`` vs dm_control's composer ``reset`` and ``step`` (the
  V2020 walker on a floor, ``GoToTarget`` task, same physics and control timesteps; its
  step also against its own raw physics), plus dm_control's suite ``humanoid_CMU`` step;
* ``SubprocVecEnv`` with 2 workers vs 1 worker, environment steps per second.

Targets: step/raw <= 1.15, reset <= 2 ms, 2-worker speedup >= 1.6 (needs 2 free cores:
the JSON records the load average, since other processes on the machine cap the speedup).

Usage: ``python benchmarks/env_speed.py [--json] [--quick] [--motion walk]``
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import sys
import time
from typing import Callable

import mujoco
import numpy as np

from sb3_tempo.envs import CMUHumanoidEnv

TARGET_STEP_OVER_RAW = 1.15
TARGET_RESET_MS = 2.0
TARGET_SUBPROC_SPEEDUP = 1.6


def make_env(motion: str, control_freq: float) -> CMUHumanoidEnv:
    """Return the env under test, on a packaged clip or a ``.npz`` path."""
    return CMUHumanoidEnv(motion, control_freq=control_freq)


def replay_actions(env: CMUHumanoidEnv, steps: int) -> np.ndarray:
    """Return the actions that replay the reference's hinge targets for ``steps`` control steps."""
    times = (np.arange(steps) + 1) * env.control_dt
    qpos, _ = env.reference_state(times)
    return env.hinge_pose_to_action(qpos[:, 7:])


def time_env_vs_raw(env: CMUHumanoidEnv, episodes: int, steps: int, block: int = 3) -> dict[str, float]:
    """Time env.step and the raw substep loops on identical trajectories, interleaved in short blocks.

    Every ``block`` control steps the simulator state is saved; the env, the Python loop of
    ``mj_step`` and one ``mj_step(nstep)`` call per control step each run the block from
    that same state (restored between them, untimed), in an order that rotates. Blocks last
    a few milliseconds, so load from other processes hits the three loops alike.
    """
    model, data = env.model, env.data
    substeps = env.physics_substeps
    start_state, env_state = mujoco.MjData(model), mujoco.MjData(model)

    def raw_loop(actions: np.ndarray) -> None:
        for action in actions:
            data.ctrl[:] = action
            for _ in range(substeps):
                mujoco.mj_step(model, data)

    def nstep_loop(actions: np.ndarray) -> None:
        for action in actions:
            data.ctrl[:] = action
            mujoco.mj_step(model, data, substeps)

    def env_loop(actions: np.ndarray) -> None:
        for action in actions:
            env.step(action)

    loops = {"env": env_loop, "raw": raw_loop, "nstep": nstep_loop}
    seconds = {name: [] for name in loops}
    count = 0
    for seed in range(episodes):
        env.reset(seed=seed)
        actions = replay_actions(env, steps)
        for first in range(0, steps, block):
            chunk = actions[first : first + block]
            names = list(loops)
            rotate = count % len(names)
            names = names[rotate:] + names[:rotate]
            mujoco.mj_copyData(start_state, model, data)
            for name in names:
                mujoco.mj_copyData(data, model, start_state)
                tic = time.perf_counter()
                loops[name](chunk)
                seconds[name].append(time.perf_counter() - tic)
                if name == "env":
                    mujoco.mj_copyData(env_state, model, data)
            mujoco.mj_copyData(data, model, env_state)  # go on from the env's own state
            count += 1
    total = {name: float(np.sum(values)) for name, values in seconds.items()}
    per_block = np.array(seconds["env"]) / np.array(seconds["raw"])
    steps_timed = episodes * steps
    return {
        "env_step_us": 1e6 * total["env"] / steps_timed,
        "raw_step_us": 1e6 * total["raw"] / steps_timed,
        "raw_nstep_us": 1e6 * total["nstep"] / steps_timed,
        "step_overhead_us": 1e6 * (total["env"] - total["raw"]) / steps_timed,
        "step_over_raw": total["env"] / total["raw"],
        "step_over_raw_median_block": float(np.median(per_block)),
        "step_over_raw_nstep": total["env"] / total["nstep"],
    }


def time_resets(reset: Callable[[], object], count: int) -> float:
    """Return the mean milliseconds of ``reset()``."""
    reset()  # first call may build caches
    start = time.perf_counter()
    for _ in range(count):
        reset()
    return 1e3 * (time.perf_counter() - start) / count


def time_composer(physics_timestep: float, control_timestep: float, steps: int, resets: int) -> dict[str, float]:
    """Time dm_control's composer env with the V2020 walker on a floor, and its own raw physics.

    After each timed composer step its physics state is copied (untimed) to a spare
    ``MjData`` that then runs the same substeps with the bare ``mj_step`` loop: the
    composer's overhead over its own physics, measured step by step.
    """
    from dm_control import composer
    from dm_control.locomotion.arenas import floors
    from dm_control.locomotion.tasks import go_to_target
    from dm_control.locomotion.walkers import cmu_humanoid

    task = go_to_target.GoToTarget(
        walker=cmu_humanoid.CMUHumanoidPositionControlledV2020(),
        arena=floors.Floor(),
        physics_timestep=physics_timestep,
        control_timestep=control_timestep,
    )
    env = composer.Environment(task, random_state=np.random.RandomState(0))
    spec = env.action_spec()
    action = np.zeros(spec.shape, dtype=spec.dtype)
    substeps = int(round(control_timestep / physics_timestep))
    reset_ms = time_resets(env.reset, resets)
    env.reset()
    step_time = raw_time = 0.0
    for _ in range(steps):
        model, data = env.physics.model.ptr, env.physics.data.ptr  # a reset may rebuild them
        spare = mujoco.MjData(model)
        mujoco.mj_copyData(spare, model, data)
        tic = time.perf_counter()
        last = env.step(action).last()
        step_time += time.perf_counter() - tic
        spare.ctrl[:] = data.ctrl
        tic = time.perf_counter()
        for _ in range(substeps):
            mujoco.mj_step(model, spare)
        raw_time += time.perf_counter() - tic
        if last:  # the walker fell: reset outside the timed step
            env.reset()
    return {
        "composer_step_us": 1e6 * step_time / steps,
        "composer_raw_step_us": 1e6 * raw_time / steps,
        "composer_step_over_raw": step_time / raw_time,
        "composer_reset_ms": reset_ms,
    }


def time_suite(steps: int) -> dict[str, float]:
    """Time dm_control's suite ``humanoid_CMU`` run task (torque motors, its own timesteps)."""
    from dm_control import suite

    env = suite.load("humanoid_CMU", "run", task_kwargs={"random": 0})
    spec = env.action_spec()
    action = np.zeros(spec.shape, dtype=spec.dtype)
    env.reset()
    start = time.perf_counter()
    for _ in range(steps):
        env.step(action)
    step_time = (time.perf_counter() - start) / steps
    return {"suite_step_us": 1e6 * step_time, "suite_control_dt": float(env.control_timestep())}


def _worker_factory(motion: str, control_freq: float) -> Callable[[], CMUHumanoidEnv]:
    def factory() -> CMUHumanoidEnv:
        return make_env(motion, control_freq)

    return factory


def time_subproc(motion: str, control_freq: float, workers: int, steps: int) -> float:
    """Return environment steps per second of a ``SubprocVecEnv`` with ``workers`` processes."""
    from stable_baselines3.common.vec_env import SubprocVecEnv

    # fork (where available) starts workers with sb3_tempo already imported: only the
    # steady-state stepping is timed, not the start-up.
    start_method = "fork" if "fork" in multiprocessing.get_all_start_methods() else None
    vec_env = SubprocVecEnv([_worker_factory(motion, control_freq) for _ in range(workers)], start_method=start_method)
    try:
        vec_env.seed(0)
        vec_env.reset()
        actions = np.zeros((workers, vec_env.action_space.shape[0]), dtype=np.float32)
        for _ in range(5):  # warm up the pipes
            vec_env.step(actions)
        start = time.perf_counter()
        for _ in range(steps):
            vec_env.step(actions)
        return workers * steps / (time.perf_counter() - start)
    finally:
        vec_env.close()


def run(motion: str, quick: bool, control_freq: float = 30.0) -> dict[str, object]:
    """Run every measurement and return the results with the targets they meet."""
    episodes, steps = (2, 15) if quick else (10, 60)
    resets = 20 if quick else 300
    composer_steps, composer_resets = (10, 2) if quick else (300, 20)
    subproc_steps = 30 if quick else 1500

    env = make_env(motion, control_freq)
    results: dict[str, object] = {
        "motion": env.motion_type,
        "control_freq": env.control_freq,
        "physics_timestep": env.model.opt.timestep,
        "substeps": env.physics_substeps,
        "cpu_count": os.cpu_count(),
        "load_average_1min_at_start": os.getloadavg()[0],
        "quick": quick,
    }
    results.update(time_env_vs_raw(env, episodes, steps))
    results["env_reset_ms"] = time_resets(env.reset, resets)
    results.update(time_composer(env.model.opt.timestep, env.control_dt, composer_steps, composer_resets))
    results.update(time_suite(composer_steps))
    results["env_vs_composer_step_speedup"] = results["composer_step_us"] / results["env_step_us"]
    results["env_vs_composer_reset_speedup"] = results["composer_reset_ms"] / results["env_reset_ms"]
    one = time_subproc(motion, control_freq, 1, subproc_steps)
    two = time_subproc(motion, control_freq, 2, subproc_steps)
    results.update({"subproc_1_steps_per_s": one, "subproc_2_steps_per_s": two, "subproc_speedup": two / one})
    results["load_average_1min_at_end"] = os.getloadavg()[0]
    results["targets_met"] = {
        f"step_over_raw<={TARGET_STEP_OVER_RAW}": results["step_over_raw"] <= TARGET_STEP_OVER_RAW,
        f"env_reset_ms<={TARGET_RESET_MS}": results["env_reset_ms"] <= TARGET_RESET_MS,
        f"subproc_speedup>={TARGET_SUBPROC_SPEEDUP}": results["subproc_speedup"] >= TARGET_SUBPROC_SPEEDUP,
    }
    return results


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", action="store_true", help="print the results as one JSON object")
    parser.add_argument("--quick", action="store_true", help="a few iterations only (for tests)")
    parser.add_argument("--motion", default="walk", help="walk, jog, run or a clip .npz path")
    parser.add_argument("--control-freq", type=float, default=30.0, help="control rate in Hz")
    args = parser.parse_args(argv)
    results = run(args.motion, args.quick, args.control_freq)
    if args.json:
        print(json.dumps(results, indent=2))
    else:
        for key, value in results.items():
            print(f"{key:32s} {value}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
