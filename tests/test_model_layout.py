"""The CMU humanoid model layout (sb3_tempo.humanoid)."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from sb3_tempo import humanoid


def test_model_layout():
    model = humanoid.make_model(timestep=0.004)
    assert model.opt.timestep == pytest.approx(0.004)
    assert (model.nq, model.nv, model.nu) == (humanoid.NQ, humanoid.NV, humanoid.NUM_HINGES)
    assert mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, humanoid.mj_name("lfoot")) > 0
    limits = humanoid.hinge_limits(model)
    assert limits.shape == (56, 2) and np.all(limits[:, 0] < limits[:, 1])
    with pytest.raises(ValueError, match="timestep"):
        humanoid.make_model(timestep=0.0)
