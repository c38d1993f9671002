"""``DiscriminatorTrainer``: the one owner of the trainable discriminator.

It holds the discriminator, its Adam optimiser, the :class:`PolicyReplayBuffer` of policy
frames, the reference :class:`~sb3_tempo.motion.MotionLibrary` and the sampling generator;
it draws the (reference, policy) batches, runs the updates (in line or in a background
thread) and gives its state for checkpoints. Every window travels with the clip index of its
episode, so discriminators routed by clip and unrouted ones are trained alike.
"""

from __future__ import annotations

import contextlib
import copy
import threading
from typing import Any

import numpy as np
import torch

from sb3_tempo.configs import TempoConfig
from sb3_tempo.discriminators import Discriminator, resolve_score_dtype
from sb3_tempo.motion import MotionLibrary
from sb3_tempo.training.recorder import StepRecord
from sb3_tempo.training.replay_buffer import PolicyReplayBuffer

Batch = tuple[torch.Tensor, torch.Tensor, np.ndarray, np.ndarray]


def fused_adam(module: torch.nn.Module, lr: float) -> torch.optim.Adam:
    """Adam with the fused kernel where torch has it (about 5x faster than the default on CPU for 2x1024 nets)."""
    try:
        return torch.optim.Adam(module.parameters(), lr=lr, fused=True)
    except (RuntimeError, TypeError, ValueError):
        return torch.optim.Adam(module.parameters(), lr=lr)


