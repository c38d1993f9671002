"""The ``sb3-tempo`` command line: ``retarget`` DeepMimic clips, ``train`` a configuration,
``evaluate`` a trained policy, ``render`` clips and policies, ``export`` a policy folder to commit.

This module imports only ``argparse`` at load time (each command imports what it needs), so
``sb3-tempo --help`` answers at once.
"""

from __future__ import annotations

import argparse
import sys
from typing import Any, Sequence

DESCRIPTION = (
    "Tempo-Match adversarial motion priors for Stable-Baselines3: retarget DeepMimic clips, train a "
    "configuration, evaluate a trained policy, render clips and policies."
)
#: Environment steps between ``sb3-tempo train`` progress lines unless ``--progress-every`` says otherwise.
PROGRESS_EVERY = 2048
#: ``sb3-tempo train --recipe`` choices: the names of :data:`sb3_tempo.recipes.RECIPES` (kept here
#: so that ``--help`` imports nothing; a test checks they agree).
RECIPE_NAMES = ("paper", "practical", "sac", "tqc", "crossq")
#: The sub-folder of an off-policy run folder that holds its newest complete checkpoint.
CHECKPOINT_FOLDER = "checkpoints"
#: The file in :data:`CHECKPOINT_FOLDER` naming the job, which ``--resume`` trains on.
JOB_FILE = "job.json"


