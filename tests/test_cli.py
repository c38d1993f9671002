"""The `sb3-tempo train` command: the README's main job, on the packaged run clip."""

from __future__ import annotations

import json

import pytest
import torch

from sb3_tempo.callback import load_tempo_file
from sb3_tempo.cli import main


@pytest.mark.slow
def test_train_writes_model_discriminator_and_metrics(tmp_path, capsys):
    torch.set_num_threads(1)
    assert main(["train", "--config", "run1", "--motion", "walk", "--steps", "512", "--n-steps", "256", "-o", str(tmp_path)]) == 0
    assert (tmp_path / "model.zip").is_file()
    payload = load_tempo_file(tmp_path / "tempo.pt")
    assert payload["config"]["name"] == "run1" and payload["motion_type"] == "walk"
    assert payload["disc_updates_done"] > 0
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert metrics["status"] == "ok" and [row["step"] for row in metrics["rows"]] == [100, 200, 300, 400, 500]
    assert "discriminator reward" in capsys.readouterr().out


def test_train_rejects_an_unknown_configuration(capsys):
    assert main(["train", "--config", "run9", "--steps", "10"]) == 2
    assert "config: expected one of run0" in capsys.readouterr().err
