"""Tests of core.direction: the forward axis and the sign of an unsigned odometer."""

import cmath
import dataclasses
import math

import numpy as np
import pytest

from riss_kfpci.core.config import EngineConfig
from riss_kfpci.core.constants import NS_PER_S, STANDARD_GRAVITY_MPS2
from riss_kfpci.core.direction import (
    DirectionCounts,
    ForwardAxis,
    horizontal_basis,
    MIN_AXIS_INTERVALS,
    TravelDirection,
)
from riss_kfpci.core.engine import NavigationEngine
from riss_kfpci.core.mount import UpAxis, Z_UP
from riss_kfpci.core.samples import GnssVelocity, GyroSample
from riss_kfpci.io.simulator import simulate_drive, SimulationConfig

IMU_DT_S = 0.1


@pytest.mark.parametrize('up', [Z_UP, UpAxis(0.0, 1.0, 0.0), UpAxis(-1.0, 0.0, 0.0),
                                UpAxis(0.6, 0.0, 0.8), UpAxis(0.48, -0.6, 0.64)])
def test_the_horizontal_basis_is_orthonormal_and_right_handed(up):
    e1, e2 = (np.array(e) for e in horizontal_basis(up))
    u = np.array(up)
    assert np.dot(e1, e1) == pytest.approx(1.0) and np.dot(e2, e2) == pytest.approx(1.0)
    assert abs(np.dot(e1, e2)) < 1e-12 and abs(np.dot(e1, u)) < 1e-12
    assert np.cross(e1, e2) == pytest.approx(u)  # e1, e2, up: right-handed


class SyntheticImu:
    """
    An IMU mounted z up, turned ``yaw_deg`` about up in the vehicle, with a force bias.

    Specific force in the vehicle frame (x forward, y left): (dv/dt, v w, g), seen by the IMU
    rotated by -yaw; 1 Hz odometer readings of |v|.
    """

    def __init__(self, yaw_deg: float, noise_mps2: float = 0.0, seed: int = 3):
        self.yaw = math.radians(yaw_deg)
        self.bias = (0.07, -0.04)
        self.noise = noise_mps2
        self.rng = np.random.default_rng(seed)
        self.t_s = 0.0
        self.v = 0.0
        self.cutoff_mps = 0.0  # the odometer reads zero below this

    def sample(self, accel_mps2: float, rate_radps: float) -> GyroSample:
        self.t_s += IMU_DT_S
        self.v += accel_mps2 * IMU_DT_S
        body = complex(accel_mps2, self.v * rate_radps) * cmath.exp(-1j * self.yaw)
        noise = self.noise * self.rng.standard_normal(2)
        return GyroSample(int(round(self.t_s * NS_PER_S)), rate_radps, 0.0, 0.0,
                          body.real + self.bias[0] + noise[0],
                          body.imag + self.bias[1] + noise[1], STANDARD_GRAVITY_MPS2)

    def drive(self, direction: TravelDirection, seconds: float, accel_mps2: float,
              rate_radps: float = 0.0) -> None:
        """Feed ``seconds`` of samples, with an odometer reading at every whole second."""
        for _ in range(int(round(seconds / IMU_DT_S))):
            sample = self.sample(accel_mps2, rate_radps)
            direction.observe_gyro(sample, rate_radps, IMU_DT_S)
            if round(self.t_s / IMU_DT_S) % 10 == 0:
                reading = abs(self.v) if abs(self.v) >= self.cutoff_mps else 0.0
                direction.observe_speed(sample.stamp_ns, reading)

    def learn_the_axis(self, direction: TravelDirection) -> None:
        """Speed up, weave and slow down above 4 m/s until the axis is learned; then stop."""
        self.drive(direction, 6.0, 1.0)
        for k in range(MIN_AXIS_INTERVALS + 10):
            self.drive(direction, 1.0, 0.8 if k % 4 < 2 else -0.8, 0.2 if k % 3 else -0.2)
        assert direction.axis.axis is not None
        self.drive(direction, self.v / 1.0, -1.0)
        self.v = 0.0
        self.drive(direction, 5.0, 0.0)


