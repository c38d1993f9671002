"""Quality and speed of the DeepMimic -> CMU humanoid retargeter on walk, jog and run.

Usage::

    python benchmarks/retarget_quality.py --json            # walk, jog, run, JSON per clip
    python benchmarks/retarget_quality.py --all --json      # + stealthy/zombie walk, synthetic clips, bad inputs
    python benchmarks/retarget_quality.py --quick --json    # walk only (what the test runs)
    python benchmarks/retarget_quality.py --write-reference # regenerate reference_motions/
    python benchmarks/retarget_quality.py --character humanoid3d --json   # the clips on DeepMimic's own character

``--character humanoid3d`` measures the clips mapped without retargeting onto the character
built from the same character file (:func:`sb3_tempo.map_deepmimic_motion`): every joint's
position against the source's forward kinematics (:func:`sb3_tempo.mapping_fidelity`), mean and
max per clip, per joint, and the share of hinge values the joint limits clipped, against
:data:`CHARACTER_TARGETS`.

Each clip is also measured against the SOURCE's own kinematics
(:func:`sb3_tempo.motion.retarget.measure_fidelity`: bone directions, heading, feet on the
floor where the source's are, loop length), under ``"fidelity"``, with the bounds it
misses under ``"problems"``. ``--all`` adds synthetic clips built from the walk to break
what used to break (:func:`write_synthetic_sources`): a walk turning 360 degrees per cycle,
the walk with its torso horizontal, a long take whose floor level drifts, a loop that is not
a whole number of frames long, a two-frame loop, and a stance with one foot flat and the
other on its toes (from the stealthy walk); and the time each bad input
(:data:`BAD_INPUTS`) takes to be refused, in process.

Per clip: keypoint error (legs and arms apart, per keypoint), foot penetration, stance float,
the loop seam step against the clip's largest frame-to-frame step, and frames solved per
second. Baselines measured in the same run: the seam step of a naive loop of the unclosed
source (frames 0..N-2 then frame 0 again) and the solve rate without warm starts (every
frame from the neutral pose), reported as ratios.

``--write-reference`` regenerates the packaged clips with the ``sb3-tempo retarget`` command
(:func:`write_reference_motions`); it lives here, not in the library, so that no library
module depends on the command line.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import shlex
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np

REPO_ROOT = Path(__file__).resolve().parent.parent
DEFAULT_DEEPMIMIC = REPO_ROOT.parent / "shared" / "deepmimic"
if not (DEFAULT_DEEPMIMIC / "motions").is_dir():  # a fresh clone: the packaged copy
    DEFAULT_DEEPMIMIC = REPO_ROOT / "sb3_tempo" / "motion" / "data" / "deepmimic"
CLIPS = ("walk", "jog", "run")
MORE_CLIPS = ("stealthy_walk", "zombie_walk")

#: Targets from the retargeting brief (cm, rad ratios, frames/s).
TARGETS = {
    "leg_error_mean_cm": 1.0,
    "leg_error_max_cm": 3.0,
    "penetration_cm": 1.0,
    "stance_float_mean_cm": 2.0,
    "frames_per_second": 50.0,
}

#: Targets of the clips mapped onto a DeepMimic-built character (``--character humanoid3d``), cm.
CHARACTER_TARGETS = {"keypoint_error_mean_cm": 1.0}


def measure_character_clip(deepmimic_dir: Path, name: str, character: str) -> dict:
    """Map one clip onto a DeepMimic-built character and return its keypoint error against the
    source's forward kinematics (cm) and the time the mapping took.

    :param deepmimic_dir: the DeepMimic folder (its ``motions/humanoid3d_<name>.txt``).
    :param name: ``walk``, ``jog``, ``run`` ...
    :param character: the character's name, e.g. ``humanoid3d``.
    """
    from sb3_tempo import map_deepmimic_motion, mapping_fidelity

    source = deepmimic_dir / "motions" / f"humanoid3d_{name}.txt"
    started = time.perf_counter()
    clip = map_deepmimic_motion(source, character, motion_type=name)
    seconds = time.perf_counter() - started
    fidelity = mapping_fidelity(clip, source)
    result = {
        "clip": name,
        "character": character,
        "frames": fidelity.frames,
        "keypoint_error_mean_cm": _cm(fidelity.mean_error),
        "keypoint_error_max_cm": _cm(fidelity.max_error),
        "keypoints_cm": {joint: _cm(error) for joint, error in fidelity.joint_mean_error.items()},
        "clipped_percent": round(100.0 * fidelity.clipped_share, 3),
        "map_seconds": round(seconds, 4),
    }
    result["targets_met"] = {key: result[key] <= bound for key, bound in CHARACTER_TARGETS.items()}
    return result


def _fidelity_limits() -> dict:
    from sb3_tempo.motion.retarget import FIDELITY_LIMITS

    return dict(FIDELITY_LIMITS)


def _cm(value: float) -> float:
    return round(100.0 * float(value), 3)


def measure_clip(deepmimic_dir: Path, name: str, fps: float, baseline_frames: int) -> dict:
    """Retarget one clip and return its quality numbers and baselines.

    :param deepmimic_dir: the DeepMimic folder.
    :param name: ``walk``, ``jog`` or ``run``.
    :param fps: output control rate.
    :param baseline_frames: frames solved cold for the no-warm-start baseline.
    """
    from sb3_tempo.humanoid import make_model
    from sb3_tempo.motion import deepmimic, retarget

    source = deepmimic_dir / "motions" / f"humanoid3d_{name}.txt"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the report's "problems" say the same
        clip, report = retarget.retarget_deepmimic(source, fps=fps)

    # Baselines on the same machine, same run: the unclosed source solved as is, and cold solves.
    model = make_model()
    character = deepmimic.load_character(deepmimic_dir / "characters" / "humanoid3d.txt")
    raw = deepmimic.load_motion_file(source)
    skeleton = retarget.CMUSkeleton.from_model(model)
    targets = retarget.build_targets(character, raw, skeleton, report.root_scale)
    solver = retarget.KeypointIKSolver(model)
    unclosed = retarget.solve_frames(solver, targets)
    # A naive loop plays the unique frames 0..N-2 and wraps to frame 0.
    unclosed_seam = float(np.max(np.abs(unclosed[0, 7:] - unclosed[-2, 7:])))
    unclosed_max_step = float(np.max(np.abs(np.diff(unclosed[:-1, 7:], axis=0))))
    positions = np.stack([targets.positions[k] for k in solver.position_names], axis=1)
    orientations = np.stack([targets.orientations[b] for b in solver.orientation_names], axis=1)
    started = time.perf_counter()
    frames = min(baseline_frames, targets.num_frames)
    for frame in range(frames):
        start = np.zeros(63)
        start[7:] = solver.neutral
        start[:3] = positions[frame, 0]
        start[3:7] = orientations[frame, 0]
        solver.solve(start, positions[frame], orientations[frame], 300, smooth=False)
    cold_fps = frames / max(time.perf_counter() - started, 1e-9)

    result = {
        "clip": name,
        "source": source.name,
        "frames_out": clip.num_frames,
        "fps": clip.fps,
        "cycle_s": round(clip.duration, 6),
        "cycle_offset_m": [round(float(v), 4) for v in clip.cycle_offset],
        "root_scale": round(report.root_scale, 4),
        "leg_error_mean_cm": _cm(report.leg_error_mean),
        "leg_error_max_cm": _cm(report.leg_error_max),
        "arm_error_mean_cm": _cm(report.arm_error_mean),
        "arm_error_max_cm": _cm(report.arm_error_max),
        "keypoints_cm": {
            k: {"mean": _cm(report.keypoint_error_mean[k]), "max": _cm(report.keypoint_error_max[k])}
            for k in report.keypoint_error_mean
        },
        "penetration_cm": _cm(report.penetration),
        "stance_float_mean_cm": _cm(report.stance_float),
        "contact_foot_speed_m_s": round(report.contact_foot_speed, 3),
        "foot_lock_shift_cm": _cm(report.foot_lock_shift),
        "seam_step_rad": round(report.seam_step, 4),
        "max_frame_step_rad": round(report.max_step, 4),
        "source_seam_gap_cm": _cm(report.source_seam_gap),
        "frames_per_second": round(report.frames_per_second, 1),
        "fidelity": fidelity_figures(report),
        "problems": report.problems,
        "baseline": {
            "unclosed_seam_step_rad": round(unclosed_seam, 4),
            "unclosed_max_frame_step_rad": round(unclosed_max_step, 4),
            "seam_step_ratio": round(report.seam_step / max(unclosed_seam, 1e-9), 3),
            "cold_start_frames_per_second": round(cold_fps, 1),
            "warm_start_speedup": round(report.frames_per_second / max(cold_fps, 1e-9), 2),
        },
    }
    result["targets_met"] = {
        "leg_error_mean": result["leg_error_mean_cm"] <= TARGETS["leg_error_mean_cm"],
        "leg_error_max": result["leg_error_max_cm"] <= TARGETS["leg_error_max_cm"],
        "penetration": result["penetration_cm"] <= TARGETS["penetration_cm"],
        "stance_float": result["stance_float_mean_cm"] <= TARGETS["stance_float_mean_cm"],
        "seam_step": report.seam_step <= report.max_step,
        "frames_per_second": result["frames_per_second"] >= TARGETS["frames_per_second"],
    }
    return result


def fidelity_figures(report) -> dict:
    """The report's fidelity against the source as rounded JSON figures (degrees, cm, %)."""
    f = report.fidelity
    return {
        "leg_direction_median_deg": round(f.leg_direction_median_deg, 2),
        "leg_direction_p95_deg": round(f.leg_direction_p95_deg, 2),
        "leg_direction_max_deg": round(f.leg_direction_max_deg, 2),
        "arm_direction_median_deg": round(f.arm_direction_median_deg, 2),
        "arm_direction_p95_deg": round(f.arm_direction_p95_deg, 2),
        "heading_median_deg": round(f.heading_median_deg, 2),
        "heading_p95_deg": round(f.heading_p95_deg, 2),
        "heading_frames": round(f.heading_frames, 3),
        "foot_contact_p95_cm": _cm(f.foot_contact_p95_m),
        "foot_contact_max_cm": _cm(f.foot_contact_max_m),
        "hover_percent": round(100 * f.hover_share, 1),
        "penetration_cm": _cm(f.penetration_m),
        "duration_error_percent": round(100 * f.duration_error, 4),
        "source_duration_s": round(f.source_duration, 6),
        "clip_duration_s": round(f.clip_duration, 6),
    }


