"""Does window="auto" find the motion cycles? Detected cycle vs each clip's own loop length.

For each DeepMimic clip (walk, jog, run, stealthy_walk, zombie_walk), estimated directly on
the file's joint rotations (:func:`sb3_tempo.motion.periodicity.estimate_cycle`): the detected
cycle in seconds, in frames at 30 Hz and at the clip's own rate, next to the clip's loop
length (the sum of its frame durations), and their ratio (target: within 5%). The same
clip replayed at 0.5x and 2x speed (frame durations scaled) must get 2x and 0.5x the
window. For the packaged retargeted clips (walk, jog, run) the same on the CMU hinge angles,
with the speed-scaled clips resampled to 30 fps (``MotionClip.resampled`` rounds a loop to
whole frames, e.g. the 2x jog's 12.5 frames to 12: that clip's loop is then 0.400 s, not
0.417 s, and ``loop_s`` of each speed row says so). Windows are whole frames, so
``window_ratio`` carries rounding (12 / 25 = 0.48); ``frames_ratio`` is the unrounded one. Without ``--quick``, one retargeting of the
walk is timed to show what estimating on retargeted clips would cost per clip.

Usage: ``python benchmarks/periodicity.py [--json] [--quick] [--motions DIR]``
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

from sb3_tempo.motion import MotionClip, load_motion
from sb3_tempo.motion.deepmimic import DeepMimicMotion, load_motion_file
from sb3_tempo.motion.periodicity import auto_window, estimate_cycle

CONTROL_FREQ = 30.0
SPEEDS = (0.5, 2.0)
DEEPMIMIC_NAMES = ("walk", "jog", "run", "stealthy_walk", "zombie_walk")
PACKAGED_NAMES = ("walk", "jog", "run")
TOLERANCE = 0.05


def _speed_key(speed: float) -> str:
    return f"{speed:g}"


def deepmimic_at_speed(motion: DeepMimicMotion, speed: float) -> DeepMimicMotion:
    """The motion played ``speed`` times faster: every frame duration divided by ``speed``."""
    return dataclasses.replace(motion, durations=motion.durations / speed)


def clip_at_speed(clip: MotionClip, speed: float, fps: float = CONTROL_FREQ) -> MotionClip:
    """The clip played ``speed`` times faster, resampled to ``fps``."""
    return dataclasses.replace(clip, fps=clip.fps * speed, qvel=clip.qvel * speed).resampled(fps)


def loop_seconds(source: DeepMimicMotion | MotionClip) -> float:
    """The clip's own loop length: the sum of the frame durations (DeepMimic) or ``T / fps``."""
    return source.cycle_duration if isinstance(source, DeepMimicMotion) else source.duration


def measure(source, scaled: dict[float, object]) -> dict:
    """Estimate one clip and its speed-scaled versions; ratios against the clip's loop and its 1x window."""
    loop = loop_seconds(source)
    started = time.perf_counter()
    estimate = estimate_cycle(source)
    elapsed = time.perf_counter() - started
    window = auto_window(source, control_freq=CONTROL_FREQ)
    speeds = {}
    for speed, version in scaled.items():
        other = estimate_cycle(version)
        other_window = auto_window(version, control_freq=CONTROL_FREQ)
        speeds[_speed_key(speed)] = {
            "period_s": other.period,
            "loop_s": loop_seconds(version),  # resampling a loop rounds it to whole frames at 30 Hz
            "nominal_period_s": loop / speed,
            "frames_30hz": other.frames_at(CONTROL_FREQ),
            "frames_ratio": other.frames_at(CONTROL_FREQ) / estimate.frames_at(CONTROL_FREQ),
            "window_30hz": other_window,
            "window_ratio": other_window / window,
            "expected_ratio": 1.0 / speed,
            "score": other.score,
        }
    return {
        "loop_s": loop,
        "period_s": estimate.period,
        "ratio_to_loop": estimate.period / loop,
        "frames_own_rate": estimate.period_frames,
        "own_fps": estimate.fps,
        "frames_30hz": estimate.frames_at(CONTROL_FREQ),
        "window_30hz": window,
        "score": estimate.score,
        "half_period_score": estimate.half_period_score,
        "signal": estimate.signal,
        "estimate_ms": 1e3 * elapsed,
        "speed": speeds,
    }


