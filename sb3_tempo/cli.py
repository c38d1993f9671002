"""The ``sb3-tempo`` command line: ``retarget`` DeepMimic clips, ``train`` a configuration, ``render`` clips and policies."""

from __future__ import annotations

import argparse
import sys
from typing import Sequence


def build_parser() -> argparse.ArgumentParser:
    """Return the argument parser of the ``sb3-tempo`` command."""
    parser = argparse.ArgumentParser(prog="sb3-tempo", description=__doc__)
    commands = parser.add_subparsers(dest="command", required=True)

    retarget = commands.add_parser(
        "retarget", help="retarget a DeepMimic humanoid3d clip onto the CMU humanoid (.npz)"
    )
    retarget.add_argument("source", help="DeepMimic motion file, e.g. humanoid3d_walk.txt")
    retarget.add_argument("-o", "--output", required=True, help="output clip (.npz)")
    retarget.add_argument(
        "--fps", type=float, default=30.0,
        help="control rate of the output clip, 1-1000 (moved slightly so that whole frames span the cycle)",
    )  # fmt: skip
    retarget.add_argument(
        "--motion-type", default=None, help="label stored in the clip (default: from the file name)"
    )
    retarget.add_argument(
        "--character", default=None, help="DeepMimic character file (default: the packaged humanoid3d.txt)"
    )
    retarget.add_argument(
        "--keep-turn", action="store_true",
        help="keep even a small heading drift of a loop as its turn per cycle (default: under 20 deg is straightened)",
    )  # fmt: skip
    retarget.set_defaults(handler=_retarget)

    render = commands.add_parser("render", help="draw a clip on the CMU humanoid as a PNG filmstrip or a GIF")
    render.add_argument("clip", nargs="?", help="clip name (walk, jog, run) or .npz path")
    render.add_argument(
        "--model", default=None, help="a trained model.zip: draw the policy beside the reference ghost (GIF)"
    )
    render.add_argument(
        "--motion", default=None, help="with --model: walk, jog, run or a clip path (default: from tempo.pt beside the model)"
    )
    render.add_argument("-o", "--output", required=True, help="out.png (filmstrip) or out.gif (animation)")
    render.add_argument("--frames", type=int, default=8, help="frames in a PNG filmstrip")
    render.add_argument("--seconds", type=float, default=None, help="length of a GIF (default: one cycle; with --model 5 s)")
    render.add_argument("--width", type=int, default=320)
    render.add_argument("--height", type=int, default=240)
    render.set_defaults(handler=_render)

    train = commands.add_parser(
        "train", help="train one configuration on a packaged motion with the paper's PPO settings"
    )
    train.add_argument("--config", default="run4", help="run0 ... run4, or beyond the paper run5_auto, run6_multiscale, run7_adaptive_weights (default: run4, adaptive windows)")
    train.add_argument("--motion", default="run", choices=("walk", "jog", "run"), help="reference motion")
    train.add_argument("--steps", type=int, default=2048, help="environment steps (the paper: 10000)")
    train.add_argument("--seed", type=int, default=0)
    train.add_argument("--n-steps", type=int, default=1024, help="PPO rollout length")
    train.add_argument("-o", "--out", default=None, help="folder for model.zip, tempo.pt, metrics.json (default: runs/CONFIG-MOTION-seedSEED)")
    train.set_defaults(handler=_train)
    return parser


def _retarget(args: argparse.Namespace) -> int:
    """``sb3-tempo retarget SOURCE -o OUT.npz [--fps] [--motion-type] [--character] [--keep-turn]``."""
    import warnings

    import numpy as np

    from sb3_tempo.motion.retarget import STRAIGHTEN_TURN, retarget_to_file

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        clip, report = retarget_to_file(
            args.source, args.output, fps=args.fps, motion_type=args.motion_type, character=args.character,
            straighten_turn=0.0 if args.keep_turn else STRAIGHTEN_TURN,
        )  # fmt: skip
    rate = f"{clip.fps:g} fps" if clip.fps == args.fps else f"{clip.fps:.4f} fps (asked {args.fps:g}: whole frames span the cycle)"
    if clip.loop:
        motion = (
            f"a loop of {clip.duration:.4f} s per cycle, {np.linalg.norm(clip.cycle_offset):.3f} m and "
            f"{np.degrees(clip.cycle_yaw):.1f} deg turn per cycle"
        )
    else:
        travel = np.linalg.norm(clip.qpos[-1, :2] - clip.qpos[0, :2])
        motion = f"plays once (not a loop), {clip.duration:.4f} s, travels {travel:.3f} m"
    print(f"{args.output}: {clip.motion_type}, {clip.num_frames} frames at {rate}; {motion}")
    print(report.summary())
    for warning in caught:  # the report's WARNING lines already say what is off
        if not issubclass(warning.category, UserWarning) or "off its source" not in str(warning.message):
            print(f"warning: {warning.message}", file=sys.stderr)
    return 0


def _render(args: argparse.Namespace) -> int:
    """``sb3-tempo render CLIP -o out.png|out.gif`` or ``sb3-tempo render --model model.zip -o out.gif``."""
    if args.model is not None:
        if args.clip:
            raise ValueError("clip: give either a clip or --model, not both (use --motion to pick the policy's clip)")
        from sb3_tempo.render_policy import render_policy

        path = render_policy(
            args.model,
            args.output,
            motion=args.motion,
            seconds=5.0 if args.seconds is None else args.seconds,
            width=args.width,
            height=args.height,
        )
    else:
        if not args.clip:
            raise ValueError("clip: give a clip name (walk, jog, run) or a .npz path")
        from sb3_tempo.render import render_clip

        path = render_clip(
            args.clip, args.output, frames=args.frames, seconds=args.seconds, width=args.width, height=args.height
        )
    print(f"wrote {path}")
    return 0


def _train(args: argparse.Namespace) -> int:
    import json
    from pathlib import Path

    from sb3_tempo.experiment import TrainingJob, run_training_job

    job = TrainingJob(args.config, args.motion, seed=args.seed, total_timesteps=args.steps, n_steps=args.n_steps)
    out = Path(args.out or f"runs/{job.name}")
    print(f"training {job.name}: {args.steps} steps -> {out}/", flush=True)
    result = run_training_job(job, save_dir=out)
    if result["status"] != "ok":
        print(result["traceback"], file=sys.stderr)
        raise ValueError(f"training {job.name} failed: {result['error']}")
    (out / "metrics.json").write_text(json.dumps(result, indent=2))
    final = result["final"]
    print(
        f"done in {result['wall_time_s']:.1f} s ({result['steps_per_s']:.0f} steps/s): "
        f"discriminator reward {final['reward']:.3f}, pose error {final['pose_error']:.3f}, "
        f"discriminator loss {final['disc_loss']:.3f} (means over the last 1000 steps)"
    )
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; returns the process exit status."""
    args = build_parser().parse_args(argv)
    try:
        return int(args.handler(args) or 0)
    except (ValueError, OSError) as exc:  # OSError: missing, unreadable or unwritable files
        print(f"sb3-tempo {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
