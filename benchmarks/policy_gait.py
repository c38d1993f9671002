"""A saved policy's gait by joint group: does its stepping repeat, and at what period against the clip's?

``sb3-tempo evaluate`` and ``export`` measure the gait period on the whole joint vector (arms,
spine and head included), as :func:`sb3_tempo.motion.periodicity.estimate_cycle` does for a
clip. A policy that walks with irregular arms scores no cycle there even when its legs step
in a rhythm, so this benchmark asks the same question of joint groups:

* ``all``: every hinge (what ``evaluate`` reports);
* ``legs``: the hinges whose names match ``--legs`` (CMU humanoid: femur, tibia, foot, toes);
* ``sagittal_legs``: of those, the ones matching ``--sagittal`` (hip and knee flexion, ``rx``).

For each episode that lasts two clip cycles it gives each group's period and autocorrelation
score (a period counts from :data:`sb3_tempo.evaluation.MIN_GAIT_SCORE`), and per episode the
root's path speed and net displacement against the clip's root speed.

Beside the groups it gives each episode's stride period (:mod:`sb3_tempo.strides`: the median
time between two touchdowns of a foot, which ``evaluate`` reports too) and how many of the
episodes lie within 10 % of the clip's period. The clip itself, played for three cycles, is the
check: its groups score ~1 at its own period and its strides last one cycle.

And it scores the episodes' feet with the env's pay for stepping at the clip's cadence
(:class:`~sb3_tempo.envs.stride_pay.StridePay`, ``--stride-weight``, 3 by default, and
``--stride-scale``, 0.2) whether or not the policy was trained with it: the pay per step, how
many touchdowns it paid and what each earned on average, against what a gait at the clip's period earns (every touchdown paid in full,
both feet once a period). A policy that goes after the pay closes that gap. Beside it, the
episodes' mean servo power (W), which the env's ``energy_weight`` charges for.

And the feet's rhythm (``rhythm``) over the episodes that lasted two cycles: how often each foot
comes down (touchdowns per second; the clip's feet once a cycle), the period that rate stands
for, and how uneven the strides are (their coefficient of variation; the clip's ~0). A median
stride short of the clip's can come from quick steps or from uneven ones around the clip's
rate: the rate and the spread tell them apart.

    python benchmarks/policy_gait.py benchmarks/results/efficacy/v11-crossq-run4-seed0/policy --seed 900000 --episodes 30 --json
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from typing import Any, Sequence

import numpy as np

#: Joint-name patterns of the groups (CMU humanoid names; --legs / --sagittal change them).
LEGS = r"femur|tibia|foot|toes"
SAGITTAL = r"(femur|tibia)rx$"


def groups_of(names: Sequence[str], legs: str = LEGS, sagittal: str = SAGITTAL) -> dict[str, list[int]]:
    """Hinge indices of each group (``all``, ``legs``, ``sagittal_legs``) by name pattern."""
    leg = [i for i, name in enumerate(names) if re.search(legs, name)]
    return {"all": list(range(len(names))), "legs": leg, "sagittal_legs": [i for i in leg if re.search(sagittal, names[i])]}


def cycle_by_group(hinges: np.ndarray, groups: dict[str, list[int]], control_freq: float, max_period: float) -> dict[str, dict[str, float | None]]:
    """Each group's ``{"period", "score"}`` (``None`` where it cannot be measured: too short, no motion, empty group)."""
    from sb3_tempo.evaluation import gait_cycle

    out: dict[str, dict[str, float | None]] = {}
    for name, index in groups.items():
        period, score = gait_cycle(hinges[:, index], control_freq, max_period) if index else (None, None)
        out[name] = {"period": period, "score": score}
    return out


def summarize_groups(episodes: list[dict[str, Any]], groups: Sequence[str], clip_period: float, min_score: float) -> dict[str, Any]:
    """Per group: mean score over the searched episodes, and the periods of those that reach ``min_score``."""
    summary: dict[str, Any] = {}
    for name in groups:
        cycles = [e["cycles"][name] for e in episodes if e.get("cycles") and e["cycles"][name]["score"] is not None]
        periods = [c["period"] for c in cycles if c["score"] >= min_score]
        mean_period = float(np.mean(periods)) if periods else None
        summary[name] = {
            "searched": len(cycles),
            "score_mean": float(np.mean([c["score"] for c in cycles])) if cycles else None,
            "with_period": len(periods),
            "period_mean_s": mean_period,
            "error_percent": 100.0 * (mean_period - clip_period) / clip_period if mean_period is not None else None,
        }
    return summary


