"""Offscreen rendering: the env's rgb_array frames, render_clip's PNG filmstrip / GIF, the CLI."""

from __future__ import annotations

import numpy as np
import pytest

from sb3_tempo.cli import main as cli_main
from sb3_tempo.envs import CMUHumanoidEnv
from sb3_tempo.humanoid import make_model
from sb3_tempo.render import HumanoidRenderer, render_clip

WIDTH, HEIGHT = 96, 72


@pytest.fixture(scope="module")
def gl_backend() -> None:
    """Skip (with the reason) where no OpenGL backend can make an offscreen context."""
    try:
        HumanoidRenderer(make_model(), 16, 16).close()
    except RuntimeError as exc:
        pytest.skip(f"no OpenGL backend for offscreen rendering: {exc}")


@pytest.fixture(scope="module")
def imageio():
    return pytest.importorskip("imageio.v2", reason="imageio (the 'media' extra) is not installed")


def _is_a_picture(image: np.ndarray) -> bool:
    """True when the image has content: not one flat colour."""
    return float(image.reshape(-1, 3).std(axis=0).max()) > 10.0


def test_env_render_returns_an_rgb_frame(gl_backend):
    env = CMUHumanoidEnv("walk", render_mode="rgb_array", render_width=WIDTH, render_height=HEIGHT)
    env.reset(seed=0)
    env.step(env.reference_action())
    frame = env.render()
    assert frame.shape == (HEIGHT, WIDTH, 3) and frame.dtype == np.uint8
    assert _is_a_picture(frame)
    env.close()


def test_env_render_draws_the_reference_ghost(gl_backend):
    kwargs = dict(render_mode="rgb_array", render_width=WIDTH, render_height=HEIGHT, random_start=False)
    plain = CMUHumanoidEnv("walk", **kwargs)
    ghost = CMUHumanoidEnv("walk", render_reference=True, **kwargs)
    plain.reset(seed=1)
    ghost.reset(seed=1)
    plain_frame, ghost_frame = plain.render(), ghost.render()
    assert ghost_frame.shape == plain_frame.shape
    # the translucent blue ghost makes the picture bluer than the agent alone
    blue = lambda image: float(np.mean(image[..., 2].astype(float) - image[..., 0]))  # noqa: E731
    assert blue(ghost_frame) > blue(plain_frame)
    plain.close()
    ghost.close()


def test_render_without_render_mode_returns_none():
    env = CMUHumanoidEnv("walk")
    env.reset(seed=0)
    assert env.render() is None


def test_render_clip_writes_a_png_filmstrip(gl_backend, imageio, tmp_path):
    path = render_clip("walk", tmp_path / "strip.png", frames=3, width=WIDTH, height=HEIGHT)
    image = imageio.imread(path)
    assert image.shape[:2] == (HEIGHT, 3 * WIDTH)
    assert all(_is_a_picture(image[:, k * WIDTH : (k + 1) * WIDTH, :3]) for k in range(3))


def test_cli_render_writes_a_gif(gl_backend, imageio, tmp_path):
    path = tmp_path / "run.gif"
    status = cli_main(["render", "run", "-o", str(path), "--seconds", "0.1", "--width", "64", "--height", "48"])
    assert status == 0
    frames = imageio.mimread(path)
    assert len(frames) == 3 and frames[0].shape[:2] == (48, 64)


def test_render_clip_rejects_bad_arguments(tmp_path, capsys):
    with pytest.raises(ValueError, match="output"):
        render_clip("walk", tmp_path / "strip.jpg")
    with pytest.raises(ValueError, match="motion"):
        render_clip("dance", tmp_path / "strip.png")
    with pytest.raises(ValueError, match="seconds"):
        render_clip("walk", tmp_path / "strip.png", seconds=0.0)
    assert cli_main(["render", "-o", str(tmp_path / "x.png")]) == 2
    assert "clip" in capsys.readouterr().err
