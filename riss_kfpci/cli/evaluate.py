"""
riss_kfpci_evaluate: the paper's section 5 on a bag with a reference track.

::

    riss_kfpci_evaluate BAG [--durations 60 120] [--count 10] [--outage START_S:DURATION_S]...
                        [--report DIR] [--methods dr kf kfpci] [--error-model closed_loop|paper]
                        [--params FILE] [--seed N|none]

For each outage duration, ``count`` windows are placed by the rule of ``outages.PlacementRule``
(or the ``--outage`` windows are used, grouped by duration); each method runs once over the
whole bag with all of that duration's windows (they are separated by GPS time), and its solution
is compared with ``/reference/fix``. Prints the per-outage and summary tables; with ``--report``
writes report.md, results.json and PNG plots into DIR. The bag is read once. Exit status 0 on
success, 2 on any error (one line on stderr).
"""

import argparse
from collections import defaultdict
import logging
import math
from pathlib import Path
import sys
from typing import Sequence

from riss_kfpci.cli.common import (
    check_bag_path,
    CliError,
    load_config,
    OnelineParser,
    outage_spec,
    outage_windows,
    run_cli,
    run_method,
)
from riss_kfpci.core.config import EngineConfig, ErrorModelKind, Method
from riss_kfpci.core.constants import NS_PER_S
from riss_kfpci.io.bags import read_bag
from riss_kfpci.io.metrics import ERROR_THRESHOLD_M, evaluate_method, track_from_poses
from riss_kfpci.io.outages import drive_profile, moving_fraction, place_outages, PlacementRule
from riss_kfpci.io.report import EvaluationCase, method_label, text_report, write_report

_LOG = logging.getLogger('riss_kfpci')
DEFAULT_DURATIONS_S = (60.0, 120.0)
DEFAULT_METHODS = (Method.DR, Method.KF, Method.KFPCI)


def seed_arg(text: str) -> int | None:
    """Parse a seed: an integer, or 'none' for deterministic slot-centre placement."""
    if text.lower() == 'none':
        return None
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f'bad seed {text!r}: an integer or none') from None


def positive_float(text: str) -> float:
    """Parse a finite number > 0 (argparse type)."""
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value > 0.0):
        raise argparse.ArgumentTypeError(f'expected a positive number of seconds, got {text!r}')
    return value


def positive_int(text: str) -> int:
    """Parse an integer >= 1 (argparse type)."""
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise argparse.ArgumentTypeError(f'expected a positive integer, got {text!r}')
    return value


def choose_methods(requested: Sequence[str] | None) -> list[Method]:
    """The requested methods in order without repeats, or the defaults."""
    if requested:
        return list(dict.fromkeys(Method(m) for m in requested))
    return list(DEFAULT_METHODS)


def given_groups(specs: Sequence[tuple[float, float]]) -> dict[float, list[tuple[float, float]]]:
    """Group --outage (start_s, duration_s) specs by duration; CliError if a group overlaps."""
    groups = defaultdict(list)
    for spec in sorted(specs):
        groups[spec[1]].append(spec)
    for duration_s, group in groups.items():
        for (a, _), (b, _) in zip(group, group[1:]):
            if b < a + duration_s:
                raise CliError(f'outages overlap: {a:g}:{duration_s:g} and {b:g}:{duration_s:g}'
                               f' (one run per duration holds all its windows)')
    return dict(sorted(groups.items()))


def plan_cases(args, data, config: EngineConfig) -> list[dict]:
    """Outage sets: the given windows grouped by duration, or one placed set per duration."""
    profile = drive_profile(data.samples, config.heading_init_min_speed_mps)
    speed_ns, speed_mps, heading_ns = (profile.speed_ns, profile.speed_mps,
                                       profile.first_heading_ns)
    if args.outage:
        if args.durations is not None:
            _LOG.info('--outage given: --durations and --count are ignored')
        cases = []
        for duration_s, group in given_groups(args.outage).items():
            windows = outage_windows(group, data.start_ns)
            for w in windows:
                if heading_ns is None or w.start_ns < heading_ns:
                    _LOG.warning('the outage at %g s starts before the filter has a heading '
                                 'from GPS while moving: it measures initialization',
                                 (w.start_ns - data.start_ns) / NS_PER_S)
            cases.append({'name': f'outages_{duration_s:g}s', 'windows': tuple(windows),
                          'rule': f'{len(windows)} window(s) of {duration_s:g} s given on the '
                                  f'command line', 'warning': None,
                          'fractions': tuple(moving_fraction(speed_ns, speed_mps, w)
                                             for w in windows)})
        return cases
    reference = data.reference
    start_ns = max(data.start_ns, reference[0].stamp_ns)
    end_ns = min(data.end_ns, reference[-1].stamp_ns)
    cases = []
    for duration_s in args.durations or DEFAULT_DURATIONS_S:
        rule = PlacementRule(duration_s=duration_s, count=args.count, seed=args.seed)
        placement = place_outages(speed_ns, speed_mps, start_ns, end_ns, rule, heading_ns)
        if placement.warning:
            _LOG.warning('%g s outages: %s', duration_s, placement.warning)
        cases.append({'name': f'outages_{duration_s:g}s', 'windows': placement.windows,
                      'rule': placement.describe(data.start_ns), 'warning': placement.warning,
                      'fractions': placement.moving_fractions})
    return cases


