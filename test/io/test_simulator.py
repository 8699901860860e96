"""Tests of the drive simulator: determinism, physical consistency, sensor error figures."""

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from riss_kfpci.cli import simulate as cli
from riss_kfpci.core import riss
from riss_kfpci.core.constants import STANDARD_GRAVITY_MPS2
from riss_kfpci.core.earth import (
    EARTH_RATE_RADPS,
    LocalTangentPlane,
    meridian_radius_m,
    normal_radius_m,
)
from riss_kfpci.core.samples import GnssFix, GyroSample
from riss_kfpci.io import bags
from riss_kfpci.io.gyro_errors import DEG
from riss_kfpci.io.simulator import simulate_drive, SimulationConfig, write_drive_bag

EMBEDDED_BAG = Path(__file__).resolve().parents[2] / 'bags' / 'sim_urban'


@pytest.fixture(scope='module')
def drive():
    return simulate_drive(seed=3, duration_s=600.0)


def enu(drive, lat, lon):
    datum = LocalTangentPlane(drive.truth_lat_rad[0], drive.truth_lon_rad[0], 75.0)
    east, north, _ = datum.to_enu(lat, lon)
    return east, north


def test_deterministic_by_seed(drive):
    again = simulate_drive(seed=3, duration_s=600.0)
    for name in ('truth_lat_rad', 'gyro_radps', 'speed_mps', 'gps_lat_rad', 'gps_v_east_mps'):
        assert np.array_equal(getattr(drive, name), getattr(again, name))
    other = simulate_drive(seed=4, duration_s=600.0)
    assert not np.array_equal(drive.truth_lat_rad[-10:], other.truth_lat_rad[-10:])


def test_urban_drive_shape(drive):
    t, v, r = drive.truth_t_s, drive.truth_speed_mps, drive.truth_yaw_rate_radps
    assert np.all(v[t < 30.0] == 0.0)  # initial stop
    assert v.max() <= 15.0 and v.min() >= 0.0
    stopped = v < 1e-6
    stops = np.count_nonzero(np.diff(stopped.astype(int)) == 1)
    assert stops >= 3
    turning = np.abs(r) > 0.05
    starts = np.flatnonzero(np.diff(turning.astype(int)) == 1)
    ends = np.flatnonzero(np.diff(turning.astype(int)) == -1)
    assert len(starts) >= 5
    heading_changes = [abs(math.degrees(np.sum(r[a:b]) * 0.01)) for a, b in zip(starts, ends)]
    assert sum(60.0 < h < 100.0 for h in heading_changes) >= 4
    lateral = np.abs(r * v[:-1])
    assert lateral.max() < 4.0  # m/s^2: a car, not a race car
    assert 0.1 < np.mean(stopped) < 0.5


def local_steps(lat, lon):
    """East and north steps between consecutive points with the radii at each start point."""
    north_scale = np.array([meridian_radius_m(x) for x in lat[:-1]]) + 75.0
    east_scale = (np.array([normal_radius_m(x) for x in lat[:-1]]) + 75.0) * np.cos(lat[:-1])
    return np.diff(lon) * east_scale, np.diff(lat) * north_scale


def test_reference_positions_follow_speed_and_azimuth(drive):
    d_east, d_north = local_steps(drive.ref_lat_rad, drive.ref_lon_rad)
    step = np.hypot(d_east, d_north)
    # distance per second = integral of the speed over that second
    per_second = int(round(1.0 / 0.01))
    travelled = np.add.reduceat(drive.truth_speed_mps[:-1] * 0.01,
                                np.arange(0, drive.truth_speed_mps.size - 1, per_second))
    # chord <= arc; 1 cm slack: truth_speed_mps holds node averages of the interval speeds
    assert np.all(step <= travelled[:step.size] + 0.01)
    assert np.max(travelled[:step.size] - step) < 0.15  # chord vs arc in turns
    track_azimuth = np.arctan2(d_east, d_north)
    mid_azimuth = np.angle(np.exp(1j * drive.ref_azimuth_rad[:-1])
                           + np.exp(1j * drive.ref_azimuth_rad[1:]))
    error = np.angle(np.exp(1j * (track_azimuth - mid_azimuth)))
    turn = np.abs(np.angle(np.exp(1j * np.diff(drive.ref_azimuth_rad))))
    moving = step > 3.0
    # the chord lies within the headings traversed: within half the change of their mean
    assert np.all(np.abs(error[moving]) <= 0.5 * turn[moving] + 1e-6)
    straight = moving & (turn < 1e-9)
    assert np.count_nonzero(straight) > 200
    assert np.max(np.abs(error[straight])) < 1e-6
    speed = np.hypot(drive.ref_v_east_mps, drive.ref_v_north_mps)
    assert speed == pytest.approx(drive.truth_speed_mps[::per_second], abs=1e-9)


