"""
riss_kfpci_calibrate's analysis (``io.calibration``) on seeded simulated drives, directly.

``yaml_value`` and ``params_yaml``: the text reads back through PyYAML and the project's
parameter loader to the same values and types (floats with a dot, NaN, bools, quoted strings,
the comments harmless). ``clamp``: inside the EngineConfig range unchanged, outside moved to the
bound with a note. ``DriveRecorder``: the arrays in stamp order without repeats or non-finite
rows. ``calibrate``: on drives of ``io.simulator`` (fed to the recorder sample by sample, as the
CLI feeds it from a bag) the figures the simulator drew are recovered: the gyro's white noise
(the profile's ARW), the bias at rest with the Earth rate removed, the odometer's lag, scale
error and clock drift, the GPS velocity and position noise, the stretches at rest where the car
stood; and the drives it cannot calibrate raise CalibrationError saying why.
"""

import dataclasses
from functools import lru_cache
import math
import re

import numpy as np
import pytest
import yaml

from riss_kfpci.core.calibration import COURSE_BIAS_MARGIN
from riss_kfpci.core.config import DEG, EngineConfig
from riss_kfpci.core.constants import NODE_NAME
from riss_kfpci.core.earth import EARTH_RATE_RADPS
from riss_kfpci.core.samples import GnssFix, GnssVelocity, GyroSample, SpeedSample
from riss_kfpci.io.calibration import (
    calibrate,
    CalibrationError,
    clamp,
    DriveRecorder,
    Entry,
    FEW_STOPS_S,
    MIN_STOP_S,
    params_yaml,
    RESOLVE_RATE_RADPS,
    yaml_value,
)
from riss_kfpci.io.gyro_errors import GYRO_SPECS
from riss_kfpci.io.params import load_parameters, ParameterLoader
from riss_kfpci.io.simulator import simulate_drive, SimulationConfig

# The simulator's GPS: position error per axis Gauss-Markov 1.2 m plus 0.3 m white.
GPS_POSITION_STD_M = math.hypot(SimulationConfig.gps_gm_std_m, SimulationConfig.gps_white_std_m)


def record(samples):
    """A Drive from samples fed one by one, as riss_kfpci_calibrate feeds its recorder."""
    recorder = DriveRecorder()
    for sample in samples:
        recorder.add(sample)
    return recorder.drive()


@lru_cache(maxsize=None)
def simulated(seed: int, duration_s: float = 600.0, config: SimulationConfig = SimulationConfig()):
    """(the simulated drive, its recorded Drive) of one seed."""
    drive = simulate_drive(seed, duration_s, config)
    return drive, record(drive.samples())


def calibrated(seed: int, duration_s: float = 600.0, config: SimulationConfig = SimulationConfig(),
               engine: EngineConfig = EngineConfig()):
    """(the simulated drive, calibrate's Calibration of it)."""
    drive, recorded = simulated(seed, duration_s, config)
    return drive, calibrate(recorded, engine)


def same(a, b) -> bool:
    """Equal values of the same type, NaN equal to NaN, -0.0 not 0.0."""
    if isinstance(a, float) and isinstance(b, float):
        if math.isnan(a):
            return math.isnan(b)
        return a == b and math.copysign(1.0, a) == math.copysign(1.0, b)
    return type(a) is type(b) and a == b


# yaml_value and params_yaml

@pytest.mark.parametrize('value, text', [
    (True, 'true'), (False, 'false'), (0, '0'), (-3, '-3'),
    (300.0, '300.0'), (0.1, '0.1'), (-0.0, '-0.0'), (1e-05, '1.0e-05'), (1e+20, '1.0e+20'),
    (1.5e-07, '1.5e-07'), (-2.5e+30, '-2.5e+30'),
    (math.nan, '.nan'), (math.inf, '.inf'), (-math.inf, '-.inf'),
    ('/imu/data', "'/imu/data'"), ("it's", "'it''s'"), ('true', "'true'"), ('1e-3', "'1e-3'"),
    ([1.0, 2, 'a'], "[1.0, 2, 'a']"), ((), '[]')])
def test_yaml_value_writes_each_kind_as_intended(value, text):
    """Closed-form texts: floats with a dot before any exponent, NaN/inf, quoted strings."""
    assert yaml_value(value) == text


@pytest.mark.parametrize('value, text', [
    (np.float64(0.5), '0.5'), (np.float32(0.25), '0.25'), (np.int64(3), '3'),
    (np.bool_(True), 'true'), (np.float64(1e-05), '1.0e-05'), (np.float64(np.nan), '.nan')])
