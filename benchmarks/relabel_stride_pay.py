"""Fork an off-policy checkpoint into one whose replay buffer already holds the stride pay or the
servos' energy cost, and optionally the stride clock in every observation.

A fork that adds ``stride_weight`` to the env (``efficacy.py --fork-from ... --env
'{"stride_weight": W}'``) would otherwise learn from a buffer whose stored rewards lack the pay
on every transition collected before the fork: most of what it samples at first. This copies a
checkpoint (model, VecNormalize statistics, discriminator, checkpoint record) and adds to each
stored transition's reward the pay the env would have given it: the feet are read back from the
stored observations (:func:`sb3_tempo.envs.stride_pay.foot_heights_from_observations`), each
episode is replayed through :class:`~sb3_tempo.envs.stride_pay.StridePay` from its first stored
step, and a terminating step pays nothing, as in the env.

With ``--energy-weight W`` each stored reward is also charged the env's ``energy_weight``
(:mod:`sb3_tempo.envs.servo_power`): ``W`` per kilowatt of the servos' mechanical power at the
end of the step. The hinge states are read from the stored next observations and the servos'
activations replayed from the stored actions (:func:`energy_costs`), each episode from the
activations its reset set; a terminating step is charged nothing, as in the env.

With ``--observe-stride-clock`` the fork also sees the clock the pay is timed by (the env's
``observe_stride_clock``): the two clock values are appended to every stored observation (from the
same replay), to the VecNormalize statistics (the stored clocks' mean and variance) and to the
networks' inputs. The new inputs enter each first layer through zero weights (and, under a batch
normalisation, at its identity with the stored clocks' statistics), so the forked policy and
critics start as the source's functions and learn to use the clock; the Adam moments of the new
weights start at zero. The first episode after the fork starts from a reset.

    python benchmarks/relabel_stride_pay.py SOURCE_DIR/run4-seed1 TARGET_DIR/run4-seed1 --steps 201555 \\
        [--stride-weight 3] [--stride-scale 0.2] [--observe-stride-clock] [--energy-weight 0.02] [--motion walk] [--json]

Then fork from ``TARGET_DIR`` with the same ``--env`` options. Prints what it paid as JSON.
"""

from __future__ import annotations

import argparse
import importlib
import json
import pickle
import shutil
import sys
from pathlib import Path
from typing import Any

import numpy as np

CHECKPOINT_PREFIX = "efficacy"


