"""The device path of :class:`~sb3_tempo.training.TempoCallback` for a
:class:`~sb3_tempo.envs.TempoWarpRecorder`: recording, scoring and the replay buffer's writes on
the env's device, with no per-env info dicts in the step loop.

Each step :class:`DeviceRolloutRecorder` takes the recorder's
:class:`~sb3_tempo.envs.warp_tempo.WarpStepBatch` (device tensors), writes the episode starts
and the step's frames into a :class:`~sb3_tempo.training.device_replay.DeviceReplayBuffer` in
two batched calls, and keeps the step's tensors. It lays every env's frames out as
:class:`~sb3_tempo.training.recorder.RolloutRecorder` does (the last ``max_window`` frames
before the rollout, then per step the history of an episode that began and the state after the
step), all envs one after another in ONE device tensor built by scatter, and scores every window
with ``score_sequence``: in large chunks on a GPU, on the CPU in small ones. On the CPU the
chunks are scored during the rollout, in a thread of their own, as soon as the discriminator's
updates of the last rollout have finished (:meth:`DeviceRolloutRecorder.score_ahead`: the
weights the rollout is scored with are final then); what is left at the rollout's end is scored
side by side by as many threads as step the physics. The same windows, so the same rewards as
the info-dict path, to float rounding. The rewards reach SB3's rollout buffer through
the unchanged :class:`~sb3_tempo.training.relabel.RolloutRelabeler` (one host copy per rollout).

:func:`choose_rollout_recorder` is the callback's one hook: the device path for on-policy
algorithms with batched relabelling on a chain holding a ``TempoWarpRecorder`` (and no
``TempoVecRewardWrapper``), else the info-dict :class:`RolloutRecorder`.
"""

from __future__ import annotations

import sys
from concurrent.futures import Future, ThreadPoolExecutor
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.on_policy_algorithm import OnPolicyAlgorithm
from stable_baselines3.common.vec_env import VecEnv

from sb3_tempo.discriminators import Discriminator
from sb3_tempo.training.device_replay import DeviceReplayBuffer
from sb3_tempo.training.recorder import RolloutRecorder, StepRecord
from sb3_tempo.training.trainer import DiscriminatorTrainer
from sb3_tempo.wrapper import find_vec_reward_wrapper

if TYPE_CHECKING:
    from sb3_tempo.envs.warp_tempo import TempoWarpRecorder

#: Windows per ``score_sequence`` chunk when scoring a rollout on the device path (a GPU).
DEVICE_SCORE_CHUNK = 16384
#: Windows per chunk on the CPU: chunks small enough for the env's physics threads to score
#: them side by side (the threads change no score; a chunk's size at most its last float bit).
CPU_SCORE_CHUNK = 512


