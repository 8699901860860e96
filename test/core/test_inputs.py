"""Tests of the input gate: validation, time order, latency, the odometer between readings."""

import math

import pytest

from riss_kfpci.core.config import EngineConfig
from riss_kfpci.core.inputs import GyroAdmission, InputGate, MAX_EXTRAPOLATION_S, OdometerSpeed
from riss_kfpci.core.problems import Problem, ProblemLog
from riss_kfpci.core.samples import GnssFix, GnssVelocity, GyroSample, SpeedSample

NS = 1_000_000_000
T0 = 1_700_000_000 * NS


def gate(**changes) -> InputGate:
    return InputGate(EngineConfig(**changes), ProblemLog())


def gyro(stamp_ns: int, rate_radps: float) -> tuple[GyroSample, float]:
    """A z-up sample and its yaw rate, as the engine hands them to the gate."""
    return GyroSample(stamp_ns, rate_radps), rate_radps


def test_gyro_time_steps_and_rejections():
    g = gate()
    assert g.admit_gyro(*gyro(T0, 0.1)) is GyroAdmission.FIRST
    assert g.admit_gyro(*gyro(T0 + NS // 10, 0.1)) == pytest.approx(0.1)
    assert g.admit_gyro(*gyro(T0 + NS // 10, 0.1)) is GyroAdmission.REJECTED
    assert g.admit_gyro(*gyro(T0 + NS // 20, 0.1)) is GyroAdmission.REJECTED
    assert g.admit_gyro(*gyro(T0 + NS, math.nan)) is GyroAdmission.REJECTED
    assert g.admit_gyro(*gyro(T0 + NS, 11.0)) is GyroAdmission.REJECTED
    assert g.stamp_ns == T0 + NS // 10  # only accepted samples move the filter time
    assert g.problems.named_counts() == {'duplicate_gyro': 1, 'out_of_order_gyro': 1,
                                         'non_finite_gyro': 1, 'gyro_out_of_range': 1}


def test_a_jump_back_beyond_the_bound_is_a_jump_once_the_next_stamp_agrees():
    g = gate(time_jump_back_s=1.0)
    g.admit_gyro(*gyro(T0, 0.0))
    assert g.admit_gyro(*gyro(T0 - 2 * NS, 0.0)) is GyroAdmission.REJECTED  # waits
    assert g.admit_gyro(*gyro(T0 - 2 * NS + NS // 10, 0.0)) is GyroAdmission.JUMPED_BACK
    assert g.jump_s == -2.0  # where the new clock began
    assert g.problems.named_counts() == {}


@pytest.mark.parametrize('glitch_ns', [0, T0 - 5 * NS, T0 + 11 * NS, T0 + 86_400 * NS])
def test_a_single_gyro_stamp_off_the_clock_is_a_glitch_not_a_jump(glitch_ns):
    """The next stamp is on the old clock: the off one is dropped, the clock goes on."""
    g = gate(time_jump_back_s=1.0, time_jump_forward_s=10.0)
    g.admit_gyro(*gyro(T0, 0.0))
    for k in (1, 2):
        assert g.admit_gyro(*gyro(glitch_ns, 0.0)) is GyroAdmission.REJECTED
        assert g.admit_gyro(*gyro(T0 + k * NS // 10, 0.0)) == pytest.approx(0.1)
    assert g.admit_gyro(*gyro(glitch_ns, 0.0)) is GyroAdmission.REJECTED
    assert g.admit_gyro(*gyro(glitch_ns + 2 * NS, 0.0)) is GyroAdmission.REJECTED  # 2 s later
    assert g.stamp_ns == T0 + 2 * NS // 10
    assert g.problems.named_counts() == {'gyro_stamp_glitch': 3}


def test_speed_order_and_range():
    g = gate(max_speed_mps=50.0)
    assert g.admit_speed(SpeedSample(T0, 5.0))
    assert not g.admit_speed(SpeedSample(T0, 6.0))
    assert not g.admit_speed(SpeedSample(T0 - NS // 2, 6.0))
    assert not g.admit_speed(SpeedSample(T0 + NS, 51.0))
    assert not g.admit_speed(SpeedSample(T0 + NS, math.inf))
    assert not g.admit_speed(SpeedSample(T0 + NS, -51.0))
    assert g.admit_speed(SpeedSample(T0 + NS, -1.0))  # reversing
    assert g.odometer.last_mps == -1.0 and g.odometer.at(T0 + NS) == -1.0
    assert g.admit_speed(SpeedSample(T0 + 2 * NS, -0.005))  # noise around zero reads zero
    assert g.odometer.at(T0 + 2 * NS) == 0.0
    assert g.problems.named_counts() == {'duplicate_speed': 1, 'out_of_order_speed': 1,
                                         'speed_out_of_range': 2, 'non_finite_speed': 1}


def test_the_odometer_offset_is_added_to_moving_readings_only():
    g = gate(odo_offset_mps=0.1)
    for k, speed in enumerate((5.0, 0.0, -2.0, 0.005)):
        assert g.admit_speed(SpeedSample(T0 + k * NS, speed))
        assert g.odometer.last_mps == pytest.approx((5.1, 0.0, -2.1, 0.005)[k])


def test_a_reversing_speed_is_extrapolated_but_not_through_zero():
    g = gate()
    g.admit_speed(SpeedSample(T0, -2.0))
    g.admit_speed(SpeedSample(T0 + NS, -1.0))  # braking while reversing: +1 m/s^2
    assert g.odometer.at(T0 + NS + NS // 2) == pytest.approx(-0.5)
    assert g.odometer.at(T0 + 3 * NS // 2 + NS) == 0.0  # not forward


def test_a_speed_loop_restarts_the_odometer():
    g = gate(time_jump_back_s=1.0)
    g.admit_speed(SpeedSample(T0, 5.0))
    g.admit_speed(SpeedSample(T0 + NS, 6.0))
    assert g.admit_speed(SpeedSample(T0 - 10 * NS, 2.0))
    assert g.odometer.accel_mps2 == 0.0 and g.odometer.last_mps == 2.0


def test_a_speed_stamped_far_from_the_gyro_time_is_rejected():
    """
    A glitched stamp (0, or a day ahead) is not a loop: the gyro says whether the clock stepped.

    A reading stamped 0 taken as a loop had aged the odometer by 38 years and blown up the
    covariance (found by seeded random corruption).
    """
    g = gate(time_jump_back_s=1.0, speed_timeout_s=3.0, time_jump_forward_s=10.0)
    g.admit_gyro(*gyro(T0, 0.0))
    assert g.admit_speed(SpeedSample(T0, 5.0))
    assert not g.admit_speed(SpeedSample(0, 6.0))
    assert not g.admit_speed(SpeedSample(T0 + 86_400 * NS, 6.0))
    assert not g.admit_speed(SpeedSample(T0 - 4 * NS, 6.0))  # beyond the speed timeout
    assert g.admit_speed(SpeedSample(T0 + 9 * NS, 7.0))  # ahead within a gyro gap's bound
    assert g.admit_speed(SpeedSample(T0 - 2 * NS, 6.0))  # behind the last, not the gyro: taken
    assert g.odometer.last_stamp_ns == T0 - 2 * NS
    assert g.problems.named_counts() == {'out_of_order_speed': 3}
    g.restart_clock()  # the gyro's clock stepped back: the readings follow it
    g.admit_gyro(*gyro(T0 - 3600 * NS, 0.0))
    assert g.admit_speed(SpeedSample(T0 - 3600 * NS, 4.0))
    assert g.odometer.last_mps == 4.0


def test_gnss_latency():
    g = gate(gnss_max_latency_s=0.5, max_gyro_gap_s=1.0)
    assert g.latency_s(T0) == 0.0  # no gyro yet: nothing to be late against
    g.admit_gyro(*gyro(T0, 0.0))
    assert g.latency_s(T0 - NS // 4) == pytest.approx(0.25)
    assert g.latency_s(T0 - NS) is None
    assert g.latency_s(T0 + NS) == pytest.approx(-1.0)
    assert g.latency_s(T0 + 2 * NS) is None
    assert g.problems.named_counts() == {'stale_gnss': 1, 'future_gnss': 1}


def test_fix_and_velocity_validation_is_reported():
    g = gate()
    assert g.admit_fix(GnssFix(T0, 0.77, -1.33, 75.0))
    assert not g.admit_fix(GnssFix(T0, 0.77, -1.33, 75.0, status=-1))
    assert g.admit_velocity(GnssVelocity(T0, 1.0, 2.0))
    assert not g.admit_velocity(GnssVelocity(T0, math.nan, 2.0))
    assert g.problems.counts == {Problem.NO_FIX_STATUS: 1, Problem.NON_FINITE_VELOCITY: 1}


def test_an_odometer_that_lags_is_never_extrapolated_backwards():
    odometer = OdometerSpeed(lag_s=0.2)
    odometer.add(T0, 10.0)
    odometer.add(T0 + NS, 12.0)
    assert odometer.at(T0 + NS) == pytest.approx(12.0 + 2.0 * 0.2)
    assert odometer.at(T0 + NS // 2) == pytest.approx(12.0)  # a gyro stamped before it


def test_odometer_extrapolates_with_its_acceleration_and_lag():
    odometer = OdometerSpeed(lag_s=-0.25)
    assert odometer.at(T0) == 0.0 and odometer.age_s(T0) == math.inf
    odometer.add(T0, 10.0)
    odometer.add(T0 + NS, 12.0)  # 2 m/s^2
    assert odometer.accel_mps2 == pytest.approx(2.0)
    # an odometer that leads by 0.25 s reads at t the speed of t + 0.25 s: moved back by it,
    # also within 0.25 s of its reading (that had read 12 m/s before), and no further
    assert odometer.at(T0 + NS + NS // 2) == pytest.approx(12.0 + 2.0 * 0.25)
    assert odometer.at(T0 + NS) == pytest.approx(12.0 - 2.0 * 0.25)
    assert odometer.at(T0 + NS // 2) == pytest.approx(12.0 - 2.0 * 0.25)
    assert odometer.at(T0 + 10 * NS) == pytest.approx(12.0 + 2.0 * MAX_EXTRAPOLATION_S)
    assert odometer.age_s(T0 + 3 * NS) == pytest.approx(2.0)
    odometer.add(T0 + 5 * NS, 0.0)  # readings more than 2 s apart: no acceleration
    assert odometer.accel_mps2 == 0.0 and odometer.at(T0 + 6 * NS) == 0.0
