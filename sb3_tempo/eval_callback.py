"""Evaluate a policy as it trains and keep the best one: :class:`TempoEvalCallback`.

The adversarial curves are noisy (a run's mean episode can drop by a quarter between two
evaluations and come back), so the last policy of a run is often not its best. Like SB3's
``EvalCallback``, :class:`TempoEvalCallback` evaluates every ``eval_every`` env steps, but with
:func:`sb3_tempo.evaluation.evaluate_policy` (deterministic episodes from fixed seeds: how long
the character stays up, the pose error, the style reward, the gait period) and it keeps the
best policy by :data:`BEST_BY` (mean episode length) as a run folder that ``sb3-tempo
evaluate``, ``render`` and ``export`` take: model, a light ``tempo.pt``, VecNormalize statistics
and ``run.json`` with the evaluation that made it the best. The best folder is replaced whole
(written beside it, then renamed), so a run killed at any moment leaves the previous best.

The evaluations go to ``log_path`` (JSON, rewritten atomically after each) and to SB3's logger
(``eval/...``). A resumed run reads ``log_path`` back, so a later, worse policy does not take
the place of a better one from the earlier session.

``sb3-tempo train --eval-every N`` adds it (``RUN/evaluations.json``, ``RUN/best/``).
"""

from __future__ import annotations

import json
import math
import os
import shutil
from pathlib import Path
from typing import Any, Callable

from stable_baselines3.common.callbacks import BaseCallback

#: The first reset seed of the evaluation episodes (as ``benchmarks/efficacy.py``): far from the
#: training envs' seeds (0, 1, ...) and from an exported policy's (900,000 on).
EVAL_SEED_BASE = 10_000
#: The summary entry that decides the best policy (larger is better).
BEST_BY = "episode_seconds_mean"
#: Logger keys of an evaluation (``eval/<key>``), from the summary.
LOGGED_KEYS = ("episode_seconds_mean", "episode_seconds_max", "pose_error_1s", "style_reward", "gait_score")


