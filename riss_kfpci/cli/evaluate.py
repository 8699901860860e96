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
writes report.md, results.json and PNG plots into DIR (a new or empty folder; written under a
temporary name and renamed at the end, never over an existing report). The bag is streamed:
one pass for the drive profile and the reference track, then one per run, keeping of each run
only the solutions around the reference times, so memory does not grow with the bag's length
or its gyro rate. Exit status 0 on success, 2 on any error (one line on stderr), 130 / 143 on
SIGINT / SIGTERM.
"""

import argparse
from collections import defaultdict
from dataclasses import dataclass
import logging
from pathlib import Path
import sys
from typing import Any, Sequence

from riss_kfpci.cli.common import (
    BAG_HELP,
    check_bag_path,
    check_report_path,
    CliError,
    load_config,
    OnelineParser,
    open_inputs,
    outage_spec,
    outage_windows,
    positive_float,
    run_cli,
    with_progress,
)
from riss_kfpci.cli.runs import EngineRun, InputTally
from riss_kfpci.core.config import EngineConfig, ErrorModelKind, Method
from riss_kfpci.core.constants import NS_PER_S
from riss_kfpci.core.samples import GnssFix, GnssVelocity, Sample, SpeedSample
from riss_kfpci.core.track import MAX_TRACK_LENGTHS
from riss_kfpci.io.atomic import atomic_path
from riss_kfpci.io.bags import InputBag
from riss_kfpci.io.metrics import (
    ERROR_THRESHOLD_M,
    evaluate_method,
    ReferenceTimesTrack,
    Track,
    track_from_poses,
)
from riss_kfpci.io.outages import (
    drive_profile,
    DriveProfile,
    moving_fraction,
    place_outages,
    PlacementRule,
)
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


@dataclass(frozen=True, eq=False)
class BagSurvey:
    """What one pass over the bag gives the evaluation: counts, stamps, profile, reference."""

    tally: InputTally
    profile: DriveProfile
    reference: Track
    reference_points: int

    @property
    def start_ns(self) -> int:
        return self.tally.clock.start_ns() or 0

    @property
    def end_ns(self) -> int:
        return self.tally.max_ns or 0


def survey_bag(bag: InputBag, config: EngineConfig) -> BagSurvey:
    """One pass: the input tally, the drive profile and the reference track (compact)."""
    tally = InputTally()
    for_profile: list[Sample] = []  # odometer, GPS velocity and fix samples only

    def take(sample: Sample) -> None:
        tally.add(sample)
        if isinstance(sample, (SpeedSample, GnssVelocity, GnssFix)):
            for_profile.append(sample)

    poses = bag.read(take)
    profile = drive_profile(for_profile, config.heading_init_min_speed_mps,
                            MAX_TRACK_LENGTHS * config.heading_init_min_distance_m)
    return BagSurvey(tally, profile, track_from_poses(poses), len(poses))


def plan_cases(args, data: BagSurvey) -> list[dict]:
    """Outage sets: the given windows grouped by duration, or one placed set per duration."""
    profile = data.profile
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
    reference_ns = data.reference.stamps_ns
    start_ns = max(data.start_ns, int(reference_ns[0]))
    end_ns = min(data.end_ns, int(reference_ns[-1]))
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
        prog='riss_kfpci_evaluate', dash_values=('--outage',),
        description='Per-outage RMS / max horizontal error, time to 5 m and improvement of '
                    "each method against /reference/fix (the paper's section 5).")
    parser.add_argument('bag', type=Path, help=BAG_HELP + ', with a reference')
    parser.add_argument('--durations', type=positive_float, nargs='+', default=None,
                        metavar='S', help='outage durations in seconds (default: 60 120)')
    parser.add_argument('--count', type=positive_int, default=10,
                        help='outages per duration (default: 10)')
    parser.add_argument('--outage', type=outage_spec, action='append', default=[],
                        metavar='START_S:DURATION_S',
                        help='use these windows (seconds after the first message) instead of '
                             'placing them; repeatable')
    parser.add_argument('--report', type=Path, default=None, metavar='DIR',
                        help='write report.md, results.json and PNGs into this new (or empty) '
                             'folder')
    parser.add_argument('--no-plots', action='store_true',
                        help='with --report: write report.md and results.json only')
    parser.add_argument('--methods', nargs='+', choices=[m.value for m in Method], default=None,
                        help='methods to compare (default: dr kf kfpci)')
    parser.add_argument('--params', type=Path, default=None,
                        help="yaml parameters (flat or the ROS 2 form): the engine's, and the "
                             "node's topic names and message types")
    parser.add_argument('--reference-topic', default=None, metavar='TOPIC',
                        help='NavSatFix reference track (default /reference/fix); a bag '
                             'without ground truth can name its own GPS fixes: then only the '
                             'errors inside outages (at withheld fixes) say something')
    parser.add_argument('--error-model', choices=[k.value for k in ErrorModelKind],
                        default=None, help='override the KF error model')
    parser.add_argument('--seed', type=seed_arg, default=0,
                        help='outage placement seed, or none for slot centres (default: 0)')
    parser.add_argument('--quiet', '-q', action='store_true', help='log warnings only')
    return parser


def _preamble(args, data: BagSurvey, config: EngineConfig, methods: Sequence[Method]
              ) -> list[str]:
    defaults = EngineConfig().to_mapping()
    changed = {k: v for k, v in config.to_mapping().items() if defaults[k] != v}
    return [f'- bag: `{args.bag}`',
            f'- samples: {data.tally.total}; reference points: {data.reference_points}',
            f'- methods: {", ".join(method_label(m.value) for m in methods)}',
            f'- error model: {config.error_model.value}; parameters: '
            f'{args.params if args.params else "defaults"}'
            + (f'; changed: {changed}' if changed else ''),
            f'- error threshold: {ERROR_THRESHOLD_M:g} m; improvement of B over A = '
            f'1 - mean_max(B) / mean_max(A)']


def _run(bag: InputBag, data: BagSurvey, config: EngineConfig, method: Method, plan: dict,
         first: bool, pci_decisions: list[dict[str, Any]] | None = None) -> Track:
    """One engine run over the bag; the solution track at the reference times."""
    label = f'{plan["name"]} {method.value}'
    run = EngineRun(config, method, plan['windows'], bag.topics, pci_decisions)
    track = ReferenceTimesTrack(data.reference.stamps_ns)
    for solution in run.solutions(with_progress(bag.samples(), data.tally.total, label)):
        track.add(solution)
    if track.count == 0:
        raise CliError(f'{label}: the engine produced no solution: {run.no_solution_reason()}')
    if first:
        run.log_outcome(label)
    return track.track()


def _evaluate(args) -> int:
    check_bag_path(args.bag)
    check_report_path(args.report)
    given_groups(args.outage)
    config, node = load_config(args.params, args.error_model)
    methods = choose_methods(args.methods)
    bag = open_inputs(args.bag, node, args.reference_topic)
    data = survey_bag(bag, config)
    if not data.reference_points:
        topic = args.reference_topic or '/reference/fix'
        raise CliError(f'{args.bag}: no reference track ({topic}) to evaluate against')
    if not data.tally.total:
        raise CliError(f'{args.bag}: no input samples')
    stamps = data.tally.stamp_problem()
    if stamps:
        raise CliError(f'{args.bag}: {stamps}')
    reference = data.reference
    plans = plan_cases(args, data)
    cases = []
    for plan in plans:
        evaluations = []
        pci_models: list[dict] = []
        for method in methods:
            track = _run(bag, data, config, method, plan, first=not cases and not evaluations,
                         pci_decisions=pci_models if method is Method.KFPCI else None)
            evaluation = evaluate_method(method.value, track, reference, plan['windows'])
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
                    'samples': data.tally.total, 'reference_points': data.reference_points}
        with atomic_path(args.report, replace_empty_folder=True) as staging:
            files = write_report(staging, cases, f'riss_kfpci evaluation: {args.bag.name}',
                                 _preamble(args, data, config, methods), metadata,
                                 plots=not args.no_plots)
        _LOG.info('wrote %s, %s and %d plot(s) to %s', files.markdown.name,
                  files.results_json.name, len(files.images), args.report)
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Console entry point; returns the exit status."""
    return run_cli('riss_kfpci_evaluate', _parser(), _evaluate, argv)


if __name__ == '__main__':
    sys.exit(main())
