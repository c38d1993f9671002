"""How trained policies fall (issue #16): what ends their episodes, which way, and how fast they go.

For each saved run folder (``benchmarks/efficacy.py``'s ``best/`` or ``models/<run>``, or any
:func:`sb3_tempo.runs.save_run` folder) this plays episodes on the efficacy benchmark's
evaluation seeds, with the policy's mean action and with sampled actions, in the env the run
trained on (``run.json``'s ``env_kwargs``), and reports per mode:

* mean and longest episode (s) and how many reached the time limit;
* what ended each fall: the head below ``min_head_height`` or the bodies that touched the floor;
* which way the body leant when it fell (gravity in the root frame: backward, forward, sideways);
* the root's forward speed (heading frame, m/s): its peak, and its mean over the last 1/3 s
  before the fall, against the clip's mean forward speed.

    python benchmarks/efficacy_falls.py benchmarks/results/efficacy/v3-long/best [more folders] [--out falls.json]

``--probes`` asks the same of no policy at all (FINDINGS section 1): for the walk and run clips,
20 random-start episodes each, how long the humanoid stays up under zero actions and under
replay of the clip's own PD targets (``reference_action()``), with the servos stiffened x1,
x2.5, x5, x10, with and without extra damping (kd = ratio * kp on the actuators' velocity
bias), and whether the physics stays finite. ``gainprm[0]``, ``biasprm[0]`` and ``biasprm[1]``
are scaled together (so the ctrl -> target angle mapping is unchanged), ``biasprm[2] = -kd``
adds damping and ``actuator_forcerange`` is scaled with the stiffness.

    taskset -c 1 python benchmarks/efficacy_falls.py --probes   # writes results/efficacy/probes.json
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

#: The efficacy benchmark's evaluation seeds start here (``benchmarks/efficacy.py``).
EVAL_SEED = 10_000
#: Where ``--probes`` writes by default.
PROBES_FILE = Path(__file__).resolve().parent / "results" / "efficacy" / "probes.json"
#: Seconds before a fall over which the "speed before the fall" is averaged.
LAST_SECONDS = 1.0 / 3.0


def lean_direction(gravity_in_root: np.ndarray) -> str:
    """``"backward"``, ``"forward"`` or ``"sideways"``: where the body leans, from gravity in its frame.

    :param gravity_in_root: unit gravity in the root body's frame (x left, y up, z forward).
    """
    left, _, forward = gravity_in_root
    if abs(forward) >= abs(left):
        return "backward" if forward < 0.0 else "forward"  # the forward axis tipped up: gravity points backward
    return "sideways"


def play(run: Any, env: Any, episodes: int, deterministic: bool) -> dict[str, Any]:
    """Play ``episodes`` episodes on the evaluation seeds; return the mode's figures.

    :param run: a loaded run (:func:`sb3_tempo.runs.load_run`).
    :param env: the env the run trained on.
    :param episodes: episodes (seeds ``EVAL_SEED ...``).
    :param deterministic: the policy's mean action, else sampled actions.
    """
    from sb3_tempo.evaluation import evaluate_policy

    base = env.unwrapped
    last = max(1, int(round(LAST_SECONDS * base.control_freq)))
    seeds = range(EVAL_SEED, EVAL_SEED + episodes)
    played = evaluate_policy(run.model, env, seeds, deterministic, observation_normalizer=run.normalizer, keep_trajectories=True)
    lengths, causes, leans, peak, before = [], Counter(), Counter(), [], []
    for episode in played["episodes"]:
        observations = episode["trajectory"]["observations"]
        speeds = observations[1:, 4].astype(np.float64)  # the root's forward speed after each step
        lengths.append(episode["seconds"])
        peak.append(float(speeds.max()))
        causes[episode["ended_by"]] += 1
        if episode["fell"]:
            leans[lean_direction(observations[-1, 1:4])] += 1
            before.append(float(np.mean(speeds[-last:])))
    return {
        "episodes": episodes,
        "episode_seconds_mean": float(np.mean(lengths)),
        "episode_seconds_max": float(np.max(lengths)),
        "ended_by": dict(causes.most_common()),
        "falls_lean": dict(leans.most_common()),
        "forward_speed_peak_mean": float(np.mean(peak)),
        "forward_speed_before_fall_mean": float(np.mean(before)) if before else None,
    }


def clip_forward_speed(env: Any) -> float:
    """The clip's mean horizontal root speed (m/s) over one cycle."""
    clip = env.motion_clip
    qvel = np.asarray(clip.qvel)
    return float(np.linalg.norm(qvel[:, :2], axis=1).mean())