def _parser() -> argparse.ArgumentParser:
    parser = OnelineParser(
        prog='riss_kfpci_evaluate',
        description='Per-outage RMS / max horizontal error, time to 5 m and improvement of '
                    "each method against /reference/fix (the paper's section 5).")
    parser.add_argument('bag', type=Path, help='input bag with /reference/fix')
    parser.add_argument('--durations', type=positive_float, nargs='+', default=None,
                        metavar='S', help='outage durations in seconds (default: 60 120)')
    parser.add_argument('--count', type=positive_int, default=10,
                        help='outages per duration (default: 10)')
    parser.add_argument('--outage', type=outage_spec, action='append', default=[],
                        metavar='START_S:DURATION_S',
                        help='use these windows (seconds after the first message) instead of '
                             'placing them; repeatable')
    parser.add_argument('--report', type=Path, default=None, metavar='DIR',
                        help='write report.md, results.json and PNGs here')
    parser.add_argument('--no-plots', action='store_true',
                        help='with --report: write report.md and results.json only')
    parser.add_argument('--methods', nargs='+', choices=[m.value for m in Method], default=None,
                        help='methods to compare (default: dr kf kfpci)')
    parser.add_argument('--params', type=Path, default=None,
                        help='yaml parameters (flat EngineConfig keys or the ROS 2 form)')
    parser.add_argument('--error-model', choices=[k.value for k in ErrorModelKind],
                        default=None, help='override the KF error model')
    parser.add_argument('--seed', type=seed_arg, default=0,
                        help='outage placement seed, or none for slot centres (default: 0)')
    parser.add_argument('--quiet', '-q', action='store_true', help='log warnings only')
    return parser


def _preamble(args, data, config: EngineConfig, methods: Sequence[Method]) -> list[str]:
    defaults = EngineConfig().to_mapping()
    changed = {k: v for k, v in config.to_mapping().items() if defaults[k] != v}
    return [f'- bag: `{args.bag}`',
            f'- samples: {len(data.samples)}; reference points: {len(data.reference)}',
            f'- methods: {", ".join(method_label(m.value) for m in methods)}',
            f'- error model: {config.error_model.value}; parameters: '
            f'{args.params if args.params else "defaults"}'
            + (f'; changed: {changed}' if changed else ''),
            f'- error threshold: {ERROR_THRESHOLD_M:g} m; improvement of B over A = '
            f'1 - mean_max(B) / mean_max(A)']


def _evaluate(args) -> int:
    check_bag_path(args.bag)
    if args.report is not None and args.report.exists() and not args.report.is_dir():
        raise CliError(f'report path exists and is not a folder: {args.report}')
    given_groups(args.outage)
    config, _ = load_config(args.params, args.error_model)
    methods = choose_methods(args.methods)
    data = read_bag(args.bag)
    if not data.reference:
        raise CliError(f'{args.bag}: no reference track (/reference/fix) to evaluate against')
    if not data.samples:
        raise CliError(f'{args.bag}: no input samples')
    reference = track_from_poses(data.reference)
    plans = plan_cases(args, data, config)
    cases = []
    for plan in plans:
        evaluations = []
        pci_models: list[dict] = []
        for method in methods:
            label = f'{plan["name"]} {method.value}'
            solutions = run_method(data.samples, config, method, plan['windows'], label,
                                   pci_models if method is Method.KFPCI else None)
            evaluation = evaluate_method(method.value, track_from_poses(solutions), reference,
                                         plan['windows'])
            for result in evaluation.outages:
                if result.points == 0:
                    _LOG.warning('%s: outage %d has no reference time covered by the %s '
                                 'solution', plan['name'], result.number, method.value)
            evaluations.append(evaluation)
        case = EvaluationCase(name=plan['name'], windows=tuple(plan['windows']),
                              methods=tuple(evaluations), reference=reference,
                              origin_ns=data.start_ns, rule=plan['rule'],
                              warning=plan['warning'], moving_fractions=plan['fractions'],
                              pci_models=tuple(pci_models))
        sys.stdout.write(text_report(case) + '\n')
        cases.append(case)
    if args.report is not None:
        metadata = {'bag': str(args.bag), 'methods': [m.value for m in methods],
                    'seed': args.seed, 'error_model': config.error_model.value,
                    'config': config.to_mapping(), 'bag_start_ns': data.start_ns,
                    'samples': len(data.samples), 'reference_points': len(data.reference)}
        files = write_report(args.report, cases, f'riss_kfpci evaluation: {args.bag.name}',
                             _preamble(args, data, config, methods), metadata,
                             plots=not args.no_plots)
        _LOG.info('wrote %s, %s and %d plot(s)', files.markdown, files.results_json,
                  len(files.images))
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Console entry point; returns the exit status."""
    return run_cli('riss_kfpci_evaluate', _parser(), _evaluate, argv)


if __name__ == '__main__':
    sys.exit(main())