class DeviceRolloutRecorder:
    """:class:`RolloutRecorder`'s interface (what the relabeller and the callback read) for the
    steps of a ``TempoWarpRecorder``, kept as device tensors.

    :param source: the ``TempoWarpRecorder`` whose :meth:`last_step_batch` each step reads.
    :param n_envs: number of worlds.
    :param max_window: frames per window (the discriminator's).
    :param state_size: floats per state row.
    :param score_chunk: windows per ``score_sequence`` chunk (default: :data:`CPU_SCORE_CHUNK`
        on the CPU, :data:`DEVICE_SCORE_CHUNK` elsewhere).
    :param score_threads: threads scoring the chunks side by side at the rollout's end, when
        nothing else runs (default: on the CPU, as many as step the env's physics; else 1).
    :param score_ahead: let :meth:`score_ahead` score chunks during the rollout (default: on the CPU).
    """

    def __init__(
        self,
        source: "TempoWarpRecorder",
        n_envs: int,
        max_window: int,
        state_size: int,
        score_chunk: int | None = None,
        score_threads: int | None = None,
        score_ahead: bool | None = None,
    ) -> None:
        self.source = source
        self.n_envs = int(n_envs)
        self.max_window = int(max_window)
        self.device: torch.device = source.base.torch_device
        on_cpu = self.device.type == "cpu"
        self.score_chunk = int(score_chunk or (CPU_SCORE_CHUNK if on_cpu else DEVICE_SCORE_CHUNK))
        if score_threads is None:
            score_threads = int(getattr(source.base, "n_threads", 1)) if on_cpu else 1
        if isinstance(score_threads, bool) or int(score_threads) != score_threads or score_threads < 1:
            raise ValueError(f"score_threads: expected a positive int, got {score_threads!r}")
        self.score_threads = int(score_threads)
        #: Whether :meth:`score_ahead` scores chunks during the rollout (``False``: all at its end).
        self.scores_ahead: bool = on_cpu if score_ahead is None else bool(score_ahead)
        self._ahead_pool: ThreadPoolExecutor | None = None
        #: The chunks scored ahead: ``(first step, stop step, future of the scores)``, in step order.
        self._ahead: list[tuple[int, int, Future]] = []
        #: What the chunks were scored by: ``(trainer, discriminator, dtype, trainer.weights_version)``.
        self._ahead_key: tuple[Any, ...] | None = None
        #: ``(n_envs, max_window, state_size)`` each env's last frames before the current rollout, on the device.
        self.last_history = torch.zeros((self.n_envs, self.max_window, int(state_size)), dtype=torch.float32, device=self.device)
        #: ``(n_envs,)`` the clip of each env's last step (host copy of the last batch's).
        self.clip_indices = np.zeros(self.n_envs, dtype=np.int64)
        self.start_rollout()

    def sync(self, env_index: int, history: np.ndarray | torch.Tensor, clip_index: int = 0) -> None:
        """Set one env's frames before the rollout (the last ``max_window`` rows of ``history``)."""
        rows = torch.as_tensor(history, dtype=torch.float32).to(self.device)[-self.max_window :]
        self.last_history[env_index, : -len(rows)] = rows[0]
        self.last_history[env_index, -len(rows) :] = rows
        self.clip_indices[env_index] = int(clip_index)

    def start_rollout(self) -> None:
        """Forget the previous rollout; its last frames start the new one."""
        self._drop_ahead()
        self._states: list[torch.Tensor] = []
        self._starts: list[torch.Tensor] = []
        self._histories: list[torch.Tensor] = []
        self._clips: list[torch.Tensor] = []
        self._env_rewards: list[torch.Tensor] = []
        self._placeholders: list[np.ndarray] = []
        self._layout: tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor] | None = None

    def add_batch(self, placeholders: np.ndarray, trainer: DiscriminatorTrainer) -> StepRecord:
        """Record the source's last step and write its frames into ``trainer``'s replay buffer
        (made a :class:`DeviceReplayBuffer` if it is not one); return what the metrics read.

        :param placeholders: ``(n_envs,)`` the rewards the envs returned (before SB3 adds a timeout bootstrap).
        :return: a :class:`StepRecord` with host ``env_rewards``, ``clip_indices``, ``pose_errors``,
            NaN ``rewards`` (known after the rollout), the device ``states`` and no ``episode_starts``.
        """
        batch = self.source.last_step_batch()
        histories = batch.histories[:, -self.max_window :]
        replay = device_replay(trainer)
        if len(batch.start_worlds):
            replay.start_episodes(batch.start_worlds, histories, batch.clip_indices[batch.start_worlds])
        replay.add(batch.states)
        self._states.append(batch.states)
        self._starts.append(batch.episode_starts)
        if len(batch.start_worlds):
            self._histories.append(histories)
        self._clips.append(batch.clip_indices)
        self._env_rewards.append(batch.env_rewards)
        self._placeholders.append(np.asarray(placeholders, dtype=np.float32).copy())
        self._layout = None
        host = torch.stack([batch.env_rewards.double(), batch.pose_errors.double(), batch.clip_indices.double()]).cpu().numpy()
        self.clip_indices = host[2].astype(np.int64)
        return StepRecord(
            states=batch.states,
            env_rewards=host[0].astype(np.float32),
            clip_indices=self.clip_indices,
            pose_errors=host[1].astype(np.float32),
            rewards=np.full(self.n_envs, np.nan, dtype=np.float32),
            episode_starts={},
        )

    def end_rollout(self) -> None:
        """Keep each env's last ``max_window`` frames for the next rollout."""
        if self.n_steps == 0:
            return
        frames, _, _, env_ends = self._frames_layout()
        rows = env_ends[:, None] - self.max_window + torch.arange(self.max_window, device=frames.device)
        self.last_history = frames[rows]

    # ------------------------------------------------------------------ what the relabeller reads
    @property
    def state_size(self) -> int:
        """Floats per state row."""
        return self.last_history.shape[2]

    @property
    def n_steps(self) -> int:
        """Steps recorded in the current rollout."""
        return len(self._states)

    def placeholders(self) -> np.ndarray:
        """``(n_steps, n_envs)`` the rewards the envs returned."""
        return np.stack(self._placeholders)

    def env_rewards(self) -> np.ndarray:
        """``(n_steps, n_envs)`` the envs' own rewards (one host copy)."""
        return torch.stack(self._env_rewards).cpu().numpy()

    def score(self, discriminator: Discriminator, dtype: str = "float32", batch_size: int | None = None) -> dict[str, np.ndarray]:
        """Score every window of the rollout, ``score_sequence`` on chunks of the windows (side by
        side in :attr:`score_threads` threads): each output ``(n_steps, n_envs)``. Chunks
        :meth:`score_ahead` scored by the same discriminator, dtype and weights are kept; the rest
        (all, if the weights changed since) are scored now.

        :param batch_size: windows per chunk (default :attr:`score_chunk`).
        """
        pieces = self._take_ahead(discriminator, dtype)
        first = self._ahead[-1][1] if pieces else 0
        if first < self.n_steps:
            frames, ends, clips, _ = self._frames_layout()
            pieces.append(self._score_steps(discriminator, dtype, frames, ends[first:], clips[first:], batch_size, self.score_threads))
        scores = {key: np.concatenate([piece[key] for piece in pieces]) for key in pieces[0]}
        return {key: value.reshape(self.n_steps, self.n_envs) for key, value in scores.items()}

    def score_ahead(self, trainer: DiscriminatorTrainer, dtype: str = "float32") -> int:
        """Start scoring, in a thread of its own, the recorded steps that fill whole chunks and are
        not scored yet, by ``trainer``'s discriminator in its weights now; return how many steps
        were handed over. Call it only while the weights stay as they are until the rollout's
        :meth:`score` (the callback calls it at each step once the last updates have finished);
        a change of the weights (``trainer.weights_version``) makes :meth:`score` score anew.

        :param trainer: the trainer whose discriminator scores the rollout.
        :param dtype: the scoring precision (resolved).
        """
        if not self.scores_ahead:
            return 0
        discriminator = trainer.discriminator
        if not self._ahead_scored_by(discriminator, dtype, trainer):
            self._drop_ahead()
            self._ahead_key = (trainer, discriminator, dtype, trainer.weights_version)
        block = max(1, self.score_chunk // self.n_envs)  # steps per chunk: the end's chunks, where n_envs divides it
        first = self._ahead[-1][1] if self._ahead else 0
        stop = first + (self.n_steps - first) // block * block
        if stop == first:
            return 0
        if self._ahead_pool is None:
            self._ahead_pool = ThreadPoolExecutor(1, thread_name_prefix="sb3-tempo-score-ahead")
        frames, ends, clips = self._prefix_layout(stop)
        for start in range(first, stop, block):
            part = slice(start, start + block)
            future = self._ahead_pool.submit(self._score_steps, discriminator, dtype, frames, ends[part], clips[part], None, 1)
            self._ahead.append((start, start + block, future))
        return stop - first

    def wait_scoring(self) -> None:
        """Stop scoring ahead for now (before anything may change the weights): the chunks not
        started yet are taken back, for :meth:`score` (or a later :meth:`score_ahead`) to score;
        the one being scored is waited for."""
        for index, (_, _, future) in enumerate(self._ahead):
            if future.cancel():  # one worker, in order: the chunks after it have not started either
                for _, _, later in self._ahead[index + 1 :]:
                    later.cancel()
                self._ahead = self._ahead[:index]
                break
        for _, _, future in self._ahead:
            future.exception()

    def _take_ahead(self, discriminator: Discriminator, dtype: str) -> list[dict[str, np.ndarray]]:
        """The scores of the chunks scored ahead, if by ``discriminator`` and ``dtype`` in the weights it has now (else ``[]``, dropped)."""
        if not self._ahead or not self._ahead_scored_by(discriminator, dtype):
            self._drop_ahead()
            return []
        self.wait_scoring()  # the chunks not started are scored with the rest, side by side
        return [future.result() for _, _, future in self._ahead]

    def _ahead_scored_by(self, discriminator: Discriminator, dtype: str, trainer: DiscriminatorTrainer | None = None) -> bool:
        """Whether the chunks scored ahead were scored by ``discriminator`` in ``dtype`` with the weights it has now."""
        if self._ahead_key is None:
            return False
        by_trainer, by_discriminator, by_dtype, version = self._ahead_key
        same_trainer = trainer is None or trainer is by_trainer
        return same_trainer and by_discriminator is discriminator and by_dtype == dtype and by_trainer.weights_version == version

    def _drop_ahead(self) -> None:
        self.wait_scoring()
        self._ahead, self._ahead_key = [], None

    def _score_steps(
        self, discriminator: Discriminator, dtype: str, frames: torch.Tensor, ends: torch.Tensor, clips: torch.Tensor,
        batch_size: int | None, threads: int,
    ) -> dict[str, np.ndarray]:  # fmt: skip
        """Score the windows ending at ``ends`` (``(steps, n_envs)`` rows of ``frames``), step-major, flat."""
        chunk = batch_size or self.score_chunk
        flat_ends, flat_clips = ends.reshape(-1).cpu().numpy(), clips.reshape(-1)

        def score(part: slice) -> dict[str, np.ndarray]:
            return discriminator.score_sequence(frames, flat_ends[part], clip_indices=flat_clips[part], batch_size=chunk, dtype=dtype)

        parts = [slice(start, start + chunk) for start in range(0, len(flat_ends), chunk)]
        if threads > 1 and len(parts) > 1:  # the products release the GIL: chunks side by side
            with ThreadPoolExecutor(min(threads, len(parts)), thread_name_prefix="sb3-tempo-score") as pool:
                pieces = list(pool.map(score, parts))
            return {key: np.concatenate([piece[key] for piece in pieces]) for key in pieces[0]}
        return score(slice(None))

    def sequence(self, env_index: int, start: int = 0, stop: int | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Return one env's frames ``(T, state_size)``, the window ends of rollout steps
        ``start:stop`` and their clip indices (host copies, as :meth:`RolloutRecorder.sequence`)."""
        frames, ends, clips, env_ends = self._frames_layout()
        first = int(env_ends[env_index - 1]) if env_index > 0 else 0
        own = frames[first : int(env_ends[env_index])].cpu().numpy()
        return own, (ends[start:stop, env_index] - first).cpu().numpy(), clips[start:stop, env_index].cpu().numpy()

    def windows(self, env_index: int, start: int = 0, stop: int | None = None) -> np.ndarray:
        """Return the ``(steps, max_window, state_size)`` windows ending at rollout steps ``start:stop`` of one env."""
        frames, ends, _ = self.sequence(env_index, start, stop)
        return frames[ends[:, None] + np.arange(self.max_window)[None, :] - (self.max_window - 1)]

    def _frames_layout(self) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """``(frames (F, S), ends (n_steps, n_envs), clips (n_steps, n_envs), env_ends (n_envs,))``:
        every env's frames one after another, where each step's window ends, and where each env's frames end."""
        if self._layout is None:
            if self.n_steps == 0:
                raise RuntimeError("DeviceRolloutRecorder: no step recorded in this rollout")
            self._layout = self._layout_of(self.n_steps)
        return self._layout

    def _prefix_layout(self, n_steps: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``(frames, ends, clips)`` of the rollout's first ``n_steps`` steps (the windows of those steps, as :meth:`_frames_layout` has them)."""
        frames, ends, clips, _ = self._frames_layout() if n_steps == self.n_steps else self._layout_of(n_steps)
        return frames, ends, clips

    def _layout_of(self, n_steps: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        window, dev = self.max_window, self.device
        states = torch.stack(self._states[:n_steps])  # (T, n, S)
        starts = torch.stack(self._starts[:n_steps])
        rows_per_step = 1 + window * starts.long()  # the state, after the episode's history where one began
        env_rows = window + rows_per_step.sum(0)
        env_ends = torch.cumsum(env_rows, 0)
        env_firsts = env_ends - env_rows
        ends = env_firsts[None, :] + window + torch.cumsum(rows_per_step, 0) - 1
        lags = torch.arange(window, device=dev)
        frames = torch.empty((int(env_ends[-1]), states.shape[2]), dtype=torch.float32, device=dev)
        frames[env_firsts[:, None] + lags] = self.last_history
        frames[ends] = states
        # one batch of histories per step where an episode began: the first steps' are the first batches
        histories = self._histories[: int(starts.any(dim=1).sum())]
        if histories:  # nonzero is step-major, worlds ascending: the order they were appended
            steps, worlds = starts.nonzero(as_tuple=True)
            frames[ends[steps, worlds][:, None] - window + lags] = torch.cat(histories)
        return frames, ends, torch.stack(self._clips[:n_steps]), env_ends


def device_replay(trainer: DiscriminatorTrainer) -> DeviceReplayBuffer:
    """``trainer``'s replay buffer, first made a :class:`DeviceReplayBuffer` on its device (contents copied) if it is not one."""
    if not isinstance(trainer.replay, DeviceReplayBuffer):
        trainer.replay = DeviceReplayBuffer.from_buffer(trainer.replay, trainer.device)
    return trainer.replay


def find_warp_recorder(env: VecEnv | None) -> "TempoWarpRecorder | None":
    """Return the ``TempoWarpRecorder`` in a chain of VecEnv wrappers, or ``None``."""
    module = sys.modules.get("sb3_tempo.envs.warp_tempo")  # not imported: no TempoWarpRecorder exists
    if module is None:
        return None
    current: Any = env
    while isinstance(current, VecEnv):
        if isinstance(current, module.TempoWarpRecorder):
            return current
        current = getattr(current, "venv", None)
    return None


def choose_rollout_recorder(
    model: BaseAlgorithm, recorder: RolloutRecorder | DeviceRolloutRecorder, trainer: DiscriminatorTrainer, batched: bool = True
) -> RolloutRecorder | DeviceRolloutRecorder:
    """The rollout recorder for ``model``'s env chain (see the module docstring).

    On the device path the chain's ``TempoWarpRecorder`` stops writing ``tempo/*`` infos and the
    trainer's replay buffer becomes a :class:`DeviceReplayBuffer`; on the info-dict path it writes them.

    :param recorder: the callback's current recorder (its sizes are kept).
    :param batched: the callback's ``batched`` (whole rollouts relabelled).
    """
    env = model.get_env()
    source = find_warp_recorder(env)
    device_path = source is not None and batched and isinstance(model, OnPolicyAlgorithm) and find_vec_reward_wrapper(env) is None
    if source is not None:
        source.write_infos = not device_path
    if not device_path:
        if isinstance(recorder, RolloutRecorder):
            return recorder
        return RolloutRecorder(recorder.n_envs, recorder.max_window, recorder.state_size)
    device_replay(trainer)
    return DeviceRolloutRecorder(source, recorder.n_envs, recorder.max_window, recorder.state_size)


__all__ = ["DEVICE_SCORE_CHUNK", "DeviceRolloutRecorder", "choose_rollout_recorder", "device_replay", "find_warp_recorder"]
