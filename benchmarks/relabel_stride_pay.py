"""Fork an off-policy checkpoint into one whose replay buffer already holds the stride pay.

A fork that adds ``stride_weight`` to the env (``efficacy.py --fork-from ... --env
'{"stride_weight": W}'``) would otherwise learn from a buffer whose stored rewards lack the pay
on every transition collected before the fork: most of what it samples at first. This copies a
checkpoint (model, VecNormalize statistics, discriminator, checkpoint record) and adds to each
stored transition's reward the pay the env would have given it: the feet are read back from the
stored observations (:func:`sb3_tempo.envs.stride_pay.foot_heights_from_observations`), each
episode is replayed through :class:`~sb3_tempo.envs.stride_pay.StridePay` from its first stored
step, and a terminating step pays nothing, as in the env.

    python benchmarks/relabel_stride_pay.py SOURCE_DIR/run4-seed1 TARGET_DIR/run4-seed1 --steps 201555 \\
        --stride-weight 3 [--stride-scale 0.2] [--motion walk] [--json]

Then fork from ``TARGET_DIR`` with the same ``--env`` options. Prints what it paid as JSON.
"""

from __future__ import annotations

import argparse
import json
import pickle
import shutil
import sys
from pathlib import Path
from typing import Any

import numpy as np

CHECKPOINT_PREFIX = "efficacy"


def stride_pays(buffer: Any, pay: Any, character: Any) -> np.ndarray:
    """The stride pay of every stored transition of a one-env replay buffer ``(rows,)`` (float32), in storage order.

    :param buffer: an SB3 ``ReplayBuffer`` of :class:`~sb3_tempo.envs.HumanoidEnv` observations (``n_envs`` 1).
    :param pay: a :class:`~sb3_tempo.envs.stride_pay.StridePay` of the env's clip (one world).
    :param character: the env's character spec.
    """
    from sb3_tempo.envs.stride_pay import foot_heights_from_observations

    if buffer.n_envs != 1:
        raise ValueError(f"buffer: expected a one-env replay buffer, got n_envs={buffer.n_envs}")
    if buffer.optimize_memory_usage:
        raise ValueError("buffer: a buffer with optimize_memory_usage keeps no next observations to read the feet from")
    rows = buffer.buffer_size if buffer.full else buffer.pos
    order = np.roll(np.arange(rows), -buffer.pos) if buffer.full else np.arange(rows)  # oldest first
    before = foot_heights_from_observations(buffer.observations[order, 0], character)
    after = foot_heights_from_observations(buffer.next_observations[order, 0], character)
    dones, timeouts = buffer.dones[order, 0] > 0.5, buffer.timeouts[order, 0] > 0.5
    pays = np.zeros(rows, dtype=np.float32)
    step = 0
    for index in range(rows):
        if index == 0 or dones[index - 1]:
            pay.start(slice(None), np.array([0]), before[index : index + 1])
            step = 0
        step += 1
        value = pay.pay_one(after[index : index + 1], step)
        pays[order[index]] = 0.0 if dones[index] and not timeouts[index] else value
    return pays


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("source", type=Path, help="a run's checkpoint folder (efficacy.py --checkpoint-dir DIR: DIR/NAME)")
    parser.add_argument("target", type=Path, help="where the relabelled checkpoint goes (a new folder)")
    parser.add_argument("--steps", type=int, required=True, help="the checkpoint's step count")
    parser.add_argument("--stride-weight", type=float, required=True, help="the env's stride_weight in the fork")
    parser.add_argument("--stride-scale", type=float, default=0.2, help="the env's stride_scale in the fork")
    parser.add_argument("--motion", default="walk", help="the clip the run trains on")
    parser.add_argument("--json", action="store_true", help="print only the JSON")
    args = parser.parse_args(argv)

    from sb3_tempo.envs import CMUHumanoidEnv
    from sb3_tempo.io import atomic_write

    files = sorted(args.source.glob(f"{CHECKPOINT_PREFIX}*_{args.steps}_steps.*"))
    buffers = [path for path in files if "replay_buffer" in path.name]
    if not buffers:
        print(f"relabel_stride_pay.py: {args.source}: no replay buffer of a checkpoint at {args.steps} steps", file=sys.stderr)
        return 2
    if args.target.exists() and any(args.target.iterdir()):
        print(f"relabel_stride_pay.py: {args.target}: not empty; the relabelled checkpoint needs a new folder", file=sys.stderr)
        return 2
    env = CMUHumanoidEnv(args.motion, stride_weight=args.stride_weight, stride_scale=args.stride_scale)
    with open(buffers[0], "rb") as handle:
        buffer = pickle.load(handle)
    pays = stride_pays(buffer, env.stride_pay, env.character)
    rows = len(pays)
    buffer.rewards[:rows, 0] += pays
    if hasattr(buffer, "env_rewards"):
        buffer.env_rewards[:rows, 0] += pays
    args.target.mkdir(parents=True, exist_ok=True)
    for path in files:
        if path != buffers[0]:
            shutil.copy2(path, args.target / path.name)
    written = args.target / buffers[0].name
    atomic_write(written, lambda tmp: Path(tmp).write_bytes(pickle.dumps(buffer, protocol=pickle.HIGHEST_PROTOCOL)))
    for record in args.target.glob(f"{CHECKPOINT_PREFIX}_checkpoint_{args.steps}_steps.json"):  # it names each file's size
        manifest = json.loads(record.read_text())
        if written.name in manifest.get("sizes", {}):
            manifest["sizes"][written.name] = written.stat().st_size
            atomic_write(record, lambda tmp, text=json.dumps(manifest, indent=1): Path(tmp).write_text(text))
    report = {
        "source": str(args.source), "target": str(args.target), "steps": args.steps, "transitions": rows,
        "stride_weight": args.stride_weight, "stride_scale": args.stride_scale,
        "clip_period_s": float(env.stride_pay.clip_period[0]), "paid_transitions": int(np.count_nonzero(pays)),
        "mean_pay_per_transition": float(pays.mean()) if rows else 0.0,
        "mean_pay_per_paid_transition": float(pays[pays > 0].mean()) if np.any(pays > 0) else 0.0,
    }  # fmt: skip
    print(json.dumps(report, indent=None if args.json else 2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