# ---------------------------------------------------------------------------- synthetic clips
def _frames(path: Path) -> tuple[dict, np.ndarray]:
    data = json.loads(path.read_text())
    return data, np.array(data["Frames"], dtype=np.float64)


def _write_frames(path: Path, loop: str, frames: np.ndarray) -> Path:
    path.write_text(json.dumps({"Loop": loop, "Frames": frames.tolist()}))
    return path


def _turn_roots(frames: np.ndarray, angles: np.ndarray, axis: np.ndarray, about_root: bool) -> np.ndarray:
    """Frames with each root rotation turned by ``angles`` about world ``axis``; for a yaw
    (``about_root=False``) the root path turns with it, step by step."""
    from sb3_tempo.rotations import quat_from_axis_angle, quat_multiply, quat_rotate

    out = frames.copy()
    turn = quat_from_axis_angle(axis, angles)
    out[:, 4:8] = quat_multiply(turn, frames[:, 4:8])
    if not about_root:
        steps = np.diff(frames[:, 1:4], axis=0)
        mid = quat_from_axis_angle(axis, 0.5 * (angles[1:] + angles[:-1]))
        out[1:, 1:4] = frames[0, 1:4] + np.cumsum(quat_rotate(mid, steps), axis=0)
    return out


def write_synthetic_sources(deepmimic_dir: str | os.PathLike, out_dir: str | os.PathLike) -> dict[str, Path]:
    """Write DeepMimic clips built from the walk (and the stealthy walk) that exercise turns, lying torsos,
    floor drift, timing and uneven stances.

    =========================  ==================================================================
    name                       what it is
    =========================  ==================================================================
    ``turning_walk``           the walk loop with its root turning 360 deg about the vertical per
                               cycle (the root path turns with it)
    ``lying_walk``             the walk loop pitched 90 deg forward about the root, lowered to the
                               floor: the torso horizontal, face down
    ``drifting_floor_walk``    three walk cycles played once (``Loop: none``), the whole body
                               rising 12 cm over the take (the floor level drifts)
    ``odd_length_walk``        the walk loop slowed by 3.7 %: 1.3135 s, 39.4 frames at 30 fps
    ``two_frame_loop``         the walk's first two frames as a loop of one 1/30 s frame
    ``tiptoe_stance``          16 frames (0.625 s) of the stealthy walk's double stance, played
                               once: one foot flat, the other on its toes, both on the source's
                               floor; on its toes the CMU foot reaches lower than DeepMimic's,
                               so one root height leaves the flat foot 5 cm up
    =========================  ==================================================================

    :param deepmimic_dir: the DeepMimic folder (``motions/humanoid3d_walk.txt``, ``humanoid3d_stealthy_walk.txt``).
    :param out_dir: where the ``humanoid3d_<name>.txt`` files go.
    :return: name -> file written.
    """
    deepmimic_dir, out_dir = Path(deepmimic_dir), Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    _, walk = _frames(deepmimic_dir / "motions" / "humanoid3d_walk.txt")
    times = np.concatenate([[0.0], np.cumsum(walk[:-1, 0])])
    cycle = times[-1]
    up, right = np.array([0.0, 1.0, 0.0]), np.array([0.0, 0.0, 1.0])
    written = {}

    def put(name: str, loop: str, frames: np.ndarray) -> None:
        written[name] = _write_frames(out_dir / f"humanoid3d_{name}.txt", loop, frames)

    put("turning_walk", "wrap", _turn_roots(walk, 2.0 * np.pi * times / cycle, up, about_root=False))
    lying = _turn_roots(walk, np.full(len(walk), -0.5 * np.pi), right, about_root=True)
    lying[:, 2] -= walk[:, 2].mean() - 0.2  # the pelvis 20 cm above the floor
    put("lying_walk", "wrap", lying)
    step = walk[-1, 1:4] - walk[0, 1:4]
    step[1] = 0.0
    repeated = [walk[:-1] + np.r_[0.0, k * step, np.zeros(40)] for k in range(3)]
    drifting = np.concatenate(repeated + [walk[-1:] + np.r_[0.0, 2 * step, np.zeros(40)]])
    drifting[:, 2] += 0.12 * np.linspace(0.0, 1.0, len(drifting))
    drifting[-1, 0] = 0.0
    put("drifting_floor_walk", "none", drifting)
    slow = walk.copy()
    slow[:, 0] *= 1.037
    put("odd_length_walk", "wrap", slow)
    two = walk[:2].copy()
    two[:, 0] = [1.0 / 30.0, 0.0]
    put("two_frame_loop", "wrap", two)
    _, stealthy = _frames(deepmimic_dir / "motions" / "humanoid3d_stealthy_walk.txt")
    tiptoe = stealthy[44:60].copy()
    tiptoe[-1, 0] = 0.0
    put("tiptoe_stance", "none", tiptoe)
    return written


