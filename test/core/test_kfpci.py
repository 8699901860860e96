"""
Tests of the engine's PCI component.

The training pairs (targets), the trainer hand-over, the outage correction, and the
do-nothing component of methods kf and dr.
"""

import math

import numpy as np
import pytest

from riss_kfpci.core import training
from riss_kfpci.core.config import EngineConfig, PciInput
from riss_kfpci.core.earth import EARTH_RATE_RADPS
from riss_kfpci.core.frames import wrap_two_pi
from riss_kfpci.core.kfpci import KfPci, NoPci
from riss_kfpci.core.riss import RissState
from riss_kfpci.core.samples import GnssVelocity

NS = 1_000_000_000
SPEED = 10.0


class RecordingTrainer(training.InlineTrainer):
    """The inline trainer, keeping what it was given."""

    def __init__(self, settings):
        super().__init__(settings)
        self.jobs = []

    def submit(self, data, version):
        self.jobs.append((training.training_data(data), version))
        return super().submit(data, version)


def velocity_at(second: int, azimuth_rad: float) -> GnssVelocity:
    return GnssVelocity(second * NS, SPEED * math.sin(azimuth_rad),
                        SPEED * math.cos(azimuth_rad))


def feed_epochs(pci: KfPci, count: int, rate_radps: float, made_error_rad: float) -> None:
    """Epochs of 1 s where the mechanization drifts ``made_error_rad`` from the GPS course."""
    course = 1.0
    for second in range(1, count + 1):
        pci.gyro_step(rate_radps, rate_radps, 0.5, SPEED, 0.0, False)
        pci.gyro_step(rate_radps, rate_radps, 0.5, SPEED, 0.0, False)
        mech = wrap_two_pi(course + made_error_rad)
        pci.close_gnss_epoch(velocity_at(second, course), SPEED, True, mech, 0.0, course, 0.0)


def test_rate_targets_are_the_error_made_in_each_epoch_as_a_rate():
    config = EngineConfig(pci_min_train_s=20.0, pci_input=PciInput.RATE)
    trainer = RecordingTrainer(training.settings_from_config(config))
    pci = KfPci(config, trainer)
    feed_epochs(pci, 25, rate_radps=0.2, made_error_rad=0.003)
    data, version = trainer.jobs[0]
    assert version == 1 and len(data) == 20  # at min_epochs (the first has no previous one)
    np.testing.assert_allclose(data.inputs, 0.2)
    np.testing.assert_allclose(data.targets, 0.003)  # rad in a 1 s epoch
    np.testing.assert_allclose(data.speed_mps, SPEED)
    assert pci.state().startswith(('ready: ', 'not used: '))


def test_paper_targets_are_eq_12():
    config = EngineConfig(pci_min_train_s=20.0, pci_input=PciInput.PAPER)
    trainer = RecordingTrainer(training.settings_from_config(config))
    pci = KfPci(config, trainer)
    course, estimate, mech = 1.0, 0.002, 1.0 + 0.005
    for second in range(1, 21):
        pci.gyro_step(0.0, 0.0, 1.0, SPEED, 0.0, False)
        pci.close_gnss_epoch(velocity_at(second, course), SPEED, False, mech, estimate,
                             course, 0.0)
    data, _ = trainer.jobs[0]
    np.testing.assert_allclose(data.inputs, estimate)
    np.testing.assert_allclose(data.targets, mech - estimate - course)  # eq. (12)


def test_slow_or_gated_epochs_break_the_training_segment():
    config = EngineConfig(pci_min_train_s=20.0, pci_input=PciInput.RATE)
    trainer = RecordingTrainer(training.settings_from_config(config))
    pci = KfPci(config, trainer)
    for second in range(1, 31):
        pci.gyro_step(0.1, 0.1, 1.0, SPEED, 0.0, False)
        gated = second % 2 == 0
        pci.close_gnss_epoch(velocity_at(second, 1.0), SPEED, not gated, 1.0, 0.0, 1.0, 0.0)
    assert trainer.jobs == [] and pci.state() == 'collecting (0 epochs)'


