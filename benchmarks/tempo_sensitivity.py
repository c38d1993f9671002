"""Does a trained discriminator see tempo? Its score on the reference clip played at other
cadences, beside its score on the clip and on the policy frames it trained against.

    python benchmarks/tempo_sensitivity.py run4=RUN4_TEMPO.pt run0=RUN0_TEMPO.pt --json

For each factor ``k`` the clip's poses are played ``k`` times as fast (a cycle of
``duration / k``) in two ways: ``scaled`` (the root travels ``k`` times as fast too) and
``same_speed`` (the root covers the clip's ground per second: strides ``1 / k`` as long, what
a policy that steps quicker at the clip's speed does). Windows end at uniform times of the
cycle and are scored as training scores them; ``policy`` rows are windows of the state file's
policy replay buffer (a checkpoint's ``tempo.pt`` keeps it). A discriminator that scores the
quick clip as high as the clip does not reward the clip's cadence.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

DEFAULT_FACTORS = (0.67, 1.0, 1.25, 1.5)


def played_faster(clip: Any, factor: float, same_speed: bool) -> Any:
    """``clip`` with its poses played ``factor`` times as fast; ``same_speed``: the root's ground
    travel per second kept as the clip's (x, y displacement and velocity divided by ``factor``)."""
    qpos, qvel, offset = clip.qpos.copy(), clip.qvel * factor, clip.cycle_offset.copy()
    if same_speed:
        qpos[:, :2] = qpos[0, :2] + (qpos[:, :2] - qpos[0, :2]) / factor
        qvel[:, :2] = clip.qvel[:, :2]
        offset[:2] = offset[:2] / factor
    return dataclasses.replace(clip, qpos=qpos, qvel=qvel, fps=clip.fps * factor, cycle_offset=offset)


def level_means(outputs: dict[str, np.ndarray]) -> dict[str, float]:
    return {key: float(np.mean(value)) for key, value in outputs.items() if key == "d" or key.startswith("d/")}


def policy_windows(payload: dict[str, Any], count: int, rng: np.random.Generator) -> np.ndarray | None:
    """Windows of the state file's policy replay buffer, or ``None`` where it keeps none."""
    from sb3_tempo.training import PolicyReplayBuffer

    state = payload.get("replay_buffer")
    if state is None:
        return None
    buffer = PolicyReplayBuffer.from_state_dict(state)
    return buffer.sample_windows(count, rng) if len(buffer) else None


def sensitivity(tempo_file: str | Path, motion: str, factors: tuple[float, ...], windows: int, seed: int) -> dict[str, Any]:
    """Mean scores (``d`` and per level) of one state file's discriminator on each variant."""
    from sb3_tempo.motion import load_motion
    from sb3_tempo.training.state_file import load_discriminator, load_tempo_file

    payload = load_tempo_file(tempo_file)
    discriminator = load_discriminator(tempo_file)
    dt = float(payload["control_dt"])
    clip = load_motion(motion)
    rng = np.random.default_rng(seed)
    rows = []
    for factor in factors:
        for same_speed in (False, True) if factor != 1.0 else (False,):
            variant = played_faster(clip, factor, same_speed)
            states = variant.window_states(rng.random(windows) * variant.duration, discriminator.max_window, dt)
            rows.append({"variant": "clip" if factor == 1.0 else ("same_speed" if same_speed else "scaled"), "factor": factor,
                         "cycle_s": variant.duration, **level_means(discriminator.score(states))})  # fmt: skip
    policy = policy_windows(payload, windows, rng)
    if policy is not None:
        rows.append({"variant": "policy", "factor": None, "cycle_s": None, **level_means(discriminator.score(policy))})
    return {"tempo_file": str(tempo_file), "levels": list(discriminator.level_names), "control_dt": dt,
            "disc_updates_done": payload.get("disc_updates_done"), "rows": rows}  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("files", nargs="+", help="NAME=PATH of a TempoCallback state file (tempo.pt)")
    parser.add_argument("--motion", default="walk", help="the reference clip (default: %(default)s)")
    parser.add_argument("--factors", type=float, nargs="+", default=list(DEFAULT_FACTORS), help="cadence factors (default: %(default)s)")
    parser.add_argument("--windows", type=int, default=512, help="windows per variant (default: %(default)s)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", action="store_true", help="print JSON only")
    parser.add_argument("--out", type=Path, default=None, help="also write the JSON here")
    args = parser.parse_args(argv)
    if args.windows < 1 or any(not f > 0 for f in args.factors):
        parser.error("--windows and --factors: expected positive numbers")
    named = {}
    for item in args.files:
        name, sep, path = item.partition("=")
        if not sep or not Path(path).is_file():
            parser.error(f"{item}: expected NAME=PATH of an existing tempo.pt")
        named[name] = path
    result = {"command": " ".join(["python", "benchmarks/tempo_sensitivity.py", *(argv if argv is not None else sys.argv[1:])]),
              "motion": args.motion, "discriminators": {name: sensitivity(path, args.motion, tuple(args.factors), args.windows, args.seed)
                                                          for name, path in named.items()}}  # fmt: skip
    text = json.dumps(result, indent=1)
    if args.out is not None:
        args.out.write_text(text + "\n")
    if args.json:
        print(text)
        return 0
    for name, entry in result["discriminators"].items():
        print(f"{name} ({', '.join(entry['levels'])}):")
        for row in entry["rows"]:
            levels = "  ".join(f"{key} {value:.3f}" for key, value in row.items() if key.startswith("d"))
            cycle = "" if row["cycle_s"] is None else f" x{row['factor']:g} cycle {row['cycle_s']:.2f} s"
            print(f"  {row['variant']:>10}{cycle}: {levels}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
