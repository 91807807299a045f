"""pytest-benchmark measurements (no timed assertions).  Numbers:

    .venv/bin/python -m pytest tests/bench --benchmark-enable

In the default run (``--benchmark-disable``) each body runs once, as a smoke test.
"""

import math

import pytest

from uavform.app import config
from uavform.app.runner import run
from uavform.controllers.feedback_linearization import FeedbackLinearizationController
from uavform.controllers.robust import RobustController
from uavform.controllers.sliding_mode import SlidingModeController
from uavform.types import FormationSetpoint, VehicleState

OWN = VehicleState(1.0, 150.0, 20.0, 900.0, math.pi, 20.0, 0.01, 0.0)
LEADER = VehicleState(1.0, 0.0, 0.0, 1000.0, math.pi - 0.1, 17.5, 0.1, 0.0, 0.2, 0.01)
SP = FormationSetpoint(100.0, 5 * math.pi / 4)


@pytest.mark.benchmark
@pytest.mark.parametrize(
    "ctrl", [FeedbackLinearizationController(), SlidingModeController(), RobustController()],
    ids=["C1", "C2", "C3"],
)  # fmt: skip
def test_controller_step(benchmark, ctrl):
    lead = LEADER.pose() if ctrl.name == "C3" else LEADER
    mem = ctrl.step(0.99, OWN, lead, SP, ctrl.reset()).memory
    res = benchmark(ctrl.step, 1.0, OWN, lead, SP, mem)
    assert all(math.isfinite(x) for x in res.output.as_tuple())


@pytest.mark.benchmark
def test_ch4_c2_scenario_end_to_end(benchmark):
    """§4.4.2 at 100 Hz: 200 s simulated (the target is >= 1000x real time)."""
    sc = config.load(config.resolve("ch4_c2_turns"))
    res = benchmark.pedantic(run, args=(sc,), rounds=1, iterations=1)
    assert res.steps == 20000