def measure_synthetic(deepmimic_dir: Path, fps: float) -> dict:
    """Retarget :func:`write_synthetic_sources`' clips and return each one's figures against its source."""
    from sb3_tempo.motion import retarget

    results = {}
    with tempfile.TemporaryDirectory() as folder:
        for name, source in write_synthetic_sources(deepmimic_dir, folder).items():
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                clip, report = retarget.retarget_deepmimic(source, fps=fps)
            results[name] = {
                "frames_out": clip.num_frames,
                "fps": round(clip.fps, 4),
                "loop": clip.loop,
                "cycle_yaw_deg": round(float(np.degrees(clip.cycle_yaw)), 2),
                "fidelity": fidelity_figures(report),
                "problems": report.problems,
            }
    return results


#: Bad inputs of the issue, each refused before any work: name -> (how to make it, retarget_to_file keywords).
BAD_INPUTS = ("frame duration 1e6 s", "root x 1e300", "fps inf", "output a folder", "missing clip")


def time_bad_inputs(deepmimic_dir: Path) -> dict:
    """Time how long :func:`retarget_to_file` takes to refuse each of :data:`BAD_INPUTS` (in process)."""
    from sb3_tempo.motion import retarget

    _, walk = _frames(deepmimic_dir / "motions" / "humanoid3d_walk.txt")
    out = {}
    with tempfile.TemporaryDirectory() as folder:
        folder = Path(folder)
        long_frame = walk.copy()
        long_frame[3, 0] = 1e6
        far = walk.copy()
        far[5, 1] = 1e300
        good = _write_frames(folder / "humanoid3d_walk.txt", "wrap", walk)
        cases = {
            "frame duration 1e6 s": (_write_frames(folder / "long.txt", "wrap", long_frame), folder / "a.npz", 30.0),
            "root x 1e300": (_write_frames(folder / "far.txt", "wrap", far), folder / "b.npz", 30.0),
            "fps inf": (good, folder / "c.npz", float("inf")),
            "output a folder": (good, str(folder) + os.sep, 30.0),
            "missing clip": (folder / "humanoid3d_mistyped.txt", folder / "d.npz", 30.0),
        }
        for name, (source, output, fps) in cases.items():
            started = time.perf_counter()
            try:
                retarget.retarget_to_file(source, output, fps=fps)
                message = "NOT REFUSED"
            except (ValueError, OSError) as exc:
                message = str(exc)
            out[name] = {"seconds": round(time.perf_counter() - started, 4), "error": message}
        out["stray_files"] = sorted(p.name for p in folder.iterdir() if p.suffix not in (".txt",))
    return out