def test_truth_is_consistent_with_the_riss_mechanization(drive):
    """Error-free gyro and speed through core.riss.step reproduce the truth."""
    state = riss.RissState(drive.truth_lat_rad[0], drive.truth_lon_rad[0], 75.0,
                           drive.truth_azimuth_rad[0])
    speed_10hz = drive.truth_speed_mps[:-1].reshape(-1, 10).mean(axis=1)
    for k, (rate, speed) in enumerate(zip(drive.gyro_true_radps, speed_10hz)):
        state = riss.step(state, float(rate), float(speed), 0.1)
    end = 10 * (k + 1)
    east, north = enu(drive, np.array([state.lat_rad, drive.truth_lat_rad[end]]),
                      np.array([state.lon_rad, drive.truth_lon_rad[end]]))
    assert math.hypot(east[0] - east[1], north[0] - north[1]) < 1.0  # after 600 s, ~5 km
    azimuth_error = math.remainder(state.azimuth_rad - drive.truth_azimuth_rad[end], 2 * math.pi)
    assert abs(azimuth_error) < math.radians(0.01)


def test_gyro_errors_are_the_documented_sum(drive):
    measured_minus_true = drive.gyro_radps - drive.gyro_true_radps
    np.testing.assert_allclose(
        measured_minus_true,
        drive.gyro_errors.total_radps + drive.gyro_extra_nonlinear_radps, rtol=0, atol=1e-15)
    w = drive.gyro_true_radps
    # the simulation-only nonlinear term: |c2| w^2 + |c3| w^3 magnitudes at 30 deg/s
    coefficients = np.polyfit(w, drive.gyro_extra_nonlinear_radps, 3)
    c3, c2 = coefficients[0], coefficients[1]
    assert abs(c2) * (30 * DEG) ** 2 == pytest.approx(0.3 * DEG, rel=1e-6)
    assert abs(c3) * (30 * DEG) ** 3 == pytest.approx(0.15 * DEG, rel=1e-6)
    # stationary: the gyro senses only the vertical Earth rate at the car's latitude
    node_speed = drive.truth_speed_mps[:10 * w.size + 1]
    stopped = np.array([np.all(node_speed[10 * k:10 * k + 11] == 0.0) for k in range(w.size)])
    lat_end = drive.truth_lat_rad[10 * np.arange(1, w.size + 1)]
    earth_rate = EARTH_RATE_RADPS * np.sin(lat_end)
    assert np.count_nonzero(stopped) > 600
    assert w[stopped] == pytest.approx(earth_rate[stopped], rel=1e-9)


def test_clean_gyro_profile():
    clean = simulate_drive(seed=3, duration_s=100.0, config=SimulationConfig(
        gyro_profile='none', gyro_quadratic_at_30dps_radps=0.0, gyro_cubic_at_30dps_radps=0.0))
    assert np.array_equal(clean.gyro_radps, clean.gyro_true_radps)


def test_odometer_quantized_scaled_and_lagged(drive):
    quantum = 1.0 / 3.6
    assert np.allclose(drive.speed_mps / quantum, np.round(drive.speed_mps / quantum))
    assert -0.012 <= drive.odo_scale_error <= -0.008
    lagged = np.interp(drive.speed_t_s - 0.2, drive.truth_t_s, drive.truth_speed_mps)
    residual = drive.speed_mps - (1 + drive.odo_scale_error) * lagged
    assert np.max(np.abs(residual)) <= 0.5 * quantum + 1e-9
    unlagged = np.interp(drive.speed_t_s, drive.truth_t_s, drive.truth_speed_mps)
    assert np.std(drive.speed_mps - (1 + drive.odo_scale_error) * unlagged) > np.std(residual)


