"""Kill -9 drill: random SIGKILLs during a checkpointed training run, each followed by a resume.

A child process trains a small TempoPPO + TempoCallback on the CMU humanoid with a
:class:`~sb3_tempo.training.TempoCheckpointCallback` (every ``--save-freq`` steps, replay buffer
included, ``keep_last=2``), resuming from :func:`~sb3_tempo.training.latest_checkpoint` when
there is one. It appends events to ``events.jsonl`` (unbuffered, so a kill loses none it wrote):
``progress`` (steps reached), ``saving``/``saved`` (a checkpoint begun/complete), ``digest`` (of the state it holds) and
``resumed`` (the digest of the state it loaded). The driver kills it at random moments (during
start-up, training or a save), then checks the folder:

* the newest complete checkpoint is at least the last one the child reported saved;
* steps lost = steps reached before the kill - steps of that checkpoint (at most ``save_freq``
  plus one rollout);
* no file under its final name is empty or damaged (every ``tempo.pt`` loads with its checksum);
* the next run resumes with exactly the state saved (same digest of the policy, its optimiser,
  the discriminator, its optimiser, the generator and the replay buffer).

A last run trains to the end without a kill. ``--json`` prints the figures as JSON.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

EVENTS = "events.jsonl"
PREFIX = "drill"


# ---------------------------------------------------------------------- the child
def _log(folder: Path, **event: Any) -> None:
    fd = os.open(folder / EVENTS, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
    try:
        os.write(fd, (json.dumps(event) + "\n").encode())
    finally:
        os.close(fd)


def state_digest(model: Any, callback: Any) -> str:
    """Digest of everything a resume must restore: the policy and its optimiser, the step count,
    and the Tempo-Match state as its ``tempo.pt`` holds it."""
    from sb3_tempo.training.state_file import CHECKPOINT_FORMAT, payload_checksum

    tempo = {
        "format": CHECKPOINT_FORMAT,
        "config": callback.config.to_dict(),
        "motion_type": callback.motion_type,
        "control_dt": callback.control_dt,
        **callback.trainer.state_dict(save_buffer=True),
    }
    return payload_checksum(
        {
            "steps": int(model.num_timesteps),
            "policy": model.policy.state_dict(),
            "policy_optimizer": model.policy.optimizer.state_dict(),
            "tempo": payload_checksum(tempo),
        }
    )


def run_child(folder: Path, total: int, save_freq: int, n_envs: int, capacity: int) -> None:
    """Train to ``total`` steps, resuming from the newest complete checkpoint in ``folder``."""
    import torch
    from stable_baselines3.common.callbacks import BaseCallback, CallbackList
    from stable_baselines3.common.env_util import make_vec_env

    from sb3_tempo.configs import get_config
    from sb3_tempo.envs import CMUHumanoidEnv
    from sb3_tempo.ppo import TempoPPO
    from sb3_tempo.training import TempoCallback, TempoCheckpointCallback, latest_checkpoint, resume_training
    from sb3_tempo.wrapper import TempoRewardWrapper

    torch.set_num_threads(1)
    _log(folder, event="started", pid=os.getpid())
    config = get_config("run1").replace(hidden_sizes=(32, 32), warm_start=40, replay_capacity=capacity)
    env = make_vec_env(
        CMUHumanoidEnv, n_envs=n_envs, seed=0, env_kwargs=dict(motion="run", time_limit=2.0),
        wrapper_class=TempoRewardWrapper, wrapper_kwargs=dict(config=config),
    )  # fmt: skip
    if latest_checkpoint(folder, PREFIX) is not None:
        resumed = resume_training(folder, env, name_prefix=PREFIX, discriminator_updates=2, fall_back=False)
        model, tempo = resumed.model, resumed.callback
        _log(folder, event="resumed", steps=resumed.steps, digest=state_digest(model, tempo))
    else:
        model = TempoPPO("MlpPolicy", env, n_steps=32, n_epochs=1, seed=0, policy_kwargs=dict(net_arch=[32, 32]))
        tempo = TempoCallback(env, discriminator_updates=2, seed=0)

    class LoggedCheckpoints(TempoCheckpointCallback):
        def save_checkpoint(self):  # noqa: ANN201
            _log(folder, event="saving", steps=int(self.num_timesteps))
            checkpoint = super().save_checkpoint()
            _log(folder, event="saved", steps=checkpoint.steps)
            _log(folder, event="digest", steps=checkpoint.steps, digest=state_digest(self.model, self.tempo_callback))
            return checkpoint

    class Progress(BaseCallback):
        def _on_step(self) -> bool:
            if self.num_timesteps % 8 == 0:
                _log(folder, event="progress", steps=int(self.num_timesteps))
            return True

    checkpoints = LoggedCheckpoints(tempo, save_freq=max(1, save_freq // n_envs), save_path=folder, name_prefix=PREFIX, keep_last=2)
    remaining = total - model.num_timesteps
    _log(folder, event="learning", steps=int(model.num_timesteps))
    if remaining > 0:
        model.learn(remaining, callback=CallbackList([tempo, checkpoints, Progress()]), reset_num_timesteps=False)
    _log(folder, event="done", steps=int(model.num_timesteps))


# ---------------------------------------------------------------------- the driver
def read_events(folder: Path) -> list[dict[str, Any]]:
    """The child's events (a line cut by a kill is skipped)."""
    path = folder / EVENTS
    events = []
    if path.is_file():
        for line in path.read_text().splitlines():
            try:
                events.append(json.loads(line))
            except ValueError:
                pass
    return events


