"""Evaluate a policy the way the efficacy benchmark and ``sb3-tempo evaluate`` report it.

:func:`evaluate_policy` plays episodes from fixed seeds (random clip starts and headings, as
in training) and measures, per episode: how long the character stays up, whether it fell,
the pose error over the first second and over the whole episode, the style reward the
discriminator gives it (when one is passed), and its gait period (from the hinge angles of
episodes long enough to hold two cycles) against the clip's, the rhythm that Tempo-Match is
about, with its gait score (how strongly the joint angles repeat: the autocorrelation at the
period, 1 for a perfect cycle; a period is reported only from a score of
:data:`MIN_GAIT_SCORE`), and its stride period, the median time between two touchdowns of a
foot (:mod:`sb3_tempo.strides`), which irregular steps do not hide. The summary averages them.
"""

from __future__ import annotations

import math
from typing import Any, Sequence

import numpy as np

from sb3_tempo.features import pack_states
from sb3_tempo.rewards import style_reward
from sb3_tempo.strides import clip_foot_heights, flat_foot_heights, foot_heights, stride_period, stride_times
from sb3_tempo.wrapper import episode_start_states

#: Seconds of an episode over which the "first second" pose error is taken.
FIRST_SECOND = 1.0

#: The joint angles' autocorrelation at the period must reach this for a gait period to count.
MIN_GAIT_SCORE = 0.25
#: How close an episode's stride period must come to the clip's period to match it (a fraction).
STRIDE_TOLERANCE = 0.1


def gait_period(hinge_angles: np.ndarray, control_freq: float, max_period: float) -> float | None:
    """The period (s) of a joint-angle sequence, or ``None`` when it does not repeat clearly.

    :param hinge_angles: ``(T, hinges)`` angles at ``control_freq``.
    :param control_freq: samples per second.
    :param max_period: the longest period searched (s).
    """
    period, score = gait_cycle(hinge_angles, control_freq, max_period)
    return period if score is not None and score >= MIN_GAIT_SCORE else None


def gait_cycle(hinge_angles: np.ndarray, control_freq: float, max_period: float) -> tuple[float | None, float | None]:
    """The strongest repetition of a joint-angle sequence: ``(period in s, autocorrelation there)``.

    ``(None, None)`` when the sequence is too short to hold two periods, its angles do not move, or
    their autocorrelation has no peak at all (nothing repeats).

    :param hinge_angles: ``(T, hinges)`` angles at ``control_freq``.
    :param control_freq: samples per second.
    :param max_period: the longest period searched (s).
    """
    from sb3_tempo.motion.periodicity import estimate_cycle

    try:
        estimate = estimate_cycle(hinge_angles, fps=control_freq, max_period=max_period, min_cycles=2.0, min_score=-1.0)
    except ValueError:
        return None, None
    return float(estimate.period), float(estimate.score)


