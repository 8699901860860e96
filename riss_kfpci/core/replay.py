"""Offline replay: the engine fed straight from samples, deterministic, with simulated outages."""

from typing import Any, Iterable, Iterator, Sequence

from riss_kfpci.core.config import EngineConfig, Method
from riss_kfpci.core.engine import EngineStatus, NavigationEngine
from riss_kfpci.core.gnss import drop_gnss_in_outages, OutageWindow
from riss_kfpci.core.ordering import StampOrderBuffer
from riss_kfpci.core.problems import ProblemLog
from riss_kfpci.core.samples import NavSolution, Sample


def iter_offline(samples: Iterable[Sample], config: EngineConfig | None = None,
                 method: Method = Method.KF, outages: Sequence[OutageWindow] = (),
                 problems: ProblemLog | None = None,
                 pci_decisions: list[dict[str, Any]] | None = None,
                 final_status: list[EngineStatus] | None = None) -> Iterator[NavSolution]:
    """
    Run the engine over samples as a node receives them, GPS withheld inside ``outages``.

    The samples go through the node's stamp-order buffer (no delay) to the engine, so a bag
    read in its log order and the same messages over DDS give the same solutions. A generator:
    samples are consumed and solutions yielded as they come (memory does not grow with the
    input's length); the engine is closed when it ends or is closed.
    :param problems: the engine reports into this log (read its counts afterwards).
    :param pci_decisions: if given, extended at the end with the PCI models of the run and the
        gate's decision on each (``NavigationEngine.pci_decisions``).
    :param final_status: if given, the engine's status at the end is appended to it.
    :return: one solution per gyro sample after initialization.
    """
    config = config or EngineConfig()
    engine = NavigationEngine(config, method, problems=problems)
    order = StampOrderBuffer.for_inputs(config)
    process, push = engine.process, order.push  # the per-sample loop
    try:
        for sample in drop_gnss_in_outages(samples, outages):
            for ordered in push(sample):
                solution = process(ordered)
                if solution is not None:
                    yield solution
        for ordered in order.flush():
            process(ordered)  # no gyro sample after them: no solution
        if pci_decisions is not None:
            pci_decisions.extend(engine.pci_decisions())
        if final_status is not None:
            final_status.append(engine.status())
    finally:
        engine.close()


def run_offline(samples: Iterable[Sample], config: EngineConfig | None = None,
                method: Method = Method.KF, outages: Sequence[OutageWindow] = (),
                problems: ProblemLog | None = None) -> list[NavSolution]:
    """``iter_offline`` collected into a list (see there)."""
    return list(iter_offline(samples, config, method, outages, problems))