class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """Shows each option's default, except where the help already says it or there is none to show."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        nothing = action.default is None or action.default is False or action.default == argparse.SUPPRESS
        if "default" in text or nothing or not action.option_strings or action.nargs == 0:  # flags say it themselves
            return text
        return super()._get_help_string(action)


def build_parser() -> argparse.ArgumentParser:
    """Return the argument parser of the ``sb3-tempo`` command."""
    from sb3_tempo import __version__

    parser = argparse.ArgumentParser(prog="sb3-tempo", description=DESCRIPTION, formatter_class=HelpFormatter)
    parser.add_argument("--version", action="version", version=f"sb3-tempo {__version__}")
    commands = parser.add_subparsers(dest="command", required=True)

    retarget = commands.add_parser(
        "retarget", help="retarget a DeepMimic humanoid3d clip onto the CMU humanoid (.npz)", formatter_class=HelpFormatter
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

    render = commands.add_parser(
        "render", help="draw a clip on the CMU humanoid as a PNG filmstrip or a GIF, or a trained policy as a GIF",
        formatter_class=HelpFormatter,
    )  # fmt: skip
    render.add_argument("clip", nargs="?", help="clip name (walk, jog, run) or .npz path")
    render.add_argument(
        "--character", default=None, type=str.lower,
        help="whose packaged clip a clip name means: cmu_humanoid (default) or humanoid3d; a .npz clip names its own",
    )  # fmt: skip
    render.add_argument(
        "--model", default=None, help="a trained run folder or model.zip: draw the policy beside the reference ghost (GIF)"
    )
    render.add_argument(
        "--motion", default=None, help="with --model: walk, jog, run or a clip path (default: from tempo.pt beside the model)"
    )
    render.add_argument("-o", "--output", required=True, help="out.png (filmstrip) or out.gif (animation)")
    render.add_argument("--frames", type=int, default=8, help="frames in a PNG filmstrip")
    render.add_argument("--seconds", type=float, default=None, help="length of a GIF (default: one cycle; with --model 5 s)")
    render.add_argument("--width", type=int, default=320, help="image width in pixels")
    render.add_argument("--height", type=int, default=240, help="image height in pixels")
    _add_policy_options(render, what="GIF", seed_help="seed of the first episode; each restart after a fall takes the next")
    render.add_argument("--fps", type=float, default=15.0, help="with --model: GIF frames per second (fewer: faster to make)")
    render.add_argument("--fast", action="store_true", help="with --model: no shadows or reflections, about 2.5x faster with software OpenGL")
    render.set_defaults(handler=_render)

    train = commands.add_parser(
        "train", formatter_class=HelpFormatter,
        help="train one configuration on a packaged motion (the paper's settings, or --recipe practical / sac)",
        description=(
            "Train PPO (or SAC, --recipe sac) under Tempo-Match on a packaged clip and write a run folder (model.zip, "
            "tempo.pt, vecnormalize.pkl with a normalising recipe, run.json, metrics.json) that sb3-tempo evaluate and "
            "sb3-tempo render read. PPO collects whole rollouts, so the steps trained round up to a multiple "
            "of n-steps x n-envs (10,000 with 2048 x 1 trains 10,240). An off-policy run also keeps its newest "
            "complete checkpoint (model, discriminator, VecNormalize statistics, replay buffer) in RUN/checkpoints/, "
            "and --resume goes on from it to --steps in a later session."
        ),
    )  # fmt: skip
    train.add_argument(
        "--config", default="run4", type=str.lower,
        help="run0 ... run4, or beyond the paper run5_auto, run6_multiscale, run7_adaptive_weights (any case)",
    )  # fmt: skip
    train.add_argument("--motion", default="run", type=str.lower, choices=("walk", "jog", "run"), help="reference motion")
    train.add_argument(
        "--character", default=None, type=str.lower,
        help="the character: cmu_humanoid (default) or humanoid3d (DeepMimic's, its own packaged clips without retargeting)",
    )  # fmt: skip
    train.add_argument(
        "--recipe", default="paper", type=str.lower, choices=RECIPE_NAMES,
        help="paper: the paper's PPO settings (batch 32, n-steps 2048, 1 env); practical: what teaches the humanoid "
        "to move (batch 512, n-steps 128, 16 envs batched in one process, VecNormalize, reward -log(1 - D), gradient penalty 5, "
        "actions centred on the clip's mean pose); sac: SB3's SAC with rl-zoo3's Humanoid settings (1 env, buffer 1e6, "
        "10,000 steps before learning) on the practical recipe's env and discriminator settings; tqc, crossq: the same with "
        "sb3-contrib's TQC or CrossQ (pip install sb3-contrib; crossq at lr 1e-3)",
    )  # fmt: skip
    train.add_argument("--steps", type=int, default=10_000, help="environment steps (the paper's 10,000); rounded up to whole rollouts")
    train.add_argument("--seed", type=int, default=0, help="seed of PPO, the envs and the discriminator")
    train.add_argument("--n-steps", type=int, default=None, help="PPO rollout length per env (default: the recipe's, 2048 paper / 128 practical)")
    train.add_argument("--n-envs", type=int, default=None, help="parallel envs, vectorised as the recipe says (default: the recipe's, 1 paper / 16 practical, in one process)")
    train.add_argument("--device", default="cpu", help="torch device of the policy and the discriminator: cpu, cuda, auto")
    train.add_argument("--logdir", default=None, help="TensorBoard folder (the run logs as CONFIG-MOTION-seedSEED; default: none)")
    train.add_argument("--progress-every", type=int, default=PROGRESS_EVERY, help="print a progress line every this many steps (0: none)")
    train.add_argument("--disc-hidden", type=int, nargs="+", default=None, help="discriminator hidden sizes for quick trials (default: the configuration's 1024 1024)")
    train.add_argument(
        "--set", dest="settings", action="append", default=None, metavar="KEY=VALUE",
        help="change an off-policy recipe's setting (a JSON value), e.g. --set learning_starts=1000 --set 'net_arch=[64, 64]'",
    )  # fmt: skip
    train.add_argument(
        "--env", dest="env_options", action="append", default=None, metavar="KEY=VALUE",
        help="an env option on top of the recipe's (a JSON value), e.g. --env stride_weight=3 for the pay for stepping "
        "at the clip's cadence (any HumanoidEnv option; evaluate and render rebuild the env with it)",
    )  # fmt: skip
    train.add_argument(
        "--rescore", default=None,
        help="off-policy: after each discriminator training give the newest N stored transitions (or 'all' the callback "
        "still holds windows of) the current discriminator's rewards (default: off, the rewards paid when collected)",
    )  # fmt: skip
    train.add_argument("--threads", type=int, default=None, help="torch threads (default: 1 for PPO; the cores free now for an off-policy recipe)")
    train.add_argument("--checkpoint-every", type=int, default=25_000, help="off-policy: steps between checkpoints in RUN/checkpoints/ (one is also written at the end)")
    train.add_argument(
        "--resume", action="store_true",
        help="off-policy: go on from the checkpoint in RUN/checkpoints/ (the job it names; --steps is the new total)",
    )  # fmt: skip
    train.add_argument(
        "--eval-every", type=int, default=0,
        help="evaluate the policy every this many steps on fixed seeds (deterministic) and keep the best one in RUN/best/, "
        "all evaluations in RUN/evaluations.json (0: none)",
    )  # fmt: skip
    train.add_argument("--eval-episodes", type=int, default=10, help="episodes per --eval-every evaluation")
    train.add_argument("-o", "--out", default=None, help="run folder (default: runs/CONFIG-MOTION-seedSEED)")
    train.add_argument("--force", action="store_true", help="overwrite a finished run (and its checkpoints) in the output folder")
    train.set_defaults(handler=_train)

    evaluate = commands.add_parser(
        "evaluate", formatter_class=HelpFormatter,
        help="play episodes with a trained policy and report style reward, pose error, episode length, falls, gait period",
        description=(
            "Play one episode per seed with a trained policy (its VecNormalize statistics and discriminator read "
            "from the run folder) and print and write the per-episode and mean results as JSON."
        ),
    )  # fmt: skip
    evaluate.add_argument("--model", required=True, help="a run folder or its model.zip (tempo.pt beside it gives the motion and the style reward)")
    evaluate.add_argument("--motion", default=None, help="walk, jog, run or a clip path (default: from tempo.pt beside the model)")
    evaluate.add_argument("--episodes", type=int, default=10, help="episodes to play (seeds SEED ... SEED + EPISODES - 1)")
    evaluate.add_argument("--max-seconds", type=float, default=None, help="stop each episode after this long (default: the env's 10 s limit)")
    _add_policy_options(evaluate, what="evaluation", seed_help="seed of the first episode")
    evaluate.add_argument("-o", "--output", default=None, help="write the report as JSON here too (default: print only)")
    evaluate.add_argument("--json", action="store_true", help="print the whole report as JSON instead of a summary")
    evaluate.set_defaults(handler=_evaluate)

    export = commands.add_parser(
        "export", formatter_class=HelpFormatter,
        help="turn a run or checkpoint folder into the small policy folder to commit (model, statistics, fp16 discriminator, GIF, evaluation)",
        description=(
            "Write the policy folder of a run folder, a checkpoint folder or a run folder with checkpoints/: model.zip, "
            "vecnormalize.pkl, run.json, tempo.pt (inference only, float16 weights), evaluation.json (deterministic "
            "episodes on fresh seeds, never a training or efficacy evaluation seed, with the gait period against the "
            "clip's) and policy.gif. sb3-tempo evaluate --model and render --model take the folder as it is. Prints "
            "a JSON report."
        ),
    )  # fmt: skip
    export.add_argument("source", help="a run folder (model.zip, tempo.pt), a checkpoint folder, or a run folder with checkpoints/")
    export.add_argument("-o", "--output", required=True, help="the policy folder to write")
    export.add_argument("--episodes", type=int, default=30, help="evaluation episodes")
    export.add_argument("--seed", type=int, default=None, help="first evaluation seed (default: 900000, far from training and efficacy seeds)")
    export.add_argument("--gif-seconds", type=float, default=5.0, help="length of policy.gif (0: no GIF)")
    export.add_argument("--recipe", default=None, type=str.lower, help="a checkpoint's recipe when no job.json beside it names it (its env options)")
    export.add_argument("--force", action="store_true", help="overwrite a policy folder already at -o")
    export.add_argument(
        "--discriminator", default="float16", type=str.lower, choices=("float16", "bfloat16", "float32", "none"),
        help="precision of tempo.pt's weights, or none to leave the discriminator out (a folder under a size cap: "
        "evaluate and render do not need it)",
    )  # fmt: skip
    export.set_defaults(handler=_export)
    return parser


def _add_policy_options(parser: argparse.ArgumentParser, what: str, seed_help: str) -> None:
    """The options ``render --model`` and ``evaluate`` share."""
    parser.add_argument("--seed", type=int, default=0, help=seed_help)
    parser.add_argument("--stochastic", action="store_true", help=f"sample actions in the {what} (default: the policy's mean action)")
    starts = parser.add_mutually_exclusive_group()
    starts.add_argument(
        "--random-starts", dest="random_starts", action="store_true", default=True,
        help="start each episode at a random time of the clip, as in training (the default)",
    )  # fmt: skip
    starts.add_argument("--clip-start", dest="random_starts", action="store_false", help="start every episode at the clip's start")
    parser.add_argument(
        "--vecnormalize", default=None,
        help="VecNormalize statistics of the policy (default: vecnormalize.pkl beside the model, or rl-zoo3's MODEL/vecnormalize.pkl)",
    )  # fmt: skip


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
        if args.character is not None:
            raise ValueError("--character: a trained run renders on its own character; give --character with a clip only")
        from sb3_tempo.render_policy import render_policy

        path = render_policy(
            args.model,
            args.output,
            motion=args.motion,
            seconds=5.0 if args.seconds is None else args.seconds,
            width=args.width,
            height=args.height,
            deterministic=not args.stochastic,
            seed=args.seed,
            random_starts=args.random_starts,
            fps=args.fps,
            vecnormalize=args.vecnormalize,
            fast=args.fast,
        )
    else:
        if not args.clip:
            raise ValueError("clip: give a clip name (walk, jog, run) or a .npz path")
        from sb3_tempo.render import render_clip

        if args.character is not None:
            from sb3_tempo.character import get_character

            try:
                get_character(args.character)
            except ValueError as exc:
                raise ValueError(f"--{exc}") from None
        path = render_clip(
            args.clip, args.output, frames=args.frames, seconds=args.seconds, width=args.width, height=args.height,
            character=args.character,
        )
    print(f"wrote {path}")
    return 0


def _train(args: argparse.Namespace) -> int:
    """``sb3-tempo train [--config] [--motion] [--recipe] [--steps] ... [-o RUN] [--resume]``: train and write a run folder."""
    import math
    from pathlib import Path

    if args.progress_every < 0:
        raise ValueError(f"--progress-every: expected a number of steps >= 0, got {args.progress_every}")
    if args.checkpoint_every < 1:
        raise ValueError(f"--checkpoint-every: expected a positive number of steps, got {args.checkpoint_every}")
    if args.eval_every < 0:
        raise ValueError(f"--eval-every: expected a number of steps >= 0, got {args.eval_every}")
    if args.eval_episodes < 1:
        raise ValueError(f"--eval-episodes: expected a positive number of episodes, got {args.eval_episodes}")
    from sb3_tempo.experiment import FINAL_WINDOW_STEPS, TrainingJob, run_training_job

    if args.resume:
        job, out = _resumed_job(args)
    else:
        fields: dict[str, Any] = dict(seed=args.seed, total_timesteps=args.steps, n_steps=args.n_steps, n_envs=args.n_envs)
        if args.disc_hidden:
            fields["disc_hidden"] = tuple(args.disc_hidden)
        if args.threads is not None:
            fields["torch_threads"] = args.threads
        if args.settings:
            fields["algorithm"] = _parse_settings(args.settings)
        if args.env_options:
            fields["env_options"] = _parse_settings(args.env_options, "--env")
        if args.rescore is not None:
            fields["rescore"] = _parse_rescore(args.rescore)
        if args.character is not None:
            from sb3_tempo.character import get_character

            try:
                fields["character"] = get_character(args.character).name
            except ValueError as exc:
                raise ValueError(f"--{exc}") from None
        job = TrainingJob.for_recipe(args.config, args.motion, args.recipe, **fields)
        out = Path(args.out or f"runs/{job.name}")
        _check_output_folder(out, args.force)
    checkpoints = out / CHECKPOINT_FOLDER if job.off_policy else None
    if checkpoints is not None and not args.resume:
        from sb3_tempo.runs import write_json

        checkpoints.mkdir(parents=True, exist_ok=True)
        write_json(checkpoints / JOB_FILE, job.to_dict())
    device = _resolve_device(args.device)
    if job.off_policy:
        rounding = ""
    else:
        rollout = job.n_steps * (job.n_envs or 1)
        trained = -(-job.total_timesteps // rollout) * rollout
        rounding = f" (PPO collects whole rollouts of {job.n_steps} x {job.n_envs} env: trains {trained:,})" if trained != job.total_timesteps else ""
    how = "going on with" if args.resume else "training"
    print(
        f"{how} {job.name} with the {job.recipe} recipe to {job.total_timesteps:,} steps{rounding} on {device}, "
        f"{job.torch_threads} torch thread{'s' if job.torch_threads > 1 else ''} -> {out}/",
        flush=True,
    )
    result = run_training_job(
        job, save_dir=out, tensorboard_log=args.logdir, device=device, progress_every=args.progress_every or None,
        checkpoint_dir=checkpoints, checkpoint_every=args.checkpoint_every, resume=args.resume,
        eval_every=args.eval_every or None, eval_episodes=args.eval_episodes,
    )  # fmt: skip
    if result["status"] != "ok":
        if args.resume and result["error"] and result["error"].split(":")[0] in ("ValueError", "FileNotFoundError"):
            raise ValueError(f"--resume: {result['error'].partition(': ')[2]} (the checkpoint is left as it was)")
        print(result["traceback"], file=sys.stderr)
        raise ValueError(f"training {job.name} failed: {result['error']}")
    from sb3_tempo.runs import write_json

    write_json(out / "metrics.json", result)
    final, rows = result["final"], result["rows"]
    span = min(FINAL_WINDOW_STEPS, rows[-1]["step"] - (result.get("resumed_from") or 0)) if rows else 0

    def number(value: float) -> str:
        return f"{value:.3f}" if math.isfinite(value) else "n/a"

    resumed = f", resumed from {result['resumed_from']:,}" if result.get("resumed_from") is not None else ""
    print(
        f"done in {result['wall_time_s']:.1f} s ({result['steps_per_s']:.0f} steps/s, {result['steps']:,} steps{resumed}): "
        f"style reward {number(final.get('reward', math.nan))}/step, pose error {number(final.get('pose_error', math.nan))}, "
        f"discriminator loss {number(final.get('disc_loss', math.nan))} (means over the last {span:,} steps)"
    )
    if result.get("rescore"):
        stats = result["rescore"]
        print(f"rescored {int(stats['transitions']):,} transitions in {int(stats['calls'])} calls, {100 * stats['share_of_training_time']:.1f} % of the training time")
    kept = f"; {CHECKPOINT_FOLDER}/ holds the checkpoint to go on from (--resume)" if checkpoints is not None else ""
    best = result.get("best_evaluation")
    if best is not None:
        kept += f"; best/ holds the best evaluated policy ({best['episode_seconds_mean']:.2f} s mean episode at {best['step']:,} steps, evaluations.json all of them)"
    print(f"wrote {out}/: model.zip, tempo.pt, run.json, metrics.json{kept}; next: sb3-tempo evaluate --model {out}")
    return 0


def _resumed_job(args: argparse.Namespace) -> tuple[Any, Any]:
    """``--resume``: the job ``RUN/checkpoints/job.json`` names, to ``--steps`` in all, and the run folder."""
    import dataclasses
    import json
    from pathlib import Path

    from sb3_tempo.experiment import TrainingJob

    if args.out is None:
        raise ValueError("--resume: name the run folder to go on with: -o RUN")
    out = Path(args.out)
    path = out / CHECKPOINT_FOLDER / JOB_FILE
    try:
        job = TrainingJob.from_dict(json.loads(path.read_text()))
    except FileNotFoundError:
        raise ValueError(f"--resume: {path}: no such file; {out} holds no off-policy checkpoints to go on from") from None
    except (ValueError, TypeError) as exc:
        raise ValueError(f"--resume: {path}: not a training job ({exc})") from None
    from sb3_tempo.experiment import free_cores

    changes: dict[str, Any] = {"total_timesteps": args.steps, "torch_threads": args.threads or free_cores()}  # this session's cores
    if args.rescore is not None:
        changes["rescore"] = _parse_rescore(args.rescore)
    return dataclasses.replace(job, **changes), out


def _parse_settings(settings: Sequence[str], flag: str = "--set") -> dict[str, Any]:
    """``--set KEY=VALUE`` (or ``flag``) pairs as a dict (values read as JSON, else kept as text)."""
    import json

    parsed: dict[str, Any] = {}
    for item in settings:
        key, sep, text = item.partition("=")
        if not sep or not key.strip():
            raise ValueError(f"{flag}: expected KEY=VALUE, got {item!r}")
        try:
            parsed[key.strip()] = json.loads(text)
        except ValueError:
            parsed[key.strip()] = text
    return parsed


def _parse_rescore(text: str) -> int | str:
    """``--rescore N|all``."""
    if text.lower() == "all":
        return "all"
    try:
        value = int(text)
    except ValueError:
        raise ValueError(f"--rescore: expected a positive number of transitions or 'all', got {text!r}") from None
    if value < 1:
        raise ValueError(f"--rescore: expected a positive number of transitions or 'all', got {text!r}")
    return value


def _check_output_folder(out: Any, force: bool) -> None:
    """Refuse to write over a finished run, or the checkpoints of an unfinished one, unless ``force``
    (which deletes the old checkpoints so that the new run's are the only ones)."""
    import shutil

    from sb3_tempo.runs import MANIFEST_FILE, MODEL_FILE

    finished = [name for name in (MODEL_FILE, MANIFEST_FILE) if (out / name).exists()]
    if finished and not force:
        raise ValueError(f"-o: {out} holds a finished run ({', '.join(finished)}); pass --force to overwrite it, --resume to go on, or choose another -o")
    checkpoints = out / CHECKPOINT_FOLDER
    if checkpoints.is_dir() and any(checkpoints.iterdir()):
        if not force:
            raise ValueError(f"-o: {checkpoints} holds the checkpoints of a run; pass --resume to go on with it, --force to start over, or choose another -o")
        shutil.rmtree(checkpoints)
    if force:  # an earlier run's best policy and evaluations are not this run's
        from sb3_tempo.experiment import BEST_FOLDER, EVALUATIONS_FILE

        shutil.rmtree(out / BEST_FOLDER, ignore_errors=True)
        (out / EVALUATIONS_FILE).unlink(missing_ok=True)


def _resolve_device(device: str) -> str:
    """``auto`` becomes ``cuda`` where a GPU is available, else ``cpu``; other names pass through."""
    if device != "auto":
        return device
    import torch

    return "cuda" if torch.cuda.is_available() else "cpu"


def _evaluate(args: argparse.Namespace) -> int:
    """``sb3-tempo evaluate --model RUN [--episodes] [--stochastic] [--clip-start] [--seed] [-o out.json]``."""
    from pathlib import Path

    from sb3_tempo.runs import evaluate_run, format_report

    if args.episodes < 1:
        raise ValueError(f"--episodes: expected a positive number of episodes, got {args.episodes}")
    if args.output is not None and Path(args.output).suffix.lower() != ".json":
        raise ValueError(f"-o: the report is JSON; expected a .json file, got {args.output!r}")
    report = evaluate_run(
        args.model, episodes=args.episodes, seed=args.seed, deterministic=not args.stochastic,
        random_starts=args.random_starts, motion=args.motion, max_seconds=args.max_seconds, vecnormalize=args.vecnormalize,
    )  # fmt: skip
    if args.json:
        import json

        from sb3_tempo.runs import strict_json

        print(json.dumps(strict_json(report), indent=2, allow_nan=False))
    else:
        print(format_report(report))
    if args.output is not None:
        from sb3_tempo.runs import write_json

        print(f"wrote {write_json(args.output, report)}")
    return 0


def _export(args: argparse.Namespace) -> int:
    """``sb3-tempo export SOURCE -o POLICY [--episodes 30] [--seed] [--gif-seconds] [--recipe] [--force] [--discriminator]``."""
    import json

    from sb3_tempo.export import EXPORT_SEED_BASE, export_policy
    from sb3_tempo.runs import strict_json

    if args.gif_seconds < 0:
        raise ValueError(f"--gif-seconds: expected seconds >= 0, got {args.gif_seconds}")
    report = export_policy(
        args.source, args.output, episodes=args.episodes, seed=EXPORT_SEED_BASE if args.seed is None else args.seed,
        gif_seconds=args.gif_seconds or None, recipe=args.recipe, force=args.force, discriminator=args.discriminator,
    )  # fmt: skip
    print(json.dumps(strict_json(report), indent=2, allow_nan=False))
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