def test_gps_errors(drive):
    east, north = enu(drive, drive.gps_lat_rad, drive.gps_lon_rad)
    true_east, true_north = enu(drive, drive.ref_lat_rad, drive.ref_lon_rad)
    error = np.hypot(east - true_east, north - true_north)
    clean = ~drive.gps_jump
    assert 1.0 < np.sqrt(np.mean(error[clean] ** 2)) < 2.5
    assert np.count_nonzero(drive.gps_jump) > 0
    assert error[drive.gps_jump].max() > 10.0
    np.testing.assert_allclose(np.column_stack((east - true_east, north - true_north)),
                               drive.gps_error_enu_m, rtol=1e-3, atol=1e-3)
    assert set(drive.gps_std_m[clean]) == {1.3} and set(drive.gps_std_m[~clean]) == {4.0}
    velocity_error = np.concatenate((drive.gps_v_east_mps - drive.ref_v_east_mps,
                                     drive.gps_v_north_mps - drive.ref_v_north_mps))
    assert np.std(velocity_error) == pytest.approx(0.07, rel=0.1)


def test_bag_round_trip(tmp_path, drive):
    counts = write_drive_bag(tmp_path / 'sim', drive)
    assert counts == {'/imu/data': 6000, '/vehicle/speed': 601, '/gps/fix': 601,
                      '/gps/vel': 601, '/reference/fix': 601, '/reference/odometry': 601}
    data = bags.read_bag(tmp_path / 'sim')
    assert [type(s) for s in data.samples] == [type(s) for s in drive.samples()]
    gyro = [s.rate_z_radps for s in data.samples if isinstance(s, GyroSample)]
    assert np.array_equal(gyro, drive.gyro_radps)
    assert data.start_ns == drive.start_ns
    azimuth_error = np.angle(np.exp(1j * (np.array([r.azimuth_rad for r in data.reference])
                                          - drive.ref_azimuth_rad)))
    assert np.max(np.abs(azimuth_error)) < 1e-12


def test_a_truncating_odometer_reads_half_a_km_h_low():
    truncated = simulate_drive(seed=3, duration_s=600.0,
                               config=SimulationConfig(odo_truncate=True))
    quantum = 1.0 / 3.6
    lagged = np.interp(truncated.speed_t_s - 0.2, truncated.truth_t_s, truncated.truth_speed_mps)
    residual = (truncated.speed_mps - (1 + truncated.odo_scale_error) * lagged)[lagged > 1.0]
    assert np.all((residual <= 1e-9) & (residual > -quantum - 1e-9))
    assert np.mean(residual) == pytest.approx(-quantum / 2, abs=0.03)


def test_an_odometer_clock_that_drifts_grows_the_lag():
    drifting = simulate_drive(seed=3, duration_s=600.0,
                              config=SimulationConfig(odo_clock_drift_ppm=500.0))
    late = drifting.speed_t_s > 300.0
    lag_s = 0.2 + 500e-6 * drifting.speed_t_s[late]
    lagged = np.interp(drifting.speed_t_s[late] - lag_s, drifting.truth_t_s,
                       drifting.truth_speed_mps)
    residual = drifting.speed_mps[late] - (1 + drifting.odo_scale_error) * lagged
    assert np.max(np.abs(residual)) <= 0.5 / 3.6 + 1e-9  # rounding only, at the drifted lag


def test_cli(tmp_path, capsys):
    out = tmp_path / 'cli_sim'
    assert cli.main([str(out), '--seed', '2', '--duration', '60', '--obd-truncate']) == 0
    data = bags.read_bag(out)
    assert sum(isinstance(s, GyroSample) for s in data.samples) == 600
    assert sum(isinstance(s, GnssFix) for s in data.samples) == 61
    assert cli.main([str(out)]) == 2
    assert 'output exists' in capsys.readouterr().err
    assert cli.main([str(tmp_path / 'short'), '--duration', '5']) == 2
    assert 'duration must exceed' in capsys.readouterr().err


