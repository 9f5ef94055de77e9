"""The actuation delay line."""

from __future__ import annotations

import numpy as np
import pytest

from mpc_gym.delay import BatchDelayLine, DelayLine, delay_steps


@pytest.mark.parametrize("delay,steps", [(0.0, 0), (0.01, 1), (0.1, 10), (0.25, 25)])
def test_delay_steps(delay, steps):
    assert delay_steps(delay, 0.01) == steps


@pytest.mark.parametrize("bad", [-0.01, 0.015, float("nan"), "abc", None])
def test_delay_steps_rejects_non_multiples(bad):
    with pytest.raises(ValueError, match="multiple of the physics step"):
        delay_steps(bad, 0.01)


def test_delay_line_holds_exactly_the_unapplied_commands():
    line = DelayLine(10)
    assert line.feed(1.0, 5) == [0.0] * 5
    assert line.pending == [0.0] * 5 + [1.0] * 5
    assert line.feed(2.0, 5) == [0.0] * 5
    assert line.feed(3.0, 5) == [1.0] * 5
    assert line.pending == [2.0] * 5 + [3.0] * 5
    line.reset()
    assert line.pending == [0.0] * 10


def test_zero_delay_applies_at_once():
    line = DelayLine(0)
    assert line.feed(0.7, 5) == [0.7] * 5


def test_batch_line_matches_scalar_line():
    rng = np.random.default_rng(1)
    batch = BatchDelayLine(7, 3)
    singles = [DelayLine(7) for _ in range(3)]
    for _ in range(20):
        cmd = rng.uniform(-1, 1, 3)
        out = batch.feed(cmd, 5)
        for i, line in enumerate(singles):
            np.testing.assert_array_equal(out[:, i], line.feed(float(cmd[i]), 5))
    batch.reset(np.array([True, False, False]))
    assert np.all(batch.pending[0] == 0.0)
    np.testing.assert_array_equal(batch.pending[1], singles[1].pending)


def test_batch_line_with_per_car_lags_matches_scalar_lines():
    lags = np.array([0, 3, 7, 5])
    batch = BatchDelayLine(lags, 4, capacity=9)
    singles = [DelayLine(k) for k in lags]
    rng = np.random.default_rng(0)
    for _ in range(12):
        v = rng.uniform(-1, 1, 4)
        applied = batch.feed(v, 5)
        for i, line in enumerate(singles):
            np.testing.assert_array_equal(applied[:, i], line.feed(float(v[i]), 5))
            np.testing.assert_array_equal(batch.pending[i, 9 - lags[i]:], line.pending)
            assert np.all(batch.pending[i, :9 - lags[i]] == 0.0)
    batch.set_steps(np.array([9, 9]), np.array([0, 1]))
    assert list(batch.steps) == [9, 9, 7, 5]
    with pytest.raises(ValueError, match="per-car"):
        batch.set_steps(10)