# ---------------------------------------------------------------------------- reference clips
#: The packaged clips: output name -> DeepMimic motion file (relative to the DeepMimic folder).
REFERENCE_SOURCES = {
    "walk": "motions/humanoid3d_walk.txt",
    "jog": "motions/humanoid3d_jog.txt",
    "run": "motions/humanoid3d_run.txt",
}


def write_reference_motions(
    deepmimic_dir: str | os.PathLike, out_dir: str | os.PathLike, fps: float = 30.0
) -> dict:
    """Regenerate ``walk/jog/run.npz`` and ``MANIFEST.json`` in ``out_dir`` with ``sb3-tempo retarget``.

    Each clip is made by the command line itself (the command is recorded verbatim in the
    manifest), so the files are reproducible from the shared DeepMimic data.

    :param deepmimic_dir: the DeepMimic folder (``characters/``, ``motions/``, ``LICENSE``).
    :param out_dir: where the clips and the manifest go.
    :param fps: control rate of the clips.
    :return: the manifest written.
    """
    from sb3_tempo import __version__
    from sb3_tempo.cli import main as sb3_tempo_command
    from sb3_tempo.motion import MotionClip

    deepmimic_dir = Path(deepmimic_dir)
    out_dir = Path(out_dir)
    licence = _licence_line(deepmimic_dir / "LICENSE")
    clips = []
    for name, relative in REFERENCE_SOURCES.items():
        source = deepmimic_dir / relative
        output = out_dir / f"{name}.npz"
        argv = ["retarget", _display_path(source), "-o", _display_path(output), "--fps", f"{fps:g}"]
        status = sb3_tempo_command(argv)
        if status != 0:
            raise RuntimeError(f"sb3-tempo {' '.join(argv)} failed with status {status}")
        clip = MotionClip.load(output)
        clips.append(
            {
                "file": output.name,
                "motion_type": clip.motion_type,
                "source": f"{deepmimic_dir.name}/{relative}",
                "source_sha256": clip.source_sha256,
                "licence": licence,
                "command": shlex.join(["sb3-tempo", *argv]),
                "frames": clip.num_frames,
                "fps": clip.fps,
                "cycle_seconds": clip.duration,
                "cycle_offset_m": [round(float(v), 6) for v in clip.cycle_offset],
            }
        )
    manifest = {
        "generator": f"sb3-tempo {__version__}",
        "sb3_tempo_version": __version__,
        "date": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"),
        "regenerate": "python benchmarks/retarget_quality.py --write-reference",
        "clips": clips,
    }
    (out_dir / "MANIFEST.json").write_text(json.dumps(manifest, indent=2) + "\n")
    return manifest