class TempoEvalCallback(BaseCallback):
    """Every ``eval_every`` env steps, evaluate the policy and keep the best one as a run folder.

    :param eval_env: a gymnasium env like the training envs (a :class:`~sb3_tempo.envs.HumanoidEnv`
        with the same options), not wrapped in a reward wrapper.
    :param eval_every: env steps between evaluations (all envs together).
    :param episodes: episodes per evaluation, reset seeds ``seed ... seed + episodes - 1``.
    :param seed: the first reset seed.
    :param tempo_callback: the run's :class:`~sb3_tempo.training.TempoCallback`: its discriminator
        gives the style reward, and its state goes into the best folder's ``tempo.pt``; ``None``:
        neither.
    :param best_dir: the folder of the best policy (``None``: keep none).
    :param log_path: a JSON file of all evaluations (``None``: not written).
    :param metadata: extra ``run.json`` entries of the best folder (e.g. ``{"env_kwargs": ...}``).
    :param deterministic: the policy's mean action (``False``: sampled actions).
    :param on_evaluation: called with each evaluation's row (``{"step", **summary}``).
    :param verbose: 1: print a line per evaluation.
    """

    def __init__(
        self,
        eval_env: Any,
        eval_every: int,
        episodes: int = 10,
        seed: int = EVAL_SEED_BASE,
        tempo_callback: Any = None,
        best_dir: str | os.PathLike | None = None,
        log_path: str | os.PathLike | None = None,
        metadata: dict[str, Any] | None = None,
        deterministic: bool = True,
        on_evaluation: Callable[[dict[str, Any]], None] | None = None,
        verbose: int = 0,
    ) -> None:
        super().__init__(verbose)
        for name, value in (("eval_every", eval_every), ("episodes", episodes)):
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"TempoEvalCallback: {name}: expected a positive int, got {value!r}")
        self.eval_env = eval_env
        self.eval_every = eval_every
        self.seeds = [int(seed) + i for i in range(episodes)]
        self.tempo_callback = tempo_callback
        self.best_dir = Path(best_dir) if best_dir is not None else None
        self.log_path = Path(log_path) if log_path is not None else None
        self.metadata = dict(metadata or {})
        self.deterministic = bool(deterministic)
        self.on_evaluation = on_evaluation
        #: Every evaluation so far: ``{"step", **evaluate_policy summary}``.
        self.evaluations: list[dict[str, Any]] = []
        #: The best evaluation's row, or ``None``.
        self.best: dict[str, Any] | None = None
        self.next_evaluation = eval_every

    def _on_training_start(self) -> None:
        done = int(self.model.num_timesteps)
        self.next_evaluation = (done // self.eval_every + 1) * self.eval_every
        if self.log_path is not None and self.log_path.is_file() and not self.evaluations:
            self._read_log(done)

    def _read_log(self, done: int) -> None:
        """The evaluations an earlier session of this run wrote (those up to ``done`` steps)."""
        try:
            saved = json.loads(self.log_path.read_text())
            rows = [row for row in saved["evaluations"] if int(row["step"]) <= done]
        except (ValueError, KeyError, TypeError) as error:
            raise ValueError(f"{self.log_path}: not an evaluation log of TempoEvalCallback ({error})") from None
        self.evaluations = rows
        best = saved.get("best")
        self.best = best if best is not None and int(best["step"]) <= done else None

    def _on_step(self) -> bool:
        if self.num_timesteps >= self.next_evaluation:
            while self.next_evaluation <= self.num_timesteps:
                self.next_evaluation += self.eval_every
            self.evaluate()
        return True

    def evaluate(self) -> dict[str, Any]:
        """Evaluate the policy now; keep it when it is the best so far. Returns the row.

        Callable outside ``learn`` too (after :meth:`init_callback`), e.g. for the untrained policy."""
        from sb3_tempo.evaluation import evaluate_policy

        tempo = self.tempo_callback
        result = evaluate_policy(
            self.model, self.eval_env, self.seeds, deterministic=self.deterministic,
            observation_normalizer=self.model.get_vec_normalize_env(),
            discriminator=getattr(tempo, "discriminator", None), config=getattr(tempo, "config", None),
        )  # fmt: skip
        row: dict[str, Any] = {"step": int(self.model.num_timesteps), **result["summary"]}
        self.evaluations.append(row)
        if getattr(self.model, "_logger", None) is not None:  # SB3 sets the logger up when learn starts
            for key in LOGGED_KEYS:
                value = row.get(key)
                if isinstance(value, (int, float)) and math.isfinite(value):
                    self.logger.record(f"eval/{key}", float(value))
        if self.best is None or _score(row) > _score(self.best):
            self.best = row
            if self.best_dir is not None:
                self._keep_best(row)
        self._write_log()
        if self.verbose:
            print(f"eval at {row['step']} steps: {row[BEST_BY]:.2f} s mean episode (best {self.best[BEST_BY]:.2f} s at {self.best['step']})", flush=True)
        if self.on_evaluation is not None:
            self.on_evaluation(row)
        return row

    def _keep_best(self, row: dict[str, Any]) -> None:
        """Write the policy to a new folder beside :attr:`best_dir`, then put it in its place."""
        from sb3_tempo.runs import save_run

        target = self.best_dir
        fresh, stale = target.with_name(target.name + ".new"), target.with_name(target.name + ".old")
        for leftover in (fresh, stale):
            shutil.rmtree(leftover, ignore_errors=True)
        metadata = {**self.metadata, "evaluation": {"seeds": self.seeds, "deterministic": self.deterministic, **row}}
        save_run(fresh, self.model, self.tempo_callback, inference_only=True, metadata=metadata)
        if target.exists():
            target.rename(stale)
        fresh.rename(target)
        shutil.rmtree(stale, ignore_errors=True)

    def _write_log(self) -> None:
        if self.log_path is None:
            return
        from sb3_tempo.runs import write_json

        write_json(self.log_path, {"best_by": BEST_BY, "seeds": self.seeds, "deterministic": self.deterministic,
                                   "best": self.best, "evaluations": self.evaluations})  # fmt: skip


def _score(row: dict[str, Any]) -> float:
    value = row.get(BEST_BY)
    return float(value) if isinstance(value, (int, float)) and math.isfinite(value) else -math.inf


__all__ = ["BEST_BY", "EVAL_SEED_BASE", "TempoEvalCallback"]