def test_yaml_value_writes_numpy_scalars_as_their_values(value, text):
    """A numpy scalar (a figure computed with numpy) is written as the number it holds."""
    assert yaml_value(value) == text


def scalars():
    """Floats over 60 decades (seeded), edge floats, ints, bools, strings like other types."""
    rng = np.random.default_rng(11)
    floats = rng.standard_normal(300) * 10.0 ** rng.integers(-30, 30, 300)
    return ([float(x) for x in floats]
            + [0.0, -0.0, 1.0, 300.0, 1e16, 1e-16, 5e-324, 1.7976931348623157e308,
               math.nan, math.inf, -math.inf, 2 ** 31, -7, 0, True, False,
               'true', 'no', 'on', 'null', '~', '', '1e-3', '0x10', '.nan', 'a: b # c', "'"])


@pytest.mark.parametrize('loader', [yaml.SafeLoader, ParameterLoader])
def test_yaml_values_read_back_as_written(loader):
    """Every scalar reads back to the same value and type with PyYAML and the params loader."""
    for value in scalars():
        text = yaml_value(value)
        assert same(yaml.load(text, Loader=loader), value), (value, text)
        if isinstance(value, float) and math.isfinite(value):
            # rcl's parser takes a number without a dot for an integer: never written so
            assert '.' in text.split('e')[0], text


def test_params_yaml_layout():
    """Header commented, the node's section, a comment above each value, --params after."""
    entries = {'odo_lag_s': Entry(0.25, 'odometer against GPS speed'),
               'self_calibration': Entry(False, 'measured here')}
    carried = {'odo_lag_s': 0.5, 'imu_topic': '/imu/data'}
    text = params_yaml(entries, carried, 'riss_kfpci_calibrate drive\n\nsecond line')
    assert text == (
        '# riss_kfpci_calibrate drive\n'
        '#\n'
        '# second line\n'
        f'{NODE_NAME}:\n'
        '  ros__parameters:\n'
        '    # odometer against GPS speed\n'
        '    odo_lag_s: 0.25\n'
        '    # measured here\n'
        '    self_calibration: false\n'
        '    # from --params\n'
        "    imu_topic: '/imu/data'\n")


def random_config(seed: int) -> EngineConfig:
    """Every EngineConfig field changed (seeded); the NaN-unset ones left unset."""
    # floats and ints inside their ranges, bools flipped, enums to another member
    rng = np.random.default_rng(seed)
    defaults = EngineConfig()
    changes = {}
    for f in dataclasses.fields(EngineConfig):
        value = getattr(defaults, f.name)
        low, high = f.metadata['range']
        if isinstance(value, bool):
            changes[f.name] = not value
        elif isinstance(value, int):
            changes[f.name] = int(rng.integers(low, min(high, 1000) + 1))
        elif isinstance(value, float) and not math.isnan(value):
            changes[f.name] = float(low + (high - low) * rng.uniform() ** 4)  # small ones too
        elif not isinstance(value, float):  # an enum
            changes[f.name] = next(m for m in type(value) if m is not value).value
    return defaults.replace(**changes)


def test_a_params_file_reads_back_to_the_same_config_and_node_values(tmp_path):
    """Every field and node parameters carried, comments with YAML's characters: read back."""
    config = random_config(5)
    node = {'imu_topic': '/imu/data', 'speed_msg_type': 'TwistStamped', 'gps_fix_topic': '/fix'}
    entries = {'odo_lag_s': Entry(-0.125, "a source: with 'quotes', \"more\" # and - [a, b] {c}"),
               'gyro_noise_radps': Entry(1.25e-05, 'ARW #1: 0.043 deg/sqrt(h)')}
    path = tmp_path / 'params.yaml'
    path.write_text(params_yaml(entries, {**config.to_mapping(), **node},
                                'made by: test # header\n- not a list'), encoding='utf-8')
    loaded = load_parameters(path)
    assert loaded.engine == config.replace(odo_lag_s=-0.125, gyro_noise_radps=1.25e-05)
    assert loaded.node == node


def test_a_calibrations_entries_read_back_from_its_params_file(tmp_path):
    """A calibration's entries written by params_yaml load back exactly, one comment each."""
    _, cal = calibrated(1)
    path = tmp_path / 'params.yaml'
    path.write_text(params_yaml(cal.entries, {}, 'header'), encoding='utf-8')
    loaded = load_parameters(path)
    assert loaded.node == {}
    assert loaded.engine == EngineConfig().replace(
        **{name: entry.value for name, entry in cal.entries.items()})
    assert all('\n' not in entry.source for entry in cal.entries.values())
    lines = path.read_text().splitlines()
    assert sum(line.startswith('    # ') for line in lines) == len(cal.entries)


# clamp