def test_cli_rate_nonlinearity_options(tmp_path):
    out = tmp_path / 'nonlinear'
    assert cli.main([str(out), '--seed', '2', '--duration', '60', '--gyro-quadratic', '1.0',
                     '--gyro-cubic', '0']) == 0
    recipe = simulate_drive(seed=2, duration_s=60.0, config=SimulationConfig(
        gyro_quadratic_at_30dps_radps=math.radians(1.0), gyro_cubic_at_30dps_radps=0.0))
    rates = [s.rate_z_radps for s in bags.read_bag(out).samples if isinstance(s, GyroSample)]
    np.testing.assert_allclose(rates, recipe.gyro_radps, rtol=0.0, atol=1e-12)
    true_rate = recipe.gyro_true_radps
    np.testing.assert_allclose(recipe.gyro_extra_nonlinear_radps,
                               np.sign(recipe.gyro_extra_nonlinear_radps.sum())
                               * math.radians(1.0) * (true_rate / math.radians(30.0)) ** 2,
                               rtol=1e-9, atol=1e-15)


def test_embedded_bag_matches_its_recipe():
    """bags/sim_urban is what bags/README.md says: riss_kfpci_simulate --seed 7 --duration 900."""
    data = bags.read_bag(EMBEDDED_BAG)
    assert data.message_counts == {'/imu/data': 9000, '/vehicle/speed': 901, '/gps/fix': 901,
                                   '/gps/vel': 901, '/reference/fix': 901,
                                   '/reference/odometry': 901}
    recipe = simulate_drive(seed=7, duration_s=900.0)
    _assert_same_samples(data.samples, recipe.samples())
    assert sum(f.stat().st_size for f in EMBEDDED_BAG.iterdir()) < 3_000_000


def _assert_same_samples(read, made) -> None:
    """
    Equal stamps, types and integers; floats within a few ulps of their magnitude.

    The recipe's floats come from numpy and libm (sin, cos, exp, ...), whose last bit differs
    between numpy releases and CPUs (numpy 2.4 on this machine: 64 of 11,703 samples); the deg
    <-> rad round trip of NavSatFix latitude and longitude adds one more rounding.
    """
    assert [type(s) for s in read] == [type(s) for s in made]
    for a, b in zip(read, made):
        assert a.stamp_ns == b.stamp_ns
        for name, value in vars(a).items():
            expected = getattr(b, name)
            if isinstance(value, float):
                np.testing.assert_allclose(value, expected, rtol=1e-13, atol=1e-15,
                                           err_msg=f'{type(a).__name__}.{name} at {a.stamp_ns}')
            else:
                assert value == expected, f'{type(a).__name__}.{name} at {a.stamp_ns}'


def test_obd_cut_off_and_creeping_turns_under_it():
    """Real OBD reads 0 below a few km/h; a car may creep and turn there before a stop."""
    config = SimulationConfig(odo_zero_below_mps=5.0 / 3.6, creep_probability=1.0,
                              gyro_profile='mems')
    drive = simulate_drive(seed=3, duration_s=600.0, config=config)
    assert np.all((drive.speed_mps == 0.0) | (drive.speed_mps >= 5.0 / 3.6))
    truth_at_odo = np.interp(drive.speed_t_s, drive.truth_t_s, drive.truth_speed_mps)
    rate = np.interp(drive.speed_t_s, drive.truth_t_s[:-1], drive.truth_yaw_rate_radps)
    creeping = (drive.speed_mps == 0.0) & (truth_at_odo > 0.3) & (np.abs(rate) > math.radians(0.4))
    assert np.count_nonzero(creeping) >= 10  # seconds of turning while the OBD reads zero
    # the same seed without the options: the same drive until the first creep
    plain = simulate_drive(seed=3, duration_s=600.0)
    first_creep_s = drive.speed_t_s[np.flatnonzero(creeping)[0]]
    before = drive.truth_t_s < first_creep_s - 20.0
    np.testing.assert_array_equal(drive.truth_speed_mps[before], plain.truth_speed_mps[before])