class DiscriminatorTrainer:
    """Train one discriminator on reference windows against replayed policy windows.

    :param discriminator: the discriminator to train (moved to ``device``).
    :param library: the reference clips; windows are drawn by clip weight, and a routed
        discriminator's clip ``i`` is ``library[i]``.
    :param config: supplies ``disc_lr``, ``disc_batch_size``, ``disc_updates``, ``replay_capacity`` and ``warm_start``.
    :param control_dt: seconds between frames.
    :param n_envs: number of envs writing policy frames.
    :param updates: updates per :meth:`train` (default ``config.disc_updates``).
    :param device: torch device of the discriminator.
    :param seed: seed of the sampling generator (default: random).
    :param verbose: 1 prints when training starts.
    """

    def __init__(
        self,
        discriminator: Discriminator,
        library: MotionLibrary,
        config: TempoConfig,
        control_dt: float,
        n_envs: int,
        updates: int | None = None,
        device: str | torch.device = "cpu",
        seed: int | None = None,
        verbose: int = 0,
    ) -> None:
        updates = config.disc_updates if updates is None else updates
        if isinstance(updates, bool) or int(updates) != updates or updates < 0:
            raise ValueError(f"discriminator_updates: expected a non-negative int, got {updates!r}")
        self.updates = int(updates)
        self.device = torch.device(device)
        self.discriminator: Discriminator = discriminator.to(self.device).eval()
        self.library = library
        self.config = config
        self.control_dt = float(control_dt)
        self.verbose = verbose
        self.optimizer = fused_adam(self.discriminator, config.disc_lr)
        # The scoring caches (bfloat16 copies) follow the weights this optimiser changes.
        self.optimizer.register_step_post_hook(lambda *args, **kwargs: self.discriminator.invalidate_scoring_cache())
        max_window = self.discriminator.max_window
        self.replay = PolicyReplayBuffer(
            capacity=max(config.replay_capacity, max_window * n_envs),
            max_window=max_window,
            n_envs=n_envs,
            warm_start=config.warm_start,
            state_size=self.discriminator.character.state_size,
        )
        self.rng = np.random.default_rng(seed)
        #: Updates run so far (all :meth:`train` calls and background jobs joined).
        self.updates_done = 0
        #: Mean statistics of the last updates (or of one evaluation batch before the warm start).
        self.last_stats: dict[str, float] = {}
        #: Counts the changes of the discriminator's weights and normalisers (each run of updates,
        #: each load): scores taken at one value hold while it stays.
        self.weights_version = 0
        self._job: _BackgroundUpdates | None = None

    # ------------------------------------------------------------------ data
    def record(self, step: StepRecord) -> None:
        """Add one vectorised step's policy frames (and the histories of episodes that began)."""
        for index, history in step.episode_starts.items():
            self.replay.start_episode(index, history, clip_index=int(step.clip_indices[index]))
        self.replay.add(step.states)

    def sample_batch(self, batch_size: int) -> Batch:
        """Draw reference windows (clips by weight) and policy windows, with their clip indices."""
        ref_clips, ref = self.library.sample_windows(batch_size, self.discriminator.max_window, self.control_dt, self.rng)
        policy, policy_clips = self.replay.sample_windows(batch_size, self.rng, return_clip_indices=True)
        return (
            torch.as_tensor(ref, device=self.device),
            torch.as_tensor(policy, device=self.device),
            np.asarray(ref_clips, dtype=np.int64),
            np.asarray(policy_clips, dtype=np.int64),
        )

    def draw_batches(self, updates: int | None = None, step: int | None = None) -> list[Batch] | None:
        """The batches of ``updates`` updates, or ``None`` before the warm start (or for 0 updates).

        :param step: the env step count, for the verbose message.
        """
        updates = self.updates if updates is None else int(updates)
        if updates == 0 or not self.replay.ready:
            return None
        if self.updates_done == 0 and self.verbose >= 1:
            print(f"TempoCallback: discriminator training starts at {step} steps")
        return [self.sample_batch(self.config.disc_batch_size) for _ in range(updates)]

    # ------------------------------------------------------------------ updates
    def batch_loss(
        self, batch: Batch, update_normalizers: bool, penalty_scale: float = 1.0, train_dtype: str = "float32"
    ) -> tuple[torch.Tensor, dict[str, float]]:
        """The discriminator's loss on one batch (after fitting its normalisers on it, if asked),
        without the weight decay's term, whose gradient :meth:`run_updates` adds after ``backward``
        (the ``disc_loss`` statistic includes it).

        :param penalty_scale: multiplies the gradient penalty's weight (0: left out).
        :param train_dtype: ``"float32"`` or ``"bfloat16"`` (the loss under ``torch.autocast``;
            the normalisers are fitted in float32 either way).
        """
        ref, policy, ref_clips, policy_clips = batch
        if update_normalizers:
            self.discriminator.update_normalizers(torch.cat([ref, policy]), np.concatenate([ref_clips, policy_clips]))
        precision = (
            torch.autocast(self.device.type, dtype=torch.bfloat16) if train_dtype == "bfloat16" else contextlib.nullcontext()
        )
        with precision:
            return self.discriminator.loss(
                ref, policy, ref_clips, policy_clips, penalty_scale=penalty_scale, weight_decay_in_loss=False
            )

    @property
    def train_dtype(self) -> str:
        """The precision the updates run in here: ``"float32"`` or ``"bfloat16"`` (the config's
        ``disc_train_dtype`` resolved on this device)."""
        return resolve_score_dtype(self.config.disc_train_dtype, self.device)

    def penalty_scale(self, update_index: int) -> float:
        """Weight multiplier of the gradient penalty on update ``update_index`` (counted over the
        whole run): ``k`` on every k-th update (``config.grad_penalty_every``), else 0."""
        every = self.config.grad_penalty_every
        return float(every) if update_index % every == 0 else 0.0

    def run_updates(self, batches: list[Batch]) -> dict[str, float]:
        """Normaliser update + one Adam step per batch; return the mean of each statistic over
        the batches that report it (a clip's ``clip_<i>_d_*`` only where the batch holds that
        clip, ``grad_penalty`` only where it was computed)."""
        totals: dict[str, float] = {}
        counts: dict[str, int] = {}
        self.weights_version += 1
        train_dtype, first = self.train_dtype, self.updates_done
        self.discriminator.train()
        try:
            for index, batch in enumerate(batches):
                scale = self.penalty_scale(first + index)
                loss, stats = self.batch_loss(batch, update_normalizers=True, penalty_scale=scale, train_dtype=train_dtype)
                self.optimizer.zero_grad(set_to_none=True)
                loss.backward()
                self.discriminator.add_weight_decay_gradients()  # the loss left its term out
                self.optimizer.step()
                for key, value in stats.items():
                    totals[key] = totals.get(key, 0.0) + value
                    counts[key] = counts.get(key, 0) + 1
        finally:
            self.discriminator.eval()
        return {key: value / counts[key] for key, value in totals.items()}

    def evaluate_stats(self) -> dict[str, float]:
        """Statistics of one batch, without training (``{}`` while the buffer is empty)."""
        if len(self.replay) == 0:
            return {}
        with torch.no_grad():
            _, stats = self.batch_loss(self.sample_batch(self.config.disc_batch_size), update_normalizers=False)
        return stats

    def train(self, updates: int | None = None, step: int | None = None) -> dict[str, float]:
        """Run ``updates`` updates now if the buffer is warm (else evaluate one batch); return the stats."""
        self.finish()
        batches = self.draw_batches(updates, step)
        if batches is None:
            self.last_stats = self.evaluate_stats()
            return self.last_stats
        return self.train_batches(batches)

    def train_batches(self, batches: list[Batch]) -> dict[str, float]:
        """Run one update per given batch as :meth:`train` does with drawn ones (counted, so the
        lazy penalty's k-th updates fall as in training); return their mean stats."""
        self.finish()
        self._done(self.run_updates(batches), len(batches))
        return self.last_stats

    def start_background(self, step: int) -> bool:
        """Start the next updates in a thread (batches drawn now, so the result equals training in
        line); ``False`` when there is nothing to train yet.

        :param step: the env step count the updates belong to (returned by :meth:`finish`).
        """
        self.finish()
        batches = self.draw_batches(None, step)
        if batches is None:
            return False
        self._job = _BackgroundUpdates(self.run_updates, batches, step)
        return True

    def finish(self) -> int | None:
        """Wait for background updates, if any, and take their stats; return the step they started at."""
        job, self._job = self._job, None
        if job is None:
            return None
        self._done(job.result(), job.updates)
        return job.started_at_step

    @property
    def training_in_background(self) -> bool:
        """Whether background updates are running (or finished but not yet joined)."""
        return self._job is not None

    @property
    def updating_in_background(self) -> bool:
        """Whether background updates are still changing the weights (finished but not yet joined: ``False``)."""
        return self._job is not None and self._job.running

    def _done(self, stats: dict[str, float], updates: int) -> None:
        self.updates_done += updates
        self.last_stats = stats

    # ------------------------------------------------------------------ checkpoints
    def state_dict(self, save_buffer: bool = False) -> dict[str, Any]:
        """The discriminator, optimiser, update count, generator state (and replay buffer)."""
        self.finish()
        state: dict[str, Any] = {
            "discriminator_config": self.discriminator.config(),
            "discriminator": self.discriminator.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "disc_updates_done": self.updates_done,
            "rng": rng_state_to_strings(self.rng),
        }
        if save_buffer:
            state["replay_buffer"] = {
                key: torch.from_numpy(value) if isinstance(value, np.ndarray) else value
                for key, value in self.replay.state_dict().items()
            }
        return state

    def load_state_dict(self, state: dict[str, Any], config: TempoConfig | None = None) -> None:
        """Restore a :meth:`state_dict`; every part is checked before any is replaced, so on a
        ``ValueError`` (naming the part) the trainer is unchanged. The caller checks that the
        discriminators are built alike.

        :param config: train on with this configuration (e.g. the file's): its learning rate,
            batch size, capacity and warm start; a new capacity or warm start rebuilds the buffer.
        """
        self.finish()
        config = self.config if config is None else config
        for key in ("discriminator", "optimizer"):
            if key not in state:
                raise ValueError(f"missing {key!r}")
        # Check on copies: torch would change the real ones part-way before raising.
        scratch = copy.deepcopy(self.discriminator)
        try:
            scratch.load_state_dict(state["discriminator"])
        except (RuntimeError, KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"discriminator: {_first_line(exc)}") from exc
        try:
            fused_adam(scratch, config.disc_lr).load_state_dict(copy.deepcopy(state["optimizer"]))
        except (RuntimeError, KeyError, TypeError, ValueError, IndexError) as exc:
            raise ValueError(f"optimizer: {_first_line(exc)}") from exc
        rng_state = None
        if "rng" in state:
            try:
                rng_state = rng_state_from_strings(state["rng"])
                np.random.default_rng().bit_generator.state = rng_state
            except (KeyError, TypeError, ValueError) as exc:
                raise ValueError(f"rng: {_first_line(exc)}") from exc
        updates_done = state.get("disc_updates_done", 0)
        if isinstance(updates_done, bool) or not isinstance(updates_done, (int, np.integer)) or updates_done < 0:
            raise ValueError(f"disc_updates_done: expected a non-negative int, got {updates_done!r}")
        replay = self.replay
        if config.replay_capacity != self.config.replay_capacity or config.warm_start != self.config.warm_start:
            replay = PolicyReplayBuffer(
                capacity=max(config.replay_capacity, self.replay.max_window * self.replay.n_envs),
                max_window=self.replay.max_window,
                n_envs=self.replay.n_envs,
                warm_start=config.warm_start,
                state_size=self.replay.state_size,
            )
        buffer = None
        if "replay_buffer" in state:
            buffer = state["replay_buffer"]  # its tensors (a state file read back) are read as arrays
            try:
                replay.check_state_dict(buffer)
            except ValueError as exc:
                raise ValueError(f"replay buffer: {exc}") from exc
        # Everything fits: replace (none of these raise now).
        self.weights_version += 1
        self.discriminator.load_state_dict(state["discriminator"])
        self.discriminator.eval()
        self.discriminator.invalidate_scoring_cache()
        self.optimizer.load_state_dict(copy.deepcopy(state["optimizer"]))  # torch would alias the moments
        self.updates_done = int(updates_done)
        if rng_state is not None:
            self.rng.bit_generator.state = rng_state
        self.replay = replay
        if buffer is not None:
            self.replay.load_state_dict(buffer)
        self.config = config