@pytest.mark.parametrize('name, value', [
    ('odo_lag_s', 0.3), ('odo_lag_s', -2.0), ('odo_lag_s', 2.0), ('stop_window_s', 0.1),
    ('stop_window_s', 10.0), ('gyro_noise_radps', 0.0), ('gyro_bias_corr_time_s', 1.0e6)])
def test_clamp_keeps_a_value_in_range(name, value):
    """Inside the field's range, its ends included: the value itself, no note."""
    assert clamp(name, value) == (value, '')


@pytest.mark.parametrize('name, value, bound, shown', [
    ('odo_lag_s', -5.0, -2.0, '-5'), ('odo_lag_s', 2.5, 2.0, '2.5'),
    ('stop_window_s', 12.0, 10.0, '12'), ('stop_window_s', 0.01, 0.1, '0.01'),
    ('gyro_noise_radps', -1.234567e-3, 0.0, '-0.001235'),
    ('odo_scale_init_std', 1.2, 1.0, '1.2')])
def test_clamp_moves_a_value_outside_to_the_nearest_bound(name, value, bound, shown):
    """Outside the range: the nearer end, and a note with the value to 4 digits."""
    assert clamp(name, value) == (bound, f' (clamped from {shown} to the valid range)')


@pytest.mark.parametrize('value', [math.nan, math.inf, -math.inf])
def test_clamp_refuses_a_figure_that_is_not_finite(value):
    """A figure that was not measured is not written, nor said to be clamped."""
    with pytest.raises(CalibrationError, match='^odo_lag_s: .* is not a figure to write$'):
        clamp('odo_lag_s', value)


def test_a_clamped_figure_says_so_in_its_source():
    """An odometer 60 % fast: twice its error (1.2) exceeds odo_scale_init_std's 1.0."""
    drive, cal = calibrated(1, config=SimulationConfig(odo_scale_error=(0.6, 0.6)))
    assert cal.lag.odometer_error == pytest.approx(drive.odo_scale_error, abs=0.005)
    entry = cal.entries['odo_scale_init_std']
    assert entry.value == 1.0
    assert re.search(r'twice that .* \(clamped from 1\.[12]\d* to the valid range\)$',
                     entry.source), entry.source


# DriveRecorder

def test_the_recorder_keeps_rows_in_stamp_order_without_repeats_or_non_finite_values():
    """Times from the earliest gyro/odometer/fix stamp, the first of a repeated stamp kept."""
    recorder = DriveRecorder()
    recorder.add(GyroSample(3_000_000_000, 0.3))
    recorder.add(GyroSample(1_000_000_000, 0.1, 0.01, 0.02, 0.5, 0.0, 9.8))
    recorder.add(GyroSample(2_000_000_000, math.nan))          # not finite: dropped
    recorder.add(GyroSample(1_000_000_000, 0.7))               # repeated stamp: dropped
    recorder.add(SpeedSample(500_000_000, 2.0))
    recorder.add(SpeedSample(1_500_000_000, math.inf))         # not finite: dropped
    recorder.add(GnssFix(4_000_000_000, 0.8, -1.3, 80.0, std_east_m=1.0, std_north_m=3.0))
    recorder.add(GnssVelocity(6_000_000_000, 1.0, 2.0, 0.1))   # not in the span
    drive = recorder.drive()
    assert drive.start_ns == 500_000_000
    assert drive.gyro_t.tolist() == [0.5, 2.5]
    assert drive.rates.tolist() == [[0.01, 0.02, 0.1], [0.0, 0.0, 0.3]]
    assert drive.accels[0].tolist() == [0.5, 0.0, 9.8] and np.isnan(drive.accels[1]).all()
    assert drive.odo_t.tolist() == [0.0] and drive.odo_mps.tolist() == [2.0]
    assert drive.fix_t.tolist() == [3.5] and drive.fix_std_m.tolist() == [2.0]
    assert drive.vel_t.tolist() == [5.5] and drive.vel_std_mps.tolist() == [0.1]
    assert drive.span_s == 3.5


def test_the_recorder_keeps_only_values_the_engine_would_take():
    """A 1e300 m/s speed had made the odometer fit's scale 0 and ended riss_kfpci_calibrate."""
    recorder = DriveRecorder(EngineConfig(max_speed_mps=70.0))
    recorder.add(GyroSample(1_000_000_000, 0.1))
    recorder.add(GyroSample(2_000_000_000, 1e300))                # beyond the rate range
    recorder.add(GyroSample(3_000_000_000, 0.1, 1e300))           # about any axis
    recorder.add(GyroSample(4_000_000_000, 0.1, 0.0, 0.0, 1e300, 0.0, 9.8))  # force dropped
    recorder.add(SpeedSample(1_000_000_000, 1e300))
    recorder.add(SpeedSample(2_000_000_000, 71.0))
    recorder.add(SpeedSample(3_000_000_000, 12.0))
    drive = recorder.drive()
    assert drive.gyro_t.tolist() == [0.0, 3.0]
    assert np.isnan(drive.accels).all()
    assert drive.odo_t.tolist() == [2.0] and drive.odo_mps.tolist() == [12.0]