def replay_feet(buffer: Any, pay: Any, character: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Replay the feet of every stored transition of a one-env replay buffer through ``pay``, in storage order.

    :param buffer: an SB3 ``ReplayBuffer`` of :class:`~sb3_tempo.envs.HumanoidEnv` observations (``n_envs`` 1).
    :param pay: a :class:`~sb3_tempo.envs.stride_pay.StridePay` of the env's clip (one world).
    :param character: the env's character spec.
    :return: each row's stride pay ``(rows,)`` (float32; 0 on a fall) and the stride clock of its
        observation and of its next observation, ``(rows, feet)`` each (float32).
    """
    from sb3_tempo.envs.stride_pay import foot_heights_from_observations

    rows, order = _storage_order(buffer)
    width = pay.clip_ground.shape[1]
    before = foot_heights_from_observations(buffer.observations[order, 0], character)
    after = foot_heights_from_observations(buffer.next_observations[order, 0], character)
    dones, timeouts = buffer.dones[order, 0] > 0.5, buffer.timeouts[order, 0] > 0.5
    pays = np.zeros(rows, dtype=np.float32)
    clocks, next_clocks = np.zeros((rows, width), dtype=np.float32), np.zeros((rows, width), dtype=np.float32)
    step = 0
    for index in range(rows):
        if index == 0 or dones[index - 1]:
            pay.start(slice(None), np.array([0]), before[index : index + 1])
            step = 0
        clocks[order[index]] = pay.clock([step])[0]
        step += 1
        value = pay.pay_one(after[index : index + 1], step)
        next_clocks[order[index]] = pay.clock([step])[0]
        pays[order[index]] = 0.0 if dones[index] and not timeouts[index] else value
    return pays, clocks, next_clocks


def _storage_order(buffer: Any) -> tuple[int, np.ndarray]:
    """How many rows a one-env replay buffer with next observations holds and their indices,
    oldest first; a ValueError for any other buffer (a replay needs one env's rows in order)."""
    if buffer.n_envs != 1:
        raise ValueError(f"buffer: expected a one-env replay buffer, got n_envs={buffer.n_envs}")
    if buffer.optimize_memory_usage:
        raise ValueError("buffer: a buffer with optimize_memory_usage keeps no next observations to read the feet and hinges from")
    rows = buffer.buffer_size if buffer.full else buffer.pos
    return rows, (np.roll(np.arange(rows), -buffer.pos) if buffer.full else np.arange(rows))


def energy_costs(buffer: Any, env: Any, energy_weight: float) -> tuple[np.ndarray, np.ndarray]:
    """Charge every stored transition of a one-env replay buffer the env's energy cost, in storage order.

    The servos' activations are replayed from the stored actions (SB3 stores them scaled to
    [-1, 1]; the env applied ``unscale_action`` of them), each episode's from the controls its
    reset set (the servos settled on the first stored observation's pose). An episode cut off at
    the buffer's oldest row starts from the same guess, which the servos' filter forgets within
    a few steps.

    :param buffer: an SB3 ``ReplayBuffer`` of :class:`~sb3_tempo.envs.HumanoidEnv` observations (``n_envs`` 1).
    :param env: an env of the run's character (its ``servo_power`` and ``servos``); the action
        bounds are the buffer's.
    :param energy_weight: the cost per step and kilowatt.
    :return: each row's cost ``(rows,)`` (float32; 0 on a fall) and servo power in watts ``(rows,)``.
    """
    from sb3_tempo.envs.servo_power import WATTS_PER_KW, hinge_states_from_observations

    rows, order = _storage_order(buffer)
    servo_power, servos, character = env.servo_power, env.servos, env.character
    low, high = buffer.action_space.low, buffer.action_space.high
    env_actions = low + 0.5 * (buffer.actions[order, 0] + 1.0) * (high - low)  # SB3's unscale_action, in float32
    controls = env_actions.astype(np.float64) + (-1.0 - low.astype(np.float64))  # + ctrl_center: the bounds are [-1, 1] - centre
    reset_poses, _ = hinge_states_from_observations(buffer.observations[order, 0], character)
    next_angles, next_velocities = hinge_states_from_observations(buffer.next_observations[order, 0], character)
    dones, timeouts = buffer.dones[order, 0] > 0.5, buffer.timeouts[order, 0] > 0.5
    drives = np.zeros((rows, servos.nu))
    drive = None
    for index in range(rows):
        if drive is None or dones[index - 1]:
            drive = servos.hinge_pose_to_ctrl(reset_poses[index]).astype(np.float64)
        drive = servo_power.drive_after_step(drive, controls[index])
        drives[index] = drive
    power = servo_power.power(drives, next_angles, next_velocities) if rows else np.zeros(0)
    costs = np.where(dones & ~timeouts, 0.0, energy_weight * power / WATTS_PER_KW)
    out_costs, out_power = np.zeros(rows, dtype=np.float32), np.zeros(rows, dtype=np.float32)
    out_costs[order], out_power[order] = costs, power
    return out_costs, out_power


def stride_pays(buffer: Any, pay: Any, character: Any) -> np.ndarray:
    """The stride pay of every stored transition of a one-env replay buffer ``(rows,)`` (float32), in
    storage order (:func:`replay_feet`'s first value)."""
    return replay_feet(buffer, pay, character)[0]


def widened_space(space: Any, extra: int) -> Any:
    """The observation ``Box`` ``space`` with ``extra`` unbounded values appended."""
    from gymnasium import spaces

    low = np.concatenate([space.low, np.full(extra, -np.inf, dtype=space.dtype)])
    high = np.concatenate([space.high, np.full(extra, np.inf, dtype=space.dtype)])
    return spaces.Box(low, high, dtype=space.dtype)


def widen_buffer(buffer: Any, clocks: np.ndarray, next_clocks: np.ndarray) -> None:
    """Append the stride clock to every stored observation and next observation of ``buffer`` (in place).

    :param clocks: ``(rows, feet)`` clocks of the stored observations (:func:`replay_feet`); rows not
        stored yet get zeros.
    :param next_clocks: the same for the next observations.
    """
    rows = len(clocks)
    for name, values in (("observations", clocks), ("next_observations", next_clocks)):
        stored = getattr(buffer, name)
        extra = np.zeros(stored.shape[:-1] + (values.shape[1],), dtype=stored.dtype)
        extra[:rows, 0] = values
        setattr(buffer, name, np.concatenate([stored, extra], axis=-1))
    buffer.observation_space = widened_space(buffer.observation_space, clocks.shape[1])
    buffer.obs_shape = buffer.observation_space.shape


def _inserted(old: Any, new_shape: tuple[int, ...], at: int, fill: float) -> Any:
    """``old`` with ``fill`` inserted at index ``at`` of the one axis where ``new_shape`` is longer."""
    import torch

    (axis,) = [index for index, (a, b) in enumerate(zip(old.shape, new_shape)) if a != b]
    extra = new_shape[axis] - old.shape[axis]
    shape = list(old.shape)
    shape[axis] = extra
    head, tail = old.narrow(axis, 0, at), old.narrow(axis, at, old.shape[axis] - at)
    return torch.cat([head, torch.full(shape, fill, dtype=old.dtype, device=old.device), tail], dim=axis)


def _input_fill(name: str, old: Any, mean: float, var: float) -> float:
    """What a new input's entry of ``name`` starts at: the identity of a batch normalisation
    (scale 1, shift 0, the stored clocks' running mean and variance) and zero weights elsewhere."""
    leaf = name.rsplit(".", 1)[-1]
    if leaf in ("ra_mean", "running_mean"):
        return mean
    if leaf in ("ra_var", "running_var"):
        return var
    if leaf == "scale" or (leaf == "weight" and old.dim() == 1):
        return 1.0
    return 0.0


def widen_model(source: Path, target: Path, algorithm: str, extra: int, mean: float, var: float) -> dict[str, int]:
    """Save the SB3 off-policy model of ``source`` to ``target`` with ``extra`` observation values
    appended, which its first layers read through zero weights (see the module docstring).

    :param algorithm: the model's class as ``"module:Class"`` (the checkpoint record's).
    :param mean: the running mean a batch normalisation starts with at the new (normalised) inputs.
    :param var: their running variance.
    :return: how many tensors of the policy and of the optimizers' moments were widened.
    """
    import torch
    from stable_baselines3.common.save_util import load_from_zip_file

    module, _, name = algorithm.partition(":")
    cls = getattr(importlib.import_module(module), name)
    data, params, variables = load_from_zip_file(source, device="cpu")
    width = int(data["observation_space"].shape[0])
    data["observation_space"] = widened_space(data["observation_space"], extra)
    data["_last_obs"] = data["_last_original_obs"] = None  # the fork's first episode starts from a reset
    model = cls(policy=data["policy_class"], env=None, device="cpu", _init_setup_model=False)
    model.__dict__.update(data)
    model._setup_model()
    shapes = {key: tuple(value.shape) for key, value in model.policy.state_dict().items()}
    widened = {"policy": 0, "optimizer moments": 0}
    for key, value in params["policy"].items():
        if tuple(value.shape) != shapes[key]:
            params["policy"][key] = _inserted(value, shapes[key], width, _input_fill(key, value, mean, var))
            widened["policy"] += 1
    for optimizer_name in ("actor.optimizer", "critic.optimizer"):
        optimizer = getattr(model, optimizer_name.split(".")[0]).optimizer
        ordered = [parameter for group in optimizer.param_groups for parameter in group["params"]]
        for index, moments in params[optimizer_name]["state"].items():
            for key in ("exp_avg", "exp_avg_sq"):
                if key in moments and tuple(moments[key].shape) != tuple(ordered[index].shape):
                    moments[key] = _inserted(moments[key], tuple(ordered[index].shape), width, 0.0)
                    widened["optimizer moments"] += 1
    model.set_parameters(params, exact_match=True, device="cpu")
    for variable, value in (variables or {}).items():
        with torch.no_grad():
            getattr(model, variable).data.copy_(value.data)
    from sb3_tempo.io import atomic_write

    atomic_write(target, lambda tmp: model.save(tmp))
    return widened


def widen_normalizer(source: Path, target: Path, clocks: np.ndarray) -> tuple[float, float]:
    """Write ``source``'s pickled VecNormalize to ``target`` with the clock's statistics appended.

    :param clocks: ``(rows, feet)`` the stored observations' clocks.
    :return: the mean and variance of the clocks after normalisation (what the networks see), over both feet.
    """
    from sb3_tempo.io import atomic_write

    with open(source, "rb") as handle:
        normalizer = pickle.load(handle)
    mean, var = clocks.mean(axis=0).astype(np.float64), clocks.var(axis=0).astype(np.float64) + 1e-6
    rms = normalizer.obs_rms
    rms.mean, rms.var = np.concatenate([rms.mean, mean]), np.concatenate([rms.var, var])
    normalizer.observation_space = widened_space(normalizer.observation_space, clocks.shape[1])
    normalizer.old_obs = None
    normalizer.class_attributes, normalizer.returns = {}, None  # what VecNormalize's pickling drops, absent once unpickled
    atomic_write(target, lambda tmp: Path(tmp).write_bytes(pickle.dumps(normalizer, protocol=pickle.HIGHEST_PROTOCOL)))
    seen = np.clip((clocks - mean) / np.sqrt(var + normalizer.epsilon), -normalizer.clip_obs, normalizer.clip_obs)
    return float(seen.mean()), float(seen.var())


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("source", type=Path, help="a run's checkpoint folder (efficacy.py --checkpoint-dir DIR: DIR/NAME)")
    parser.add_argument("target", type=Path, help="where the relabelled checkpoint goes (a new folder)")
    parser.add_argument("--steps", type=int, required=True, help="the checkpoint's step count")
    parser.add_argument("--stride-weight", type=float, default=0.0, help="the env's stride_weight in the fork (0: none, or the clock alone)")
    parser.add_argument("--stride-scale", type=float, default=0.2, help="the env's stride_scale in the fork")
    parser.add_argument("--observe-stride-clock", action="store_true", help="widen the observations, normaliser and networks by the stride clock")
    parser.add_argument("--energy-weight", type=float, default=0.0, help="the env's energy_weight in the fork: cost per step and kW of servo power")
    parser.add_argument("--motion", default="walk", help="the clip the run trains on")
    parser.add_argument("--json", action="store_true", help="print only the JSON")
    args = parser.parse_args(argv)
    if args.stride_weight < 0 or args.energy_weight < 0:
        print("relabel_stride_pay.py: --stride-weight and --energy-weight: expected >= 0", file=sys.stderr)
        return 2
    if args.stride_weight == 0 and args.energy_weight == 0 and not args.observe_stride_clock:
        print("relabel_stride_pay.py: nothing to relabel: expected --stride-weight > 0, --energy-weight > 0 or --observe-stride-clock", file=sys.stderr)
        return 2

    from sb3_tempo.envs import CMUHumanoidEnv
    from sb3_tempo.io import atomic_write

    files = sorted(args.source.glob(f"{CHECKPOINT_PREFIX}*_{args.steps}_steps.*"))
    by_role = {role: [path for path in files if path.name.startswith(f"{CHECKPOINT_PREFIX}_{role}")] for role in ("replay_buffer", "vecnormalize", "checkpoint")}
    models = [path for path in files if path.name == f"{CHECKPOINT_PREFIX}_{args.steps}_steps.zip"]
    if not by_role["replay_buffer"]:
        print(f"relabel_stride_pay.py: {args.source}: no replay buffer of a checkpoint at {args.steps} steps", file=sys.stderr)
        return 2
    if args.observe_stride_clock and not (models and by_role["vecnormalize"] and by_role["checkpoint"]):
        print(f"relabel_stride_pay.py: {args.source}: --observe-stride-clock needs the checkpoint's model, VecNormalize and record at {args.steps} steps", file=sys.stderr)
        return 2
    if args.target.exists() and any(args.target.iterdir()):
        print(f"relabel_stride_pay.py: {args.target}: not empty; the relabelled checkpoint needs a new folder", file=sys.stderr)
        return 2
    env = CMUHumanoidEnv(
        args.motion, stride_weight=args.stride_weight, stride_scale=args.stride_scale, observe_stride_clock=args.observe_stride_clock,
        energy_weight=args.energy_weight,
    )  # fmt: skip
    buffer_file = by_role["replay_buffer"][0]
    with open(buffer_file, "rb") as handle:
        buffer = pickle.load(handle)
    rows = _storage_order(buffer)[0]
    pays = np.zeros(rows, dtype=np.float32)
    if env.stride_pay is not None:
        pays, clocks, next_clocks = replay_feet(buffer, env.stride_pay, env.character)
    costs = power = np.zeros(rows, dtype=np.float32)
    if args.energy_weight > 0:
        costs, power = energy_costs(buffer, env, args.energy_weight)
    buffer.rewards[:rows, 0] += pays - costs
    if hasattr(buffer, "env_rewards"):
        buffer.env_rewards[:rows, 0] += pays - costs
    args.target.mkdir(parents=True, exist_ok=True)
    rewritten = [buffer_file]
    report: dict[str, Any] = {}
    if args.observe_stride_clock:
        widen_buffer(buffer, clocks, next_clocks)
        normalizer_file = by_role["vecnormalize"][0]
        seen_mean, seen_var = widen_normalizer(normalizer_file, args.target / normalizer_file.name, clocks)
        record = json.loads(by_role["checkpoint"][0].read_text())
        widened = widen_model(models[0], args.target / models[0].name, record["algorithm"], clocks.shape[1], seen_mean, seen_var)
        rewritten += [normalizer_file, models[0]]
        report.update(
            observation_size=int(buffer.obs_shape[0]), clock_mean=clocks.mean(axis=0).round(4).tolist(),
            clock_std=clocks.std(axis=0).round(4).tolist(), widened_tensors=widened,
        )  # fmt: skip
    for path in files:
        if path not in rewritten:
            shutil.copy2(path, args.target / path.name)
    written = args.target / buffer_file.name
    atomic_write(written, lambda tmp: Path(tmp).write_bytes(pickle.dumps(buffer, protocol=pickle.HIGHEST_PROTOCOL)))
    for record_file in args.target.glob(f"{CHECKPOINT_PREFIX}_checkpoint_{args.steps}_steps.json"):  # it names each file's size
        manifest = json.loads(record_file.read_text())
        for path in rewritten:
            if path.name in manifest.get("sizes", {}):
                manifest["sizes"][path.name] = (args.target / path.name).stat().st_size
        atomic_write(record_file, lambda tmp, text=json.dumps(manifest, indent=1): Path(tmp).write_text(text))
    report = {
        "source": str(args.source), "target": str(args.target), "steps": args.steps, "transitions": rows,
        "stride_weight": args.stride_weight, "stride_scale": args.stride_scale, "observe_stride_clock": args.observe_stride_clock,
        "clip_period_s": float(env.stride_pay.clip_period[0]) if env.stride_pay is not None else None,
        "paid_transitions": int(np.count_nonzero(pays)), "mean_pay_per_transition": float(pays.mean()) if rows else 0.0,
        "mean_pay_per_paid_transition": float(pays[pays > 0].mean()) if np.any(pays > 0) else 0.0,
        "energy_weight": args.energy_weight, "mean_energy_cost_per_transition": float(costs.mean()) if rows else 0.0,
        "mean_servo_power_w": float(power.mean()) if rows and args.energy_weight > 0 else None, **report,
    }  # fmt: skip
    print(json.dumps(report, indent=None if args.json else 2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