def test_a_usable_model_corrects_mechanization_ii_in_one_second_epochs():
    config = EngineConfig(pci_min_train_s=200.0, pci_input=PciInput.RATE)
    settings = training.settings_from_config(config)
    rng = np.random.default_rng(6)
    n = 1200
    rates = np.convolve(rng.normal(0.0, 0.25, n + 9), np.ones(10) / 10.0, 'valid')[:n]
    k = 0.2 / math.radians(30.0) ** 2 * math.radians(1.0)
    data = training.TrainingData(rates, k * rates ** 2, k * rates ** 2, np.full(n, SPEED),
                                 np.zeros(n))
    trainer = training.InlineTrainer(settings)
    trainer.submit(data, 1)
    assert trainer.take_newer(0).usable
    pci = KfPci(config, trainer)
    feed_epochs(pci, 1, 0.0, 0.0)  # takes the model from the trainer
    pci.start_outage()
    assert pci.state() == 'correcting'
    pci.gyro_step(0.3, 0.3, 0.5, SPEED, 0.0, False)
    assert pci.outage_step() is None  # half an epoch
    pci.gyro_step(0.3, 0.3, 0.5, SPEED, 0.0, False)
    step = pci.outage_step()
    assert step is not None and step != 0.0
    assert pci.applied_correction_rad == step
    pci.end_outage()
    assert pci.applied_correction_rad == 0.0 and pci.state() != 'correcting'


def test_without_a_model_there_is_nothing_to_save_and_no_correction(tmp_path):
    pci = KfPci(EngineConfig(), training.InlineTrainer(
        training.settings_from_config(EngineConfig())))
    with pytest.raises(ValueError, match='no PCI model'):
        pci.save_model(tmp_path / 'model.npz')
    pci.start_outage()
    pci.gyro_step(0.1, 0.1, 1.0, SPEED, 0.0, False)
    assert pci.outage_step() is None and math.isnan(pci.score())


def test_no_pci_does_nothing():
    pci = NoPci()
    nav = RissState(0.77, -1.33, 75.0, 1.0)
    assert pci.correct_with_gnss(nav, False) is nav
    pci.start_outage()
    assert pci.outage_step() is None and pci.applied_correction_rad == 0.0
    assert pci.state() == 'disabled' and math.isnan(pci.score())
    with pytest.raises(ValueError, match='kfpci only'):
        pci.load_model('model.npz')


def test_physical_epochs_keep_slow_ones_and_the_uncorrected_heading():
    """
    The smoother's epochs: every epoch of the segment, with the uncorrected heading's error.

    The KF corrects the azimuth by 0.001 rad at each velocity update; H adds it back, so the
    course residual of H grows by that much per epoch while mechanization I stays on course.
    """
    config = EngineConfig(pci_min_train_s=20.0, pci_input=PciInput.PHYSICAL)
    trainer = RecordingTrainer(training.settings_from_config(config))
    pci = KfPci(config, trainer)
    course = 1.0
    for second in range(1, 26):
        stopped = second in (10, 11)
        pci.gyro_step(0.05, 0.04, 0.5, 0.0 if stopped else SPEED, 0.2, stopped)
        pci.gyro_step(0.05, 0.04, 0.5, 0.0 if stopped else SPEED, 0.2, stopped)
        pci.on_feedback(0.001)  # the velocity update's azimuth correction
        speed = 0.0 if stopped else SPEED
        mech = wrap_two_pi(course + 0.001)  # before the update; after it: on course
        pci.close_gnss_epoch(GnssVelocity(second * NS, speed * math.sin(course),
                                          speed * math.cos(course)), speed, True, mech,
                             0.001, course, 0.0)
    data, _ = trainer.jobs[0]
    assert len(data) == 20 and np.all(data.segment == data.segment[0])
    np.testing.assert_allclose(data.inputs[:, 0], 0.04)       # the compensated rate
    np.testing.assert_allclose(data.inputs[:, 1], 0.2)        # the acceleration
    np.testing.assert_allclose(data.inputs[:, 3], np.arange(1, 21))  # time since start
    np.testing.assert_allclose(data.turn_rad, 0.04)
    np.testing.assert_allclose(data.heading_time_s[[9, 10]], 0.0)  # the heading held
    assert np.isnan(data.course_residual_rad[[9, 10]]).all()  # too slow for a course
    moving = np.isfinite(data.course_residual_rad)
    steps = np.diff(data.course_residual_rad[moving])
    np.testing.assert_allclose(np.delete(steps, 8), 0.001)
    np.testing.assert_allclose(data.course_residual_rad[11] - data.course_residual_rad[8],
                               0.003)  # across the stop, three corrections
    np.testing.assert_allclose(data.velocity_std_mps, config.gnss_velocity_std_default_mps)
    assert np.isnan(data.targets).all()  # the smoother makes them


