"""How the ``sb3_tempo.TempoCallback/1`` fixture files here were made (kept for provenance).

Run against the tree of commit 8b157de (before the training-layer redesign), e.g.
``PYTHONPATH=<checkout of 8b157de> python tests/training/data/make_v1_files.py``. Each
``<name>.pt`` is a ``TempoCallback.save`` file; ``<name>.npz`` holds a few state windows
(``windows``, ``clip_indices``) and the saved discriminator's float32 scores of them
(``d``, ``d/<level>``), which a loader of the file must reproduce.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from sb3_tempo.callback import TempoCallback
from sb3_tempo.configs import CONFIGS
from sb3_tempo.envs import CMUHumanoidEnv
from sb3_tempo.ppo import TempoPPO
from sb3_tempo.wrapper import TempoRewardWrapper

HERE = Path(__file__).resolve().parent
FILES = {
    # name: (config, motions)
    "v1_windows_1_4": (CONFIGS["run1"].replace(window=4, windows=(1, 4), hidden_sizes=(8,), warm_start=20), "run"),
    "v1_multiclip_jog_run": (CONFIGS["run4"].replace(hidden_sizes=(2,), warm_start=20), ["jog", "run"]),
}


def main() -> None:
    torch.manual_seed(0)
    torch.set_num_threads(1)
    for name, (config, motion) in FILES.items():
        env = TempoRewardWrapper(CMUHumanoidEnv(motion, time_limit=1.0), config)
        model = TempoPPO("MlpPolicy", env, n_steps=32, n_epochs=1, policy_kwargs=dict(net_arch=[8]), seed=0)
        callback = TempoCallback(env, discriminator_updates=2, seed=0, background_training=False)
        model.learn(96, callback=callback)
        callback.save(HERE / f"{name}.pt")
        windows, clips = callback.replay.sample_windows(6, np.random.default_rng(0), return_clip_indices=True)
        kwargs = {"clip_indices": clips} if hasattr(callback.discriminator, "clip_windows") else {}
        scores = callback.discriminator.score(windows, dtype="float32", **kwargs)
        np.savez_compressed(HERE / f"{name}.npz", windows=windows, clip_indices=clips, **scores)
        print(name, callback.disc_updates_done, {k: v.round(4).tolist() for k, v in scores.items() if k == "d"})


if __name__ == "__main__":
    main()
