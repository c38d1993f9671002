"""Env probes for issue #16: how long does the CMU humanoid stay up without learning?

For the walk and run clips, 20 random-start episodes each, this measures the survival time
under zero actions and under replay of the clip's own PD targets (``reference_action()``)
for servo stiffness scaled x1, x2.5, x5, x10, with and without extra servo damping
(kd = ratio * kp on the actuators' velocity bias), and checks that the physics stays finite.

The servo changes are applied to ``env.model`` directly: ``gainprm[0]``, ``biasprm[0]`` and
``biasprm[1]`` are scaled together (so the ctrl -> target angle mapping is unchanged),
``biasprm[2] = -kd`` adds damping and ``actuator_forcerange`` is scaled with the stiffness.

    taskset -c 1 python benchmarks/efficacy_probes.py            # writes results/efficacy/probes.json
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from sb3_tempo.envs.cmu_humanoid import CMUHumanoidEnv

RESULTS = Path(__file__).resolve().parent / "results" / "efficacy"


def scale_servos(
    model: mujoco.MjModel,
    stiffness_scale: float,
    damping_ratio: float | None,
    force_scale: float,
    integrator: str | None = None,
    filter_off: bool = False,
) -> None:
    """Stiffen the position servos of ``model`` in place, keeping the ctrl -> target mapping."""
    model.actuator_gainprm[:, 0] *= stiffness_scale
    model.actuator_biasprm[:, 0] *= stiffness_scale
    model.actuator_biasprm[:, 1] *= stiffness_scale
    if damping_ratio is not None:
        model.actuator_biasprm[:, 2] = damping_ratio * model.actuator_biasprm[:, 1]  # = -ratio * kp
    model.actuator_forcerange[:] *= force_scale
    if integrator is not None:
        model.opt.integrator = getattr(mujoco.mjtIntegrator, f"mjINT_{integrator.upper()}")
    if filter_off:  # the activation state stays (na is fixed at compile time): make it follow ctrl at once
        model.actuator_dyntype[:] = mujoco.mjtDyn.mjDYN_FILTEREXACT
        model.actuator_dynprm[:, 0] = 1e-4


def run_episodes(
    env: CMUHumanoidEnv, policy: str, seeds: list[int], lookahead: float | None = None
) -> dict[str, Any]:
    """Play one episode per seed under ``policy`` ("zero" or "reference"); return survival stats.

    Besides survival: the mean hinge-angle error (rad) and root-orientation error (rad) against
    the reference over each episode's first 0.3 s, and the episodes in which MuJoCo flagged an
    unstable simulation (it resets such a state itself, so finiteness alone says little).
    """
    lengths, finite, max_qvel, timeouts, unstable = [], True, 0.0, 0, 0
    joint_err, root_err = [], []
    zero = np.zeros(env.action_space.shape, dtype=np.float32)
    early = max(1, round(0.3 * env.control_freq))
    for seed in seeds:
        env.reset(seed=seed)
        steps = 0
        while True:
            action = zero if policy == "zero" else env.reference_action(lookahead)
            _, _, terminated, truncated, info = env.step(action)
            steps += 1
            if steps <= early:
                joint_err.append(info["pose_error/joints"])
                root_err.append(info["pose_error/root_rot"])
            state_ok = bool(np.isfinite(info["qpos"]).all() and np.isfinite(info["qvel"]).all())
            finite &= state_ok
            if state_ok:
                max_qvel = max(max_qvel, float(np.abs(info["qvel"][6:]).max()))
            if terminated or truncated:
                timeouts += int(truncated and not terminated)
                break
        lengths.append(steps * env.control_dt)
        unstable += int(env.data.warning[mujoco.mjtWarning.mjWARN_BADQACC].number > 0)
    return {
        "mean_s": float(np.mean(lengths)),
        "max_s": float(np.max(lengths)),
        "min_s": float(np.min(lengths)),
        "timeouts": timeouts,
        "finite": finite,
        "max_hinge_speed": max_qvel,
        "unstable_episodes": unstable,
        "joint_error_0.3s": float(np.mean(joint_err)),
        "root_rot_error_0.3s": float(np.mean(root_err)),
    }


def probe(
    motion: str, variant: dict[str, Any], seeds: list[int], policies: tuple[str, ...]
) -> dict[str, Any]:
    """Build an env, apply ``variant`` to its model and run every policy on it."""
    env = CMUHumanoidEnv(motion=motion)
    scale_servos(env.model, **variant["servo"])
    lookahead = variant.get("lookahead")
    out = {"motion": motion, "name": variant["name"], **variant["servo"], "lookahead": lookahead}
    for policy in policies:
        out[policy] = run_episodes(env, policy, seeds, lookahead)
    env.close()
    return out


def variants(extra: bool) -> list[dict[str, Any]]:
    """The servo settings probed: stiffness x {1, 2.5, 5, 10}, with and without kd = kp/10."""
    out = []
    for scale in (1.0, 2.5, 5.0, 10.0):
        for ratio in (None, 0.1):
            name = f"kp x{scale:g}" + ("" if ratio is None else f", kd=kp*{ratio:g}")
            servo = dict(stiffness_scale=scale, damping_ratio=ratio, force_scale=scale)
            out.append({"name": name, "servo": servo})
    if extra:
        for scale in (2.5, 5.0, 10.0):
            servo = dict(stiffness_scale=scale, damping_ratio=0.1, force_scale=scale, integrator="implicitfast")
            out.append({"name": f"kp x{scale:g}, kd=kp*0.1, implicitfast", "servo": servo})
        for scale in (1.0, 5.0):
            servo = dict(stiffness_scale=scale, damping_ratio=None, force_scale=scale, filter_off=True)
            out.append({"name": f"kp x{scale:g}, no actuator filter", "servo": servo})
        servo = dict(stiffness_scale=5.0, damping_ratio=None, force_scale=1.0)
        out.append({"name": "kp x5, force limits x1", "servo": servo})
        for lookahead in (0.0, 2 / 30, 3 / 30):
            for scale in (1.0, 5.0):
                servo = dict(stiffness_scale=scale, damping_ratio=None, force_scale=scale)
                out.append({"name": f"kp x{scale:g}, lookahead {lookahead * 30:g} steps", "servo": servo, "lookahead": lookahead})
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--motions", nargs="+", default=["walk", "run"])
    parser.add_argument("--no-extra", action="store_true", help="skip the integrator/filter/force-limit extras")
    parser.add_argument("--out", type=Path, default=RESULTS / "probes.json")
    args = parser.parse_args()
    seeds = list(range(args.episodes))
    rows: list[dict[str, Any]] = []
    start = time.perf_counter()
    for motion in args.motions:
        for variant in variants(not args.no_extra):
            row = probe(motion, variant, seeds, ("zero", "reference"))
            rows.append(row)
            z, r = row["zero"], row["reference"]
            print(
                f"{motion:5s} {row['name']:38s} zero {z['mean_s']:.2f}/{z['max_s']:.2f} s  "
                f"reference {r['mean_s']:.2f}/{r['max_s']:.2f} s  "
                f"ref err j {r['joint_error_0.3s']:.3f} root {r['root_rot_error_0.3s']:.3f}  "
                f"unstable eps {z['unstable_episodes'] + r['unstable_episodes']}/{2 * len(seeds)}  "
                f"max |qdot| {max(z['max_hinge_speed'], r['max_hinge_speed']):.0f}",
                flush=True,
            )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    result = {
        "command": "taskset -c 1 python benchmarks/efficacy_probes.py",
        "episodes": args.episodes,
        "seeds": seeds,
        "wall_s": time.perf_counter() - start,
        "rows": rows,
    }
    args.out.write_text(json.dumps(result, indent=1) + "\n")
    print(f"wrote {args.out} ({result['wall_s']:.0f} s)")


if __name__ == "__main__":
    main()