@pytest.mark.parametrize('yaw_deg', [0.0, 30.0, -90.0, 180.0])
def test_the_forward_axis_of_a_turned_mount_is_learned(yaw_deg):
    imu = SyntheticImu(yaw_deg, noise_mps2=0.05)
    direction = TravelDirection(Z_UP)
    imu.learn_the_axis(direction)
    axis = direction.axis
    # The IMU's x axis is the basis e1 for z up: forward lies at -yaw in the IMU frame.
    assert math.degrees(abs(cmath.phase(axis.axis * cmath.exp(1j * imu.yaw)))) < 1.0


def test_the_axis_waits_for_enough_excitation():
    axis = ForwardAxis(Z_UP)
    for _ in range(MIN_AXIS_INTERVALS * 2):  # steady cruising: no acceleration, no turn
        axis.observe_force(complex(0.05, 0.02), 0.0, 1.0)
        axis.end_interval(10.0, 10.0, 1.0)
    assert axis.axis is None


def pull_away(direction: TravelDirection, imu: SyntheticImu, sign: float) -> list[float]:
    """Set off from the standstill at 0.5 m/s^2 in direction ``sign`` for 3 s; signs seen."""
    signs = []
    for _ in range(3):
        imu.drive(direction, 1.0, 0.5 * sign)
        signs.append(direction.sign)
    return signs


@pytest.mark.parametrize('yaw_deg', [0.0, 120.0])
def test_a_pull_away_in_reverse_is_told_and_ends_at_the_next_stop(yaw_deg):
    imu = SyntheticImu(yaw_deg, noise_mps2=0.05)
    direction = TravelDirection(Z_UP)
    imu.learn_the_axis(direction)
    assert pull_away(direction, imu, -1.0) == [1.0, -1.0, -1.0]  # two readings decide
    assert direction.counts.reverse == 1
    imu.drive(direction, 3.0, 0.5)  # brakes the reverse to a standstill
    imu.v = 0.0
    imu.drive(direction, 3.0, 0.0)
    assert direction.sign == 1.0
    assert pull_away(direction, imu, 1.0) == [1.0, 1.0, 1.0]
    assert direction.counts.forward >= 1 and direction.counts.reverse == 1


def test_under_the_cut_off_the_speed_is_carried_on_from_the_forward_force():
    imu = SyntheticImu(30.0, noise_mps2=0.05)
    imu.cutoff_mps = 5.0 / 3.6
    direction = TravelDirection(Z_UP)
    imu.learn_the_axis(direction)
    imu.drive(direction, 5.0, 1.0)
    imu.drive(direction, 10.0, 0.0)  # cruising at 5 m/s: the force offset is its bias
    assert direction.creep_speed_mps(round(imu.t_s * NS_PER_S), 5.0) == 0.0  # not rolling
    imu.drive(direction, 8.4, -0.5)  # down to 0.8 m/s: the odometer reads zero from 1.4 m/s
    seen = []
    for _ in range(10):  # creeping on at 0.8 m/s
        imu.drive(direction, 1.0, 0.0)
        seen.append(direction.creep_speed_mps(round(imu.t_s * NS_PER_S), imu.cutoff_mps))
    assert imu.v == pytest.approx(0.8)
    assert np.max(np.abs(np.array(seen) - imu.v)) < 0.15
    assert direction.creep_speed_mps(round(imu.t_s * NS_PER_S), 0.5) == 0.5  # the cut-off
    direction.stopped()
    assert direction.creep_speed_mps(round(imu.t_s * NS_PER_S), imu.cutoff_mps) == 0.0


def test_with_detect_reversing_off_the_sign_stays_forward():
    imu = SyntheticImu(0.0, noise_mps2=0.05)
    direction = TravelDirection(Z_UP, detect_reversing=False)
    imu.learn_the_axis(direction)
    assert pull_away(direction, imu, -1.0) == [1.0, 1.0, 1.0]
    direction.observe_gnss(0.0, 0.0, -1.0)  # a GPS velocity against the heading
    assert direction.sign == 1.0 and direction.counts.gnss_reverse == 0


