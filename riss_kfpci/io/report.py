"""
Evaluation reports: terminal and Markdown tables, results.json and PNG plots (Agg, no display).

The plots follow the paper's section 5: trajectory with numbered outage starts, horizontal error
against time with the outages shaded, per-outage RMS and max error bars (Figs 6-9), max azimuth
error per outage (Fig. 10) and the time until the error reaches 5 m (Figs 18-19).
"""

from dataclasses import dataclass, field
import json
import math
from pathlib import Path
from typing import Any, Callable, Sequence

from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
import numpy as np

from riss_kfpci.core.constants import NS_PER_S
from riss_kfpci.core.earth import LocalTangentPlane
from riss_kfpci.core.gnss import OutageWindow
from riss_kfpci.io.metrics import (
    improvement,
    interpolate_track,
    MethodEvaluation,
    OutageResult,
    path_length_m,
    time_improvement,
    Track,
)

METHOD_LABELS = {'dr': 'DR', 'kf': 'KF', 'kfpci': 'KF-PCI'}
METHOD_COLOURS = {'dr': 'tab:orange', 'kf': 'tab:red', 'kfpci': 'tab:blue'}
DPI = 110


def method_label(method: str) -> str:
    """Display name of a method ('kfpci' -> 'KF-PCI')."""
    return METHOD_LABELS.get(method, method.upper())


def _colour(method: str, index: int) -> str:
    return METHOD_COLOURS.get(method, f'C{index + 3}')


@dataclass(frozen=True, eq=False)
class EvaluationCase:
    """
    One set of outage windows and every method run once over the bag with all of them.

    Times in tables and plots are seconds after ``origin_ns`` (the bag's first message).
    ``rule`` states how the windows were chosen (placement rule and seed, or given by hand).
    ``pci_models``: the PCI models of the KF-PCI run and the gate's decision on each
    (``NavigationEngine.pci_decisions``).
    """

    name: str
    windows: tuple[OutageWindow, ...]
    methods: tuple[MethodEvaluation, ...]
    reference: Track
    origin_ns: int
    rule: str
    warning: str | None = None
    moving_fractions: tuple[float, ...] = field(default=())
    pci_models: tuple[dict[str, Any], ...] = field(default=())

    @property
    def has_azimuth(self) -> bool:
        return any(math.isfinite(r.max_abs_azimuth_error_rad)
                   for m in self.methods for r in m.outages)


@dataclass(frozen=True)
class Improvement:
    """Improvement of method B over method A (fractions; NaN when undefined)."""

    method_a: str
    method_b: str
    max_error: float
    rms_error: float
    time_to_threshold: float
    time_to_threshold_rms: float


def improvements(case: EvaluationCase) -> list[Improvement]:
    """Improvement of each later method over each earlier one, in the case's method order."""
    out = []
    for i, a in enumerate(case.methods):
        for b in case.methods[i + 1:]:
            sa, sb = a.summary, b.summary
            out.append(Improvement(
                a.method, b.method,
                max_error=improvement(sa.mean_max_m, sb.mean_max_m),
                rms_error=improvement(sa.mean_rms_m, sb.mean_rms_m),
                time_to_threshold=time_improvement(sa.mean_time_to_threshold_s,
                                                   sb.mean_time_to_threshold_s),
                time_to_threshold_rms=time_improvement(sa.mean_time_to_threshold_rms_s,
                                                       sb.mean_time_to_threshold_rms_s)))
    return out


def _fmt(value: float, digits: int = 2) -> str:
    return f'{value:.{digits}f}' if math.isfinite(value) else '-'


def _pct(value: float) -> str:
    return f'{100.0 * value:.1f} %' if math.isfinite(value) else '-'


def _time(result: OutageResult) -> str:
    if not math.isfinite(result.time_to_threshold_s):
        return '-'
    return f'{result.time_to_threshold_s:.0f}' + ('' if result.reached_threshold else '*')


def _time_rms(result: OutageResult) -> str:
    if not math.isfinite(result.time_to_threshold_rms_s):
        return '-'
    never = result.time_to_threshold_rms_s >= result.duration_s
    return f'{result.time_to_threshold_rms_s:.0f}' + ('*' if never else '')


def _window_rows(case: EvaluationCase) -> list[list[str]]:
    rows = []
    for i, window in enumerate(case.windows):
        fraction = case.moving_fractions[i] if i < len(case.moving_fractions) else math.nan
        rows.append([str(i + 1), _fmt((window.start_ns - case.origin_ns) / NS_PER_S, 1),
                     _fmt(window.duration_ns / NS_PER_S, 0),
                     _fmt(100.0 * fraction, 0), _fmt(path_length_m(case.reference, window), 0)])
    return rows