def test_reversing_after_stops_reads_as_its_magnitude_on_obd():
    config = SimulationConfig(reverse_probability=1.0, accelerometer=True)
    drive = simulate_drive(seed=3, duration_s=600.0, config=config)
    truth_at_odo = np.interp(drive.speed_t_s - config.odo_lag_s, drive.truth_t_s,
                             drive.truth_speed_mps)
    assert np.count_nonzero(truth_at_odo < -0.5) >= 10  # seconds of reversing
    assert np.all(drive.speed_mps >= 0.0)
    backing = truth_at_odo < -0.5
    np.testing.assert_allclose(drive.speed_mps[backing],
                               -truth_at_odo[backing] * (1.0 + drive.odo_scale_error),
                               atol=0.5 * config.odo_quantum_mps + 1e-9)
    signed = simulate_drive(seed=3, duration_s=600.0,
                            config=dataclasses.replace(config, odo_signed=True))
    np.testing.assert_array_equal(signed.speed_mps, np.where(truth_at_odo < 0.0, -1.0, 1.0)
                                  * drive.speed_mps)
    # the same seed without the option: the same drive until the first reversal
    plain = simulate_drive(seed=3, duration_s=600.0)
    before = drive.truth_t_s < drive.speed_t_s[np.flatnonzero(backing)[0]] - 20.0
    np.testing.assert_array_equal(drive.truth_speed_mps[before], plain.truth_speed_mps[before])


def test_the_accelerometer_senses_the_acceleration_the_turn_and_gravity():
    config = SimulationConfig(reverse_probability=1.0, accelerometer=True, accel_noise_mps2=0.0)
    drive = simulate_drive(seed=3, duration_s=600.0, config=config)
    assert drive.accel_mps2 is not None and drive.accel_mps2.shape == (drive.gyro_t_s.size, 3)
    bias = drive.accel_mps2[0] - (0.0, 0.0, STANDARD_GRAVITY_MPS2)  # at rest at the start
    assert np.all(np.abs(bias) < 4.0 * config.accel_bias_std_mps2)
    speed = np.interp(drive.gyro_t_s, drive.truth_t_s, drive.truth_speed_mps)
    previous = np.interp(drive.gyro_t_s - config.gyro_dt_s, drive.truth_t_s,
                         drive.truth_speed_mps)
    np.testing.assert_allclose(drive.accel_mps2[:, 0] - bias[0],
                               (speed - previous) / config.gyro_dt_s, atol=0.02)
    rate = np.interp(drive.gyro_t_s, drive.truth_t_s[:-1], drive.truth_yaw_rate_radps)
    np.testing.assert_allclose(drive.accel_mps2[:, 1] - bias[1], speed * rate, atol=0.1)
    imu = next(s for s in drive.samples() if isinstance(s, GyroSample))
    assert (imu.accel_x_mps2, imu.accel_y_mps2, imu.accel_z_mps2) == tuple(drive.accel_mps2[0])
    assert math.isnan(next(s for s in simulate_drive(seed=3, duration_s=60.0).samples()
                           if isinstance(s, GyroSample)).accel_x_mps2)


def test_g_sensitivity_of_a_mems_gyro_follows_the_turns():
    drive = simulate_drive(seed=3, duration_s=300.0, config=SimulationConfig(gyro_profile='mems'))
    g_error = drive.gyro_errors.g_sensitivity_radps
    assert np.max(np.abs(g_error)) > 0.0
    speed = np.interp(drive.gyro_t_s, drive.truth_t_s, drive.truth_speed_mps)
    turning = np.abs(drive.gyro_true_radps) > math.radians(5.0)
    assert np.std(g_error[turning]) > np.std(g_error[~turning & (speed > 5.0)])


