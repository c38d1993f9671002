"""CMUHumanoidEnv (and, with mujoco-warp, CMUHumanoidWarpVecEnv on the CPU) repeat recorded
trajectories: observations, rewards, episode ends, info keys and servo maps of fixed seeded
episodes compare against ``tests/envs/data/env_trajectories.npz``, exactly where the value
does not go through the simulation and within the CPU's rounding where it does (MuJoCo's and
numpy's last bits depend on the instruction set, :data:`SIMULATED_TOLERANCE`).

The warp arrays are exact only under the mujoco-warp release that wrote them (stored as
``warp_version``); under another release, whose solver may round differently, they compare
within :data:`WARP_TOLERANCE` (4.0 and 4.1 differ by at most 3.6e-4 in the observations).

The arrays pin behaviour across refactors. They were written by this file's
``record()`` before the environments were split into components; regenerate them only for a
deliberate change of behaviour: ``python tests/envs/test_env_determinism.py --write``.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

DATA = Path(__file__).resolve().parent / "data" / "env_trajectories.npz"
STEPS = 40
SEEDS = (0, 1, 2)
#: Absolute tolerance per warp array when the installed mujoco-warp is not the recording's.
WARP_TOLERANCE = {"obs": 5e-3, "reward": 1e-4, "pose_error": 1e-5, "qpos": 1e-4}
INFO_KEYS = ("pose_error", "pose_error/root_pos", "pose_error/root_rot", "pose_error/joints", "ref_time", "clip_index")
#: name -> (motion, CMUHumanoidEnv options, pose_anchor_period)
CASES: dict[str, tuple[Any, dict[str, Any], float | None]] = {
    "walk": ("walk", {}, 10.0),
    "walk_run": (["walk", "run"], {"motion_weights": (0.5, 0.5), "observe_phase": True, "position_noise": 0.2}, 10.0),
    # servo options, a 60 Hz schedule, a re-anchoring every 0.25 s and every body allowed to touch
    "options": (
        "run",
        {"control_freq": 60.0, "servo_stiffness_scale": 2.0, "servo_damping_ratio": 0.05, "allowed_contacts": "all", "time_limit": 0.5},
        0.25,
    ),
}


def _episode_arrays(env: Any, seed: int, options: dict[str, Any] | None) -> dict[str, np.ndarray]:
    """:data:`STEPS` steps from a seeded reset with actions near the reference's; an ended
    episode is followed by an unseeded reset (its observation and info go to ``reset/...``)."""
    rng = np.random.default_rng(1000 + seed)
    reset_keys = ("qpos", "qvel", *INFO_KEYS)
    step_keys = ("qpos", *INFO_KEYS)  # the observation holds the velocities
    rows: dict[str, list[Any]] = {key: [] for key in ("obs", "reward", "terminated", "truncated", *step_keys)}
    rows.update({f"reset/{key}": [] for key in ("step", "obs", *reset_keys)})

    def add_reset(step: int, obs: np.ndarray, info: dict[str, Any]) -> None:
        rows["reset/step"].append(step)
        rows["reset/obs"].append(obs)
        for key in reset_keys:
            rows[f"reset/{key}"].append(info[key])

    add_reset(0, *env.reset(seed=seed, options=options))
    for step in range(1, STEPS + 1):
        action = env.reference_action() + rng.normal(0.0, 0.15, env.action_space.shape)
        obs, reward, terminated, truncated, info = env.step(action)
        for key, value in (("obs", obs), ("reward", reward), ("terminated", terminated), ("truncated", truncated)):
            rows[key].append(value)
        for key in step_keys:
            rows[key].append(info[key])
        if terminated or truncated:
            add_reset(step, *env.reset())
    return {key: np.asarray(value) for key, value in rows.items()}


def record_env() -> dict[str, np.ndarray]:
    """Return the arrays of every case of :data:`CASES` from ``CMUHumanoidEnv``."""
    from sb3_tempo.envs import CMUHumanoidEnv

    arrays: dict[str, np.ndarray] = {}
    for name, (motion, kwargs, anchor_period) in CASES.items():
        env = CMUHumanoidEnv(motion, **kwargs)
        env.pose_anchor_period = anchor_period
        for seed in SEEDS:
            options = {"clip_index": 1} if name == "walk_run" and seed == 2 else None
            for key, value in _episode_arrays(env, seed, options).items():
                arrays[f"{name}/{seed}/{key}"] = value
        hinges = np.random.default_rng(7).uniform(-1.5, 1.5, (4, env.character.num_hinges))
        arrays[f"{name}/hinge_pose_to_action"] = env.hinge_pose_to_action(hinges)
        arrays[f"{name}/action_to_hinge_pose"] = env.action_to_hinge_pose(np.linspace(-1.2, 1.2, env.action_space.shape[0]))
        arrays[f"{name}/reference_state"] = np.concatenate(env.reference_state(np.array([-0.5, 0.0, 0.7, 3.0])), axis=-1)
        env.close()
    return arrays


def record_warp() -> dict[str, np.ndarray]:
    """Return 20 steps of 3 worlds of ``CMUHumanoidWarpVecEnv`` on warp's CPU device (auto-resets included)."""
    from sb3_tempo.envs import CMUHumanoidWarpVecEnv

    venv = CMUHumanoidWarpVecEnv(["walk", "run"], n_envs=3, device="cpu", seed=5, time_limit=0.4, observe_phase=True)
    rng = np.random.default_rng(3)
    arrays: dict[str, list[Any]] = {"obs": [venv.reset()], "reward": [], "done": [], "pose_error": [], "clip_index": [], "qpos": []}
    for _ in range(20):
        obs, reward, done, infos = venv.step(rng.uniform(-0.5, 0.5, (3, 56)).astype(np.float32))
        arrays["obs"].append(obs)
        arrays["reward"].append(reward)
        arrays["done"].append(done)
        for key in ("pose_error", "clip_index", "qpos"):
            arrays[key].append([info[key] for info in infos])
    venv.close()
    return {f"warp/{key}": np.asarray(value) for key, value in arrays.items()}


