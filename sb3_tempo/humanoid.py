"""The one robot model of sb3-tempo: dm_control's CMU humanoid on a flat floor.

The model is dm_control's position-controlled 2020 walker
(``CMUHumanoidPositionControlledV2020``) attached to ``floors.Floor()`` with a free
root joint, world z up. dm_control builds its XML once per machine (cached, see
:mod:`sb3_tempo.cache`); it then runs with the plain ``mujoco`` bindings (no composer layer on the hot path).

Layout (used by the retargeter, the reference clips and the environment):

* ``qpos`` (63,) = root position (x, y, z) + root quaternion (w, x, y, z) + 56 hinges
  in :data:`HINGE_NAMES` order (``lfemurrz`` ... ``rthumbrx``);
* ``qvel`` (62,) = root linear velocity (world frame) + root angular velocity (body
  frame, MuJoCo's free-joint convention) + 56 hinge velocities;
* a *state* row (125,) = ``qpos`` followed by ``qvel``: what the replay buffer stores and
  what :mod:`sb3_tempo.features` turns into motion features.

All MuJoCo names carry the ``walker/`` prefix; use :func:`mj_name` to build them.
"""

from __future__ import annotations

import functools
import warnings

import mujoco
import numpy as np

from sb3_tempo.character import CMU_HUMANOID

# Module-level names kept for existing imports; the facts live in ``CMU_HUMANOID``.
PREFIX = CMU_HUMANOID.body_prefix
NQ = CMU_HUMANOID.nq
NV = CMU_HUMANOID.nv
NUM_HINGES = CMU_HUMANOID.num_hinges
ROOT_QPOS = CMU_HUMANOID.root_qpos
ROOT_QVEL = CMU_HUMANOID.root_qvel
STATE_SIZE = CMU_HUMANOID.state_size  # a "state" row is qpos (63) followed by qvel (62)
HINGE_NAMES: tuple[str, ...] = CMU_HUMANOID.hinge_names


def mj_name(name: str) -> str:
    """Return the full MuJoCo name of a walker element, e.g. ``"lfoot"`` -> ``"walker/lfoot"``."""
    return CMU_HUMANOID.mj_name(name)


#: Bumped when :func:`build_cmu_humanoid_xml` changes what it builds (it names the cached file).
_XML_FORMAT = 1


@functools.lru_cache(maxsize=1)
def cmu_humanoid_xml() -> str:
    """Return the walker + floor MJCF, built by dm_control once per machine (:mod:`sb3_tempo.cache`).

    The XML needs no asset files (the floor texture is builtin), so
    ``mujoco.MjModel.from_xml_string`` loads it directly.
    """
    from importlib.metadata import PackageNotFoundError, version

    from sb3_tempo.cache import cached_xml

    try:
        dm_control_version = version("dm-control")
    except PackageNotFoundError:  # a source checkout of dm_control: nothing names its version, so no cache
        return build_cmu_humanoid_xml()
    return cached_xml(f"cmu_humanoid-v{_XML_FORMAT}-dm_control-{dm_control_version}.xml", build_cmu_humanoid_xml)


def build_cmu_humanoid_xml() -> str:
    """Build the walker + floor MJCF with dm_control (seconds: :func:`cmu_humanoid_xml` caches it)."""
    # dm_control is imported lazily: it is slow to import and only needed here. Its renderer
    # probes GLFW first and, without an X display, warns although building a model never
    # renders; the backend it then picks (EGL, OSMesa) is unchanged, only that warning goes.
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=r".*DISPLAY environment variable is missing")
        from dm_control.locomotion.arenas import floors
        from dm_control.locomotion.walkers import cmu_humanoid

    walker = cmu_humanoid.CMUHumanoidPositionControlledV2020()
    arena = floors.Floor()
    arena.add_free_entity(walker)
    return arena.mjcf_model.to_xml_string()


def make_model(timestep: float | None = None) -> mujoco.MjModel:
    """Return a fresh ``MjModel`` of the CMU humanoid (each caller owns its copy).

    :param timestep: physics timestep in seconds; ``None`` keeps the model's 2 ms.
    """
    model = mujoco.MjModel.from_xml_string(cmu_humanoid_xml())
    if timestep is not None:
        if not timestep > 0:
            raise ValueError(f"timestep must be positive seconds, got {timestep!r}")
        model.opt.timestep = timestep
    _check_layout(model)
    return model


def _check_layout(model: mujoco.MjModel) -> None:
    if model.nq != NQ or model.nv != NV:
        raise RuntimeError(
            f"dm_control's CMU humanoid changed layout: nq={model.nq}, nv={model.nv}, "
            f"expected nq={NQ}, nv={NV}"
        )
    names = tuple(
        mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, j)[len(PREFIX):]
        for j in range(1, model.njnt)
    )
    if names != HINGE_NAMES:
        raise RuntimeError("dm_control's CMU humanoid hinge order differs from HINGE_NAMES")


def hinge_limits(model: mujoco.MjModel) -> np.ndarray:
    """Return the (56, 2) hinge ranges in radians, in :data:`HINGE_NAMES` order."""
    return np.array(model.jnt_range[1:], dtype=np.float64)