def test_only_some_gyro_error_terms_of_the_same_realization(tmp_path):
    """An oracle drive: the same seed, only the unpredictable terms; everything else equal."""
    config = SimulationConfig(gyro_profile='mems')
    full = simulate_drive(seed=4, duration_s=120.0, config=config)
    kept = ('bias_instability', 'white_noise')
    oracle = simulate_drive(seed=4, duration_s=120.0,
                            config=dataclasses.replace(config, gyro_error_terms=kept))
    np.testing.assert_array_equal(oracle.gyro_true_radps, full.gyro_true_radps)
    np.testing.assert_array_equal(oracle.gps_lat_rad, full.gps_lat_rad)
    np.testing.assert_allclose(oracle.gyro_radps - oracle.gyro_true_radps,
                               full.gyro_errors.sum_of(kept), rtol=0.0, atol=1e-15)
    assert not np.any(oracle.gyro_extra_nonlinear_radps)  # the c2, c3 terms are nonlinearity
    out = tmp_path / 'oracle'
    assert cli.main([str(out), '--seed', '4', '--duration', '120', '--gyro-errors', 'mems',
                     '--gyro-error-terms', *kept]) == 0
    rates = [s.rate_z_radps for s in bags.read_bag(out).samples if isinstance(s, GyroSample)]
    np.testing.assert_allclose(rates, oracle.gyro_radps, rtol=0.0, atol=1e-12)
    with pytest.raises(ValueError, match='unknown gyro error terms'):
        simulate_drive(seed=4, duration_s=60.0, config=dataclasses.replace(
            config, gyro_error_terms=('bias',)))


def test_cli_refuses_a_negative_seed_in_one_line(tmp_path, capsys):
    assert cli.main([str(tmp_path / 'out'), '--seed', '-1']) == 2
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert line.startswith('riss_kfpci_simulate: error: argument --seed: expected an integer')
    assert not (tmp_path / 'out').exists()


def test_the_imu_temperature_drives_the_thermal_drift():
    config = SimulationConfig(gyro_profile='mems', temperature=True)
    drive = simulate_drive(seed=3, duration_s=300.0, config=config)
    assert simulate_drive(seed=3, duration_s=300.0).temperature_c is None  # off by default
    assert np.array_equal(drive.temperature_t_s, np.arange(301.0))
    drift = np.interp(drive.temperature_t_s, drive.gyro_t_s, drive.gyro_errors.thermal_drift_radps)
    expected = config.temperature_ambient_c + drift / config.temperature_coefficient_radps_per_k
    error = drive.temperature_c - expected
    assert np.all(np.abs(error) < 5 * config.temperature_noise_c + config.temperature_quantum_c)
    assert np.std(error) == pytest.approx(config.temperature_noise_c, rel=0.2)
    assert np.all(np.mod(drive.temperature_c / config.temperature_quantum_c, 1.0) == 0.0)
    # the other streams do not change with it
    plain = simulate_drive(seed=3, duration_s=300.0, config=SimulationConfig(gyro_profile='mems'))
    assert np.array_equal(plain.gyro_radps, drive.gyro_radps)
    assert np.array_equal(plain.gps_lat_rad, drive.gps_lat_rad)


def test_a_faster_receiver_samples_the_same_error_processes():
    """gps_dt_s 0.1: ten times the epochs, the errors of the same size, the truth under them."""
    fast = simulate_drive(seed=3, duration_s=600.0,
                          config=SimulationConfig(gps_dt_s=0.1, gps_jump_mean_interval_s=1e9))
    assert fast.gps_t_s.size == 6001 and fast.ref_t_s.size == 601
    assert fast.ref_alt_m.size == fast.ref_lat_rad.size == 601  # the reference at 1 Hz
    assert np.allclose(np.diff(fast.gps_t_s), 0.1)
    error = np.hypot(*fast.gps_error_enu_m.T)
    assert 0.8 < np.sqrt(np.mean(error ** 2)) < 2.6  # GM 1.2 m per axis and 0.3 m white
    lag1 = np.corrcoef(fast.gps_error_enu_m[:-10, 0], fast.gps_error_enu_m[10:, 0])[0, 1]
    assert lag1 > 0.7  # correlated over 30 s: 1 s apart much the same
    speeds = np.hypot(fast.gps_v_east_mps, fast.gps_v_north_mps)
    truth = np.interp(fast.gps_t_s, fast.truth_t_s, fast.truth_speed_mps)
    assert np.median(np.abs(speeds - truth)) < 0.1
