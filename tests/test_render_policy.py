"""``sb3-tempo render --model``: a GIF of a policy beside the reference ghost, motion read from tempo.pt."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from sb3_tempo.training import TempoCallback
from sb3_tempo.cli import main
from sb3_tempo.envs import CMUHumanoidEnv
from sb3_tempo.ppo import TempoPPO
from sb3_tempo.render_policy import motion_from_tempo_file, render_policy
from sb3_tempo.wrapper import TempoRewardWrapper
from helpers import small

imageio = pytest.importorskip("imageio.v2")
torch.set_num_threads(1)


@pytest.fixture(scope="module")
def saved_run(tmp_path_factory):
    """An (untrained) walk policy saved as an example would save it: model.zip + tempo.pt."""
    folder = tmp_path_factory.mktemp("run")
    env = TempoRewardWrapper(CMUHumanoidEnv("walk"), small("run4"))
    model = TempoPPO("MlpPolicy", env, n_steps=32, policy_kwargs=dict(net_arch=[16]), seed=0)
    model.save(folder / "model.zip")
    TempoCallback(env).save(folder / "tempo.pt")
    return folder


def test_cli_renders_the_policy_beside_the_reference_ghost(saved_run, capsys):
    out = saved_run / "walk.gif"
    code = main(["render", "--model", str(saved_run / "model.zip"), "-o", str(out), "--seconds", "0.3", "--fps", "30", "--width", "96", "--height", "72"])
    assert code == 0 and "wrote" in capsys.readouterr().out
    frames = np.stack(imageio.mimread(out))
    assert frames.shape == (9, 72, 96, 3)  # 0.3 s at 30 Hz
    assert motion_from_tempo_file(saved_run / "model.zip") == ("walk", pytest.approx(1 / 30))
    picture = frames[0].astype(int)
    ghost = (picture[..., 2] > picture[..., 0] + 60) & (picture[..., 2] > 150)  # the translucent blue reference
    assert ghost.sum() > 30
    assert picture[:15].max(axis=-1).min() < 10 and picture[:15].max() > 200  # the caption strip (black, white text; GIF palette)
    assert not np.array_equal(frames[0], frames[-1])  # it moves
    from PIL import Image

    with Image.open(out) as gif:  # the motion read from tempo.pt names the animation (it was "None")
        assert gif.info["comment"].decode().startswith(f"sb3-tempo render: {saved_run / 'model.zip'} on walk, deterministic actions, seeds 0 on")


def test_render_policy_errors_name_the_argument(saved_run, tmp_path):
    (tmp_path / "model.zip").write_bytes((saved_run / "model.zip").read_bytes())  # no tempo.pt beside it
    with pytest.raises(ValueError, match="--motion: no tempo.pt"):
        render_policy(tmp_path / "model.zip", tmp_path / "x.gif")
    with pytest.raises(ValueError, match="output: a policy renders to a .gif"):
        render_policy(saved_run / "model.zip", tmp_path / "x.png")
    with pytest.raises(FileNotFoundError, match="--model"):
        render_policy(tmp_path / "missing.zip", tmp_path / "x.gif", motion="walk")
    assert main(["render", "walk", "--model", str(saved_run / "model.zip"), "-o", str(tmp_path / "x.gif")]) == 2
