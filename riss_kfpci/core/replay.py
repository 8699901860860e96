"""Offline replay: the engine fed straight from samples, deterministic, with simulated outages."""

from typing import Callable, Iterable, Sequence

from riss_kfpci.core.config import EngineConfig, Method
from riss_kfpci.core.engine import NavigationEngine
from riss_kfpci.core.gnss import drop_gnss_in_outages, OutageWindow
from riss_kfpci.core.samples import NavSolution, Sample


def run_offline(samples: Iterable[Sample], config: EngineConfig | None = None,
                method: Method = Method.KF, outages: Sequence[OutageWindow] = (),
                progress: Callable[[int], None] | None = None) -> list[NavSolution]:
    """
    Run the engine over samples in the given (stamp) order, GPS withheld inside ``outages``.

    :param progress: called with the number of samples consumed, every 10000 samples.
    :return: one solution per gyro sample after initialization.
    """
    engine = NavigationEngine(config, method)
    solutions = []
    try:
        for count, sample in enumerate(drop_gnss_in_outages(samples, outages), start=1):
            solution = engine.process(sample)
            if solution is not None:
                solutions.append(solution)
            if progress is not None and count % 10000 == 0:
                progress(count)
    finally:
        engine.close()
    return solutions