def diagnose(folder: str, episodes: int) -> dict[str, Any]:
    """The falls report of one run folder (both modes).

    :param folder: a saved run folder or its ``model.zip``.
    :param episodes: episodes per mode.
    """
    from sb3_tempo.runs import load_run

    run = load_run(folder)
    env = run.make_env(run.motion_type or "walk")
    try:
        return {
            "run": str(folder),
            "motion": env.unwrapped.motion_type,
            "env_kwargs": run.env_kwargs,
            "clip_forward_speed": clip_forward_speed(env.unwrapped),
            "deterministic": play(run, env, episodes, True),
            "stochastic": play(run, env, episodes, False),
        }
    finally:
        env.close()


def scale_servos(
    model: Any,
    stiffness_scale: float,
    damping_ratio: float | None,
    force_scale: float,
    integrator: str | None = None,
    filter_off: bool = False,
) -> None:
    """Stiffen the position servos of ``model`` (a ``mujoco.MjModel``) in place, keeping the ctrl -> target mapping."""
    import mujoco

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


def run_episodes(env: Any, policy: str, seeds: list[int], lookahead: float | None = None) -> dict[str, Any]:
    """Play one episode per seed under ``policy`` ("zero" or "reference"); return survival stats.

    Besides survival: the mean hinge-angle error (rad) and root-orientation error (rad) against
    the reference over each episode's first 0.3 s, and the episodes in which MuJoCo flagged an
    unstable simulation (it resets such a state itself, so finiteness alone says little).
    """
    import mujoco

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


def probe(motion: str, variant: dict[str, Any], seeds: list[int], policies: tuple[str, ...]) -> dict[str, Any]:
    """Build an env, apply ``variant`` to its model and run every policy on it."""
    from sb3_tempo.envs import CMUHumanoidEnv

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


def run_probes(episodes: int, motions: list[str], extra: bool, out: Path) -> int:
    """``--probes``: every servo variant on every motion under zero actions and replayed targets; write ``out``."""
    seeds = list(range(episodes))
    rows: list[dict[str, Any]] = []
    start = time.perf_counter()
    for motion in motions:
        for variant in variants(extra):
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
    out.parent.mkdir(parents=True, exist_ok=True)
    result = {
        "command": "taskset -c 1 python benchmarks/efficacy_falls.py --probes",
        "episodes": episodes,
        "seeds": seeds,
        "wall_s": time.perf_counter() - start,
        "rows": rows,
    }
    out.write_text(json.dumps(result, indent=1) + "\n")
    print(f"wrote {out} ({result['wall_s']:.0f} s)")
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("runs", nargs="*", help="saved run folders (or their model.zip)")
    parser.add_argument("--episodes", type=int, default=None, help="episodes per mode (evaluation seeds 10000 ...; default 30, --probes 20)")
    parser.add_argument("--out", default=None, help=f"write the reports as JSON here too (--probes: default {PROBES_FILE.name} in results/efficacy)")
    parser.add_argument("--probes", action="store_true", help="no policy: zero actions and replayed clip targets under stiffer servos")
    parser.add_argument("--motions", nargs="+", default=["walk", "run"], help="--probes: the clips")
    parser.add_argument("--no-extra", action="store_true", help="--probes: skip the integrator/filter/force-limit extras")
    args = parser.parse_args(argv)
    episodes = args.episodes if args.episodes is not None else (20 if args.probes else 30)
    if episodes < 1:
        parser.error(f"--episodes: expected a positive count, got {episodes}")
    if args.probes == bool(args.runs):
        parser.error("give run folders, or --probes without them")
    if args.probes:
        return run_probes(episodes, args.motions, not args.no_extra, Path(args.out) if args.out else PROBES_FILE)
    reports = []
    for folder in args.runs:
        try:
            reports.append(diagnose(folder, episodes))
        except (FileNotFoundError, ValueError) as exc:
            print(f"efficacy_falls.py: {folder}: {exc}", file=sys.stderr)
            return 2
    text = json.dumps(reports, indent=1)
    print(text)
    if args.out:
        Path(args.out).write_text(text + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