def stride_summary(summary: dict[str, Any]) -> dict[str, Any]:
    """``evaluate_policy``'s stride figures over the episodes that lasted two cycles, with the
    mean's signed error against the clip's period."""
    from sb3_tempo.evaluation import STRIDE_TOLERANCE

    clip, mean_period = summary.get("clip_period"), summary.get("stride_period")
    return {
        "searched": int(summary["gait_searched_episodes"]),
        "with_period": int(summary["stride_episodes"]),
        "period_mean_s": mean_period,
        "error_percent": 100.0 * (mean_period - clip) / clip if mean_period is not None and clip else None,
        "within_tolerance": int(summary.get("strides_within_tolerance", 0)),
        "tolerance_percent": 100.0 * STRIDE_TOLERANCE,
    }


def episode_rhythm(heights: np.ndarray, ground: Sequence[float], seconds: float, control_freq: float) -> dict[str, Any]:
    """How often and how evenly one episode's feet come down: each foot's touchdowns per second
    and the coefficient of variation (std / mean) of all its strides (``None`` below two strides).

    :param heights: ``(T, feet)`` foot heights (row 0: the reset); :param ground: each foot's flat height.
    :param seconds: the episode's length; :param control_freq: rows per second.
    """
    from sb3_tempo.strides import stride_times, touchdowns

    counts = [len(touchdowns(heights[:, foot], float(ground[foot]))) for foot in range(heights.shape[1])]
    strides = np.asarray(stride_times(heights, ground, control_freq))
    return {
        "touchdowns_per_s": [count / seconds for count in counts],
        "stride_cv": float(strides.std() / strides.mean()) if len(strides) >= 2 else None,
    }


def rhythm_summary(rhythms: list[dict[str, Any]], clip_rhythm: dict[str, Any], clip_period: float) -> dict[str, Any]:
    """The episodes' rhythm (:func:`episode_rhythm`, the episodes that lasted two cycles) against
    the clip's: touchdowns per second by foot, the period that rate stands for (one over the
    feet's mean rate) with its error, and the strides' mean coefficient of variation."""
    rates = np.asarray([r["touchdowns_per_s"] for r in rhythms]) if rhythms else np.zeros((0, 2))
    spreads = [r["stride_cv"] for r in rhythms if r["stride_cv"] is not None]
    mean_rate = float(rates.mean()) if rates.size else 0.0
    period = 1.0 / mean_rate if mean_rate > 0 else None
    return {
        "episodes": len(rhythms),
        "touchdowns_per_s_by_foot": rates.mean(axis=0).tolist() if rates.size else None,
        "rate_period_s": period,
        "rate_period_error_percent": 100.0 * (period - clip_period) / clip_period if period is not None else None,
        "stride_cv_mean": float(np.mean(spreads)) if spreads else None,
        "clip_touchdowns_per_s_by_foot": clip_rhythm["touchdowns_per_s"],
        "clip_stride_cv": clip_rhythm["stride_cv"],
    }


def stride_pay_summary(pays: list[np.ndarray], weight: float, clip_period: float, control_dt: float, feet: int = 2) -> dict[str, Any]:
    """The episodes' stride pay: per step, the touchdowns it paid and their mean, and per step at
    the clip's cadence (``feet`` touchdowns a period, each paid ``weight``)."""
    every = np.concatenate(pays) if pays else np.zeros(0)
    paid = every[every > 0]
    return {
        "weight": weight,
        "per_step": float(every.mean()) if len(every) else 0.0,
        "touchdowns_paid": int(len(paid)),
        "mean_at_paid_touchdown": float(paid.mean()) if len(paid) else None,
        "at_clip_cadence_per_step": feet * weight * control_dt / clip_period,
    }