def _first_line(exc: BaseException) -> str:
    lines = str(exc).strip().splitlines()
    return lines[0] if lines else type(exc).__name__


class _BackgroundUpdates:
    """Discriminator updates running in a thread (torch and MuJoCo release the GIL)."""

    def __init__(self, run: Any, batches: list[Batch], started_at_step: int) -> None:
        self.updates = len(batches)
        self.started_at_step = started_at_step
        self._result: dict[str, float] | None = None
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._target, args=(run, batches), name="tempo-discriminator", daemon=True)
        self._thread.start()

    def _target(self, run: Any, batches: list[Batch]) -> None:
        try:
            self._result = run(batches)
        except BaseException as exc:  # re-raised in the main thread by result()
            self._error = exc

    @property
    def running(self) -> bool:
        """Whether the updates' thread still runs."""
        return self._thread.is_alive()

    def result(self) -> dict[str, float]:
        """Wait for the updates; re-raise their exception, if any."""
        self._thread.join()
        if self._error is not None:
            raise self._error
        assert self._result is not None
        return self._result


def rng_state_to_strings(rng: np.random.Generator) -> dict[str, Any]:
    """Return the generator state with its big integers as strings (safe for ``weights_only`` loading)."""
    state = rng.bit_generator.state
    return {
        "bit_generator": state["bit_generator"],
        "state": {key: str(value) for key, value in state["state"].items()},
        "has_uint32": int(state.get("has_uint32", 0)),
        "uinteger": int(state.get("uinteger", 0)),
    }


def rng_state_from_strings(saved: dict[str, Any]) -> dict[str, Any]:
    """Inverse of :func:`rng_state_to_strings`."""
    return {
        "bit_generator": saved["bit_generator"],
        "state": {key: int(value) for key, value in saved["state"].items()},
        "has_uint32": saved["has_uint32"],
        "uinteger": saved["uinteger"],
    }