def evaluate_policy(
    model: Any,
    env: Any,
    seeds: Sequence[int],
    deterministic: bool = True,
    observation_normalizer: Any = None,
    discriminator: Any = None,
    config: Any = None,
    max_seconds: float | None = None,
    keep_trajectories: bool = False,
) -> dict[str, Any]:
    """Play one episode per seed and return ``{"episodes": [...], "summary": {...}}``.

    Each episode says what ended it (``"ended_by"``): the env's fall cause (``"head"``,
    ``"contact:<bodies>"``, ...), ``"time limit"`` or ``"max_seconds"``, and its mean servo
    power in watts (``"servo_power"``: the env's ``power()`` after each step; NaN without one).

    :param model: anything with SB3's ``predict(obs, deterministic=...)``.
    :param env: a gymnasium env whose ``unwrapped`` is a :class:`~sb3_tempo.envs.CMUHumanoidEnv`
        (or provides ``reference_state``, ``control_dt``, ``character``, ``motion_clip``; and
        ``model``, the ``MjModel``, for the strides).
    :param seeds: one reset seed per episode.
    :param deterministic: the policy's mean action (``True``) or samples.
    :param observation_normalizer: the training run's ``VecNormalize`` (its ``normalize_obs`` is
        applied), or ``None``.
    :param discriminator: a trained discriminator; then the style reward is measured.
    :param config: the :class:`~sb3_tempo.configs.TempoConfig` whose reward transform gives the
        style reward (default ``"d"``).
    :param max_seconds: stop an episode after this long (default: the env's own time limit).
    :param keep_trajectories: also keep each episode's ``"trajectory"``: ``{"qpos", "observations"}``
        arrays with a row for the reset and one per step (not JSON: drop them before saving).
    """
    base = env.unwrapped
    dt = float(base.control_dt)
    transform = getattr(config, "reward_transform", "d")
    mj_model = getattr(base, "model", None)
    flat_feet: dict[int, np.ndarray] = {}  # each clip's flat-foot heights, by id
    power = getattr(base, "power", None)
    episodes = []
    for seed in seeds:
        obs, info = env.reset(seed=int(seed))
        clip = base.motion_clip
        clip_index = int(info.get("clip_index", 0))
        window = discriminator.window_for_clip(clip_index) if discriminator is not None else 1
        reset_state = pack_states(info["qpos"], info["qvel"], base.character)
        states = [episode_start_states(base, reset_state, max(window, 1), base.character)]
        pose_errors, qpos, observations, powers = [], [np.asarray(info["qpos"])], [np.asarray(obs)], []
        terminated = truncated = False
        steps = 0
        while not (terminated or truncated):
            action, _ = model.predict(
                observation_normalizer.normalize_obs(obs) if observation_normalizer is not None else obs,
                deterministic=deterministic,
            )
            obs, _, terminated, truncated, info = env.step(action)
            steps += 1
            state = pack_states(info["qpos"], info["qvel"], base.character)
            states.append(state[None])
            pose_errors.append(float(info.get("pose_error", math.nan)))
            if power is not None:
                powers.append(power())
            qpos.append(np.asarray(info["qpos"]))
            if keep_trajectories:
                observations.append(np.asarray(obs))
            if max_seconds is not None and steps * dt >= max_seconds:
                break
        seconds = steps * dt
        positions = np.stack(qpos)  # the reset's row, then one per step
        first = max(1, int(round(FIRST_SECOND / dt)))
        episode: dict[str, Any] = {
            "seed": int(seed),
            "clip_index": clip_index,
            "seconds": seconds,
            "fell": bool(terminated),
            "ended_by": _ended_by(base, terminated, truncated),
            "pose_error_1s": float(np.nanmean(pose_errors[:first])) if pose_errors else math.nan,
            "pose_error_episode": float(np.nanmean(pose_errors)) if pose_errors else math.nan,
            "servo_power": float(np.mean(powers)) if powers else math.nan,
            "style_reward": math.nan,
            "gait_period": None,
            "gait_score": None,
            "gait_searched": False,
            "stride_period": None,
            "strides": 0,
        }
        if mj_model is not None:
            if id(clip) not in flat_feet:
                flat_feet[id(clip)] = flat_foot_heights(clip_foot_heights(mj_model, base.character, clip, dt))
            strides = stride_times(foot_heights(mj_model, base.character, positions), flat_feet[id(clip)], 1.0 / dt)
            episode["stride_period"], episode["strides"] = stride_period(strides), len(strides)
        if discriminator is not None and steps:
            # pad to max_window history rows: this clip's heads read only their last window frames
            padded = _pad_front(np.concatenate(states), discriminator.max_window - window)
            ends = discriminator.max_window + np.arange(steps)
            d = discriminator.score_sequence(padded, ends, clip_indices=np.full(steps, clip_index))["d"]
            episode["style_reward"] = float(np.mean(style_reward(d, transform)))
        clip_cycle = float(clip.duration) if clip.loop else None
        if clip_cycle and seconds >= 2.0 * clip_cycle:
            period, score = gait_cycle(positions[1:, base.character.root_qpos :], 1.0 / dt, max_period=2.0 * clip_cycle)
            episode["gait_searched"] = True
            episode["gait_score"] = score
            episode["gait_period"] = period if score is not None and score >= MIN_GAIT_SCORE else None
        if keep_trajectories:
            episode["trajectory"] = {"qpos": positions, "observations": np.stack(observations)}
        episodes.append(episode)
    return {"episodes": episodes, "summary": summarize(episodes, env)}


