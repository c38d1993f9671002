"""Does the policy learn to move like the clip? Configurations x seeds trained under a recipe.

Every run trains PPO under one discriminator configuration (or the dense ``tracking`` reward,
the yardstick) with a recipe (:mod:`sb3_tempo.recipes`), and every ``--eval-every`` steps
plays ``--eval-episodes`` episodes from fixed evaluation seeds with deterministic actions
(:func:`sb3_tempo.evaluation.evaluate_policy`): mean and max episode length, pose error over
the first second and over whole episodes, the style reward on its own, and the gait period (with
its score, how strongly the joint angles repeat) against the clip's. Each evaluation also
records the training side (:func:`training_metrics`): the last training episodes' length with
sampled actions, the policy's action std (PPO) or entropy coefficient (SAC), and the style reward
PPO trained on. Writes, under ``--out``:

* ``runs/<config>-seed<k>.json``: the run's curve and wall time; with the local backend it is
  written after every evaluation (``"status": "running"`` until the run ends), so a run whose
  machine goes down keeps its curve so far;
* ``summary.json`` and ``table.md``: per configuration, mean and spread over seeds;
* ``curves.png``: episode length and pose error against steps, one line per configuration;
* ``best/``: the best run's ``model.zip``, ``tempo.pt``, ``vecnormalize.pkl`` (and ``best.gif``
  beside the reference when rendering works, ``--gif-seconds`` long).

Every run is its own process (``--backend local``, ``--workers`` at a time) or a Ray task
(``--backend ray``, on the cluster at ``RAY_ADDRESS``; each worker needs ``sb3-tempo[ray]``
installed). A run writes into a temporary folder where it runs; its files travel back with its
result and the driver writes them under ``--out``, so a cluster needs no shared filesystem.
A run that fails is reported (its partial curve kept) and the others go on.

    python benchmarks/efficacy.py --configs tracking run4 run0 --seeds 0 1 2 --steps 2000000 --workers 3
    RAY_ADDRESS=head:6379 python benchmarks/efficacy.py --backend ray --seeds 0 1 2 3 4
    python benchmarks/efficacy.py --quick          # about a thousand steps, what the tests run

``--algo sac`` trains SB3's SAC instead of PPO (:data:`SAC_SETTINGS`, changed with ``--sac``;
the callback scores each step before SAC stores it), with the recipe's env and discriminator
settings.

On a GPU (``--env-backend warp``) one run steps thousands of worlds at once; the PPO batch then
has to grow with the rollout, e.g. ``--n-envs 4096 --n-steps 32 --ppo '{"batch_size": 32768}'``
(131,072 samples per rollout, 4 minibatches). Evaluation stays on the CPU env, as for every run.
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib.util
import json
import math
import os
import shlex
import socket
import sys
import tempfile
import time
import traceback
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

# The best policy's GIF renders offscreen; MuJoCo picks its OpenGL backend when first imported.
if not os.environ.get("DISPLAY"):
    os.environ.setdefault("MUJOCO_GL", "egl")

from sb3_tempo.eval_callback import EVAL_SEED_BASE  # noqa: E402  (after the MUJOCO_GL default; the evaluation seeds EVAL_SEED_BASE, + 1, ...)
from sb3_tempo.recipes import get_recipe  # noqa: E402
from sb3_tempo.runs import machine_info, read_manifest, save_run, strict_json, write_json  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results" / "efficacy"
#: ``--algo sac``: the ``sac`` recipe's settings (:class:`sb3_tempo.recipes.OffPolicySettings`, SB3's
#: SAC with rl-zoo3's Humanoid settings, one gradient step per env step), which ``sb3-tempo train
#: --recipe sac`` and ``examples/train.py --recipe sac`` train with too; ``--sac`` changes them. With
#: a PPO recipe (the default, practical) its env and discriminator settings apply and of its PPO
#: settings only observation normalisation.
SAC_SETTINGS: dict[str, Any] = get_recipe("sac").algorithm.sb3_settings()


def tracking_reward(info: dict[str, Any]) -> float:
    """The yardstick's reward of one step's ``info``: 0.6 exp(-8 j^2) + 0.2 exp(-2 r^2) +
    0.2 exp(-4 p^2) from the pose-error parts (joints, root rotation, root position)."""
    j, r, p = (info[f"pose_error/{key}"] for key in ("joints", "root_rot", "root_pos"))
    return 0.6 * math.exp(-8 * j * j) + 0.2 * math.exp(-2 * r * r) + 0.2 * math.exp(-4 * p * p)


class TrackingReward(gym.Wrapper):
    """The yardstick on a gymnasium env: :func:`tracking_reward`, 0 on a fall."""

    def step(self, action):
        obs, _, terminated, truncated, info = self.env.step(action)
        return obs, 0.0 if terminated else tracking_reward(info), terminated, truncated, info


def tracking_vec_env(venv: Any) -> Any:
    """The yardstick on a VecEnv that writes the pose-error parts in its infos (the warp env with
    ``infos="full"``): :func:`tracking_reward`, 0 on a fall (done and not truncated)."""
    from stable_baselines3.common.vec_env import VecEnvWrapper

    class TrackingVecReward(VecEnvWrapper):
        def reset(self):
            return self.venv.reset()

        def step_wait(self):
            obs, _, dones, infos = self.venv.step_wait()
            fell = [bool(done) and not info.get("TimeLimit.truncated", False) for done, info in zip(dones, infos)]
            rewards = np.array([0.0 if f else tracking_reward(info) for f, info in zip(fell, infos)], dtype=np.float32)
            return obs, rewards, dones, infos

    return TrackingVecReward(venv)


def training_metrics(model: Any, control_freq: float) -> dict[str, float | None]:
    """What the policy does while it trains, beside the deterministic evaluation: the mean length
    (s) of the last (up to 100) training episodes, with sampled actions, and the policy's action
    noise: PPO's mean action std, SAC's entropy coefficient (``None`` where it has none).

    :param model: the SB3 model (its ``ep_info_buffer`` holds Monitor's episode records).
    :param control_freq: env steps per second.
    """
    import torch

    episodes = [info["l"] for info in (model.ep_info_buffer or [])]
    log_std = getattr(model.policy, "log_std", None)
    log_ent_coef = getattr(model, "log_ent_coef", None)
    with torch.no_grad():
        return {
            "train_episode_seconds": float(np.mean(episodes)) / control_freq if episodes else None,
            "action_std": None if log_std is None else float(log_std.exp().mean()),
            "ent_coef": None if log_ent_coef is None else float(log_ent_coef.exp().mean()),
        }


def run_one(config_name: str, seed: int, args: argparse.Namespace, out: Path, live: Path | None = None) -> dict[str, Any]:
    """Train one configuration with one seed, evaluating as it goes; return its result dict.

    :param out: the folder the run's files go to (the sandbox).
    :param live: a folder to copy the run record to after every evaluation, marked
        ``"status": "running"``, so a run whose process is killed leaves its curve so far.
    """
    import torch
    from stable_baselines3.common.callbacks import BaseCallback, CallbackList
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    from sb3_tempo import TempoCallback, TempoPPO
    from sb3_tempo.envs import HumanoidEnv
    from sb3_tempo.eval_callback import TempoEvalCallback
    from sb3_tempo.recipe_env import make_recipe_vec_env
    from sb3_tempo.training.checkpoint import TempoCheckpointCallback, latest_checkpoint, resume_training

    torch.set_num_threads(args.threads)
    recipe = get_recipe(args.recipe)
    if args.ppo or args.tempo or args.env:
        recipe = recipe.replace(ppo=args.ppo, tempo=args.tempo, env_kwargs=args.env)
    tracking = config_name == "tracking"
    config = None if tracking else recipe.tempo_config(config_name)
    if config is not None and args.hidden:
        config = config.replace(hidden_sizes=tuple(args.hidden))
    character = getattr(args, "character", None) or "cmu_humanoid"  # task dicts written before --character: the CMU humanoid
    env_kwargs = {"motion": args.motion, "character": character, **recipe.env_kwargs}
    sac = args.algo == "sac"
    if sac:  # the off-policy recipe's settings (or the sac recipe's under a PPO recipe), --quick's and --sac's changes
        quick = {"learning_starts": 256, "buffer_size": 10_000, "batch_size": 64, "net_arch": [32, 32]} if args.quick else {}
        settings = dataclasses.replace(recipe.off_policy or get_recipe("sac").off_policy, **{**quick, **(args.sac or {})})  # --sac wins
    else:
        settings = recipe.ppo
    n_envs = args.n_envs or settings.n_envs
    device = "cpu"
    # the batched CPU env where the recipe names it (PPO; SAC and --quick step wrapped envs)
    backend = args.env_backend or ("batched" if settings.batched_env and not (sac or args.quick) else "cpu")
    if backend == "warp":  # n_envs worlds in one MuJoCo Warp batch; policy and discriminator on its device
        from sb3_tempo.envs import CMUHumanoidWarpVecEnv, TempoWarpRecorder

        worlds = CMUHumanoidWarpVecEnv(n_envs=n_envs, device=args.device, seed=seed, infos="full" if tracking else "minimal", **env_kwargs)
        venv = tracking_vec_env(worlds) if tracking else TempoWarpRecorder(worlds, config)
        device = str(worlds.torch_device)
    elif backend == "batched" and tracking:
        from stable_baselines3.common.vec_env import VecMonitor

        from sb3_tempo.envs import CMUHumanoidVecEnv

        venv = tracking_vec_env(VecMonitor(CMUHumanoidVecEnv(n_envs=n_envs, seed=seed, infos="full", **env_kwargs)))
    elif tracking:
        venv = make_vec_env(HumanoidEnv, n_envs=n_envs, seed=seed, env_kwargs=env_kwargs, wrapper_class=TrackingReward, vec_env_cls=DummyVecEnv)
    else:  # the recipe's training env, as sb3-tempo train builds it (VecNormalize included)
        venv = make_recipe_vec_env(recipe, args.motion, config, n_envs=n_envs, seed=seed, batched=backend == "batched", env_kwargs={"character": character})
    if tracking or (backend == "warp" and settings.normalize_observations):
        venv = VecNormalize(venv, norm_obs=True, norm_reward=tracking)
    if sac:
        sac_settings = {**settings.sb3_settings(), "algorithm": settings.algorithm, "policy_kwargs": dict(settings.policy_kwargs)}
        model = settings.algorithm_class()("MlpPolicy", venv, seed=seed, device=device, **settings.model_kwargs())
    else:
        sac_settings = None
        ppo_kwargs = recipe.ppo_kwargs()
        if args.n_steps:
            ppo_kwargs["n_steps"] = args.n_steps
            ppo_kwargs["batch_size"] = min(ppo_kwargs["batch_size"], args.n_steps * n_envs)
        model = TempoPPO("MlpPolicy", venv, seed=seed, device=device, **ppo_kwargs)
    name = f"{config_name}-seed{seed}"
    checkpoints = None if args.checkpoint_dir is None else Path(args.checkpoint_dir) / name
    resumed = None
    own = checkpoints is not None and latest_checkpoint(checkpoints) is not None
    forked = checkpoints is not None and not own and args.fork_from is not None
    source = checkpoints if own else None
    if forked:  # this run's first session starts from another run's checkpoint
        source = Path(args.fork_from) / name
        if latest_checkpoint(source) is None:
            raise FileNotFoundError(f"--fork-from: {source}: no complete checkpoint of run {name} to fork")
    if source is not None:  # go on where the last session (or the forked run) stopped
        base = venv.venv if isinstance(venv, VecNormalize) else venv
        resumed = resume_training(source, base, device=device, seed=seed, rescore=args.rescore, reweight_levels=forked)
        model, tempo, venv = resumed.model, resumed.callback, resumed.env
        print(f"{name}: {'forked' if forked else 'resumed'} from {source / resumed.checkpoint.model.name} ({resumed.steps} steps)", flush=True)
    else:
        tempo = None if tracking else TempoCallback(venv, seed=seed, device=device, rescore=args.rescore)
    eval_env = HumanoidEnv(**env_kwargs)
    seeds = [EVAL_SEED_BASE + i for i in range(args.eval_episodes)]
    result: dict[str, Any] = {
        "name": name,
        "config": config_name,
        "seed": seed,
        "recipe": recipe.to_dict(),
        "tempo_config": None if config is None else config.to_dict(),
        "motion": args.motion,
        "character": character,
        "n_envs": n_envs,
        "algo": args.algo,
        "sac": sac_settings,
        "rescore": args.rescore,
        "env_backend": backend,
        "device": device,
        "eval_seeds": seeds,
        "machine": machine_info(),
        "curve": [],
    }
    if forked:
        result["forked_from"] = {"checkpoint": str(source / resumed.checkpoint.model.name), "steps": resumed.steps}
    earlier_wall = 0.0
    if resumed is not None and not forked:  # the curve so far, from the run record the last session left under --out
        record = Path(args.out) / "runs" / f"{name}.json"
        if record.exists():
            previous = json.loads(record.read_text())
            if "forked_from" in previous:
                result["forked_from"] = previous["forked_from"]
            result["curve"] = [row for row in previous.get("curve", []) if row["step"] <= resumed.steps]
            result["sessions"] = previous.get("sessions", [])
            earlier_wall = float(result["curve"][-1]["wall_s"]) if result["curve"] else 0.0
    started = time.perf_counter() - earlier_wall
    session_started = time.perf_counter()  # --max-wall caps this session's share

    def record(metrics: dict[str, Any]) -> None:  # each evaluation's row, with the benchmark's own figures
        step = metrics["step"]
        metrics["wall_s"] = time.perf_counter() - started
        rows = [] if tempo is None else [r for r in tempo.history if r["step"] <= step]
        recent = [r["tempo/reward_mean"] for r in rows[-max(1, args.eval_every // 100) :]]
        metrics["train_style_reward"] = float(np.nanmean(recent)) if recent else math.nan
        metrics.update(training_metrics(model, eval_env.control_freq))
        result["curve"].append(metrics)
        result["wall_s"] = metrics["wall_s"]
        write_json(out / "runs" / f"{name}.json", result)
        if live is not None:
            (live / "runs").mkdir(parents=True, exist_ok=True)
            write_json(live / "runs" / f"{name}.json", {**result, "status": "running"})
        print(f"{name} step {step}: {metrics['episode_seconds_mean']:.2f} s (max {metrics['episode_seconds_max']:.2f}), "
              f"pose error 1 s {metrics['pose_error_1s']:.3f}", flush=True)

    evaluator = TempoEvalCallback(eval_env, args.eval_every, episodes=args.eval_episodes, seed=EVAL_SEED_BASE, tempo_callback=tempo, on_evaluation=record)

    class WallCap(BaseCallback):
        def _on_step(self) -> bool:
            return time.perf_counter() - session_started < args.max_wall

    if resumed is None or forked:
        evaluator.init_callback(model)
        evaluator.evaluate()  # the untrained policy, or the forked one under this run's discriminator
    callbacks = [evaluator, WallCap()] if tempo is None else [tempo, evaluator, WallCap()]
    if checkpoints is not None:
        if tempo is None:
            raise ValueError("--checkpoint-dir: the tracking yardstick has no discriminator state to checkpoint")
        callbacks.insert(1, TempoCheckpointCallback(tempo, max(1, args.checkpoint_every // n_envs), checkpoints, name_prefix="efficacy",
                                                    save_replay_buffer=sac, keep_last=1))  # fmt: skip
    steps_before = int(model.num_timesteps)
    train_started = time.perf_counter()
    model.learn(max(0, args.steps - steps_before), callback=CallbackList(callbacks), reset_num_timesteps=resumed is None)
    train_wall = time.perf_counter() - train_started
    if checkpoints is not None:
        callbacks[1].save_checkpoint()  # where the next session goes on (the wall cap stops learn() between saves)
    result.setdefault("sessions", []).append({"from_step": steps_before, "to_step": int(model.num_timesteps), "wall_s": train_wall})
    if not result["curve"] or result["curve"][-1]["step"] != model.num_timesteps:
        evaluator.evaluate()
    result["steps"] = int(model.num_timesteps)
    # the callback's path: DeviceRolloutRecorder (batches on the env's device) or RolloutRecorder (info dicts)
    result["rollout_recorder"] = None if tempo is None else type(tempo.recorder).__name__
    result["train_steps_per_s"] = (model.num_timesteps - steps_before) / train_wall
    if tempo is not None and args.rescore is not None:  # this session's rescoring and its share of the training time
        result["rescore_stats"] = {**tempo.rescore_stats, "share_of_training_time": tempo.rescore_stats["seconds"] / train_wall}
    # a run folder as every other (model, VecNormalize statistics, a light tempo.pt: enough to evaluate
    # and watch; run.json with the env options it trained under, which render and evaluate rebuild)
    save_run(out / "models" / name, model, tempo, inference_only=True, metadata={"env_kwargs": {**recipe.env_kwargs, "character": character}, "seed": seed})
    write_json(out / "runs" / f"{name}.json", result)
    venv.close()
    return result


def summarize(results: list[dict[str, Any]]) -> dict[str, Any]:
    """Per configuration: the final evaluation's mean and spread over seeds, and the curves."""
    by_config: dict[str, list[dict[str, Any]]] = {}
    for result in results:
        by_config.setdefault(result["config"], []).append(result)
    summary: dict[str, Any] = {}
    for name, runs in by_config.items():
        finals = [run["curve"][-1] for run in runs]
        entry: dict[str, Any] = {"seeds": [run["seed"] for run in runs], "steps": [run.get("steps") for run in runs]}
        for key in ("episode_seconds_mean", "episode_seconds_max", "pose_error_1s", "pose_error_episode",
                    "style_reward", "gait_period", "gait_score", "rhythm_error", "train_style_reward"):  # fmt: skip
            values = [f.get(key) for f in finals if f.get(key) is not None and math.isfinite(f.get(key))]
            entry[key] = {"mean": float(np.mean(values)), "std": float(np.std(values)), "n": len(values)} if values else None
        entry["untrained_pose_error_1s"] = float(np.mean([run["curve"][0]["pose_error_1s"] for run in runs]))
        entry["train_steps_per_s"] = float(np.mean([run.get("train_steps_per_s", math.nan) for run in runs]))
        entry["wall_s"] = float(np.sum([run.get("wall_s", 0.0) for run in runs]))
        summary[name] = entry
    return summary


def write_table(summary: dict[str, Any], path: Path, command: str) -> None:
    """``table.md``: one row per configuration (mean ± std over seeds of the final evaluation)."""

    def cell(entry: dict[str, Any] | None, digits: int = 2) -> str:
        if entry is None:
            return "–"
        return f"{entry['mean']:.{digits}f} ± {entry['std']:.{digits}f}" if entry["n"] > 1 else f"{entry['mean']:.{digits}f}"

    lines = [
        f"`{command}`",
        "",
        "| config | seeds | steps | episode (s) | max (s) | pose error 1 s (untrained) | style reward | gait period (s) | gait score | steps/s |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for name, e in summary.items():
        lines.append(
            f"| {name} | {len(e['seeds'])} | {max(s or 0 for s in e['steps'])} | {cell(e['episode_seconds_mean'])} | "
            f"{cell(e['episode_seconds_max'])} | {cell(e['pose_error_1s'], 3)} ({e['untrained_pose_error_1s']:.3f}) | "
            f"{cell(e['style_reward'], 3)} | {cell(e['gait_period'], 3)} | {cell(e.get('gait_score'), 2)} | {e['train_steps_per_s']:.0f} |"
        )
    path.write_text("\n".join(lines) + "\n")


def plot_curves(results: list[dict[str, Any]], path: Path, title: str) -> bool:
    """``curves.png``: episode length and pose error (first second) against steps, mean over seeds
    with the seeds' range shaded. Returns False without matplotlib."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return False
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    by_config: dict[str, list[dict[str, Any]]] = {}
    for result in results:
        by_config.setdefault(result["config"], []).append(result)
    for name, runs in by_config.items():
        steps = sorted({row["step"] for run in runs for row in run["curve"]})
        for ax, key, label in ((axes[0], "episode_seconds_mean", "mean episode (s)"), (axes[1], "pose_error_1s", "pose error, first 1 s")):
            table = np.array([[next((r[key] for r in run["curve"] if r["step"] == s), np.nan) for s in steps] for run in runs])
            mean = np.nanmean(table, axis=0)
            line = ax.plot(steps, mean, label=f"{name} ({len(runs)} seed{'s' if len(runs) > 1 else ''})")[0]
            if len(runs) > 1:
                ax.fill_between(steps, np.nanmin(table, axis=0), np.nanmax(table, axis=0), color=line.get_color(), alpha=0.2)
            ax.set_xlabel("environment steps")
            ax.set_ylabel(label)
            ax.legend(fontsize=8)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return True


def keep_best(results: list[dict[str, Any]], out: Path, gif_seconds: float = 5.0) -> Path | None:
    """Copy the adversarial run with the longest final episodes to ``best/`` and draw ``best.gif``
    (the policy beside the reference ghost, ``gif_seconds`` long; 0: none) when rendering works."""
    import shutil

    adversarial = [r for r in results if r["config"] != "tracking"]
    if not adversarial:
        return None
    best = max(adversarial, key=lambda r: r["curve"][-1]["episode_seconds_mean"])
    target = out / "best"
    if target.exists():
        shutil.rmtree(target)
    shutil.copytree(out / "models" / best["name"], target)
    write_json(target / "run.json", {**read_manifest(target), "name": best["name"], "final": best["curve"][-1]})
    if gif_seconds <= 0:
        return target
    try:
        from sb3_tempo.render_policy import render_policy

        # without shadows and reflections: software OpenGL draws such a frame about 2.5x faster
        render_policy(target / "model.zip", target / "best.gif", motion=best["motion"], seconds=gif_seconds, seed=EVAL_SEED_BASE, fast=True)
    except Exception as exc:  # rendering needs an OpenGL backend and imageio; the numbers do not
        print(f"efficacy.py: no GIF of the best policy ({type(exc).__name__}: {exc})", file=sys.stderr)
    return target


# ---------------------------------------------------------------------- backends
def run_in_sandbox(task: dict[str, Any]) -> dict[str, Any]:
    """Run one ``task`` (``{"config", "seed", "args"}``) with :func:`run_one` in a temporary folder
    and return its result with every file it wrote; never raises for a failed run.

    :param task: the configuration, the seed and the command's arguments as plain values.
    :return: ``{"job": task, "status": "ok"|"error", "result", "files": {relative path: bytes},
        "error", "traceback", "host", "pid"}``.
    """
    args = argparse.Namespace(**task["args"])
    outcome: dict[str, Any] = {"job": task, "status": "error", "result": None, "files": {}, "error": None,
                               "traceback": None, "host": socket.gethostname(), "pid": os.getpid()}  # fmt: skip
    with tempfile.TemporaryDirectory(prefix="efficacy-") as folder:
        try:
            # a local run shares the driver's filesystem: its curve goes to --out as it grows
            live = Path(args.out) if getattr(args, "backend", "local") == "local" else None
            outcome["result"] = run_one(task["config"], task["seed"], args, Path(folder), live)
            outcome["status"] = "ok"
        except Exception as exc:  # a failed run is reported, not raised: the others go on
            outcome["error"], outcome["traceback"] = f"{type(exc).__name__}: {exc}", traceback.format_exc()
        root = Path(folder)
        outcome["files"] = {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}
    return outcome


def send_sandbox_result(task: dict[str, Any], connection: Any) -> None:
    """A local worker process's target: :func:`run_in_sandbox`, its result sent through ``connection``."""
    connection.send(run_in_sandbox(task))
    connection.close()


def failed_task(task: dict[str, Any], error: str) -> dict[str, Any]:
    """The outcome of a task whose worker died or was lost without a result."""
    return {"job": task, "status": "error", "result": None, "files": {}, "error": error, "traceback": None, "host": None, "pid": None}


def study_backends() -> Any:
    """``benchmarks/paper.py`` as a module: the study's local and Ray backends."""
    spec = importlib.util.spec_from_file_location("sb3_tempo_benchmark_paper", Path(__file__).with_name("paper.py"))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def make_backend(args: argparse.Namespace) -> Any:
    """The backend ``--backend``/``--workers``/``--cpus-per-run`` ask for."""
    paper = study_backends()
    if args.backend == "ray":
        return paper.RayBackend(function=run_in_sandbox, num_cpus=args.cpus_per_run, failed=failed_task)
    return paper.LocalBackend(args.workers, target=send_sandbox_result, failed=failed_task)


def task_arguments(args: argparse.Namespace) -> dict[str, Any]:
    """The command's arguments as plain values (paths as strings), as a task carries them to its worker."""
    return {key: str(value) if isinstance(value, Path) else value for key, value in vars(args).items()}


def run_all(args: argparse.Namespace, backend: Any = None) -> tuple[list[dict[str, Any]], dict[str, str]]:
    """Every configuration x seed on ``backend``, each run's files written under ``args.out``.

    :param args: the parsed command line.
    :param backend: where runs go (default :func:`make_backend`).
    :return: the finished runs' results in configuration x seed order, and ``{name: error}`` of the failed.
    """
    plain = task_arguments(args)
    tasks = [{"config": name, "seed": seed, "args": plain} for name in args.configs for seed in args.seeds]
    outcomes: dict[tuple[str, int], dict[str, Any]] = {}

    def on_result(outcome: dict[str, Any]) -> None:
        for relative, data in outcome["files"].items():
            target = args.out / relative
            target.parent.mkdir(parents=True, exist_ok=True)
            tmp = target.with_name(target.name + ".tmp")
            tmp.write_bytes(data)
            os.replace(tmp, target)
        task = outcome["job"]
        outcomes[(task["config"], task["seed"])] = outcome
        if outcome["status"] != "ok":
            print(f"efficacy.py: {task['config']}-seed{task['seed']} failed: {outcome['error']}", file=sys.stderr)

    (backend or make_backend(args)).run(tasks, on_result)
    results, failed = [], {}
    for task in tasks:
        outcome = outcomes.get((task["config"], task["seed"]))
        if outcome is not None and outcome["status"] == "ok":
            results.append(outcome["result"])
        else:
            failed[f"{task['config']}-seed{task['seed']}"] = outcome["error"] if outcome else "no result"
    return results, failed


def json_object(text: str) -> dict[str, Any]:
    """Parse a command-line JSON object (argparse type)."""
    try:
        value = json.loads(text)
    except json.JSONDecodeError as exc:
        raise argparse.ArgumentTypeError(f"expected a JSON object, got {text!r} ({exc.msg})") from None
    if not isinstance(value, dict):
        raise argparse.ArgumentTypeError(f"expected a JSON object, got {text!r}")
    return value


def rescore_option(text: str) -> int | str:
    """``--rescore``: a positive number of transitions, or ``all``."""
    if text.lower() == "all":
        return "all"
    if not text.isdigit() or int(text) < 1:
        raise argparse.ArgumentTypeError(f"expected a positive number of transitions or 'all', got {text!r}")
    return int(text)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--configs", nargs="+", default=["tracking", "run4", "run0"], help="tracking and/or run0 ... run7 (default: %(default)s)")
    parser.add_argument("--recipe", default="practical", help="training recipe, sb3_tempo.recipes (default: %(default)s)")
    parser.add_argument("--ppo", type=json_object, default=None, metavar="JSON",
                        help='recipe PPO settings to change, e.g. \'{"gamma": 0.99}\'')  # fmt: skip
    parser.add_argument("--tempo", type=json_object, default=None, metavar="JSON",
                        help='discriminator settings to change, e.g. \'{"style_weight": 2}\'')  # fmt: skip
    parser.add_argument("--env", type=json_object, default=None, metavar="JSON",
                        help="HumanoidEnv keyword arguments to add")
    parser.add_argument("--algo", choices=("ppo", "sac"), default=None,
                        help="ppo: TempoPPO under the recipe's PPO settings; sac: SB3's SAC (the sac recipe's settings, SAC_SETTINGS), "
                             "1 env unless --n-envs (default: the recipe's: sac for --recipe sac, else ppo)")  # fmt: skip
    parser.add_argument("--sac", type=json_object, default=None, metavar="JSON",
                        help='off-policy settings to change (with --algo sac; fields of sb3_tempo.recipes.OffPolicySettings), e.g. \'{"gradient_steps": 2}\' or \'{"algorithm": "sb3_contrib:CrossQ"}\'')  # fmt: skip
    parser.add_argument("--rescore", type=rescore_option, default=None, metavar="N|all",
                        help="with --algo sac: after each discriminator training give the newest N stored transitions (or all "
                             "whose windows the callback still holds) the current discriminator's rewards (default: off)")  # fmt: skip
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2], help="training seeds (default: %(default)s)")
    parser.add_argument("--steps", type=int, default=2_000_000, help="environment steps per run (default: %(default)s)")
    parser.add_argument("--eval-every", type=int, default=50_000, help="steps between evaluations (default: %(default)s)")
    parser.add_argument("--eval-episodes", type=int, default=10, help="evaluation episodes, fixed seeds (default: %(default)s)")
    parser.add_argument("--motion", default="walk", help="walk, jog, run or a clip path (default: %(default)s)")
    parser.add_argument("--character", default="cmu_humanoid",
                        help="the character, a name of sb3_tempo.character.CHARACTERS: cmu_humanoid or humanoid3d (default: %(default)s)")
    parser.add_argument("--n-envs", type=int, default=None, help="parallel envs (default: the recipe's)")
    parser.add_argument("--env-backend", choices=("cpu", "batched", "warp"), default=None,
                        help="cpu: HumanoidEnv in SB3 VecEnvs; batched: one CMUHumanoidVecEnv (physics in threads); warp: "
                             "CMUHumanoidWarpVecEnv, --n-envs worlds in one MuJoCo Warp batch (the gpu extra), PPO and the "
                             "discriminator on its device (default: the recipe's, batched for practical PPO, else cpu)")  # fmt: skip
    parser.add_argument("--device", default=None, help="warp device for --env-backend warp: cuda:0, cpu (default: the GPU if there is one)")
    parser.add_argument("--n-steps", type=int, default=None, help="PPO rollout length per env (default: the recipe's)")
    parser.add_argument("--gif-seconds", type=float, default=5.0, help="length of best/best.gif, simulated seconds; 0: none (default: %(default)s)")
    parser.add_argument("--hidden", type=int, nargs="+", default=None, help="discriminator hidden sizes (default: the config's)")
    parser.add_argument("--threads", type=int, default=1, help="torch threads per run (default: %(default)s)")
    parser.add_argument("--checkpoint-dir", type=Path, default=None,
                        help="keep a complete checkpoint of each run (model, discriminator, SAC's replay buffer) in DIR/<run>, "
                             "and resume a run from there when one exists; keep DIR outside the repository")
    parser.add_argument("--fork-from", type=Path, default=None, metavar="DIR",
                        help="with --checkpoint-dir: start each run that has no checkpoint of its own from the newest one in "
                             "DIR/<run> (another command's --checkpoint-dir: its model, replay buffer and discriminator), under "
                             "this command's level weights (--tempo '{\"weights\": [0.25, 0.75]}'); later sessions resume the fork")  # fmt: skip
    parser.add_argument("--checkpoint-every", type=int, default=25_000, help="steps between checkpoints (default: %(default)s)")
    parser.add_argument("--max-wall", type=float, default=3600.0, help="wall-clock cap per run, seconds (default: %(default)s)")
    parser.add_argument("--out", type=Path, default=RESULTS, help="results folder (default: benchmarks/results/efficacy)")
    parser.add_argument("--quick", action="store_true", help="1,024 steps on tiny nets, evaluated every 512, a 0.5 s GIF (for tests; --steps and --eval-every still apply)")
    parser.add_argument("--backend", choices=("local", "ray"), default="local",
                        help="where runs go: local processes or Ray tasks at RAY_ADDRESS (default: %(default)s)")  # fmt: skip
    parser.add_argument("--workers", type=int, default=1, help="runs at a time, local backend (default: %(default)s)")
    parser.add_argument("--cpus-per-run", type=float, default=1.0, help="CPUs Ray reserves per run (default: %(default)s)")
    return parser


