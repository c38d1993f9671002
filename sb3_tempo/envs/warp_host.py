"""The host side of :class:`~sb3_tempo.envs.CMUHumanoidWarpVecEnv`'s step: the actions checked
on the way in (:func:`checked_actions`), and on the way out one host copy per step: the device
quantities packed into one float64 block (:func:`pack`) and SB3's list of info dicts built from
it (:func:`info_dicts`)."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

#: Info keys of ``infos="full"`` (besides SB3's ``terminal_observation``/``TimeLimit.truncated``).
FULL_INFO_KEYS = ("qpos", "qvel", "pose_error", "pose_error/root_pos", "pose_error/root_rot", "pose_error/joints", "ref_time", "clip_index")
MINIMAL_INFO_KEYS = ("pose_error", "clip_index")


def checked_actions(actions: Any, n_envs: int, nu: int) -> np.ndarray:
    """Return ``actions`` as float32 ``(n_envs, nu)`` or raise a ValueError naming them (another shape, NaN or inf).

    :param actions: one step's actions of every world.
    :param n_envs: number of worlds; :param nu: number of actuators.
    """
    host_actions = np.asarray(actions, dtype=np.float32)
    if host_actions.shape != (n_envs, nu):
        raise ValueError(f"actions: expected shape ({n_envs}, {nu}), got {host_actions.shape}")
    if not np.isfinite(host_actions).all():
        raise ValueError(f"actions: expected finite values, got NaN or inf for envs {np.flatnonzero(~np.isfinite(host_actions).all(axis=1)).tolist()}")
    return host_actions


def pack(obs: torch.Tensor, columns: tuple[torch.Tensor, ...], qpos: torch.Tensor, qvel: torch.Tensor) -> torch.Tensor:
    """Return one float64 block ``(n, obs_size + len(columns) + nq + nv)``: observations, the
    ``(n,)`` columns (reward, terminated, truncated, then the six pose-error columns), qpos, qvel.

    :param obs: ``(n, obs_size)`` observations.
    :param columns: ``(n,)`` tensors, one column each.
    :param qpos: ``(n, nq)``; :param qvel: ``(n, nv)`` the worlds' states.
    """
    parts = [obs.double()] + [column.double().unsqueeze(1) for column in columns]
    parts += [qpos.double(), qvel.double()]
    return torch.cat(parts, dim=1)


def info_dicts(block: np.ndarray, nq: int, mode: str) -> list[dict[str, Any]]:
    """Build the list of info dicts from the packed host block's columns after obs, reward and flags.

    :param block: ``(n, 6 + nq + nv)``: pose_error, root_pos, root_rot, joints, ref_time, clip, qpos, qvel.
    :param nq: qpos size.
    :param mode: ``"full"`` (:data:`FULL_INFO_KEYS`) or ``"minimal"`` (:data:`MINIMAL_INFO_KEYS`).
    """
    n = len(block)
    pose, root_pos, root_rot, joints, ref_time, clip = (block[:, i].tolist() for i in range(6))
    clip = [int(value) for value in clip]
    if mode == "minimal":
        return [{"pose_error": pose[i], "clip_index": clip[i]} for i in range(n)]
    qpos, qvel = block[:, 6 : 6 + nq], block[:, 6 + nq :]
    return [
        {
            "qpos": qpos[i],
            "qvel": qvel[i],
            "pose_error": pose[i],
            "pose_error/root_pos": root_pos[i],
            "pose_error/root_rot": root_rot[i],
            "pose_error/joints": joints[i],
            "ref_time": ref_time[i],
            "clip_index": clip[i],
        }
        for i in range(n)
    ]


__all__ = ["FULL_INFO_KEYS", "MINIMAL_INFO_KEYS", "checked_actions", "info_dicts", "pack"]