# calibrate: the figures of simulated drives

@pytest.mark.parametrize('grade, seed', [('adi', 1), ('adi', 2), ('mems', 3), ('tactical', 4),
                                         ('automotive', 5)])
def test_the_gyro_white_noise_is_the_profiles_arw(grade, seed):
    """gyro_noise_radps within 10 % of the profile's ARW (measured 0.948-1.038 x, seeds 1-20)."""
    _, cal = calibrated(seed, config=SimulationConfig(gyro_profile=grade))
    assert cal.entries['gyro_noise_radps'].value == pytest.approx(
        GYRO_SPECS[grade].arw_rad_per_sqrt_s, rel=0.1)
    assert cal.dt_s == pytest.approx(SimulationConfig().gyro_dt_s, rel=1e-9)


@pytest.mark.parametrize('true_lag_s, seed', [(-0.3, 1), (0.0, 2), (0.2, 3), (0.45, 4)])
def test_the_odometer_lag_and_scale_error_are_recovered(true_lag_s, seed):
    """The odometer's lag and scale error within measured bounds of the simulator's."""
    # lag: 0.05 s (measured within 0.021 s at 0.2 s over seeds 1-20, 0.012 s at 0.45 s);
    # scale error: 0.5 % (measured within 0.32 % over seeds 1-20; 1 km/h steps)
    drive, cal = calibrated(seed, config=SimulationConfig(odo_lag_s=true_lag_s))
    assert cal.entries['odo_lag_s'].value == pytest.approx(true_lag_s, abs=0.05)
    error = cal.lag.odometer_error
    assert error == pytest.approx(drive.odo_scale_error, abs=0.005)
    assert cal.entries['odo_scale_init_std'].value == max(2.0 * abs(error), 0.005)
    assert not cal.lag_drifts and 'learn_odo_lag' not in cal.entries


def true_stops(drive, min_s: float):
    """(start, end) of the runs of the truth at speed zero lasting min_s or more."""
    still = np.concatenate(([False], drive.truth_speed_mps == 0.0, [False]))
    edges = np.flatnonzero(np.diff(still.astype(int)))
    t = drive.truth_t_s
    return [(t[a], t[b - 1]) for a, b in zip(edges[::2], edges[1::2]) if t[b - 1] - t[a] >= min_s]


@pytest.mark.parametrize('seed', [1, 2, 3])
def test_the_stretches_at_rest_are_where_the_car_stood(seed):
    """Every stretch at rest is where the car stood, and every true stop of 10 s has one."""
    # truth speed under 0.05 m/s (measured at most 0.007 m/s over seeds 1-20: the tail of a
    # braking ramp); each gyro sample covers the 0.1 s before its stamp
    drive, cal = calibrated(seed)
    dt = SimulationConfig().gyro_dt_s
    for start, length in cal.segments_s:
        assert length >= MIN_STOP_S - 1e-9
        covered = (drive.truth_t_s >= start - dt) & (drive.truth_t_s <= start + length - dt)
        assert np.max(drive.truth_speed_mps[covered]) < 0.05
    stops = true_stops(drive, 10.0)
    assert stops
    for a, b in stops:
        assert any(start < b and start + length > a for start, length in cal.segments_s)
    assert cal.stop_time_s == pytest.approx(sum(length for _, length in cal.segments_s))


@pytest.mark.parametrize('seed', [1, 2])
def test_the_earth_rate_is_removed_from_the_bias_at_rest(seed):
    """A white-noise-only tactical gyro: nothing but noise is left of the bias at rest."""
    # Every stop's mean is the Earth rate's vertical part plus noise of std ARW / sqrt(length);
    # the largest left is under 4 std of the shortest stop's mean (closed form: one |N(0, 1)|
    # of 7 stops beyond 4 has chance 4e-4; measured at most 2.5 std over seeds 1-20), which
    # the Earth rate itself (5.1e-5 rad/s at 44 deg) is not.
    config = SimulationConfig(gyro_profile='tactical', gyro_error_terms=('white_noise',))
    drive, cal = calibrated(seed, config=config)
    shortest = min(length for _, length in cal.segments_s)
    sigma = GYRO_SPECS['tactical'].arw_rad_per_sqrt_s / math.sqrt(shortest)
    earth = EARTH_RATE_RADPS * math.sin(math.radians(SimulationConfig().lat0_deg))
    assert 4.0 * sigma < earth  # else the test could not tell
    assert cal.bias_at_rest_max_radps < 4.0 * sigma