def parse_arguments(argv: list[str] | None = None) -> argparse.Namespace:
    """The command line, with ``--quick``'s small settings applied."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.algo is None:
        try:
            args.algo = "sac" if get_recipe(args.recipe).off_policy is not None else "ppo"
        except ValueError as exc:
            parser.error(f"--recipe: {exc}")
    if args.quick:
        if args.steps == parser.get_default("steps"):  # --quick's length unless --steps says otherwise
            args.steps = 1024
        if args.eval_every == parser.get_default("eval_every"):
            args.eval_every = 512
        args.eval_episodes = 2
        if args.gif_seconds == parser.get_default("gif_seconds"):
            args.gif_seconds = 0.5
        args.seeds, args.n_envs, args.n_steps = args.seeds[:1], 1, 512
        args.hidden = args.hidden or [32, 32]
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse_arguments(argv)
    for name, value in (("--steps", args.steps), ("--eval-every", args.eval_every), ("--eval-episodes", args.eval_episodes),
                        ("--workers", args.workers)):  # fmt: skip
        if value < 1:
            print(f"efficacy.py: {name}: expected a positive number, got {value}", file=sys.stderr)
            return 2
    if args.sac is not None and args.algo != "sac":
        print("efficacy.py: --sac: only with --algo sac", file=sys.stderr)
        return 2
    from sb3_tempo.recipes import OffPolicySettings

    known = [field.name for field in dataclasses.fields(OffPolicySettings)]  # the algorithm itself and its policy_kwargs too
    unknown = sorted(set(args.sac or {}) - set(known))
    if unknown:
        print(f"efficacy.py: --sac: unknown setting(s) {', '.join(unknown)}; expected some of {', '.join(known)}", file=sys.stderr)
        return 2
    if args.rescore is not None and args.algo != "sac":
        print("efficacy.py: --rescore: only with --algo sac (on-policy rollouts are scored with the current discriminator already)", file=sys.stderr)
        return 2
    if args.algo == "ppo" and get_recipe(args.recipe).ppo is None:
        print(f"efficacy.py: --algo ppo: recipe {args.recipe} is off-policy; pick a PPO recipe (practical, paper)", file=sys.stderr)
        return 2
    if args.algo == "sac" and args.env_backend == "warp":
        print("efficacy.py: --algo sac: the CPU env only (the warp env's device path is on-policy)", file=sys.stderr)
        return 2
    if args.fork_from is not None and args.checkpoint_dir is None:
        print("efficacy.py: --fork-from: only with --checkpoint-dir (where the fork keeps its own checkpoints)", file=sys.stderr)
        return 2
    if args.device is not None and args.env_backend != "warp":
        print("efficacy.py: --device: only with --env-backend warp (the CPU env trains on the CPU)", file=sys.stderr)
        return 2
    if args.env_backend == "warp" and importlib.util.find_spec("mujoco_warp") is None:
        print('efficacy.py: --env-backend warp: mujoco-warp is not installed (pip install -e ".[gpu]")', file=sys.stderr)
        return 2
    from sb3_tempo.character import CHARACTERS

    if args.character not in CHARACTERS:
        print(f"efficacy.py: --character: expected one of {', '.join(CHARACTERS)}, got {args.character!r}", file=sys.stderr)
        return 2
    if not args.cpus_per_run > 0:
        print(f"efficacy.py: --cpus-per-run: expected a positive number, got {args.cpus_per_run}", file=sys.stderr)
        return 2
    command = shlex.join(["python", "benchmarks/efficacy.py", *(argv if argv is not None else sys.argv[1:])])
    args.out.mkdir(parents=True, exist_ok=True)
    try:
        results, failed = run_all(args)
    except (ImportError, ConnectionError) as exc:
        print(f"efficacy.py: {exc}", file=sys.stderr)
        return 2
    if not results:
        print(f"efficacy.py: every run failed ({len(failed)})", file=sys.stderr)
        return 1
    summary = summarize(results)
    write_json(args.out / "summary.json", {"command": command, "motion": args.motion, "character": args.character, "recipe": args.recipe, "configs": summary})
    write_table(summary, args.out / "table.md", command)
    plot_curves(results, args.out / "curves.png", f"{command} ({args.motion})")
    keep_best(results, args.out, args.gif_seconds)
    print(json.dumps(strict_json(summary), indent=1))
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