def _licence_line(path: Path) -> str:
    copyright_line = ""
    if path.is_file():
        for line in path.read_text().splitlines():
            if line.strip().lower().startswith("copyright"):
                copyright_line = line.strip()
                break
    text = "MIT, DeepMimic, see ../shared/deepmimic/LICENSE"
    return f"{text} ({copyright_line})" if copyright_line else text


def _display_path(path: Path) -> str:
    """``path`` relative to the working directory when it is below it or a sibling, else absolute."""
    try:
        return os.path.relpath(path)
    except ValueError:
        return str(path)


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark; returns the process exit status."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", action="store_true", help="print one JSON object with every clip")
    parser.add_argument("--quick", action="store_true", help="walk only, small baseline")
    parser.add_argument(
        "--all", action="store_true", help="also stealthy/zombie walk, the synthetic clips and the bad inputs"
    )
    parser.add_argument("--deepmimic-dir", type=Path, default=DEFAULT_DEEPMIMIC, help="DeepMimic folder")
    parser.add_argument("--fps", type=float, default=30.0, help="output control rate")
    parser.add_argument(
        "--write-reference", action="store_true", help="regenerate reference_motions/ (clips + MANIFEST.json)"
    )
    parser.add_argument(
        "--character", default="cmu_humanoid",
        help="cmu_humanoid: retarget onto the CMU humanoid; humanoid3d: map onto DeepMimic's own character, no retargeting",
    )  # fmt: skip
    args = parser.parse_args(argv)
    if not (args.deepmimic_dir / "motions").is_dir():
        print(f"retarget_quality: DeepMimic data not found at {args.deepmimic_dir}", file=sys.stderr)
        return 2
    from sb3_tempo.character import CHARACTERS, CMU_HUMANOID

    if args.character not in CHARACTERS:
        print(f"retarget_quality: --character: expected one of {', '.join(CHARACTERS)}, got {args.character!r}", file=sys.stderr)
        return 2
    if args.character != CMU_HUMANOID.name:  # a DeepMimic-built character: the clips map onto it as they are
        if args.write_reference:
            print("retarget_quality: --write-reference: only for the CMU humanoid's reference_motions/", file=sys.stderr)
            return 2
        clips = CLIPS[:1] if args.quick else CLIPS + (MORE_CLIPS if args.all else ())
        results = [measure_character_clip(args.deepmimic_dir, name, args.character) for name in clips]
        summary = {
            "character": args.character,
            "targets": CHARACTER_TARGETS,
            "all_targets_met": all(all(r["targets_met"].values()) for r in results),
            "clips": {r["clip"]: r for r in results},
        }
        if args.json:
            print(json.dumps(summary, indent=2))
        else:
            for r in results:
                print(
                    f"{r['clip']:>13} on {args.character}: keypoints {r['keypoint_error_mean_cm']:.3f}/"
                    f"{r['keypoint_error_max_cm']:.3f} cm (mean/max), {r['clipped_percent']:.2f} % of hinge values clipped"
                )
        return 0

    if args.write_reference:
        os.chdir(REPO_ROOT)  # the manifest records repository-relative commands
        manifest = write_reference_motions(os.path.relpath(args.deepmimic_dir), "reference_motions", fps=args.fps)
        print(json.dumps(manifest, indent=2))
        return 0

    clips = CLIPS[:1] if args.quick else CLIPS + (MORE_CLIPS if args.all else ())
    results = [measure_clip(args.deepmimic_dir, name, args.fps, 3 if args.quick else 8) for name in clips]
    summary = {
        "quick": args.quick,
        "targets": TARGETS,
        "fidelity_limits": _fidelity_limits(),
        "all_targets_met": all(all(r["targets_met"].values()) for r in results),
        "clips": {r["clip"]: r for r in results},
    }
    if args.all:
        summary["synthetic"] = measure_synthetic(args.deepmimic_dir, args.fps)
        summary["bad_inputs"] = time_bad_inputs(args.deepmimic_dir)
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        for r in results:
            print(
                f"{r['clip']:>5}: legs {r['leg_error_mean_cm']:.2f}/{r['leg_error_max_cm']:.2f} cm, "
                f"arms {r['arm_error_mean_cm']:.2f}/{r['arm_error_max_cm']:.2f} cm (mean/max), "
                f"penetration {r['penetration_cm']:.2f} cm, float {r['stance_float_mean_cm']:.2f} cm, "
                f"seam {r['seam_step_rad']:.3f} <= {r['max_frame_step_rad']:.3f} rad, "
                f"{r['frames_per_second']:.0f} frames/s"
            )
        for name, r in {**summary["clips"], **summary.get("synthetic", {})}.items():
            f = r["fidelity"]
            print(
                f"{name:>20} vs source: legs {f['leg_direction_median_deg']:.1f}/{f['leg_direction_p95_deg']:.1f} deg "
                f"(median/p95), heading p95 {f['heading_p95_deg']:.1f} deg, feet p95 {f['foot_contact_p95_cm']:.1f} cm, "
                f"length error {f['duration_error_percent']:.3f} %" + ("; " + "; ".join(r["problems"]) if r["problems"] else "")
            )
        for name, r in summary.get("bad_inputs", {}).items():
            if name != "stray_files":
                print(f"{name:>20}: refused in {r['seconds']:.3f} s: {r['error']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