def run_benchmark(motions_dir: str | Path, quick: bool = False) -> dict:
    """Measure every clip; ``quick`` keeps walk and zombie_walk (DeepMimic) and the packaged walk."""
    motions_dir = Path(motions_dir)
    deepmimic_names = ("walk", "zombie_walk") if quick else DEEPMIMIC_NAMES
    packaged_names = ("walk",) if quick else PACKAGED_NAMES
    clips = []
    for name in deepmimic_names:
        motion = load_motion_file(motions_dir / f"humanoid3d_{name}.txt")
        row = measure(motion, {s: deepmimic_at_speed(motion, s) for s in SPEEDS})
        clips.append({"name": name, "source": "deepmimic", **row})
    retargeted = []
    for name in packaged_names:
        clip = load_motion(name)
        row = measure(clip, {s: clip_at_speed(clip, s) for s in SPEEDS})
        retargeted.append({"name": name, "source": "retargeted", **row})
    report: dict = {
        "control_freq": CONTROL_FREQ,
        "tolerance": TOLERANCE,
        "clips": clips,
        "retargeted": retargeted,
    }
    rows = clips + retargeted
    report["max_error_to_loop"] = max(abs(row["ratio_to_loop"] - 1.0) for row in rows)
    report["max_speed_error_to_loop"] = max(
        abs(v["period_s"] / v["loop_s"] - 1.0) for row in rows for v in row["speed"].values()
    )
    report["max_speed_window_error"] = max(
        abs(v["window_ratio"] / v["expected_ratio"] - 1.0) for row in rows for v in row["speed"].values()
    )
    report["all_within_tolerance"] = bool(max(report["max_error_to_loop"], report["max_speed_error_to_loop"]) <= TOLERANCE)
    if not quick:
        from sb3_tempo.motion.retarget import retarget_deepmimic

        started = time.perf_counter()
        retarget_deepmimic(motions_dir / "humanoid3d_walk.txt", fps=CONTROL_FREQ)
        report["retarget_walk_s"] = time.perf_counter() - started
        report["estimate_walk_deepmimic_ms"] = clips[0]["estimate_ms"]
    return report


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", action="store_true", help="print the report as JSON")
    parser.add_argument("--quick", action="store_true", help="two DeepMimic clips and the packaged walk only")
    default_dir = Path(__file__).resolve().parent.parent.parent / "shared" / "deepmimic" / "motions"
    parser.add_argument("--motions", default=str(default_dir), help="DeepMimic motions folder")
    args = parser.parse_args()
    report = run_benchmark(args.motions, quick=args.quick)
    if args.json:
        print(json.dumps(report, indent=2))
        return
    print(f"{'clip':<22}{'loop s':>8}{'found s':>9}{'ratio':>7}{'r':>7}{'w@30':>6}{'w 0.5x':>8}{'w 2x':>6}")
    for row in report["clips"] + report["retargeted"]:
        label = f"{row['name']} ({row['source']})"
        print(
            f"{label:<22}{row['loop_s']:8.3f}{row['period_s']:9.3f}{row['ratio_to_loop']:7.3f}{row['score']:7.3f}"
            f"{row['window_30hz']:6d}{row['speed']['0.5']['window_30hz']:8d}{row['speed']['2']['window_30hz']:6d}"
        )
    if "retarget_walk_s" in report:
        print(f"retargeting the walk: {report['retarget_walk_s']:.1f} s vs {report['estimate_walk_deepmimic_ms']:.1f} ms to estimate")


if __name__ == "__main__":
    main()
