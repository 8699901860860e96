"""
riss_kfpci_calibrate: the engine's sensor parameters from a recorded drive, as a params file.

::

    riss_kfpci_calibrate BAG --output PARAMS.yaml [--report DIR] [--params FILE] [--quiet]

From the bag's inputs only (never /reference/*): the gyro's Allan deviation over the stretches
at rest (angle random walk, bias instability) and its bias drift between stops, the odometer's
lag and scale against GPS velocity, the GPS noise, and the stop test's thresholds from the
at-rest noise. Writes a ROS 2 parameter file (``riss_kfpci_node: ros__parameters:``) that
``riss_kfpci_replay --params`` and the node's ``--ros-args --params-file`` both take: each value
with a comment saying where it came from, clamped to its valid range, followed by everything of
``--params`` (topic names, message types) it does not set. ``--report DIR`` writes report.md,
allan.png and odometer_lag.png. Outputs appear complete or not at all. Exit status 0 on success,
2 on any error (one line on stderr), 130 / 143 on SIGINT / SIGTERM.
"""

import argparse
import logging
import math
from pathlib import Path
import sys
from typing import Any, Iterable, Iterator, Sequence

from riss_kfpci.cli.common import (
    BAG_HELP,
    check_bag_path,
    check_output_path,
    check_report_path,
    CliError,
    load_config,
    OnelineParser,
    open_inputs,
    run_cli,
    with_progress,
)
from riss_kfpci.core.config import EngineConfig
from riss_kfpci.core.engine import EngineStatus
from riss_kfpci.core.replay import iter_offline
from riss_kfpci.core.samples import Sample
from riss_kfpci.io.atomic import atomic_path
from riss_kfpci.io.calibration import (
    calibrate,
    Calibration,
    CalibrationError,
    DriveRecorder,
    params_yaml,
)
from riss_kfpci.io.calibration_report import write_calibration_report
from riss_kfpci.io.params import load_parameters

_LOG = logging.getLogger('riss_kfpci')


def _parser() -> argparse.ArgumentParser:
    parser = OnelineParser(
        prog='riss_kfpci_calibrate',
        description='Estimate the gyro noise (Allan deviation at rest), its bias drift, the '
                    "odometer's lag and scale against GPS velocity, the GPS noise and the stop "
                    "test's thresholds from a bag's inputs (never /reference/*), and write them "
                    "as a ROS 2 params file for riss_kfpci_replay --params and the node's "
                    '--ros-args --params-file. The bag needs GPS fixes, at least 60 s of inputs '
                    'and stops of 10 s or more (odometer zero, GPS speed near zero).',
        epilog='Writes gyro_noise_radps, gyro_bias_std_radps (and gyro_bias_corr_time_s where '
               'the stops resolve it), gyro_bias_init_std_radps, stop_window_s, '
               'stop_gyro_rate_max_radps, odo_lag_s, odo_scale_init_std and the GPS noise '
               'defaults (floors only where the receiver reports less than half the measured), '
               'each with a comment saying where it came from; what the drive cannot tell keeps '
               'its default, with a warning.')
    parser.add_argument('bag', type=Path, help=BAG_HELP)
    parser.add_argument('--output', '-o', type=Path, required=True, metavar='PARAMS.yaml',
                        help='params file to write (must not exist)')
    parser.add_argument('--report', type=Path, default=None, metavar='DIR',
                        help='write report.md, allan.png and odometer_lag.png into this new (or '
                             'empty) folder')
    parser.add_argument('--params', type=Path, default=None, metavar='FILE',
                        help="yaml parameters (flat or the ROS 2 form): the bag's topic names "
                             'and message types, and the priors (kept in the output where not '
                             'calibrated)')
    parser.add_argument('--quiet', '-q', action='store_true', help='log warnings only')
    return parser


def _carried(params: Path | None, config: EngineConfig, node: dict) -> dict[str, Any]:
    """What --params sets (engine values other than the defaults, node values), to keep."""
    if params is None:
        return {}
    defaults = EngineConfig().to_mapping()
    engine = {k: v for k, v in config.to_mapping().items() if not _same(v, defaults[k])}
    return {**engine, **node}


def _same(a: Any, b: Any) -> bool:
    """Equal, NaN (unset) equal to NaN."""
    nan = isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b)
    return nan or a == b


def _log_figures(cal: Calibration) -> None:
    for name, entry in cal.entries.items():
        _LOG.info('%s = %.6g: %s', name, entry.value, entry.source)


def _calibrate(args) -> int:
    check_bag_path(args.bag)
    check_output_path(args.output)
    check_report_path(args.report)
    config, node = load_config(args.params, None)
    bag = open_inputs(args.bag, node)
    recorder = DriveRecorder(config)

    def recorded(samples: Iterable[Sample]) -> Iterator[Sample]:
        for sample in samples:
            recorder.add(sample)
            yield sample

    samples = recorded(with_progress(bag.samples(), bag.input_message_count,
                                     'calibrate: reading'))
    thermal = None
    if bag.topics.temperature in bag.topic_types:
        # In the same pass the engine's KF: its gyro bias against the IMU temperature
        status: list[EngineStatus] = []
        for _ in iter_offline(samples, config, final_status=status):
            pass
        thermal = status[0].thermal
    else:
        for _ in samples:
            pass
    try:
        cal = calibrate(recorder.drive(), config, thermal)
    except CalibrationError as error:
        raise CliError(f'{args.bag}: {error}') from None
    _log_figures(cal)
    for warning in cal.warnings():
        _LOG.warning('%s: %s', args.bag, warning)
    header = (f'riss_kfpci_calibrate {args.bag}' + (f' --params {args.params}' if args.params
                                                    else '')
              + '\nEach value: where it came from. Use: riss_kfpci_replay BAG --params FILE, '
                'or the node with --ros-args --params-file FILE.')
    text = params_yaml(cal.entries, _carried(args.params, config, node), header)
    with atomic_path(args.output) as staging:
        staging.write_text(text, encoding='utf-8')
        load_parameters(staging)  # the file reads back as the tools and the node read it
    if args.report is not None:
        with atomic_path(args.report, replace_empty_folder=True) as staging:
            files = write_calibration_report(staging, cal, str(args.bag),
                                             str(args.params) if args.params else None)
        _LOG.info('wrote %d file(s) to %s', len(files), args.report)
    _LOG.info('wrote %d calibrated parameter(s) to %s', len(cal.entries), args.output)
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Console entry point; returns the exit status."""
    return run_cli('riss_kfpci_calibrate', _parser(), _calibrate, argv)


if __name__ == '__main__':
    sys.exit(main())
