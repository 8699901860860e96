"""The calibrate tool's report: report.md with its figures (allan, odometer lag and offset)."""

import math
from pathlib import Path

import numpy as np

from riss_kfpci.core.allan import FLICKER_FLOOR
from riss_kfpci.core.config import DEG, EngineConfig
from riss_kfpci.core.drive_fits import LAG_DRIFT_WINDOW_S
from riss_kfpci.io.calibration import Calibration, yaml_value
from riss_kfpci.io.report import markdown_grid, new_figure, save_figure

DEG_PER_H = DEG / 3600.0


def _g(value: float, digits: int = 4) -> str:
    return f'{value:.{digits}g}' if math.isfinite(value) else 'n/a'


def plot_allan(cal: Calibration, path: Path) -> Path:
    """Log-log ADEV (deg/h) with its error bars and the fitted N, B and K lines."""
    figure, (ax,) = new_figure(height_in=5.0)
    curve, noise = cal.curve, cal.noise
    tau = curve.tau_s
    ax.errorbar(tau, curve.adev / DEG_PER_H, yerr=curve.adev * curve.relative_error / DEG_PER_H,
                fmt='o', ms=3, label='measured (stretches at rest)')
    dense = np.geomspace(tau[0], tau[-1], 200)
    ax.plot(dense, noise.adev(dense) / DEG_PER_H, 'k-', lw=1, label='fit')
    ax.plot(dense, cal.entries['gyro_noise_radps'].value / np.sqrt(dense) / DEG_PER_H, '--',
            label=f'N = {_g(noise.white_radps / DEG * 60.0, 3)} deg/sqrt(h) (-1/2 slope)')
    bias = cal.entries['gyro_bias_std_radps']
    where = (', from the GPS courses while driving'
             if bias.source.startswith('the GPS courses') else '')
    ax.axhline(FLICKER_FLOOR * bias.value / DEG_PER_H, ls=':', color='C3',
               label=f'0.664 B, B = {_g(bias.value / DEG_PER_H, 3)} deg/h (written{where})')
    if noise.random_walk > 0.0:
        ax.plot(dense, noise.random_walk * np.sqrt(dense / 3.0) / DEG_PER_H, '-.', color='C2',
                label='K (+1/2 slope)')
    ax.set_xscale('log')
    ax.set_yscale('log')
    ax.set_xlabel('tau (s)')
    ax.set_ylabel('Allan deviation (deg/h)')
    ax.set_title(f'gyro at rest: {cal.stop_time_s:.0f} s in {len(cal.segments_s)} stretches')
    ax.grid(True, which='both', alpha=0.3)
    ax.legend(fontsize=8)
    return save_figure(figure, path)


def plot_lag(cal: Calibration, path: Path) -> Path | None:
    """The odometer's mean squared residual against GPS speed per lag."""
    if cal.lag is None:
        return None
    figure, (ax,) = new_figure()
    ax.plot(cal.lag.grid_s, cal.lag.cost, 'o-', ms=3)
    ax.axvline(cal.lag.lag_s, color='C3', ls='--', label=f'odo_lag_s = {cal.lag.lag_s:.3f} s')
    ax.set_xlabel('lag L (s): GPS speed ~ k |odometer(t + L)|')
    ax.set_ylabel('mean squared residual (m/s)^2')
    ax.grid(True, alpha=0.3)
    ax.legend()
    return save_figure(figure, path)


def plot_offset(cal: Calibration, path: Path) -> Path | None:
    """GPS less odometer speed per 1 km/h cell of steady epochs, and the line fitted."""
    if cal.lag is None or cal.lag.offset is None:
        return None
    odometer, gnss = cal.lag.offset_cells_mps
    offset = cal.lag.offset
    figure, (ax,) = new_figure()
    ax.plot(odometer, gnss - odometer, 'o', ms=4, label='cell means (steady epochs)')
    line = np.array([0.0, float(odometer.max())])
    ax.plot(line, (offset.scale - 1.0) * line + offset.scale * offset.offset_mps, 'C3--',
            label=f'k (odometer {"-" if offset.offset_mps < 0.0 else "+"} '
                  f'{abs(offset.offset_mps):.3f} +- {offset.std_mps:.3f} m/s), '
                  f'k = {offset.scale:.4f}')
    ax.axhline(0.0, color='0.5', lw=0.8)
    ax.set_xlabel('odometer speed, at the lag (m/s)')
    ax.set_ylabel('GPS speed - odometer (m/s)')
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    return save_figure(figure, path)


