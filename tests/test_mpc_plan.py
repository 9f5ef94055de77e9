"""The previous plan moved forward in time (agents/mpc_plan.py)."""

from __future__ import annotations

import numpy as np
import pytest

from agents.mpc_plan import shift_plan, stages_elapsed


def test_one_control_period_is_its_share_of_a_stage():
    assert stages_elapsed(0.05, 0, 0.1) == pytest.approx(0.5)
    assert stages_elapsed(0.05, 2, 0.1) == pytest.approx(1.5)  # two fallbacks since the plan was made


def test_shift_reads_between_stages_and_holds_the_last():
    plan = np.column_stack([np.arange(5.0), 10.0 * np.arange(5.0)])
    out = shift_plan(plan, 1.5)
    np.testing.assert_allclose(out[:, 0], [1.5, 2.5, 3.5, 4.0, 4.0])
    np.testing.assert_allclose(out[:, 1], 10.0 * out[:, 0])
    np.testing.assert_allclose(shift_plan(np.arange(4.0), 0.0), np.arange(4.0))
    assert shift_plan(np.arange(4.0), 0.25, n=6).shape == (6,)