@pytest.mark.parametrize('seed', [1, 2, 3])
def test_the_largest_bias_at_rest_is_the_constant_bias(seed):
    """An adi gyro of constant bias and white noise: the largest bias at rest is |b|."""
    # within 4 std of the shortest stop's mean (closed form, as above; measured at most 1.9 std
    # over seeds 1-20); the initial bias std is at least it
    config = SimulationConfig(gyro_error_terms=('constant_bias', 'white_noise'))
    drive, cal = calibrated(seed, config=config)
    shortest = min(length for _, length in cal.segments_s)
    sigma = GYRO_SPECS['adi'].arw_rad_per_sqrt_s / math.sqrt(shortest)
    bias = abs(drive.gyro_errors.constant_bias_radps)
    assert cal.bias_at_rest_max_radps == pytest.approx(bias, abs=4.0 * sigma)
    assert 4.0 * sigma < 0.5 * bias  # a bound tighter than the figure
    assert cal.entries['gyro_bias_init_std_radps'].value >= cal.bias_at_rest_max_radps


def test_the_stop_thresholds_follow_from_the_figures():
    """The stop test's window and rate threshold follow the README's closed forms."""
    # the window whose mean resolves 0.1 deg/s at stop_test_sigmas of the ARW (1-10 s); that
    # many sigma of its mean with the initial bias std; self_calibration false
    _, cal = calibrated(2)
    config = EngineConfig()
    white = cal.entries['gyro_noise_radps'].value
    window = cal.entries['stop_window_s'].value
    sigmas = config.stop_test_sigmas
    assert window == pytest.approx(min(max((sigmas * white / RESOLVE_RATE_RADPS) ** 2,
                                           config.stop_window_s), 10.0), rel=1e-12)
    assert window > config.stop_window_s  # the adi's ARW needs more than the default 1 s
    init = cal.entries['gyro_bias_init_std_radps'].value
    assert init == max(cal.bias_at_rest_max_radps, cal.entries['gyro_bias_std_radps'].value)
    assert cal.entries['stop_gyro_rate_max_radps'].value == pytest.approx(
        sigmas * math.sqrt(white ** 2 / window + init ** 2), rel=1e-12)
    assert cal.entries['self_calibration'].value is False


@pytest.mark.parametrize('noise_mps', [0.07, 0.3])
def test_the_gps_velocity_noise_is_measured_at_rest(noise_mps):
    """The GPS velocity noise at rest within 30 %, written at least at the floor."""
    # measured 0.78-1.11 x the simulator's over seeds 1-20; a receiver reporting 0.08 m/s, less
    # than half of 0.3, gets the floor raised to the measured
    config = SimulationConfig(gps_velocity_noise_mps=noise_mps)
    # GPS speed at rest is Rayleigh with scale noise_mps: 1.5 m/s is 5 of 0.3 (chance 4e-6)
    engine = EngineConfig(stop_gnss_speed_max_mps=1.5)
    _, cal = calibrated(1, config=config, engine=engine)
    measured = cal.velocity_noise_mps
    assert 0.7 * noise_mps <= measured <= 1.3 * noise_mps
    assert cal.velocity_epochs >= 100  # 1 Hz over the stops (121 s at rest)
    floor = engine.gnss_velocity_std_floor_mps
    assert cal.entries['gnss_velocity_std_default_mps'].value == max(measured, floor)
    overconfident = config.gps_velocity_reported_std_mps < 0.5 * measured
    assert overconfident == (noise_mps == 0.3)
    assert ('gnss_velocity_std_floor_mps' in cal.entries) == overconfident
    if overconfident:
        assert cal.entries['gnss_velocity_std_floor_mps'].value == measured


@pytest.mark.parametrize('reported_m', [1.3, 0.3])
def test_the_gps_position_noise_is_measured_against_gps_velocity(reported_m):
    """The GPS position noise near the simulator's; an overconfident receiver gets a floor."""
    # where s(T) levels off: 0.7-1.6 x the simulator's 1.24 m (measured 0.80-1.53 x over seeds
    # 1-20: the multipath jumps add); a receiver reporting under half the measured: a floor
    _, cal = calibrated(1, config=SimulationConfig(gps_reported_std_m=reported_m))
    measured = cal.position.total_m
    assert 0.7 * GPS_POSITION_STD_M <= measured <= 1.6 * GPS_POSITION_STD_M
    assert cal.reported_position_std_m == reported_m
    assert cal.entries['gnss_position_std_default_m'].value == max(
        measured, EngineConfig().gnss_position_std_floor_m)
    assert ('gnss_position_std_floor_m' in cal.entries) == (reported_m < 0.5 * measured)


