"""A missing QP solver stops a planner at construction with an error that says what to install."""

import re
import sys

import pytest

from baselines.shield import VOShield
from baselines.vo_mpc import VOMPC


@pytest.fixture
def without(monkeypatch):
    def hide(module: str) -> None:
        monkeypatch.setitem(sys.modules, module, None)  # `import module` now raises ImportError

    return hide


def test_shield_without_daqp_fails_at_construction(without):
    without("daqp")
    with pytest.raises(ImportError, match=r"the VO shield needs the QP solver 'daqp'.*pip install daqp"):
        VOShield()


def test_planner_without_its_solver_fails_at_construction(without):
    without("daqp")
    with pytest.raises(ImportError, match=r"the VO-MPC \(solver='dense'\) needs the QP solver 'daqp'"):
        VOMPC()
    VOMPC(solver="cvxpy")  # the reference path does not need daqp


def test_cvxpy_planner_without_clarabel_fails_at_construction(without):
    without("clarabel")
    with pytest.raises(ImportError, match=r"the VO-MPC \(solver='cvxpy'\) needs the QP solver 'clarabel'"):
        VOMPC(solver="cvxpy")


def test_registry_policy_without_daqp_fails_before_any_step(without):
    from baselines.lab.registry import make_policy

    without("daqp")
    for name in ("vo-mpc", "det-mpc", "goal+shield"):
        expected = re.escape(f"policy '{name}' is not available here: ") + ".*pip install daqp"
        with pytest.raises(ValueError, match=expected):
            make_policy(name)
