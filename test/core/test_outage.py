"""Tests of the outage solver: which mechanization drives the solution in an outage."""

import math

from riss_kfpci.core import riss
from riss_kfpci.core.config import Method
from riss_kfpci.core.kfpci import NoPci
from riss_kfpci.core.outage import OutageSolver

NAV = riss.RissState(0.77, -1.33, 75.0, 1.0, 8.4, 5.4)


class FixedStepPci(NoPci):
    """A PCI component that asks for a fixed azimuth step at every sample."""

    def __init__(self, step_rad: float):
        self.step_rad = step_rad
        self.outages = 0
        self.ends = 0

    def start_outage(self) -> None:
        self.outages += 1

    def end_outage(self) -> None:
        self.ends += 1

    def outage_step(self) -> float | None:
        return self.step_rad


def test_kf_never_runs_a_second_mechanization():
    solver = OutageSolver(Method.KF, NoPci())
    assert not solver.runs_mechanization_ii and not solver.active


def test_dead_reckoning_uses_the_raw_sensors():
    solver = OutageSolver(Method.DR, NoPci())
    solver.step(NAV, raw_rate_radps=0.05, raw_speed_mps=10.0, compensated_radps=0.0,
                speed_mps=12.0, dt_s=0.1, stationary=False)
    assert solver.active
    assert solver.secondary == riss.step(NAV, 0.05, 10.0, 0.1)


def test_kfpci_runs_the_compensated_sensors_with_the_pci_step():
    pci = FixedStepPci(0.01)
    solver = OutageSolver(Method.KFPCI, pci)
    solver.step(NAV, 0.05, 10.0, 0.0, 12.0, 0.1, False)
    expected = riss.step(NAV, 0.0, 12.0, 0.1)
    assert solver.secondary.azimuth_rad == expected.azimuth_rad - 0.01
    assert pci.outages == 1
    solver.step(NAV, 0.05, 10.0, 0.0, 12.0, 0.1, False)
    assert pci.outages == 1  # one start per outage
    solver.end()
    solver.end()  # GPS messages after the outage's end
    assert pci.ends == 1 and not solver.active


def test_feedback_moves_mechanization_ii_of_kfpci_only():
    for method, moved in ((Method.KFPCI, True), (Method.DR, False)):
        solver = OutageSolver(method, NoPci())
        solver.step(NAV, 0.0, 10.0, 0.0, 10.0, 0.1, False)
        before = solver.secondary
        solver.on_feedback(1.0, 2.0, math.radians(1.0))
        assert (solver.secondary != before) is moved
        solver.end()
        assert not solver.active and solver.secondary is None