def test_a_drifting_odometer_clock_is_followed_online():
    """An odometer clock drifting 300 ppm: the windows follow it and learn_odo_lag is set."""
    # lag 0.2 s less 300 us per s: each 900 s window's lag is the mid-window lag within 0.03 s
    # (measured 0.011 s); the whole drive's mean is written (the CLI test's -0.1 +- 0.05 s)
    drive, cal = calibrated(9, 2000.0, SimulationConfig(odo_clock_drift_ppm=-300.0))
    assert len(cal.lag_windows) >= 2
    for window in cal.lag_windows:
        middle = 0.5 * (window.start_s + window.end_s)
        assert window.lag_s == pytest.approx(0.2 - 300e-6 * middle, abs=0.03)
    assert cal.lag_drifts
    assert cal.entries['odo_lag_s'].value == pytest.approx(-0.1, abs=0.05)  # the CLI test's
    assert cal.entries['learn_odo_lag'].value is True
    assert any('the odometer lag drifts over the drive' in w for w in cal.warnings())


def test_without_gps_velocity_the_lag_and_position_noise_are_left_out():
    """Fixes but no GPS velocity: no odometer or GPS noise entries, two warnings."""
    # the gyro's figures stand (ARW within 10 %, as above)
    drive, _ = simulated(1)
    cal = calibrate(record(s for s in drive.samples() if not isinstance(s, GnssVelocity)),
                    EngineConfig())
    assert cal.lag is None and cal.position is None and cal.course_bias is None
    assert cal.velocity_epochs == 0 and math.isnan(cal.velocity_noise_mps)
    assert set(cal.entries) == {'gyro_noise_radps', 'gyro_bias_std_radps',
                                'gyro_bias_init_std_radps', 'stop_window_s',
                                'stop_gyro_rate_max_radps', 'self_calibration'}
    assert cal.entries['gyro_noise_radps'].value == pytest.approx(
        GYRO_SPECS['adi'].arw_rad_per_sqrt_s, rel=0.1)
    warnings = cal.warnings()
    assert any('odo_lag_s and odo_scale_init_std not estimated' in w for w in warnings)
    assert any('the GPS position noise not measured' in w for w in warnings)


def test_an_upside_down_imu_gives_the_same_figures():
    """An IMU rolled 180 deg gives the same figures, up from gravity or the mount."""
    # y and z negated: up is -z from gravity at rest, or from the mount parameters without
    # specific force; the yaw rate and so every figure are the same
    _, upright = simulated(1, config=SimulationConfig(accelerometer=True))
    flipped = dataclasses.replace(upright, rates=upright.rates * [1.0, -1.0, -1.0],
                                  accels=upright.accels * [1.0, -1.0, -1.0])
    reference = calibrate(upright, EngineConfig())
    assert reference.up_source == 'gravity at rest' and tuple(reference.up) == (0.0, 0.0, 1.0)
    by_gravity = calibrate(flipped, EngineConfig())
    assert by_gravity.up_source == 'gravity at rest'
    assert tuple(by_gravity.up) == (0.0, 0.0, -1.0)
    assert {k: e.value for k, e in by_gravity.entries.items()} == {
        k: e.value for k, e in reference.entries.items()}
    by_mount = calibrate(dataclasses.replace(flipped, accels=np.full_like(flipped.accels, np.nan)),
                         EngineConfig(imu_mount_roll_deg=180.0))
    assert by_mount.up_source == 'the imu_mount parameters'
    for name, entry in reference.entries.items():
        assert by_mount.entries[name].value == pytest.approx(entry.value, rel=1e-9), name


def test_a_drive_with_one_short_stop_is_warned_about():
    """The initial 30 s stop only: under FEW_STOPS_S at rest, the figures said to be uncertain."""
    _, cal = calibrated(1, 300.0, SimulationConfig(stop_probability=0.0))
    assert len(cal.segments_s) == 1 and cal.stop_time_s < FEW_STOPS_S
    assert any(re.match(r'only \d+ s at rest: the gyro figures are uncertain', w)
               for w in cal.warnings())


# calibrate: the drives it refuses

def no_fixes():
    drive, _ = simulated(5, 200.0)
    return record(s for s in drive.samples() if not isinstance(s, GnssFix))


def no_odometer():
    drive, _ = simulated(5, 200.0)
    return record(s for s in drive.samples() if not isinstance(s, SpeedSample))