def outage_table(case: EvaluationCase, with_rms_time: bool = True
                 ) -> tuple[list[str], list[list[str]]]:
    """Header and rows: one row per outage, RMS / max / time to 5 m columns per method."""
    header = ['#', 'start s', 'dur s', 'moving %', 'dist m']
    for m in case.methods:
        label = method_label(m.method)
        header += [f'{label} RMS m', f'{label} max m', f'{label} t5 s']
        if with_rms_time:
            header.append(f'{label} t5rms s')
    rows = _window_rows(case)
    for i, row in enumerate(rows):
        for m in case.methods:
            result = m.outages[i]
            row += [_fmt(result.rms_m), _fmt(result.max_m), _time(result)]
            if with_rms_time:
                row.append(_time_rms(result))
    return header, rows


def summary_table(case: EvaluationCase) -> tuple[list[str], list[list[str]]]:
    """Header and rows: one row per method with mean/worst figures and GPS-available error."""
    header = ['method', 'outages', 'mean max m', 'worst max m', 'mean RMS m', 'worst RMS m',
              'mean t5 s', 'mean t5rms s']
    if case.has_azimuth:
        header += ['mean max abs dA deg', 'worst max abs dA deg']
    header += ['GPS median m', 'GPS p95 m']
    rows = []
    for m in case.methods:
        s = m.summary
        row = [method_label(m.method), f'{s.evaluated}/{s.outages}', _fmt(s.mean_max_m),
               _fmt(s.worst_max_m), _fmt(s.mean_rms_m), _fmt(s.worst_rms_m),
               _fmt(s.mean_time_to_threshold_s, 1), _fmt(s.mean_time_to_threshold_rms_s, 1)]
        if case.has_azimuth:
            row += [_fmt(math.degrees(s.mean_max_abs_azimuth_error_rad)),
                    _fmt(math.degrees(s.worst_max_abs_azimuth_error_rad))]
        row += [_fmt(s.gnss.median_m), _fmt(s.gnss.p95_m)]
        rows.append(row)
    return header, rows


def azimuth_table(case: EvaluationCase) -> tuple[list[str], list[list[str]]]:
    """Header and rows: max |azimuth error| (deg) per outage and method (Fig. 10)."""
    header = ['#'] + [f'{method_label(m.method)} max abs dA deg' for m in case.methods]
    rows = [[str(i + 1)] + [_fmt(math.degrees(m.outages[i].max_abs_azimuth_error_rad))
                            for m in case.methods]
            for i in range(len(case.windows))]
    return header, rows


def improvement_lines(case: EvaluationCase) -> list[str]:
    """One sentence per method pair: improvement of B over A (1 - mean_max(B) / mean_max(A))."""
    return [f'{method_label(i.method_b)} over {method_label(i.method_a)}: max error '
            f'{_pct(i.max_error)}, RMS error {_pct(i.rms_error)}, time to 5 m '
            f'{_pct(i.time_to_threshold)} (max) / {_pct(i.time_to_threshold_rms)} (RMS)'
            for i in improvements(case)]