def installed_warp_version() -> str:
    from importlib.metadata import version

    return version("mujoco-warp")


#: MuJoCo's physics and numpy's vectorised exp and sums round their last bits by the CPU's
#: instruction set (AVX2 vs AVX-512): 40 steps on another CPU move the simulator state by up to
#: ~2e-11 and a float32 observation by one ulp. Everything the simulation computes compares
#: within these (rtol, atol), far below what a change of behaviour moves (1e-4 and more); what
#: it does not compute (episode ends, clip indices, reference times, servo maps) compares exactly.
SIMULATED_TOLERANCE = {np.dtype(np.float64): (1e-8, 1e-10), np.dtype(np.float32): (1e-6, 1e-9)}
SIMULATED = ("obs", "reward", "qpos", "qvel")


def _rounds_by_cpu(key: str) -> bool:
    name = key.split("/", 2)[-1].removeprefix("reset/")
    return name in SIMULATED or name.startswith("pose_error")


def _assert_same(recorded: dict[str, np.ndarray], expected: Any) -> None:
    """Every recorded array equals the stored one (values, shape and dtype): exactly, or within
    :data:`SIMULATED_TOLERANCE` for what the simulation computes."""
    for key, value in recorded.items():
        if _rounds_by_cpu(key):
            assert value.shape == expected[key].shape and value.dtype == expected[key].dtype, key
            rtol, atol = SIMULATED_TOLERANCE[value.dtype]
            np.testing.assert_allclose(value, expected[key], rtol=rtol, atol=atol, err_msg=key)
        else:
            np.testing.assert_array_equal(value, expected[key], err_msg=key, strict=True)


def test_cmu_humanoid_env_repeats_recorded_trajectories() -> None:
    recorded = record_env()
    with np.load(DATA) as expected:
        assert {key for key in expected.files if not key.startswith("warp")} == set(recorded)
        _assert_same(recorded, expected)


def test_warp_vec_env_repeats_recorded_trajectories() -> None:
    pytest.importorskip("mujoco_warp", reason='mujoco-warp is not installed (pip install -e ".[gpu]")')
    recorded = record_warp()
    with np.load(DATA) as expected:
        assert {key for key in expected.files if key.startswith("warp/")} == set(recorded)
        if str(expected["warp_version"]) == installed_warp_version():
            _assert_same(recorded, expected)
            return
        for key, value in recorded.items():  # another release: same trajectory within its rounding
            name = key.removeprefix("warp/")
            if name in WARP_TOLERANCE:
                np.testing.assert_allclose(value, expected[key], rtol=0, atol=WARP_TOLERANCE[name], err_msg=key)
            else:
                np.testing.assert_array_equal(value, expected[key], err_msg=key, strict=True)


if __name__ == "__main__" and "--write" in sys.argv:
    DATA.parent.mkdir(exist_ok=True)
    np.savez_compressed(DATA, **record_env(), **record_warp(), warp_version=np.array(installed_warp_version()))
    print(f"wrote {DATA}")