def test_an_outage_without_a_model_is_no_training_epoch():
    """
    The first training epoch after an outage lasts 1 s and starts a new segment.

    Nothing closes 1 s epochs in an outage without a usable model: the outage's time is
    dropped at its end (spanning it, the epoch's error made was the residual bias times 120 s).
    """
    config = EngineConfig(pci_min_train_s=20.0, pci_input=PciInput.PHYSICAL)
    trainer = RecordingTrainer(training.settings_from_config(config))
    pci = KfPci(config, trainer)
    course = 1.0

    def epoch(second: int) -> None:
        pci.gyro_step(0.05, 0.04, 1.0, SPEED, 0.0, False)
        pci.close_gnss_epoch(velocity_at(second, course), SPEED, True, course, 0.0, course,
                             0.0)

    for second in range(1, 26):
        epoch(second)
    pci.start_outage()
    for _ in range(120):
        pci.gyro_step(0.05, 0.04, 1.0, SPEED, 0.0, False)
        assert pci.outage_step() is None
    pci.end_outage()
    for second in range(146, 271):  # the next training after 120 s
        epoch(second)
    data, _ = trainer.jobs[-1]
    after = data.inputs[:, 3] > 145.0  # time since start
    np.testing.assert_allclose(data.duration_s, 1.0)
    assert after.sum() >= 120 and len(set(data.segment[after])) == 1
    assert set(data.segment[after]).isdisjoint(data.segment[~after])


def test_feed_forward_azimuth_error_is_what_mechanization_i_was_corrected_by():
    """
    dA_KF = A_free - A_KF, the feed-forward KF's azimuth error of a free mechanization.

    The bias estimate times the time while moving, the raw rate less the Earth rate at a stop
    (mechanization I holds its heading, the free one does not), the rotation a stop held back
    and gave back when it ended (mechanization I turned after all), and every azimuth correction.
    """
    config = EngineConfig(pci_min_train_s=20.0, pci_input=PciInput.PAPER_FEED_FORWARD)
    trainer = RecordingTrainer(training.settings_from_config(config))
    pci = KfPci(config, trainer)
    nav = RissState(0.77, -1.33, 75.0, 1.0)
    earth = EARTH_RATE_RADPS * math.sin(0.77)
    bias, course = 0.002, 1.0
    expected = []
    error = 0.0
    for second in range(1, 26):
        pci.correct_with_gnss(nav, False)
        stopped = second == 5
        pci.gyro_step(0.01 + bias, 0.01, 1.0, 0.0 if stopped else SPEED, 0.0, stopped)
        error -= (0.01 + bias - earth) if stopped else bias
        if second == 6:  # the stop's last window turned: its rotation goes to mechanization I
            pci.turn(0.004, 1.0)
            error += 0.004
        pci.on_feedback(0.0005)
        error += 0.0005
        expected.append(error - 0.0005)  # predicted: before this update's correction
        mech = wrap_two_pi(course + 0.003)
        pci.close_gnss_epoch(velocity_at(second, course), SPEED, True, mech, 0.0005, course,
                             bias)
    data, _ = trainer.jobs[0]
    np.testing.assert_allclose(data.inputs[:, 0], expected[:20], rtol=0.0, atol=1e-12)
    np.testing.assert_allclose(data.targets, 0.003)  # dA_R = A_mech - dA_KF - A_GPS (eq. 12)
    pci.break_segment()  # a new heading: the free mechanization starts again
    pci.gyro_step(bias, 0.0, 1.0, SPEED, 0.0, False)
    assert pci._epoch_inputs() == pytest.approx((-bias,))


def test_gate_and_decisions_are_reported():
    config = EngineConfig(pci_min_train_s=20.0, pci_input=PciInput.RATE)
    pci = KfPci(config, training.InlineTrainer(training.settings_from_config(config)))
    assert dict(pci.gate())['pci_models_trained'] == 0
    feed_epochs(pci, 25, rate_radps=0.2, made_error_rad=0.003)
    gate = dict(pci.gate())
    assert gate['pci_input'] == 'rate' and gate['pci_models_trained'] == 1
    assert gate['pci_models_used'] == 0 and gate['pci_usable'] is False
    [decision] = pci.decisions()
    assert decision['version'] == 1 and decision['stamp_ns'] == 21 * NS
    assert decision['reason'] == pci.state().removeprefix('not used: ')
    assert NoPci().gate() == () and NoPci().decisions() == []
