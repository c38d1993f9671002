"""rl-zoo3 support: :class:`ZooTempoCallback` trains the discriminator and saves ``tempo.pt``
beside the zoo's model when training ends.

``benchmarks/zoo/tempo_ppo.yml`` names it as the callback. rl-zoo3 builds callbacks without an
env and saves the model as ``logs/<algo>/<ENV>_<id>/<ENV>.zip`` (``VecNormalize`` statistics in
``<ENV>_<id>/<ENV>/vecnormalize.pkl``); the callback takes the model's env when learning starts
and finds the experiment's folder from rl-zoo3's ``ExperimentManager`` on the call stack (or
writes to ``save_path`` when given), so ``sb3-tempo evaluate --model logs/ppo/<ENV>_1/<ENV>.zip``
and ``sb3-tempo render --model ...`` find the discriminator and the motion.
"""

from __future__ import annotations

import inspect
import os
from pathlib import Path
from typing import Any

from sb3_tempo.runs import TEMPO_FILE
from sb3_tempo.training import TempoCallback


def zoo_save_path() -> Path | None:
    """The folder of the rl-zoo3 experiment that is training now (``ExperimentManager.save_path``), or ``None``."""
    for frame_info in inspect.stack(context=0):
        candidate = frame_info.frame.f_locals.get("self")
        if type(candidate).__name__ == "ExperimentManager" and isinstance(getattr(candidate, "save_path", None), str):
            return Path(candidate.save_path)
    return None


class ZooTempoCallback(TempoCallback):
    """A :class:`TempoCallback` that writes ``tempo.pt`` where rl-zoo3 saves the model.

    :param save_path: folder for ``tempo.pt``; ``None``: the rl-zoo3 experiment's folder (beside
        ``<ENV>.zip``), found when training ends; nothing is saved outside rl-zoo3.
    :param inference_only: write the light file (weights and normalisers, no optimiser state).
    :param kwargs: :class:`TempoCallback`'s arguments (``log_interval``, ``config``, ...).
    """

    def __init__(self, save_path: str | os.PathLike | None = None, inference_only: bool = False, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.save_path = None if save_path is None else Path(save_path)
        self.inference_only = bool(inference_only)
        #: The file written when training ended, if any.
        self.saved_to: Path | None = None

    def _on_training_start(self) -> None:
        super()._on_training_start()
        if self.save_path is None:
            self.save_path = zoo_save_path()  # learn() runs inside ExperimentManager.learn

    def _on_training_end(self) -> None:
        super()._on_training_end()
        if self.save_path is not None:
            self.saved_to = self.save(self.save_path / TEMPO_FILE, inference_only=self.inference_only)
            if self.verbose >= 1:
                print(f"ZooTempoCallback: saved the discriminator to {self.saved_to}")


__all__ = ["ZooTempoCallback", "zoo_save_path"]
