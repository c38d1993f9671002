"""sb3_tempo.training.speed.learning_speed: only the second learn is timed, and trainers are finished."""

from __future__ import annotations

import types

import pytest

from sb3_tempo.training import speed


class FakeClock:
    def __init__(self) -> None:
        self.now = 0.0

    def perf_counter(self) -> float:
        return self.now


class FakeModel:
    """learn(n) advances the clock 10 ms per step and counts steps as SB3 does."""

    def __init__(self, clock: FakeClock, seconds_per_warm_up_step: float) -> None:
        self.clock, self.num_timesteps, self.calls = clock, 0, []
        self.seconds_per_warm_up_step = seconds_per_warm_up_step

    def learn(self, steps: int, callback=None, reset_num_timesteps: bool = True) -> None:
        self.calls.append((steps, reset_num_timesteps, list(callback)))
        warm_up = reset_num_timesteps
        self.clock.now += steps * (self.seconds_per_warm_up_step if warm_up else 0.01)
        self.num_timesteps += steps


def test_learning_speed_times_only_the_steps_after_the_warm_up(monkeypatch):
    clock = FakeClock()
    monkeypatch.setattr(speed, "time", types.SimpleNamespace(perf_counter=clock.perf_counter))
    model = FakeModel(clock, seconds_per_warm_up_step=1.0)  # a slow warm-up must not count
    finished = []
    callback = types.SimpleNamespace(trainer=types.SimpleNamespace(finish=lambda: finished.append(True)))
    plain_callback = object()
    rate = speed.learning_speed(model, steps=200, warm_up=50, callbacks=[callback, plain_callback])
    assert rate == pytest.approx(100.0)
    assert [(steps, reset) for steps, reset, _ in model.calls] == [(50, True), (200, False)]
    assert all(callbacks == [callback, plain_callback] for _, _, callbacks in model.calls)
    assert finished == [True]