def no_stops():
    return simulated(4, 300.0, SimulationConfig(initial_stop_s=2.0, stop_probability=0.0))[1]


@pytest.mark.parametrize('make, message', [
    (lambda: DriveRecorder().drive(), '^no gyro samples$'),
    (lambda: simulated(6, 45.0)[1],
     r'^too short: 45 s of inputs; calibrating needs at least 60 s with stops and driving$'),
    (no_fixes, '^no valid GPS fix: '),
    (no_odometer, '^no valid odometer reading: '),
    (no_stops, r'^no stationary stretch of 7 s or more \(odometer zero, GPS speed below 0\.3 '
               r'm/s, gyro steady\): record a drive with stops of 10 s or more$')])
def test_a_drive_that_cannot_be_calibrated_says_why(make, message):
    """CalibrationError (a ValueError) with one line saying what is missing."""
    with pytest.raises(CalibrationError, match=message) as raised:
        calibrate(make(), EngineConfig())
    assert isinstance(raised.value, ValueError) and '\n' not in str(raised.value)


def test_a_stop_threshold_in_the_config_is_used():
    """The config's stop_gnss_speed_max_mps decides what is at rest."""
    # 0.05 m/s, under the GPS speed noise at rest (Rayleigh of 0.07 m/s: above 0.05 m/s with
    # chance 0.77 per epoch): no stretch at rest is left
    _, recorded = simulated(1)
    with pytest.raises(CalibrationError, match='GPS speed below 0.05 m/s'):
        calibrate(recorded, EngineConfig(stop_gnss_speed_max_mps=0.05))


def test_the_gps_courses_set_the_bias_std_written():
    """A tactical gyro: the bias std written is what the GPS courses allow, as the README says."""
    # min(max(margin x the courses' 95 % bound, at rest), max(prior, at rest)); the figure at
    # rest is read from the source, printed to 4 digits: rel 1e-3. Without the rate
    # nonlinearity beyond the spec (which the courses take for bias), as the CLI test's drives.
    config = SimulationConfig(gyro_profile='tactical', gyro_quadratic_at_30dps_radps=0.0,
                              gyro_cubic_at_30dps_radps=0.0)
    _, cal = calibrated(1, 900.0, config)
    courses = cal.course_bias
    assert courses is not None and courses.upper_bound_radps() is not None
    # a 95 % upper bound above the true bias instability (1 deg/h; 2.8e-5 rad/s measured)
    assert courses.upper_bound_radps() >= GYRO_SPECS['tactical'].bias_instability_radps
    entry = cal.entries['gyro_bias_std_radps']
    at_rest = float(re.search(r'at least the figure at rest ([0-9.e+-]+) deg/s',
                              entry.source).group(1)) * DEG
    prior = EngineConfig().gyro_bias_std_radps
    expected = min(max(COURSE_BIAS_MARGIN * courses.upper_bound_radps(), at_rest),
                   max(prior, at_rest))
    assert entry.value == pytest.approx(expected, rel=1e-3)
    assert 2.0 * at_rest < entry.value < prior  # the courses, neither bound, decide here


def test_gps_stamped_late_is_measured_and_written():
    """GPS stamped 0.4 s after its instant: gnss_stamp_delay_s within 0.05 s; none if not."""
    # the engine's measure (core.plausibility.GnssDelay): 0.30-0.32 s for 0.3 s on simulated
    # drives; a 1200 s drive has some 140 turning epochs (100 needed)
    drive, _ = simulated(5, 1200.0)
    late = sorted((dataclasses.replace(s, stamp_ns=s.stamp_ns + 400_000_000)
                   if isinstance(s, (GnssFix, GnssVelocity)) else s for s in drive.samples()),
                  key=lambda s: s.stamp_ns)
    cal = calibrate(record(late), EngineConfig())
    entry = cal.entries['gnss_stamp_delay_s']
    assert entry.value == pytest.approx(0.4, abs=0.05)
    assert 'turning epochs' in entry.source
    assert 'gnss_stamp_delay_s' not in calibrate(simulated(5, 1200.0)[1], EngineConfig()).entries