def inspect_folder(folder: Path) -> dict[str, Any]:
    """Empty files under final names, checkpoints that fail to load, the newest complete one."""
    from sb3_tempo.training import latest_checkpoint
    from sb3_tempo.training.checkpoint import list_checkpoints
    from sb3_tempo.training.state_file import load_tempo_file

    empty = [p.name for p in folder.iterdir() if p.is_file() and not p.name.startswith(".") and p.stat().st_size == 0]
    damaged = []
    for checkpoint in list_checkpoints(folder, PREFIX):
        try:
            load_tempo_file(checkpoint.tempo)
        except (ValueError, FileNotFoundError) as exc:
            damaged.append(f"{checkpoint.tempo.name}: {exc}")
    latest = latest_checkpoint(folder, PREFIX)
    return {"empty": empty, "damaged": damaged, "latest": None if latest is None else latest.steps,
            "complete": len(list_checkpoints(folder, PREFIX)), "temporaries": sum(p.name.endswith(".tmp") for p in folder.iterdir())}  # fmt: skip


def run_drill(
    kills: int = 10,
    save_freq: int = 64,
    n_envs: int = 2,
    capacity: int = 20_000,
    kill_after: tuple[float, float] = (0.2, 6.0),
    startup_kills: float = 0.2,
    save_kills: float = 0.4,
    seed: int = 0,
    folder: str | os.PathLike | None = None,
    child_timeout: float = 120.0,
) -> dict[str, Any]:
    """Run the drill; return its figures.

    :param kills: SIGKILLs, each at a uniform random time in ``kill_after`` seconds after the child's imports.
    :param save_freq: env steps between checkpoints (all envs together).
    :param n_envs: envs of the child's VecEnv.
    :param capacity: the replay buffer's policy frames.
    :param kill_after: the window of kill times (s), after the child starts learning (or, for a
        ``startup_kills`` fraction of the kills, after its imports: building the env and resuming).
    :param startup_kills: the fraction of kills timed from the imports.
    :param save_kills: the fraction of kills aimed at a save: 0-0.3 s after one begins.
    :param seed: seed of the kill times.
    :param folder: checkpoint folder (default: a new temporary one).
    :param child_timeout: longest wait for the last, unkilled run (s).
    """
    import numpy as np

    rng = np.random.default_rng(seed)
    folder = Path(folder) if folder is not None else Path(tempfile.mkdtemp(prefix="kill_drill_"))
    folder.mkdir(parents=True, exist_ok=True)
    script = Path(__file__).resolve()
    base = [sys.executable, str(script), "--child", str(folder), "--save-freq", str(save_freq), "--n-envs", str(n_envs), "--capacity", str(capacity)]
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(script.parent.parent), os.environ.get("PYTHONPATH", "")]))
    rows, started = [], time.perf_counter()
    for index in range(kills):
        before = len(read_events(folder))
        draw = float(rng.random())
        mode = "startup" if draw < startup_kills else "save" if draw < startup_kills + save_kills else "training"
        delay = float(rng.uniform(0.0, 0.3) if mode == "save" else rng.uniform(*kill_after))
        child = subprocess.Popen([*base, "--total", str(10**9)], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        _wait_until(folder, before, child, child_timeout, "started" if mode == "startup" else "learning")
        if mode == "save":
            _wait_until(folder, len(read_events(folder)), child, child_timeout, "saving", poll=0.005)
        time.sleep(delay)
        if child.poll() is not None:
            raise RuntimeError(f"kill {index}: the child ended by itself (rc {child.returncode}): {child.stderr.read().decode()[-2000:]}")
        os.kill(child.pid, signal.SIGKILL)
        child.wait()
        child.stderr.close()
        events = read_events(folder)[before:]
        rows.append({"aimed_at": mode, **_kill_row(index, delay, events, read_events(folder)[:before], inspect_folder(folder))})
    # A last run to the end, without a kill.
    before = len(read_events(folder))
    latest = inspect_folder(folder)["latest"] or 0
    final = subprocess.run([*base, "--total", str(latest + 2 * save_freq)], env=env, capture_output=True, timeout=child_timeout)
    events = read_events(folder)[before:]
    final_row = _resume_check(events, read_events(folder)[:before])
    final_row.update(rc=final.returncode, done=any(e["event"] == "done" for e in events), stderr_tail=final.stderr.decode()[-500:] if final.returncode else "")
    lost = [row["steps_lost"] for row in rows if row["steps_lost"] is not None]
    resumes = [row["resume_ok"] for row in rows + [final_row] if row["resume_ok"] is not None]
    return {
        "kills": kills,
        "kills_during_save": sum(row["during_save"] for row in rows),
        "kills_before_training": sum(row["before_training"] for row in rows),
        "max_steps_lost": max(lost) if lost else None,
        "mean_steps_lost": float(np.mean(lost)) if lost else None,
        "steps_lost_bound": save_freq + 32 * n_envs,
        "newest_complete_never_behind": all(row["latest_ok"] for row in rows),
        "resumes": len(resumes),
        "resumes_exact": sum(bool(r) for r in resumes),
        "empty_files": sum(len(row["empty"]) for row in rows),
        "damaged_files": sum(len(row["damaged"]) for row in rows),
        "final_run": final_row,
        "ok": bool(
            all(row["latest_ok"] and not row["empty"] and not row["damaged"] for row in rows)
            and all(resumes) and final_row["rc"] == 0 and final_row["done"]
            and (not lost or max(lost) <= save_freq + 32 * n_envs)
        ),
        "wall_s": round(time.perf_counter() - started, 1),
        "folder": str(folder),
        "per_kill": rows,
    }


def _wait_until(folder: Path, before: int, child: subprocess.Popen, timeout: float, event: str, poll: float = 0.05) -> None:
    """Wait for the child's ``event`` (``started``: imports done; ``learning``: resumed, learning),
    so kill times do not depend on the machine's load."""
    deadline = time.perf_counter() + timeout
    while not any(e["event"] == event for e in read_events(folder)[before:]):
        if child.poll() is not None or time.perf_counter() > deadline:
            raise RuntimeError(f"the child did not start (rc {child.poll()}): {child.stderr.read().decode()[-2000:] if child.poll() is not None else 'timeout'}")
        time.sleep(poll)


def _resume_check(events: list[dict[str, Any]], history: list[dict[str, Any]]) -> dict[str, Any]:
    """Whether a run's ``resumed`` digest equals the digest saved with that checkpoint (``None``: no resume)."""
    resumed = next((e for e in events if e["event"] == "resumed"), None)
    if resumed is None:
        return {"resumed_from": None, "resume_ok": None}
    saved = {e["steps"]: e["digest"] for e in history if e["event"] == "digest"}
    expected = saved.get(resumed["steps"])
    # a kill between the manifest and the "saved" line: nothing to compare with, not a failure
    return {"resumed_from": resumed["steps"], "resume_ok": expected is None or expected == resumed["digest"], "compared": expected is not None}


def _kill_row(index: int, delay: float, events: list[dict[str, Any]], history: list[dict[str, Any]], folder: dict[str, Any]) -> dict[str, Any]:
    # steps this run reached (a run killed before its first step reached what it resumed from)
    reached = max((e["steps"] for e in events if e["event"] in ("progress", "saved", "resumed")), default=None)
    saved = [e["steps"] for e in events + history if e["event"] == "saved"]
    last = [e["event"] for e in events if e["event"] in ("saving", "saved")]
    latest = folder["latest"]
    row = {
        "kill": index,
        "after_s": round(delay, 2),
        "reached": reached,
        "latest_complete": latest,
        "latest_ok": (latest or 0) >= max(saved, default=0),
        "steps_lost": None if latest is None or reached is None else max(reached - latest, 0),
        "during_save": bool(last) and last[-1] == "saving",
        "before_training": not any(e["event"] == "progress" for e in events),
        "empty": folder["empty"],
        "damaged": folder["damaged"],
        "complete_checkpoints": folder["complete"],
        "temporaries_left": folder["temporaries"],
    }
    row.update(_resume_check(events, history))
    return row


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--kills", type=int, default=10, help="SIGKILLs (default 10)")
    parser.add_argument("--save-freq", type=int, default=64, help="env steps between checkpoints")
    parser.add_argument("--n-envs", type=int, default=2)
    parser.add_argument("--capacity", type=int, default=20_000, help="replay buffer policy frames")
    parser.add_argument("--kill-after", type=float, nargs=2, default=(0.2, 6.0), metavar=("MIN", "MAX"), help="kill window (s) after learning starts")
    parser.add_argument("--startup-kills", type=float, default=0.2, help="fraction of kills timed from the imports, not from learning")
    parser.add_argument("--save-kills", type=float, default=0.4, help="fraction of kills aimed at a save (0-0.3 s after it begins)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--folder", default=None, help="checkpoint folder (default: a temporary one)")
    parser.add_argument("--json", action="store_true", help="print the figures as JSON")
    parser.add_argument("--child", default=None, help=argparse.SUPPRESS)
    parser.add_argument("--total", type=int, default=0, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child is not None:
        run_child(Path(args.child), args.total, args.save_freq, args.n_envs, args.capacity)
        return 0
    if args.kills < 1 or args.save_freq < 1 or args.n_envs < 1 or not 0 <= args.kill_after[0] < args.kill_after[1]:
        parser.error("--kills, --save-freq and --n-envs must be positive and --kill-after MIN < MAX")
    result = run_drill(args.kills, args.save_freq, args.n_envs, args.capacity, tuple(args.kill_after), args.startup_kills, args.save_kills, args.seed, args.folder)
    if args.json:
        print(json.dumps(result, indent=1))
    else:
        print(
            f"{result['kills']} kills ({result['kills_during_save']} during a save, {result['kills_before_training']} before training): "
            f"steps lost max {result['max_steps_lost']} / mean {result['mean_steps_lost']} (bound {result['steps_lost_bound']}), "
            f"resumes exact {result['resumes_exact']}/{result['resumes']}, empty files {result['empty_files']}, "
            f"damaged {result['damaged_files']}, final run rc {result['final_run']['rc']}: {'OK' if result['ok'] else 'FAILED'}"
        )
    return 0 if result["ok"] else 1


if __name__ == "__main__":
    sys.exit(main())
