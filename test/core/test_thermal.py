"""The gyro's temperature compensation and the slope pooled over drives (core.thermal)."""

import math

import numpy as np
import pytest

from riss_kfpci.core.config import DEG, EngineConfig
from riss_kfpci.core.constants import NS_PER_S
from riss_kfpci.core.problems import Problem
from riss_kfpci.core.thermal import (
    GyroTemperature,
    PooledSums,
    SlopeFit,
    THERMAL_BLOCK_S,
    THERMAL_T_MIN,
)

K_TRUE = 0.01 * DEG  # rad/s per K
TAU_S = 300.0
PRIOR_STD = 0.03 * DEG


def make(configured: float = math.nan, learn: bool = True, timeout_s: float = 10.0):
    return GyroTemperature(config(configured, learn, timeout_s))


def config(configured: float = math.nan, learn: bool = True,
           timeout_s: float = 10.0) -> EngineConfig:
    return EngineConfig(gyro_temperature_coefficient_radps_per_k=configured,
                        self_calibration=learn, temperature_timeout_s=timeout_s,
                        gyro_bias_corr_time_s=TAU_S, gyro_bias_std_radps=PRIOR_STD)


def drive(thermal: GyroTemperature, minutes: int, bias, temperature, t0_s: float = 0.0,
          noise_radps: float = 0.0, seed: int = 0) -> None:
    """1 Hz GPS epochs: a temperature, a gyro sample, the KF's bias = bias(T) - c + noise."""
    rng = np.random.default_rng(seed)
    for second in range(minutes * 60 + 1):
        stamp = round((t0_s + second) * NS_PER_S)
        celsius = temperature(second)
        assert thermal.observe_temperature(stamp, celsius) is None
        compensation = thermal.compensation_at(stamp)
        kf_bias = bias(celsius) - compensation + noise_radps * rng.standard_normal()
        thermal.observe_bias(stamp, kf_bias, 0.0)


def warm_up(second: float) -> float:
    return 25.0 + 10.0 * (1.0 - math.exp(-second / 600.0))


def test_the_compensation_is_the_configured_coefficient_times_the_change_since_the_first():
    thermal = make(configured=K_TRUE)
    assert not thermal.active
    assert thermal.compensation_at(0) == 0.0
    assert thermal.observe_temperature(0, 30.0) is None
    assert thermal.active
    assert thermal.observe_temperature(NS_PER_S, 32.5) is None
    assert thermal.compensation_at(NS_PER_S) == pytest.approx(2.5 * K_TRUE, rel=1e-12)
    state = thermal.state()
    assert state.source == 'configured'
    assert state.coefficient_radps_per_k == K_TRUE
    assert state.temperature_c == 32.5


def test_a_stale_temperature_holds_the_compensation():
    thermal = make(configured=K_TRUE, timeout_s=5.0)
    thermal.observe_temperature(0, 30.0)
    thermal.observe_temperature(NS_PER_S, 31.0)
    held = thermal.compensation_at(NS_PER_S)
    assert thermal.compensation_at(20 * NS_PER_S) == held  # 19 s without a reading
    thermal.observe_temperature(21 * NS_PER_S, 40.0)
    assert thermal.compensation_at(21 * NS_PER_S) == pytest.approx(10.0 * K_TRUE)


@pytest.mark.parametrize('reading, problem', [
    (math.nan, Problem.NON_FINITE_TEMPERATURE), (math.inf, Problem.NON_FINITE_TEMPERATURE),
    (-100.0, Problem.TEMPERATURE_OUT_OF_RANGE), (400.0, Problem.TEMPERATURE_OUT_OF_RANGE)])
def test_a_broken_reading_is_refused_and_named(reading, problem):
    thermal = make(configured=K_TRUE)
    thermal.observe_temperature(0, 30.0)
    assert thermal.observe_temperature(NS_PER_S, reading) is problem
    assert thermal.state().temperature_c == 30.0


def test_an_older_or_repeated_reading_is_refused():
    thermal = make()
    thermal.observe_temperature(2 * NS_PER_S, 30.0)
    assert thermal.observe_temperature(2 * NS_PER_S, 31.0) is Problem.OUT_OF_ORDER_TEMPERATURE
    assert thermal.observe_temperature(NS_PER_S, 31.0) is Problem.OUT_OF_ORDER_TEMPERATURE


def test_a_drive_measures_the_slope_but_uses_none_before_an_earlier_drive_vouches_for_it():
    thermal = make()
    drive(thermal, 60, lambda c: 0.2 * DEG + K_TRUE * c, warm_up)
    state = thermal.state()
    assert state.drive.slope_radps_per_k == pytest.approx(K_TRUE, rel=1e-9)  # noise-free
    assert state.drive.t > 100.0
    assert state.coefficient_radps_per_k == 0.0 and state.compensation_radps == 0.0
    assert state.source == 'none'


def test_the_next_drive_uses_the_slope_of_the_earlier_one():
    first = make()
    drive(first, 60, lambda c: 0.2 * DEG + K_TRUE * c, warm_up, noise_radps=0.002 * DEG)
    saved = first.pooled().state()
    second = make()
    second.restore(PooledSums(saved))
    fit = PooledSums(saved).fit(TAU_S)
    assert fit.drives == 1 and fit.t > THERMAL_T_MIN
    assert second.coefficient_radps_per_k == fit.coefficient_radps_per_k
    assert second.coefficient_radps_per_k == pytest.approx(K_TRUE, rel=0.05)
    assert second.state().source == 'earlier drives'
    # another turn-on bias on the second drive: its own intercept, the same slope
    drive(second, 60, lambda c: -0.3 * DEG + K_TRUE * c, warm_up, t0_s=1.0e5, seed=1)
    assert second.state().pooled.drives == 2
    assert second.state().pooled.slope_radps_per_k == pytest.approx(K_TRUE, rel=0.05)


