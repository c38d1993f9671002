"""Small helpers shared by test modules in several folders (import with ``from helpers import ...``)."""

from __future__ import annotations

import importlib.util
from pathlib import Path
from types import ModuleType

REPO_ROOT = Path(__file__).resolve().parent.parent


def require_mujoco_warp() -> None:
    """Skip the calling test module where mujoco-warp is not installed, without importing it:
    a module-level ``importorskip`` would import it (seconds) while every test process collects."""
    import pytest

    if importlib.util.find_spec("mujoco_warp") is None:
        pytest.skip('mujoco-warp is not installed (pip install -e ".[gpu]")', allow_module_level=True)


def load_benchmark(name: str) -> ModuleType:
    """Import ``benchmarks/<name>.py`` as a module (the benchmarks folder is not a package).

    :param name: the script's name without ``.py``, e.g. ``"retarget_quality"``.
    """
    path = REPO_ROOT / "benchmarks" / f"{name}.py"
    spec = importlib.util.spec_from_file_location(f"benchmark_{name}", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


# ---------------------------------------------------------------- discriminator training (tests/discriminators/)
def train_discriminator(disc, make_ref, make_policy, steps: int, seed: int = 0, lr: float = 1e-3) -> list[dict]:
    """Train ``disc`` for ``steps`` Adam updates on fresh batches; return each update's loss statistics.

    ``make_ref(rng)`` / ``make_policy(rng)`` return windows ``(B, >= max_window, state_size)``, or
    ``(windows, clip_indices)`` for a routed discriminator. Each step fits the normalisers on
    both batches together, steps the optimiser and invalidates the scoring cache, as the
    :class:`~sb3_tempo.discriminators.Discriminator` contract asks of whoever steps it.
    """
    import numpy as np
    import torch

    def split(batch):
        return batch if isinstance(batch, tuple) else (batch, None)

    rng = np.random.default_rng(seed)
    torch.manual_seed(seed)
    optimizer = torch.optim.Adam(disc.parameters(), lr=lr)
    history = []
    for _ in range(steps):
        (ref, ref_clips), (pol, pol_clips) = split(make_ref(rng)), split(make_policy(rng))
        clips = None if ref_clips is None else np.concatenate([ref_clips, pol_clips])
        disc.update_normalizers(np.concatenate([ref, pol]), clips)
        loss, stats = disc.loss(ref, pol, ref_clips, pol_clips)
        assert torch.isfinite(loss)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        disc.invalidate_scoring_cache()
        history.append(stats)
    return history


def mean_stat(history: list[dict], key: str, last: int = 20) -> float:
    """The mean of ``key`` over the last ``last`` rows of a :func:`train_discriminator` history."""
    return sum(row[key] for row in history[-last:]) / len(history[-last:])


# ---------------------------------------------------------------- training layer (tests/training/, tests/test_wrapper.py, examples)
#: Tiny policy and discriminator nets keep the training tests fast.
POLICY = dict(net_arch=[32, 32])
SMALL_NETS = (32, 32)


def synthetic_clip(motion_type: str = "run", frames: int = 25, fps: float = 30.0, speed: float = 3.0, loop: bool = True):
    """A clip of the CMU humanoid's default pose moving forward with swinging hinges (looping by default)."""
    import numpy as np

    from sb3_tempo.character import CMU_HUMANOID
    from sb3_tempo.humanoid import make_model
    from sb3_tempo.motion import MotionClip

    q0 = make_model().qpos0.copy()
    q0[2] = 1.0
    t = np.arange(frames) / fps
    duration = frames / fps if loop else (frames - 1) / fps
    qpos = np.repeat(q0[None], frames, axis=0)
    qpos[:, 0] = speed * t
    qpos[:, 7:] += 0.3 * np.sin(2 * np.pi * t / duration)[:, None]
    qvel = np.zeros((frames, CMU_HUMANOID.nv))
    qvel[:, 0] = speed
    qvel[:, 6:] = 0.3 * 2 * np.pi / duration * np.cos(2 * np.pi * t / duration)[:, None]
    offset = np.array([speed * duration, 0.0, 0.0])
    return MotionClip(qpos, qvel, fps, loop=loop, cycle_offset=offset, motion_type=motion_type, source="synthetic")


def reference_clip(motion: str = "run"):
    """The packaged clip when it exists, else a synthetic clip of the same motion type."""
    from sb3_tempo.motion import load_motion

    try:
        return load_motion(motion)
    except FileNotFoundError:
        return synthetic_clip(motion)


def small(config, **changes):
    """A configuration (name or TempoConfig) with small discriminator nets and a 40-frame warm start."""
    from sb3_tempo.configs import get_config

    changes.setdefault("warm_start", 40)
    changes.setdefault("hidden_sizes", SMALL_NETS)
    return get_config(config).replace(**changes)


def make_env(config="run1", clip=None, time_limit: float = 2.0, **wrapper_kwargs):
    """A TempoRewardWrapper around the CMU humanoid on ``clip`` (default: the run clip); a config
    name gets :func:`small` nets."""
    from sb3_tempo.envs import CMUHumanoidEnv
    from sb3_tempo.wrapper import TempoRewardWrapper

    cfg = small(config) if isinstance(config, str) else config
    env = CMUHumanoidEnv(clip if clip is not None else reference_clip("run"), time_limit=time_limit)
    return TempoRewardWrapper(env, cfg, **wrapper_kwargs)


def vec_env(
    config="run1", n_envs: int = 2, time_limit: float = 2.0, motion=None, vec_env_cls=None, wrapper_kwargs=None, env_kwargs=None, **kwargs
):
    """``make_vec_env`` of wrapped CMU humanoids (DummyVecEnv by default); ``motion``: a clip,
    a name or a list of clips/names (several clips), default the run clip; ``env_kwargs`` /
    ``wrapper_kwargs`` add to the env's / wrapper's arguments."""
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import DummyVecEnv

    from sb3_tempo.envs import CMUHumanoidEnv
    from sb3_tempo.wrapper import TempoRewardWrapper

    cfg = small(config) if isinstance(config, str) else config
    return make_vec_env(
        CMUHumanoidEnv,
        n_envs=n_envs,
        seed=0,
        env_kwargs=dict(motion=reference_clip("run") if motion is None else motion, time_limit=time_limit, **(env_kwargs or {})),
        wrapper_class=TempoRewardWrapper,
        wrapper_kwargs=dict(config=cfg, **(wrapper_kwargs or {})),
        vec_env_cls=vec_env_cls or DummyVecEnv,
        **kwargs,
    )


def ppo(env, n_steps: int = 32, **kwargs):
    """A small TempoPPO (one epoch, :data:`POLICY` nets, seed 0)."""
    from sb3_tempo.ppo import TempoPPO

    kwargs.setdefault("policy_kwargs", POLICY)
    return TempoPPO("MlpPolicy", env, n_steps=n_steps, n_epochs=1, seed=0, **kwargs)


def saved_walk_run(folder: Path) -> Path:
    """A run folder (``save_run``) of a barely trained policy on the walk clip, actions centred
    on the clip's mean pose: it falls at once. One torch thread."""
    import torch

    from sb3_tempo.runs import save_run
    from sb3_tempo.training import TempoCallback

    torch.set_num_threads(1)
    env_kwargs = {"action_center": "clip_mean"}
    env = vec_env("run1", n_envs=1, env_kwargs=env_kwargs, motion="walk")
    model = ppo(env, n_steps=32)
    callback = TempoCallback(env, discriminator_updates=1, seed=0)
    model.learn(32, callback=callback)
    return save_run(folder, model, callback, metadata={"env_kwargs": env_kwargs})


def contains_module(value, seen: set | None = None) -> bool:
    """Whether ``value`` is or holds (in attributes, dicts, lists, tuples, sets) a ``torch.nn.Module``."""
    import torch

    seen = set() if seen is None else seen
    if id(value) in seen or isinstance(value, (str, bytes, int, float, bool, type(None))):
        return False
    seen.add(id(value))
    if isinstance(value, torch.nn.Module):
        return True
    if isinstance(value, dict):
        return any(contains_module(v, seen) for v in value.values())
    if isinstance(value, (list, tuple, set, frozenset)):
        return any(contains_module(v, seen) for v in value)
    attributes = getattr(value, "__dict__", None)
    return isinstance(attributes, dict) and type(value).__module__.startswith("sb3_tempo") and contains_module(attributes, seen)


def episode_frame(env, reset_info: dict) -> tuple[float, float]:
    """A CMUHumanoidEnv's reset clip time and heading turn, from the public API (ref_time, reference_state),
    so that a batched env's ``reset_worlds`` can start the same episode."""
    import numpy as np

    from sb3_tempo.rotations import quat_conjugate, quat_multiply

    start = float(reset_info["ref_time"])
    frame = quat_multiply(env.reference_state(0.0)[0][3:7], quat_conjugate(env.motion_clip.qpos_at(start)[3:7]))
    return start, float(2.0 * np.arctan2(frame[3], frame[0]))


# ---------------------------------------------------------------- batched envs against CMUHumanoidEnv (tests/envs/)
def lockstep(venv, envs, steps: int = 40, noise: float = 0.1, seed: int = 0):
    """Step a batched env and one single env per world with the same actions (each single env's
    reference action plus Gaussian ``noise``) until each single env's first episode ends.

    Yields ``(step, index, batched, single)`` for every world still in its first episode:
    ``batched`` is the world's ``(obs, reward, done, info)`` row of the VecEnv step (``obs`` is
    its ``terminal_observation`` where the step ended the episode), ``single`` the env's
    ``(obs, reward, terminated, truncated, info)``. Returns (as the generator's value) each world's
    ``(step, terminated, truncated)`` of its first episode end, or ``None``.
    """
    import numpy as np

    rng = np.random.default_rng(seed)
    ended = [None] * len(envs)
    for step in range(1, steps + 1):
        actions = np.stack([env.reference_action() for env in envs]) + rng.normal(0.0, noise, (len(envs), 56)).astype(np.float32)
        obs, rewards, dones, infos = venv.step(actions)
        for index, env in enumerate(envs):
            if ended[index] is not None:
                continue
            single = env.step(actions[index])
            batched_obs = infos[index].get("terminal_observation", obs[index])
            yield step, index, (batched_obs, rewards[index], bool(dones[index]), infos[index]), single
            if dones[index]:
                ended[index] = (step, single[2], single[3])
    return ended


def run_lockstep(venv, envs, check, **kwargs) -> list:
    """Run :func:`lockstep`, calling ``check(step, index, batched, single)`` on each row and
    asserting SB3's done and ``TimeLimit.truncated`` against the single env's; return the episode ends."""
    rows = lockstep(venv, envs, **kwargs)
    while True:
        try:
            step, index, batched, single = next(rows)
        except StopIteration as stop:
            return stop.value
        check(step, index, batched, single)
        _, _, done, info = batched
        terminated, truncated = single[2], single[3]
        assert done == (terminated or truncated), f"step {step} env {index}: done={done}, {terminated=} {truncated=}"
        if done:
            assert info["TimeLimit.truncated"] == (truncated and not terminated)


# ---------------------------------------------------------------- running documented programs (tests/test_readme.py)
#: The process that forks each program: the heavy third-party imports done once (sb3_tempo itself
#: is imported by each program, as in a fresh interpreter), then one fork per request read from stdin.
_PRELOADED = r"""
import atexit, json, os, runpy, sys, traceback
import numpy, torch, gymnasium, mujoco, dm_control.mjcf, stable_baselines3, matplotlib.pyplot, imageio  # noqa: F401
# torch's optimizers import torch._dynamo on first construction (~2 s): once here, not in every
# program (the humanoid's XML comes from sb3_tempo.cache, without dm_control's locomotion package)
import torch._dynamo  # noqa: F401
print(json.dumps({"ready": True}), flush=True)
for line in sys.stdin:
    request = json.loads(line)
    pid = os.fork()
    if pid == 0:
        code = 1
        try:
            os.chdir(request["cwd"])
            os.dup2(os.open(os.devnull, os.O_RDONLY), 0)
            os.dup2(os.open(request["stdout"], os.O_WRONLY | os.O_CREAT | os.O_TRUNC), 1)
            os.dup2(os.open(request["stderr"], os.O_WRONLY | os.O_CREAT | os.O_TRUNC), 2)
            argv = request["argv"]
            if argv[0] == "-m":  # python -m MODULE ARGS: the current folder first on the path
                sys.argv, sys.path[0] = [argv[1], *argv[2:]], os.getcwd()
                runpy.run_module(argv[1], run_name="__main__", alter_sys=True)
            else:  # python SCRIPT ARGS: the script's folder first on the path
                sys.argv, sys.path[0] = list(argv), os.path.dirname(os.path.abspath(argv[0]))
                runpy.run_path(argv[0], run_name="__main__")
            code = 0
        except SystemExit as stop:
            code = stop.code if isinstance(stop.code, int) else (0 if stop.code is None else 1)
            if not isinstance(stop.code, (int, type(None))):
                print(stop.code, file=sys.stderr)
        except BaseException:
            traceback.print_exc()
        finally:
            try:
                atexit._run_exitfuncs()
            finally:
                sys.stdout.flush()
                sys.stderr.flush()
                os._exit(code)
    _, status = os.waitpid(pid, 0)
    print(json.dumps({"returncode": os.waitstatus_to_exitcode(status)}), flush=True)
"""


class PreloadedPython:
    """Run Python programs (``python SCRIPT ...`` or ``python -m MODULE ...``) each in its own
    process, forked from one interpreter that has imported torch, SB3, MuJoCo and dm_control
    once: what each program does is as in a fresh interpreter (its own namespace, imports,
    ``__main__``, exit code), minus those imports' seconds.

    :param env: the environment of every program (set before the imports).
    """

    def __init__(self, env: dict[str, str]) -> None:
        import json
        import subprocess
        import sys

        self._json = json
        self._process = subprocess.Popen([sys.executable, "-c", _PRELOADED], stdin=subprocess.PIPE, stdout=subprocess.PIPE, env=env, text=True)
        assert json.loads(self._process.stdout.readline()) == {"ready": True}

    def run(self, argv: list[str], cwd: Path, timeout: float = 600.0):
        """Run ``argv`` (without the interpreter: ``[script, *args]`` or ``["-m", module, *args]``)
        in ``cwd``; return a ``subprocess.CompletedProcess`` with its exit code and output."""
        import select
        import subprocess
        import tempfile

        with tempfile.TemporaryDirectory() as logs:
            out, err = Path(logs) / "stdout", Path(logs) / "stderr"
            request = {"argv": [str(a) for a in argv], "cwd": str(cwd), "stdout": str(out), "stderr": str(err)}
            self._process.stdin.write(self._json.dumps(request) + "\n")
            self._process.stdin.flush()
            ready, _, _ = select.select([self._process.stdout], [], [], timeout)
            if not ready:
                self.close()
                raise subprocess.TimeoutExpired(argv, timeout)
            returncode = self._json.loads(self._process.stdout.readline())["returncode"]
            return subprocess.CompletedProcess(argv, returncode, out.read_text(), err.read_text())

    def close(self) -> None:
        """End the forking interpreter."""
        if self._process.poll() is None:
            self._process.stdin.close()
            try:
                self._process.wait(timeout=30)
            except Exception:
                self._process.kill()