def test_no_axis_no_reference_or_a_signed_odometer_mean_forward():
    imu = SyntheticImu(0.0)
    direction = TravelDirection(Z_UP)
    imu.drive(direction, 3.0, 0.0)
    assert pull_away(direction, imu, -1.0) == [1.0, 1.0, 1.0]  # no axis learned yet
    assert direction.counts.undecided == 1
    imu.learn_the_axis(direction)
    direction.observe_speed(imu.sample(0.0, 0.0).stamp_ns, -0.5)  # a signed odometer
    assert direction.signed_odometer and not direction.active and direction.sign == 1.0


def test_samples_without_linear_acceleration_learn_nothing():
    direction = TravelDirection(Z_UP)
    for k in range(1, 200):
        direction.observe_gyro(GyroSample(k * 100_000_000, 0.1), 0.1, IMU_DT_S)
        direction.observe_speed(k * 100_000_000, 5.0 + k % 3)
    assert direction.axis.intervals == 0 and direction.axis.axis is None
    assert direction.counts == DirectionCounts()


# ------------------------------------------------------------------------- in the engine

REVERSING_OBD = SimulationConfig(gyro_profile='mems', odo_zero_below_mps=5.0 / 3.6,
                                 accelerometer=True, reverse_probability=1.0,
                                 gps_jump_mean_interval_s=1e9)


def visible_reversals(drive) -> np.ndarray:
    """Start times (s) of the reversals the odometer sees (it reads zero under 5 km/h)."""
    t_s = drive.truth_t_s[:-1]
    odometer = np.interp(t_s, drive.speed_t_s, drive.speed_mps)
    reversing = (drive.truth_speed_mps[:-1] < -0.05) & (odometer > 0.0)
    return t_s[np.flatnonzero(np.diff(reversing.astype(int)) == 1) + 1]


@pytest.mark.parametrize('reverse_probability', [0.0, 1.0])
def test_the_engine_counts_one_reverse_per_reversal_and_none_driving_forward(
        reverse_probability):
    """Measured on seeds 40-45 (1800 s, three gyro grades): no false reverse, 23 of 24 found."""
    config = SimulationConfig(gyro_profile='mems', odo_zero_below_mps=5.0 / 3.6,
                              creep_probability=0.5, accelerometer=True,
                              reverse_probability=reverse_probability)
    drive = simulate_drive(seed=41, duration_s=1200.0, config=config)
    engine = NavigationEngine()
    reversing = []
    for sample in drive.samples():
        engine.process(sample)
        reversing.append(engine.status().reversing)
    decisions = engine.status().direction_decisions
    # With GPS, the GPS velocity decides first; the accelerometer decides in outages.
    assert decisions['reverse'] + decisions['gnss_reverse'] == visible_reversals(drive).size
    assert decisions['forward'] + decisions['gnss_forward'] >= 8
    assert not any(reversing[-10:])


def test_creeping_under_the_obd_cut_off_keeps_its_distance():
    """
    60 s outages over the creeps of seed 11 (OBD zero under 5 km/h, creeping before every stop).

    Measured: mean of the maxima 7.7 m with the speed carried on under the cut-off, 8.6 m with
    ``estimate_creep_speed`` off (on 12 other drives of three gyro grades: 4-11 % lower means).
    """
    from test_engine import CREEPING_OBD, replay

    from riss_kfpci.core.gnss import OutageWindow

    drive = simulate_drive(seed=11, duration_s=900.0,
                           config=dataclasses.replace(CREEPING_OBD, accelerometer=True))
    t_s = drive.truth_t_s[:-1]
    odometer = np.interp(t_s, drive.speed_t_s, drive.speed_mps)
    creeping = (odometer == 0.0) & (drive.truth_speed_mps[:-1] > 0.2)
    windows, last_s = [], -math.inf
    for start_s in t_s[np.flatnonzero(np.diff(creeping.astype(int)) == 1) + 1]:
        if start_s > 100.0 and start_s - 20.0 > last_s + 90.0:
            last_s = start_s - 20.0
            windows.append(OutageWindow(drive.stamp_ns(last_s), int(60 * NS_PER_S)))
    assert len(windows) >= 5

    def maxima(config: EngineConfig) -> np.ndarray:
        run = replay(drive, config, outages=windows)
        return np.array([np.max(run.horizontal_m[run.between(start_s, start_s + 60.0)])
                         for start_s in ((w.start_ns - drive.start_ns) / NS_PER_S
                                         for w in windows)])

    carried, dropped = maxima(EngineConfig()), maxima(EngineConfig(estimate_creep_speed=False))
    assert np.mean(carried) < 0.95 * np.mean(dropped)