def test_a_configured_coefficient_or_no_self_calibration_ignores_earlier_drives():
    first = make()
    drive(first, 60, lambda c: K_TRUE * c, warm_up)
    for thermal, expected in ((make(configured=-K_TRUE), -K_TRUE), (make(learn=False), 0.0)):
        thermal.restore(first.pooled())
        assert thermal.coefficient_radps_per_k == expected


def test_a_bias_that_does_not_follow_the_temperature_gives_no_coefficient():
    first = make()
    drive(first, 60, lambda c: 0.1 * DEG, warm_up)
    fit = first.state().drive
    assert fit.slope_radps_per_k == pytest.approx(0.0, abs=1e-12)
    assert fit.coefficient_radps_per_k == 0.0


def test_pooled_sums_give_the_slope_of_drives_with_their_own_intercepts_in_closed_form():
    # two drives, y = a_d + k x exactly: the slope is k whatever the intercepts
    one = PooledSums.of_blocks([(x, 1.0 + 2.0 * x, 1.0) for x in (0.0, 1.0, 2.0, 3.0)])
    two = PooledSums.of_blocks([(x, -5.0 + 2.0 * x, 1.0) for x in (10.0, 11.0, 13.0)])
    assert (one + two).sums[:2].tolist() == pytest.approx([5.0 + 4.6666666666666, 19.333333333])
    fit = (one + two).fit(corr_time_s=THERMAL_BLOCK_S / 2.0)  # every block independent
    assert fit.slope_radps_per_k == pytest.approx(2.0)
    assert fit.t > 1e6 and fit.drives == 2 and fit.blocks == 7


def test_the_t_statistic_counts_the_blocks_correlated_over_the_bias_correlation_time():
    rng = np.random.default_rng(7)
    x = np.linspace(0.0, 10.0, 120)
    blocks = [(float(a), float(0.5 * a + rng.standard_normal()), 1.0) for a in x]
    independent = PooledSums.of_blocks(blocks).fit(THERMAL_BLOCK_S / 2.0)
    correlated = PooledSums.of_blocks(blocks).fit(10.0 * THERMAL_BLOCK_S / 2.0)
    assert correlated.slope_radps_per_k == independent.slope_radps_per_k
    assert correlated.t == pytest.approx(independent.t / math.sqrt(10.0))
    # the iid standard error of a least-squares slope
    y = np.array([b for _, b, _ in blocks])
    residual = y - np.polyval(np.polyfit(x, y, 1), x)
    se = math.sqrt(residual @ residual / (x.size - 2) / np.sum((x - x.mean()) ** 2))
    assert independent.t == pytest.approx(abs(independent.slope_radps_per_k) / se)


def test_too_few_blocks_give_no_fit():
    fit = PooledSums.of_blocks([(float(i), float(i), 1.0) for i in range(5)]).fit(TAU_S)
    assert math.isnan(fit.slope_radps_per_k) and fit.coefficient_radps_per_k == 0.0


def test_the_shrinkage_of_the_coefficient():
    assert SlopeFit(1.0, THERMAL_T_MIN, 10, 1).coefficient_radps_per_k == 0.0
    assert SlopeFit(1.0, 2.0 * THERMAL_T_MIN, 10, 1).coefficient_radps_per_k == 0.75
    assert SlopeFit(-1.0, math.inf, 10, 1).coefficient_radps_per_k == -1.0  # exact
    assert SlopeFit(1.0, math.nan, 10, 1).coefficient_radps_per_k == 0.0  # no fit


@pytest.mark.parametrize('bad', [{'temperature_sxx': -1.0}, {'temperature_blocks': math.nan},
                                 {'temperature_weight': 'x'}])
def test_a_damaged_state_is_refused(bad):
    with pytest.raises(ValueError, match='temperature_'):
        PooledSums(bad)


def test_a_state_without_temperature_sums_is_an_empty_one():
    assert PooledSums({'version': 3}).sums.tolist() == [0.0] * 6
    assert PooledSums(PooledSums.of_blocks([(0.0, 0.0, 1.0)] * 3).state()).sums[4] == 3


def test_new_parameters_keep_what_was_read_and_learned():
    thermal = make()
    drive(thermal, 60, lambda c: K_TRUE * c, warm_up)
    thermal.restore(thermal.pooled())  # as if from an earlier drive
    sums, learned = thermal.pooled().sums.tolist(), thermal.coefficient_radps_per_k
    assert learned != 0.0
    thermal.reconfigure(config(timeout_s=20.0))
    assert thermal.pooled().sums.tolist() == sums
    assert thermal.coefficient_radps_per_k == learned
    assert thermal.state().temperature_c == warm_up(3600.0) and thermal.active
    thermal.reconfigure(config(configured=-K_TRUE))
    assert thermal.coefficient_radps_per_k == -K_TRUE


def test_after_a_clock_step_back_readings_are_taken_again_without_a_step_in_the_rate():
    thermal = make(configured=K_TRUE)
    thermal.observe_temperature(100 * NS_PER_S, 30.0)
    thermal.observe_temperature(101 * NS_PER_S, 31.0)
    before = thermal.compensation_at(101 * NS_PER_S)
    thermal.restart_clock()
    assert thermal.active
    assert thermal.observe_temperature(5 * NS_PER_S, 31.0) is None  # T_0 stays 30
    assert thermal.compensation_at(5 * NS_PER_S) == before == pytest.approx(K_TRUE)
