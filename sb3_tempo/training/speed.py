"""How fast a model learns: the timing the speed benchmarks share (``benchmarks/*_speed.py``).

:func:`learning_speed` runs a warm-up ``learn`` (allocations, the discriminator's first
updates, an off-policy model's collection before learning starts), then times a second one
that goes on from it, and lets the callbacks' background discriminator updates finish
before returning, so that nothing is left running into the next measurement.
"""

from __future__ import annotations

import argparse
import time
from typing import Any, Sequence


def learning_speed(model: Any, steps: int, warm_up: int, callbacks: Sequence[Any] = ()) -> float:
    """Env steps per second of ``model.learn(steps)`` after ``model.learn(warm_up)``.

    :param model: an SB3 algorithm with its env attached.
    :param steps: env steps to time.
    :param warm_up: env steps learned first, untimed.
    :param callbacks: the callbacks of both ``learn`` calls (a TempoCallback's trainer is finished after them).
    """
    callbacks = list(callbacks)
    model.learn(warm_up, callback=callbacks)
    done = model.num_timesteps
    started = time.perf_counter()
    model.learn(steps, callback=callbacks, reset_num_timesteps=False)
    wall = time.perf_counter() - started
    for callback in callbacks:
        trainer = getattr(callback, "trainer", None)
        if trainer is not None:
            trainer.finish()
    return (model.num_timesteps - done) / wall


def add_allocator_argument(parser: argparse.ArgumentParser) -> None:
    """Give a speed benchmark ``--allocator {kept,system}`` (read by :func:`apply_allocator`)."""
    parser.add_argument(
        "--allocator", choices=("kept", "system"), default="kept",
        help="kept: sb3_tempo.training.keep_freed_memory(), as training does; system: glibc's defaults (default: %(default)s)",
    )  # fmt: skip


def apply_allocator(choice: str) -> bool:
    """Apply ``--allocator`` before anything is built; return whether freed memory is kept (what the record says).

    :param choice: ``"kept"`` or ``"system"``.
    """
    from sb3_tempo.training.allocator import keep_freed_memory

    return keep_freed_memory() if choice == "kept" else False


__all__ = ["add_allocator_argument", "apply_allocator", "learning_speed"]