def _ended_by(base: Any, terminated: bool, truncated: bool) -> str:
    if terminated:
        fall_cause = getattr(base, "fall_cause", None)
        return (fall_cause() if fall_cause is not None else None) or "fall"
    return "time limit" if truncated else "max_seconds"


def _pad_front(sequence: np.ndarray, rows: int) -> np.ndarray:
    """``sequence`` with its first row repeated ``rows`` times in front (windows longer than the
    clip's own need frames that its head never reads)."""
    if rows <= 0:
        return sequence
    return np.concatenate([np.repeat(sequence[:1], rows, axis=0), sequence])


def summarize(episodes: Sequence[dict[str, Any]], env: Any = None) -> dict[str, Any]:
    """Averages of :func:`evaluate_policy`'s episodes (and the clip's own cycle, given the env)."""
    seconds = np.array([e["seconds"] for e in episodes], dtype=np.float64)
    periods = [e["gait_period"] for e in episodes if e["gait_period"] is not None]
    # strides over the episodes that lasted two cycles, as the gait period's
    strides = [e["stride_period"] for e in episodes if e.get("gait_searched") and e.get("stride_period") is not None]
    scores = [e["gait_score"] for e in episodes if e.get("gait_score") is not None]
    summary: dict[str, Any] = {
        "episodes": len(episodes),
        "episode_seconds_mean": float(seconds.mean()) if seconds.size else math.nan,
        "episode_seconds_max": float(seconds.max()) if seconds.size else math.nan,
        "falls": int(sum(e["fell"] for e in episodes)),
        "pose_error_1s": _nanmean([e["pose_error_1s"] for e in episodes]),
        "pose_error_episode": _nanmean([e["pose_error_episode"] for e in episodes]),
        "style_reward": _nanmean([e["style_reward"] for e in episodes]),
        "servo_power": _nanmean([e.get("servo_power", math.nan) for e in episodes]),
        "gait_period": float(np.mean(periods)) if periods else None,
        "gait_episodes": len(periods),
        "gait_score": float(np.mean(scores)) if scores else None,
        "gait_scored_episodes": len(scores),
        "gait_searched_episodes": int(sum(bool(e.get("gait_searched")) for e in episodes)),
        "stride_period": float(np.mean(strides)) if strides else None,
        "stride_episodes": len(strides),
    }
    clip = getattr(getattr(env, "unwrapped", None), "motion_clip", None)
    if clip is not None and clip.loop:
        summary["clip_period"] = float(clip.duration)
        if periods:
            summary["rhythm_error"] = abs(summary["gait_period"] - summary["clip_period"]) / summary["clip_period"]
        if strides:
            summary["stride_error"] = abs(summary["stride_period"] - summary["clip_period"]) / summary["clip_period"]
            # episodes whose own stride period is within STRIDE_TOLERANCE of the clip's
            summary["strides_within_tolerance"] = int(sum(abs(p - clip.duration) <= STRIDE_TOLERANCE * clip.duration for p in strides))
            summary["stride_tolerance"] = STRIDE_TOLERANCE
    return summary


def _nanmean(values: Sequence[float]) -> float:
    finite = [v for v in values if v is not None and math.isfinite(v)]
    return float(np.mean(finite)) if finite else math.nan