def test_an_antenna_ahead_or_a_gyro_stamped_late_is_named_and_no_delay_written():
    """
    GPS at an antenna 1.5 m ahead, or a gyro stamped 0.3 s late: the course leads in turns.

    Each is named first, with its value (the other reading after it), and no GPS stamp delay
    is written: the stamps shifted by the lead (what was written before) made the outages
    worse on such drives (docs/measurements.md, "A GPS antenna ahead of the rear axle"). An
    antenna 3 m behind makes the course lag 0.56 s, which had been written as GPS stamps set
    late (one 1.5 m behind fits the two readings within 1 %: written as stamps still).
    """
    drive, _ = simulated(5, 1200.0)
    gyro_late_s = 0.3

    def at_antenna(sample, forward_m):
        if not isinstance(sample, (GnssFix, GnssVelocity)):
            return sample
        k = min(round((sample.stamp_ns - drive.start_ns) / 1e7), drive.truth_t_s.size - 2)
        azimuth, rate = drive.truth_azimuth_rad[k], drive.truth_yaw_rate_radps[k]
        if isinstance(sample, GnssVelocity):  # moving left at rate x L in a left turn
            return dataclasses.replace(
                sample, v_east_mps=sample.v_east_mps - rate * forward_m * math.cos(azimuth),
                v_north_mps=sample.v_north_mps + rate * forward_m * math.sin(azimuth))
        return sample

    samples = drive.samples()
    gyro_t_s = np.array([s.stamp_ns for s in samples if isinstance(s, GyroSample)]) / 1e9
    gyro_rates = [s.rate_z_radps for s in samples if isinstance(s, GyroSample)]
    lagged = iter(np.interp(gyro_t_s - gyro_late_s, gyro_t_s, gyro_rates).tolist())
    gyro_late = [dataclasses.replace(s, rate_z_radps=next(lagged))
                 if isinstance(s, GyroSample) else s for s in samples]
    for inputs, first, value in (([at_antenna(s, 1.5) for s in samples], 'an antenna', 1.5),
                                 ([at_antenna(s, -3.0) for s in samples], 'an antenna', -3.0),
                                 (gyro_late, 'a gyro that lags', gyro_late_s)):
        cal = calibrate(record(inputs), EngineConfig())
        assert 'gnss_stamp_delay_s' not in cal.entries
        (said,) = [w for w in cal.warnings() if 'the gyro' in w and 'fits' in w]
        assert f'it fits {first}' in said
        key = 'gnss_antenna_forward_m' if first == 'an antenna' else 'imu_stamp_delay_s'
        assert float(re.search(key + r': (-?[0-9.]+)', said).group(1)) == pytest.approx(
            value, rel=0.15)


def test_an_odometer_jittering_at_rest_still_gives_the_stretches_at_rest():
    """Readings of a few cm/s at rest (never exactly zero) read still (core.stops)."""
    drive, clean = calibrated(1)
    rng = np.random.default_rng(4)

    def jittering(sample):
        if isinstance(sample, SpeedSample) and sample.speed_mps == 0.0:
            return dataclasses.replace(sample, speed_mps=float(rng.normal(0.0, 0.015)))
        return sample

    cal = calibrate(record(map(jittering, drive.samples())), EngineConfig())
    assert cal.stop_time_s >= 0.9 * clean.stop_time_s
    assert cal.noise.white_radps == pytest.approx(clean.noise.white_radps, rel=0.1)


def test_a_speed_in_km_per_h_is_warned_about():
    """The odometer 3.6 times the GPS speed: a warning that names km/h."""
    drive, _ = simulated(2)
    kmh = (dataclasses.replace(s, speed_mps=3.6 * s.speed_mps) if isinstance(s, SpeedSample)
           else s for s in drive.samples())
    cal = calibrate(record(kmh), EngineConfig())
    assert any(re.match(r'the odometer reads 3\.[56]\d times the GPS speed \(km/h instead of '
                        r'm/s\?\)', w) for w in cal.warnings()), cal.warnings()
    assert not any('times the GPS speed' in w for w in calibrated(2)[1].warnings())


@pytest.mark.parametrize('change, words', [
    ('rate_sign', 'the yaw rate turns against the GPS course'),
    ('velocity_swapped', 'east and north swapped'),
])
def test_a_wrong_yaw_sense_or_gps_velocity_axes_is_warned_about(change, words):
    """The engine's checks of the inputs (core.plausibility) over the drive, as warnings."""
    drive, _ = simulated(3, 1200.0)

    def changed(sample):
        if change == 'rate_sign' and isinstance(sample, GyroSample):
            return dataclasses.replace(sample, rate_z_radps=-sample.rate_z_radps)
        if change == 'velocity_swapped' and isinstance(sample, GnssVelocity):
            return dataclasses.replace(sample, v_east_mps=sample.v_north_mps,
                                       v_north_mps=sample.v_east_mps)
        return sample

    cal = calibrate(record(map(changed, drive.samples())), EngineConfig())
    assert any(words in w and w.endswith('not to be trusted') for w in cal.warnings()), \
        cal.warnings()
    assert calibrate(simulated(3, 1200.0)[1], EngineConfig()).input_checks == ()