def play(folder: str, seed: int, episodes: int, legs: str, sagittal: str, stride_weight: float = 3.0, stride_scale: float = 0.2) -> dict[str, Any]:
    """Play ``episodes`` deterministic episodes of the policy in ``folder`` and measure them."""
    from sb3_tempo.envs.stride_pay import StridePay
    from sb3_tempo.evaluation import MIN_GAIT_SCORE, evaluate_policy
    from sb3_tempo.runs import load_run
    from sb3_tempo.strides import clip_qpos, flat_foot_heights, foot_heights, stride_period, stride_times

    run = load_run(folder)
    env = run.make_env(run.motion_type or "walk")
    base = env.unwrapped
    dt, clip, root = float(base.control_dt), base.motion_clip, base.character.root_qpos
    groups = groups_of(base.character.hinge_names, legs, sagittal)
    cycle = float(clip.duration)
    clip_positions = clip_qpos(clip, dt)  # three cycles
    clip_speed = float(np.linalg.norm(np.diff(clip_positions[:, :2], axis=0), axis=1).sum() / ((len(clip_positions) - 1) * dt))
    clip_feet = foot_heights(base.model, base.character, clip_positions)
    ground = flat_foot_heights(clip_feet)
    clip_strides = stride_times(clip_feet, ground, 1.0 / dt)
    pay = StridePay(base.model, base.character, [clip], dt, stride_weight, stride_scale)
    try:
        played = evaluate_policy(run.model, env, range(seed, seed + episodes), observation_normalizer=run.normalizer, keep_trajectories=True)
    finally:
        env.close()
    rows, pays, rhythms = [], [], []
    for episode in played["episodes"]:
        qpos = episode["trajectory"]["qpos"]
        feet = foot_heights(base.model, base.character, qpos)
        pays.append(pay.episode_pays(feet, episode["fell"]))
        positions, hinges, seconds = qpos[:, :2], qpos[1:, root:], episode["seconds"]
        path = float(np.linalg.norm(np.diff(positions, axis=0), axis=1).sum())
        row = {"seed": episode["seed"], "seconds": seconds, "fell": episode["fell"], "path_speed": path / seconds,
               "net_displacement_m": float(np.linalg.norm(positions[-1] - positions[0])), "cycles": None,
               "stride_period": episode["stride_period"], "strides": episode["strides"]}  # fmt: skip
        if seconds >= 2.0 * cycle:
            row["cycles"] = cycle_by_group(hinges, groups, 1.0 / dt, 2.0 * cycle)
            row["rhythm"] = episode_rhythm(feet, ground, seconds, 1.0 / dt)
            rhythms.append(row["rhythm"])
        rows.append(row)
    return {
        "model": str(folder),
        "motion": run.motion_type,
        "seeds": [seed, seed + episodes - 1],
        "groups": {name: [base.character.hinge_names[i] for i in index] for name, index in groups.items() if name != "all"},
        "clip": {
            "period_s": cycle, "root_speed": clip_speed, "cycles": cycle_by_group(clip_positions[:, root:], groups, 1.0 / dt, 2.0 * cycle),
            "stride_period": stride_period(clip_strides), "strides": len(clip_strides),
        },  # fmt: skip
        "episode_seconds_mean": float(np.mean([r["seconds"] for r in rows])),
        "path_speed_mean": float(np.mean([r["path_speed"] for r in rows])),
        "net_displacement_mean_m": float(np.mean([r["net_displacement_m"] for r in rows])),
        "servo_power_mean_w": played["summary"]["servo_power"],
        "min_score": MIN_GAIT_SCORE,
        "by_group": summarize_groups(rows, list(groups), cycle, MIN_GAIT_SCORE),
        "strides": stride_summary(played["summary"]),
        "rhythm": rhythm_summary(rhythms, episode_rhythm(clip_feet, ground, len(clip_feet) * dt, 1.0 / dt), cycle),
        "stride_pay": {**stride_pay_summary(pays, stride_weight, float(pay.clip_period[0]), dt), "scale": stride_scale},
        "episodes": rows,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("folder", help="a policy or run folder (sb3-tempo export / save_run)")
    parser.add_argument("--seed", type=int, default=900_000, help="first episode seed (default: %(default)s, export's)")
    parser.add_argument("--episodes", type=int, default=30, help="(default: %(default)s)")
    parser.add_argument("--legs", default=LEGS, help="regular expression of the leg hinges' names (default: %(default)s)")
    parser.add_argument("--sagittal", default=SAGITTAL, help="regular expression of the sagittal leg hinges (default: %(default)s)")
    parser.add_argument("--stride-weight", type=float, default=3.0, help="the stride pay the feet are scored with (default: %(default)s)")
    parser.add_argument("--stride-scale", type=float, default=0.2, help="that pay's tolerance, a fraction of the clip's period (default: %(default)s)")
    parser.add_argument("--json", action="store_true", help="print the whole report as JSON (default: the summary)")
    args = parser.parse_args(argv)
    if args.episodes < 1:
        parser.error(f"--episodes: expected a positive number, got {args.episodes}")
    if not args.stride_weight > 0:
        parser.error(f"--stride-weight: expected a positive number, got {args.stride_weight}")
    if not args.stride_scale > 0:
        parser.error(f"--stride-scale: expected a positive number, got {args.stride_scale}")
    try:
        report = play(args.folder, args.seed, args.episodes, args.legs, args.sagittal, args.stride_weight, args.stride_scale)
    except (FileNotFoundError, ValueError) as exc:
        print(f"policy_gait.py: error: {exc}", file=sys.stderr)
        return 2
    shown = report if args.json else {key: value for key, value in report.items() if key != "episodes"}
    print(json.dumps(shown, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