def markdown(cal: Calibration, bag: str, params: str | None) -> str:
    """report.md: the figures, how each was found, and the parameters written."""
    noise, drift, lag, position = cal.noise, cal.drift, cal.lag, cal.position
    parts = [f'# riss_kfpci calibration: {bag}', '',
             f'- bag: `{bag}`; input parameters: {params or "defaults"}',
             f'- inputs span {cal.drive_span_s:.0f} s; gyro every {cal.dt_s:.4g} s; yaw rate '
             f'about up = ({", ".join(f"{c:.3g}" for c in cal.up)}) in the IMU frame '
             f'({cal.up_source})',
             f'- at rest: {cal.stop_time_s:.0f} s in {len(cal.segments_s)} stretches '
             f'(odometer zero, GPS speed low where the bag has GPS velocity, gyro steady; '
             f'1 s trimmed at both ends)',
             *[f'- **warning:** {warning}' for warning in cal.warnings()], '',
             '## Gyro: Allan deviation at rest', '',
             markdown_grid(['tau (s)', 'ADEV (deg/h)', 'rel. error', 'clusters'],
                           [[_g(t), _g(a / DEG_PER_H), f'{100 * e:.1f} %', f'{c:.0f}']
                            for t, a, e, c in zip(cal.curve.tau_s, cal.curve.adev,
                                                  cal.curve.relative_error,
                                                  cal.curve.clusters)]), '',
             f'- fit AVAR = N^2/tau + (0.664 B)^2 + K^2 tau/3 (non-negative least squares): '
             f'N = {_g(noise.white_radps)} rad/s/sqrt(Hz) '
             f'({_g(noise.white_radps / DEG * 60.0)} deg/sqrt(h)), B = '
             f'{_g(noise.flicker_radps / DEG_PER_H)} deg/h, K = {_g(noise.random_walk)} '
             f'rad/s^2/sqrt(Hz)',
             f'- minimum {_g(noise.adev_min_radps / DEG_PER_H)} deg/h at tau '
             f'{_g(noise.tau_min_s)} s; / 0.664 = {_g(noise.instability_bound_radps / DEG_PER_H)}'
             f' deg/h (B where the floor shows, else an upper bound)']
    if drift is not None:
        parts.append(f'- bias drift between stops (Gauss-Markov fit to {drift.stops} stop means '
                     f'over {drift.span_s:.0f} s): sigma {_g(drift.std_radps / DEG)} deg/s, '
                     f'T {_g(drift.corr_time_s)} s, q = 2 sigma^2 / T = {_g(drift.rate, 3)} '
                     f'(rad/s)^2/s'
                     + ('' if drift.corr_time_resolved else ' (T at an end of the grid: T not '
                        'resolved; at the long end the drift is linear and q is what it tells)'))
    parts.append(f'- largest bias at rest (Earth rate removed): '
                 f'{_g(cal.bias_at_rest_max_radps / DEG)} deg/s')
    courses = cal.course_bias
    if courses is not None:
        bound = courses.upper_bound_radps()
        parts.append(f'- while driving, the GPS courses of {courses.epochs} epochs against the '
                     f'gyro integrated: bias std (Gauss-Markov) maximum likelihood '
                     f'{_g((courses.estimate_radps() or math.nan) / DEG_PER_H)} deg/h, 95 % '
                     f'upper bound ' + (f'{_g(bound / DEG_PER_H)} deg/h' if bound is not None
                                        else 'above the candidates'))
    parts += ['', '![allan](allan.png)', '', '## Odometer against GPS velocity', '']
    if lag is None:
        parts.append('- no GPS velocity above 2 m/s beside the odometer: lag and scale not '
                     'estimated (defaults kept)')
    else:
        parts += [f'- lag {lag.lag_s:.3f} s (positive: the odometer lags), scale k = '
                  f'{lag.scale:.4f} (the odometer reads {100 * lag.odometer_error:+.2f} %), '
                  f'residual {lag.rms_mps:.3g} m/s at {lag.epochs} epochs', '',
                  '![odometer lag](odometer_lag.png)', '']
        if cal.lag_windows:
            parts += [f'- lag per {LAG_DRIFT_WINDOW_S:.0f} s of the drive: '
                      + ', '.join(f'{w.start_s:.0f}-{w.end_s:.0f} s {w.lag_s:+.2f} s'
                                  for w in cal.lag_windows)
                      + ' (it changes where the clocks of the odometer and the GPS drift apart)',
                      '']
        offset = lag.offset
        if offset is None:
            parts.append('- additive offset: too few 1 km/h cells of steady epochs to tell')
        else:
            parts += [f'- additive offset (GPS speed = k (odometer + offset) over the means of '
                      f'{offset.cells} cells of 1 km/h of steady epochs, as the engine learns '
                      f'it): {offset.offset_mps:+.3f} +- {offset.std_mps:.3f} m/s, '
                      + ('written less two std' if offset.significant
                         else 'not written (under four std)'), '',
                      '![odometer offset](odometer_offset.png)']
    parts += ['', '## GPS noise', '',
              '- method: inputs only. Velocity: std of the GPS velocity at rest (assumes its '
              'noise is the same while moving). Position: the fixes against the GPS velocity '
              'integrated between them over baselines T; var(d) = 2 s(T)^2 + sigma_v^2 T per '
              'axis, robust (MAD); s(T) levels off at the error std once its correlation has '
              'died (assumes GPS velocity without bias; a slower error shows as less).',
              f'- velocity: measured {_g(cal.velocity_noise_mps)} m/s per axis at '
              f'{cal.velocity_epochs} epochs at rest; the receiver reports '
              f'{_g(cal.reported_velocity_std_mps)} m/s (median)']
    if position is not None:
        parts += [f'- position: the receiver reports {_g(cal.reported_position_std_m)} m '
                  f'(median, per axis)', '',
                  markdown_grid(['T (s)', 's(T) (m)', 'pairs'],
                                [[_g(t), _g(s, 3), str(n)] for t, s, n in
                                 zip(position.baselines_s, position.std_m, position.pairs)])]
    else:
        parts.append('- position: no GPS velocity at the fixes: not measured')
    parts += ['', '- the engine has no GPS noise scale parameter: the measured figures set the '
              'std used when the receiver reports none, and the floor where the receiver '
              'reports less than half the measured', '', '## Parameters written', '']
    defaults = EngineConfig().to_mapping()
    parts.append(markdown_grid(['parameter', 'value', 'default', 'from'],
                               [[f'`{name}`', yaml_value(entry.value),
                                 yaml_value(defaults[name]), entry.source]
                                for name, entry in cal.entries.items()]))
    return '\n'.join(parts) + '\n'


def write_calibration_report(out_dir: Path, cal: Calibration, bag: str,
                             params: str | None) -> list[Path]:
    """report.md and the plots into ``out_dir`` (created); the files written."""
    out_dir.mkdir()
    files = [plot_allan(cal, out_dir / 'allan.png')]
    for plot in (plot_lag(cal, out_dir / 'odometer_lag.png'),
                 plot_offset(cal, out_dir / 'odometer_offset.png')):
        if plot is not None:
            files.append(plot)
    report = out_dir / 'report.md'
    report.write_text(markdown(cal, bag, params), encoding='utf-8')
    return [report, *files]