def _text_grid(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    widths = [max(len(str(c)) for c in column) for column in zip(header, *rows)]
    lines = ['  '.join(str(c).rjust(w) for c, w in zip(line, widths))
             for line in [header, *rows]]
    lines.insert(1, '  '.join('-' * w for w in widths))
    return '\n'.join(lines)


def markdown_grid(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    """A markdown table."""
    lines = ['| ' + ' | '.join(header) + ' |', '|' + '---|' * len(header)]
    lines += ['| ' + ' | '.join(row) + ' |' for row in rows]
    return '\n'.join(lines)


PCI_HEADER = ('model', 'trained at (s)', 'input', 'epochs', 'cascades', 'used', 'gain',
              'held-out score', 'shadows', 'mean max KF -> KF-PCI (m)', 'ratio p90 / worst')


def pci_model_rows(case: EvaluationCase) -> list[list[str]]:
    """One row per PCI model of the case's KF-PCI run: when, what, the gate's decision."""
    rows = []
    for model in case.pci_models:
        stamp_ns = model.get('stamp_ns')
        rows.append([
            str(model['version']),
            '-' if stamp_ns is None else _fmt((stamp_ns - case.origin_ns) / NS_PER_S, 0),
            model['input'], str(model['epochs']), str(model['cascades']),
            'yes' if model['usable'] else 'no', _fmt(model['gain']), _fmt(model['score'], 3),
            str(model['shadows']),
            f'{_fmt(model["shadow_mean_max_without_m"])} -> '
            f'{_fmt(model["shadow_mean_max_with_m"])}',
            f'{_fmt(model["shadow_ratio_p90"])} / {_fmt(model["shadow_worst_ratio"])}'])
    return rows


def pci_summary_line(case: EvaluationCase) -> str | None:
    """How many PCI models were trained and used in the KF-PCI run, and the last decision."""
    if not case.pci_models:
        if any(method.method == 'kfpci' for method in case.methods):
            return ('KF-PCI: no model trained (the first needs pci_min_train_s of training '
                    'epochs): it equals the KF')
        return None
    used = sum(1 for model in case.pci_models if model['usable'])
    last = case.pci_models[-1]
    return (f'KF-PCI: {len(case.pci_models)} model(s) trained, {used} passed the gate; '
            f'the last: {"used" if last["usable"] else "not used"}, {last["reason"]}')


FOOTNOTE = ('t5: seconds from the outage start until the horizontal error first reaches 5 m '
            '(t5rms: until the running RMS does); * = never within the outage (the duration).')


def text_report(case: EvaluationCase) -> str:
    """Format the case's tables for a terminal."""
    parts = [f'== {case.name}: {case.rule}']
    if case.warning:
        parts.append(f'WARNING: {case.warning}')
    parts.append(_text_grid(*outage_table(case, with_rms_time=False)))
    parts.append(_text_grid(*summary_table(case)))
    parts += improvement_lines(case)
    summary = pci_summary_line(case)
    if summary is not None:
        parts.append(summary)
    parts.append(FOOTNOTE)
    return '\n'.join(parts) + '\n'


def markdown_case(case: EvaluationCase, images: Sequence[str] = ()) -> str:
    """Markdown section of one case: rule, tables, improvements and image links."""
    parts = [f'## {case.name}', '', f'Outage rule: {case.rule}', '']
    if case.warning:
        parts += [f'**Warning:** {case.warning}', '']
    parts += [markdown_grid(*outage_table(case)), '', FOOTNOTE, '',
              markdown_grid(*summary_table(case)), '']
    if case.has_azimuth:
        parts += [markdown_grid(*azimuth_table(case)), '']
    parts += [f'- {line}' for line in improvement_lines(case)]
    parts.append('')
    if case.pci_models:
        parts += ['KF-PCI models and the safety gate (held-out shadow outages; the held-out '
                  'score is of the errors made for physical, of the shadows for rate; a model is '
                  'used only if it passed):', '', markdown_grid(PCI_HEADER, pci_model_rows(case)),
                  '', f'- {pci_summary_line(case)}', '']
    parts += [f'![{Path(image).stem}]({image})' for image in images]
    return '\n'.join(parts) + '\n'


def new_figure(rows: int = 1, height_in: float = 4.0) -> tuple[Figure, Any]:
    """An Agg figure of ``rows`` axes stacked (no pyplot state)."""
    figure = Figure(figsize=(9.0, height_in * rows), layout='constrained')
    FigureCanvasAgg(figure)
    axes = figure.subplots(rows, 1, squeeze=False)[:, 0]
    return figure, axes


def save_figure(figure: Figure, path: Path) -> Path:
    """Write the figure as a PNG at the report's resolution."""
    figure.savefig(path, dpi=DPI)
    return path


def plot_trajectory(case: EvaluationCase, path: Path) -> Path:
    """ENU trajectory: reference, each method (bold inside outages), numbered outage starts."""
    ref = case.reference
    datum = LocalTangentPlane(float(ref.lat_rad[0]), float(ref.lon_rad[0]))
    figure, (ax,) = new_figure(height_in=8.0)
    east, north, _ = datum.to_enu(ref.lat_rad, ref.lon_rad)
    ax.plot(east, north, color='black', linewidth=1.0, label='reference')
    for index, m in enumerate(case.methods):
        colour = _colour(m.method, index)
        e, n, _ = datum.to_enu(m.track.lat_rad, m.track.lon_rad)
        ax.plot(e, n, color=colour, linewidth=0.6, alpha=0.35)
        for number, window in enumerate(case.windows):
            mask = (m.track.stamps_ns >= window.start_ns) & (m.track.stamps_ns < window.end_ns)
            ax.plot(e[mask], n[mask], color=colour, linewidth=1.8,
                    label=method_label(m.method) if number == 0 else None)
    if case.windows:
        starts = interpolate_track(ref, [w.start_ns for w in case.windows], max_gap_s=None)
        e0, n0, _ = datum.to_enu(starts.lat_rad, starts.lon_rad)
        ax.plot(e0, n0, 'o', color='black', markerfacecolor='yellow', label='outage start')
        for number, (x, y) in enumerate(zip(e0, n0), start=1):
            if math.isfinite(x) and math.isfinite(y):
                ax.annotate(str(number), (x, y), textcoords='offset points', xytext=(5, 5),
                            fontsize=9, fontweight='bold')
    ax.set_xlabel('east (m)')
    ax.set_ylabel('north (m)')
    ax.set_aspect('equal', adjustable='datalim')
    ax.grid(True, alpha=0.3)
    ax.legend(loc='best')
    ax.set_title(f'Trajectory ({case.name}); bold: solutions during outages')
    return save_figure(figure, path)


def plot_errors(case: EvaluationCase, path: Path) -> Path:
    """Horizontal error against time (log scale), outage windows shaded, 5 m line."""
    figure, (ax,) = new_figure()
    for window in case.windows:
        ax.axvspan((window.start_ns - case.origin_ns) / NS_PER_S,
                   (window.end_ns - case.origin_ns) / NS_PER_S, color='grey', alpha=0.2)
    for index, m in enumerate(case.methods):
        t = (m.errors.stamps_ns - case.origin_ns) / NS_PER_S
        ax.plot(t, np.maximum(m.errors.horizontal_m, 1e-2), color=_colour(m.method, index),
                linewidth=0.8, label=method_label(m.method))
    threshold = case.methods[0].outages[0].threshold_m if case.windows else 5.0
    ax.axhline(threshold, color='black', linestyle='--', linewidth=0.8,
               label=f'{threshold:g} m')
    ax.set_yscale('log')
    ax.set_xlabel('time since bag start (s)')
    ax.set_ylabel('horizontal error (m)')
    ax.grid(True, which='both', alpha=0.3)
    ax.legend(loc='upper left')
    ax.set_title(f'Horizontal error ({case.name}); shaded: GPS outages')
    return save_figure(figure, path)


def _bars(ax: Axes, case: EvaluationCase, values_of: Callable[[OutageResult], float],
          ylabel: str, title: str) -> None:
    numbers = np.arange(1, len(case.windows) + 1)
    width = 0.8 / max(1, len(case.methods))
    for index, m in enumerate(case.methods):
        values = np.array([values_of(r) for r in m.outages], dtype=float)
        ax.bar(numbers + (index - 0.5 * (len(case.methods) - 1)) * width,
               np.nan_to_num(values, nan=0.0), width, color=_colour(m.method, index),
               label=method_label(m.method))
    ax.set_xticks(numbers)
    ax.set_xlabel('outage number')
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(True, axis='y', alpha=0.3)
    ax.legend(loc='best')


def plot_outage_errors(case: EvaluationCase, path: Path) -> Path:
    """Per-outage RMS and max horizontal error, grouped by method (paper Figs 6-9)."""
    figure, (top, bottom) = new_figure(rows=2)
    _bars(top, case, lambda r: r.rms_m, 'RMS error (m)', f'RMS position error ({case.name})')
    _bars(bottom, case, lambda r: r.max_m, 'max error (m)', f'Max position error ({case.name})')
    return save_figure(figure, path)


def plot_azimuth(case: EvaluationCase, path: Path) -> Path | None:
    """Max |azimuth error| per outage in degrees (paper Fig. 10); None without a reference one."""
    if not case.has_azimuth:
        return None
    figure, (ax,) = new_figure()
    _bars(ax, case, lambda r: math.degrees(r.max_abs_azimuth_error_rad),
          'max |azimuth error| (deg)', f'Max azimuth error during outages ({case.name})')
    return save_figure(figure, path)


def plot_time_to_threshold(case: EvaluationCase, path: Path) -> Path:
    """Time until the running RMS and the error reach 5 m per outage (paper Figs 18-19)."""
    figure, (top, bottom) = new_figure(rows=2)
    _bars(top, case, lambda r: r.time_to_threshold_rms_s, 'time (s)',
          f'Time until RMS position error reaches 5 m ({case.name})')
    _bars(bottom, case, lambda r: r.time_to_threshold_s, 'time (s)',
          f'Time until max position error reaches 5 m ({case.name})')
    return save_figure(figure, path)


PER_OUTAGE_PLOTS = frozenset({'outage_errors', 'azimuth', 'time_to_5m'})


def plot_case(case: EvaluationCase, out_dir: Path) -> list[Path]:
    """Write the case's PNGs into out_dir; returns the written paths."""
    plots = [('trajectory', plot_trajectory), ('error', plot_errors),
             ('outage_errors', plot_outage_errors), ('azimuth', plot_azimuth),
             ('time_to_5m', plot_time_to_threshold)]
    written = []
    for suffix, plot in plots:
        if suffix in PER_OUTAGE_PLOTS and not case.windows:
            continue
        path = plot(case, out_dir / f'{case.name}_{suffix}.png')
        if path is not None:
            written.append(path)
    return written


def _clean(value: Any) -> Any:
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_clean(v) for v in value]
    return value


def case_to_dict(case: EvaluationCase) -> dict[str, Any]:
    """Machine-readable results of one case (seconds relative to the bag start)."""
    windows = [{'number': i + 1, 'start_ns': w.start_ns,
                'start_s': (w.start_ns - case.origin_ns) / NS_PER_S,
                'duration_s': w.duration_ns / NS_PER_S,
                'moving_fraction': (case.moving_fractions[i] if i < len(case.moving_fractions)
                                    else None),
                'reference_distance_m': path_length_m(case.reference, w)}
               for i, w in enumerate(case.windows)]
    methods = {}
    for m in case.methods:
        s = m.summary
        methods[m.method] = {
            'summary': {
                'outages': s.outages, 'evaluated': s.evaluated,
                'mean_max_m': s.mean_max_m, 'worst_max_m': s.worst_max_m,
                'mean_rms_m': s.mean_rms_m, 'worst_rms_m': s.worst_rms_m,
                'mean_time_to_threshold_s': s.mean_time_to_threshold_s,
                'mean_time_to_threshold_rms_s': s.mean_time_to_threshold_rms_s,
                'mean_max_abs_azimuth_error_deg': math.degrees(s.mean_max_abs_azimuth_error_rad),
                'worst_max_abs_azimuth_error_deg':
                    math.degrees(s.worst_max_abs_azimuth_error_rad),
                'gnss_points': s.gnss.points, 'gnss_median_m': s.gnss.median_m,
                'gnss_p95_m': s.gnss.p95_m},
            'outages': [{'number': r.number, 'points': r.points, 'rms_m': r.rms_m,
                         'max_m': r.max_m, 'final_m': r.final_m,
                         'time_to_threshold_s': r.time_to_threshold_s,
                         'time_to_threshold_rms_s': r.time_to_threshold_rms_s,
                         'reached_threshold': r.reached_threshold,
                         'max_abs_azimuth_error_deg': math.degrees(r.max_abs_azimuth_error_rad)}
                        for r in m.outages]}
    return _clean({
        'name': case.name, 'rule': case.rule, 'warning': case.warning,
        'threshold_m': case.methods[0].outages[0].threshold_m if case.windows else 5.0,
        'windows': windows, 'methods': methods,
        'pci_models': [{**model, 'trained_at_s': (None if model.get('stamp_ns') is None else
                                                  (model['stamp_ns'] - case.origin_ns) / NS_PER_S)}
                       for model in case.pci_models],
        'improvements': [{'a': i.method_a, 'b': i.method_b, 'max_error': i.max_error,
                          'rms_error': i.rms_error, 'time_to_threshold': i.time_to_threshold,
                          'time_to_threshold_rms': i.time_to_threshold_rms}
                         for i in improvements(case)]})


@dataclass(frozen=True)
class ReportFiles:
    """What write_report wrote."""

    markdown: Path
    results_json: Path
    images: tuple[Path, ...]


def write_report(out_dir: str | Path, cases: Sequence[EvaluationCase], title: str,
                 preamble: Sequence[str] = (), metadata: dict[str, Any] | None = None,
                 plots: bool = True) -> ReportFiles:
    """
    Write report.md, results.json and (unless ``plots`` is False) the PNGs of every case.

    ``out_dir`` is created if needed; existing files of the same names are replaced.
    ``preamble``: Markdown lines after the title (bag, configuration...); ``metadata``: extra
    top-level entries of results.json.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    sections = [f'# {title}', '', *preamble, '']
    images = []
    for case in cases:
        written = plot_case(case, out) if plots else []
        images += written
        sections.append(markdown_case(case, [p.name for p in written]))
    markdown = out / 'report.md'
    markdown.write_text('\n'.join(sections), encoding='utf-8')
    results = out / 'results.json'
    document = {**_clean(metadata or {}), 'cases': [case_to_dict(c) for c in cases]}
    results.write_text(json.dumps(document, indent=2, allow_nan=False) + '\n', encoding='utf-8')
    return ReportFiles(markdown, results, tuple(images))