def test_outages_across_reversals_stay_bounded():
    """
    60 s outages starting 10 s before the reversals the odometer sees (seed 11, 1200 s).

    Measured: maxima 3.7-8.0 m, mean 6.5 m; with ``detect_reversing`` off 19-54 m, mean 34.8 m.
    """
    from test_engine import replay  # the module's truth-error helpers

    from riss_kfpci.core.gnss import OutageWindow

    drive = simulate_drive(seed=11, duration_s=1200.0, config=REVERSING_OBD)
    windows, last_s = [], -math.inf
    for start_s in visible_reversals(drive):
        if start_s > 150.0 and start_s - 10.0 > last_s + 90.0:
            last_s = start_s - 10.0
            windows.append(OutageWindow(drive.stamp_ns(last_s), int(60 * NS_PER_S)))
    assert len(windows) >= 5

    def maxima(config: EngineConfig) -> list[float]:
        run = replay(drive, config, outages=windows)
        return [float(np.max(run.horizontal_m[run.between(start_s, start_s + 60.0)]))
                for start_s in ((w.start_ns - drive.start_ns) / NS_PER_S for w in windows)]

    detected = maxima(EngineConfig())
    ignored = maxima(EngineConfig(detect_reversing=False))
    assert max(detected) < 10.0 and np.mean(detected) < 8.0
    assert np.mean(ignored) > 3.0 * np.mean(detected)


def test_a_gps_velocity_against_the_heading_is_reversing_without_an_accelerometer():
    direction = TravelDirection(Z_UP)
    north = 0.0  # the heading: azimuth 0
    direction.observe_speed(1_000_000_000, 0.0)
    direction.observe_speed(2_000_000_000, 1.2)
    direction.observe_gnss(north, 0.3, -1.2)  # 14 degrees off the heading's opposite
    assert direction.sign == -1.0 and direction.counts.gnss_reverse == 1
    direction.observe_gnss(north, 1.2, 0.2)  # across the heading: says nothing
    direction.observe_gnss(north, 0.0, 0.3)  # too slow to say anything
    assert direction.sign == -1.0
    direction.observe_gnss(north, -0.2, 1.2)
    assert direction.sign == 1.0 and direction.counts.gnss_forward == 1
    direction.observe_speed(3_000_000_000, 6.0)  # no car reverses this fast
    direction.observe_gnss(north, 0.0, -6.0)  # a heading gone wrong, not a reversal
    assert direction.sign == 1.0 and direction.counts.gnss_reverse == 1


@pytest.mark.parametrize('accelerometer, gnss_velocity', [(True, True), (False, True),
                                                          (False, False)])
def test_backing_out_of_a_parking_space_first_costs_a_few_seconds_not_the_drive(
        accelerometer, gnss_velocity):
    """
    15 m in reverse at 1.5 m/s before the drive: the heading comes from that track, turned.

    The GPS courses at speed (4 m/s and more; without GPS velocity the chords of the fixes the
    gate rejects) turn it back (``heading_reinitialized``) and the position follows at the next
    fix. Measured: 3.6 m (4.4 m from fixes alone) at worst after 70 s, 1.2-1.3 m on average, as
    without the reversal; before, the heading stayed turned and the errors reached 0.8-1.4 km.
    """
    from test_engine import truth_errors  # the module's truth-error helpers

    config = SimulationConfig(gyro_profile='mems', accelerometer=accelerometer,
                              initial_reverse_m=15.0)
    drive = simulate_drive(seed=5, duration_s=400.0, config=config)
    assert np.min(drive.truth_speed_mps[:6000]) < -1.0  # it backs out within the first 60 s
    samples = [s for s in drive.samples() if gnss_velocity or not isinstance(s, GnssVelocity)]
    engine = NavigationEngine()
    run = truth_errors(drive, [solution for solution in map(engine.process, samples)
                               if solution is not None])
    settled = run.t_s > 70.0
    assert np.max(run.horizontal_m[settled]) < 8.0 and np.mean(run.horizontal_m[settled]) < 2.0
    assert engine.status().counts.get('heading_reinitialized') == 1
