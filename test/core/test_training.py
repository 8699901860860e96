"""Tests of the KF-PCI training, safety gate and outage corrector (core/training.py)."""

import dataclasses
import logging
import math
import os
import time
import warnings

import numpy as np
import pytest

from riss_kfpci.core import training
from riss_kfpci.core.config import EngineConfig, Method, PciInput
from riss_kfpci.core.gnss import OutageWindow
from riss_kfpci.core.replay import run_offline
from riss_kfpci.io.simulator import simulate_drive

# The rate formulation as its README figures were measured (10 cascades).
SETTINGS = training.settings_from_config(EngineConfig(pci_min_train_s=200.0,
                                                      pci_input=PciInput.RATE,
                                                      pci_max_cascades=10))
N_EPOCHS = 1200


def coloured_rates(rng: np.random.Generator, n: int) -> np.ndarray:
    """Turn-like gyro rates (rad/s): smoothed bursts, mostly near zero."""
    bursts = rng.standard_normal(n) * (rng.random(n) < 0.2)
    return np.convolve(bursts, np.ones(4) / 2.0, mode='same') * math.radians(10.0)


def epochs(targets: np.ndarray, rates: np.ndarray) -> training.TrainingData:
    """Epochs at 10 m/s of a KF whose per-epoch azimuth correction is the error made."""
    n = len(rates)
    return training.TrainingData(rates, targets, targets, np.full(n, 10.0), np.zeros(n))


def test_a_rate_dependent_error_is_learned_and_passes_the_gate():
    rng = np.random.default_rng(1)
    rates = coloured_rates(rng, N_EPOCHS)
    # Per-epoch azimuth error of an even rate nonlinearity k w^2 (1 s epochs), plus KF noise.
    k = 0.2 / math.radians(30.0) ** 2 * math.radians(1.0)
    truth = k * rates ** 2
    targets = truth + rng.normal(0.0, 0.2 * truth.std(), N_EPOCHS)
    model = training.train_model(epochs(targets, rates), SETTINGS, version=1)
    assert model.usable, model.reason
    assert model.score > 0.5
    assert 0.0 < model.gain <= 1.0
    predicted = training.error_rate(model.pci_model, rates, SETTINGS)
    # Zero at rest: a constant error is the gyro bias, the KF's job; bounded by the turn.
    assert abs(training.error_rate(model.pci_model, np.zeros(20), SETTINGS)[-1]) < 1e-12
    assert np.all(np.abs(predicted) <= SETTINGS.max_rate_error_fraction * np.abs(rates))
    held_out = slice(int(0.7 * N_EPOCHS), None)
    assert np.corrcoef(predicted[held_out], truth[held_out])[0, 1] > 0.9


def test_pure_noise_targets_are_rejected_by_the_gate():
    rng = np.random.default_rng(2)
    rates = coloured_rates(rng, N_EPOCHS)
    targets = rng.normal(0.0, math.radians(0.05), N_EPOCHS)
    model = training.train_model(epochs(targets, rates), SETTINGS, version=1)
    assert not model.usable
    assert model.score < SETTINGS.min_score


def test_a_held_out_gain_within_its_noise_is_refused():
    """The gates refuse a mean reduction of the shadows' max error that is not significant."""
    shadows = training.ShadowResult(score=0.4, gain=1.0, n_shadows=50, mean_max_without_m=6.0,
                                    mean_max_with_m=5.0, ratio_p90=1.2, worst_ratio=2.0,
                                    significance=training.RATE_MIN_SIGNIFICANCE)
    below = dataclasses.replace(shadows, significance=0.9 * training.RATE_MIN_SIGNIFICANCE)
    assert training._rate_gate(shadows, SETTINGS, training.RATE_MIN_SIGNIFICANCE) is None
    why_not = training._rate_gate(below, SETTINGS, training.RATE_MIN_SIGNIFICANCE)
    assert why_not is not None and 'not significant' in why_not
    # physical: the significance is that of the held-out errors made (held_out_fit)
    fit = dataclasses.replace(shadows, significance=training.MIN_SIGNIFICANCE)
    assert training._physical_gate(fit, SETTINGS) is None
    weak = dataclasses.replace(shadows, significance=0.9 * training.MIN_SIGNIFICANCE)
    assert 'not predicted' in training._physical_gate(weak, SETTINGS)
    worse = dataclasses.replace(fit, ratio_p90=1.01 * SETTINGS.max_shadow_ratio)
    assert 'one held-out shadow in ten' in training._physical_gate(worse, SETTINGS)


def test_held_out_fit_of_the_errors_made():
    """The slope of the held-out errors made on the predictions, its t statistic, the score."""
    rng = np.random.default_rng(6)
    n = 600
    folds = [slice(0, 200), slice(200, 400), slice(400, 600)]
    structured = coloured_rates(rng, n) * 0.01
    made = structured + rng.normal(0.0, 0.5 * structured.std(), n)
    exact = training.held_out_fit(made, [structured] * 3, folds, max_gain=1.0)
    assert exact.gain == pytest.approx(1.0, abs=0.1)
    assert exact.significance > 10.0 and exact.score > 0.5
    assert training.held_out_fit(made, [structured] * 3, folds, max_gain=0.5).gain == 0.5
    unrelated = training.held_out_fit(made, [rng.permutation(structured)] * 3, folds, 1.0)
    assert abs(unrelated.significance) < training.MIN_SIGNIFICANCE
    assert training.held_out_fit(made, [np.zeros(n)] * 3, folds, 1.0) == (0.0, 0.0, 0.0)
    broken = structured.copy()
    broken[5] = math.nan  # never a NaN gain: the model is not used
    assert training.held_out_fit(made, [broken] * 3, folds, 1.0) == (0.0, 0.0, 0.0)


def test_too_few_epochs_give_no_model():
    rng = np.random.default_rng(3)
    rates = coloured_rates(rng, 50)
    model = training.train_model(epochs(rates, rates), SETTINGS, version=1)
    assert model.pci_model is None and not model.usable


def test_shadow_score_of_the_exact_error_is_one_and_of_nothing_zero():
    rng = np.random.default_rng(4)
    rates = coloured_rates(rng, 300)
    data = epochs(0.01 * rates, rates)
    exact = training.shadow_result(*training.shadow_cross_track(
        data, data.kf_correction_rad, 0.01 * rates, SETTINGS))
    assert exact.score == pytest.approx(1.0)
    assert exact.gain == pytest.approx(1.0)
    assert exact.mean_max_with_m == pytest.approx(0.0, abs=1e-12)
    assert exact.ratio_p90 < exact.worst_ratio < 1.0
    nothing = training.shadow_result(*training.shadow_cross_track(
        data, data.kf_correction_rad, np.zeros(300), SETTINGS))
    assert (nothing.score, nothing.gain, nothing.worst_ratio) == (0.0, 0.0, 1.0)
    assert nothing.mean_max_with_m == nothing.mean_max_without_m > 0.0


def test_no_shadows_give_no_gain_and_no_warning():
    empty = np.zeros((0, 60))
    with warnings.catch_warnings():
        warnings.simplefilter('error')
        none = training.shadow_result(empty, empty, fixed_gain=0.5)
    assert (none.n_shadows, none.gain, none.score, none.worst_ratio) == (0, 0.0, 0.0, 1.0)
    assert math.isnan(none.mean_max_without_m) and math.isnan(none.mean_max_with_m)


def test_the_gain_is_capped_at_max_gain():
    """Gain g: an exact model keeps 1 - (1 - g)^2 of the SSE it removes, and g of each error."""
    rng = np.random.default_rng(4)
    rates = coloured_rates(rng, 300)
    data = epochs(0.01 * rates, rates)
    without, removed = training.shadow_cross_track(data, data.kf_correction_rad, 0.01 * rates,
                                                   SETTINGS)
    full = training.shadow_result(without, removed)
    half = training.shadow_result(without, removed, max_gain=0.5)
    assert half.gain == pytest.approx(0.5)
    assert half.score == pytest.approx(0.75)
    assert half.mean_max_with_m == pytest.approx(0.5 * full.mean_max_without_m)
    assert EngineConfig().pci_max_gain == SETTINGS.max_gain == 0.5


def test_shadow_error_includes_the_bias_learned_after_the_shadow_start():
    """A shadow keeps the bias of its first epoch: later KF bias changes are its error."""
    n = 60
    settings = dataclasses.replace(SETTINGS, shadow_length_epochs=n, shadow_spacing_epochs=n)
    bias = np.linspace(0.0, 1e-3, n)
    data = training.TrainingData(np.zeros(n), np.zeros(n), np.zeros(n), np.ones(n), bias)
    without, removed = training.shadow_cross_track(data, data.kf_correction_rad, np.zeros(n),
                                                   settings)
    expected = np.cumsum(np.cumsum(-(bias - bias[0])))
    np.testing.assert_allclose(without[0], expected)
    assert np.all(removed == 0.0)


def test_corrector_accumulates_bounded_corrections():
    rng = np.random.default_rng(5)
    rates = coloured_rates(rng, N_EPOCHS)
    k = 0.2 / math.radians(30.0) ** 2 * math.radians(1.0)
    model = training.train_model(epochs(k * rates ** 2, rates), SETTINGS, version=1)
    assert model.usable
    settings = dataclasses.replace(SETTINGS, max_total_correction_rad=math.radians(0.5))
    corrector = training.AzimuthCorrector(model, [(r,) for r in rates[:20]], settings)
    totals = [corrector.epoch((math.radians(30.0),), 1.0) for _ in range(200)]
    assert np.all(np.diff(np.abs(totals)) >= 0.0)
    assert abs(totals[-1]) == pytest.approx(math.radians(0.5))


def test_corrections_scale_with_the_epoch_duration():
    """Targets are error rates: a 2 s epoch at the same mean rate gets twice the correction."""
    rng = np.random.default_rng(5)
    rates = coloured_rates(rng, N_EPOCHS)
    k = 0.2 / math.radians(30.0) ** 2 * math.radians(1.0)
    model = training.train_model(epochs(k * rates ** 2, rates), SETTINGS, version=1)
    history = [(r,) for r in rates[:20]]
    one = training.AzimuthCorrector(model, history, SETTINGS)
    two = training.AzimuthCorrector(model, history, SETTINGS)
    rate = (math.radians(20.0),)
    error = one.epoch_error(rate, 1.0)
    assert error != 0.0
    assert two.epoch_error(rate, 2.0) == pytest.approx(2.0 * error)


def test_a_model_of_a_higher_gain_is_applied_under_the_cap_in_use():
    """A model saved (or trained) under pci_max_gain 1 corrects at most max_gain of its error."""
    rng = np.random.default_rng(5)
    rates = coloured_rates(rng, N_EPOCHS)
    k = 0.2 / math.radians(30.0) ** 2 * math.radians(1.0)
    uncapped = dataclasses.replace(SETTINGS, max_gain=1.0)
    model = training.train_model(epochs(k * rates ** 2, rates), uncapped, version=1)
    assert model.usable and model.gain > SETTINGS.max_gain
    history = [(r,) for r in rates[:20]]
    rate = (math.radians(20.0),)
    full = training.AzimuthCorrector(model, history, uncapped).epoch_error(rate, 1.0)
    capped = training.AzimuthCorrector(model, history, SETTINGS).epoch_error(rate, 1.0)
    assert full != 0.0
    assert capped == pytest.approx(SETTINGS.max_gain / model.gain * full)


def test_model_slot_hands_over_only_newer_models():
    slot = training.ModelSlot()
    older = training.AzimuthModel(None, PciInput.RATE, 0.0, False, 1.0, 10, 1, 'a')
    newer = training.AzimuthModel(None, PciInput.RATE, 0.0, False, 1.0, 10, 2, 'b')
    slot.put(newer)
    slot.put(older)
    assert slot.take_newer(1) is newer
    assert slot.take_newer(2) is None


def wait_until(predicate, what: str, timeout_s: float = 60.0) -> None:
    """Poll until ``predicate()`` holds (the worker process takes a moment to start)."""
    deadline = time.monotonic() + timeout_s
    while not predicate():
        assert time.monotonic() < deadline, f'timed out waiting for {what}'
        time.sleep(0.02)


def test_background_trainer_trains_in_its_process_what_train_model_gives():
    rng = np.random.default_rng(6)
    rates = coloured_rates(rng, N_EPOCHS)
    k = 0.2 / math.radians(30.0) ** 2 * math.radians(1.0)
    data = epochs(k * rates ** 2, rates)
    trainer = training.BackgroundTrainer(SETTINGS)
    try:
        assert trainer.submit(data, version=1)
        assert not trainer.submit(data, version=2)  # one job at a time
        wait_until(lambda: trainer.take_newer(0) is not None, 'the model')
        assert not trainer.busy
        model = trainer.take_newer(0)
        worker = trainer._process
        assert worker.is_alive() and worker.pid != os.getpid()
    finally:
        trainer.close()
    assert not trainer._thread.is_alive() and not worker.is_alive()
    # The model came through pickling intact: the same fit as in this process.
    inline = training.train_model(data, SETTINGS, version=1)
    assert model.usable and (model.version, model.reason) == (1, inline.reason)
    assert (model.score, model.gain) == (inline.score, inline.gain)
    np.testing.assert_array_equal(model.pci_model.predict(rates), inline.pci_model.predict(rates))


def test_a_snapshot_of_the_window_is_trained_as_its_arrays():
    """The engine hands the trainer a list copy; the trainer builds the arrays off the callback."""
    rng = np.random.default_rng(6)
    rates = coloured_rates(rng, N_EPOCHS)
    k = 0.2 / math.radians(30.0) ** 2 * math.radians(1.0)
    buffer = training.TrainingBuffer(N_EPOCHS)
    for rate in rates:
        error = k * rate ** 2
        buffer.add(training.Epoch((rate,), error, error, 10.0, 0.0))
    snapshot = buffer.snapshot()
    buffer.add(training.Epoch((0.0,), 0.0, 0.0, 10.0, 0.0))  # later epochs: not in the snapshot
    buffer.break_segment()
    assert len(snapshot) == N_EPOCHS and len(buffer) == N_EPOCHS  # the oldest one fell out
    expected = training.train_model(epochs(k * rates ** 2, rates), SETTINGS, version=1)
    trainer = training.BackgroundTrainer(SETTINGS)
    try:
        assert trainer.submit(snapshot, version=1)
        wait_until(lambda: trainer.take_newer(0) is not None, 'the model')
        model = trainer.take_newer(0)
    finally:
        trainer.close()
    assert model.usable and (model.n_epochs, model.reason) == (N_EPOCHS, expected.reason)
    np.testing.assert_array_equal(model.pci_model.predict(rates),
                                  expected.pci_model.predict(rates))


def test_background_trainer_closes_while_training():
    rng = np.random.default_rng(8)
    rates = coloured_rates(rng, N_EPOCHS)
    trainer = training.BackgroundTrainer(SETTINGS)
    assert trainer.submit(epochs(0.001 * rates ** 2, rates), version=1)
    wait_until(lambda: trainer._process is not None, 'the worker to start')
    assert trainer.busy
    trainer.close()
    assert not trainer._thread.is_alive()
    assert trainer._process.exitcode is not None


def broken_arrays() -> training.TrainingData:
    """Arrays that train_model cannot train (it raises in the worker process)."""
    rates = coloured_rates(np.random.default_rng(9), N_EPOCHS)
    broken = epochs(rates, rates)
    object.__setattr__(broken, 'targets', None)
    return broken


@pytest.mark.parametrize('make_broken', [
    broken_arrays,
    lambda: training.EpochSnapshot([(None, 0)]),  # its arrays raise in the trainer's thread
], ids=['training fails in the worker', 'the snapshot cannot be built'])
def test_a_failed_training_is_logged_and_the_worker_goes_on(caplog, make_broken):
    rng = np.random.default_rng(9)
    rates = coloured_rates(rng, N_EPOCHS)
    trainer = training.BackgroundTrainer(SETTINGS)
    try:
        with caplog.at_level(logging.ERROR, logger=training.__name__):
            assert trainer.submit(make_broken(), version=1)
            wait_until(lambda: not trainer.busy, 'the failed job')
        assert 'PCI training of model 1 failed' in caplog.text
        assert 'TypeError' in caplog.text  # the traceback
        assert trainer.submit(epochs(0.001 * rates ** 2, rates), version=2)
        wait_until(lambda: trainer.take_newer(0) is not None, 'the next model')
        assert trainer.take_newer(0).version == 2
    finally:
        trainer.close()


def test_a_dead_worker_is_logged_once_and_takes_no_more_jobs(caplog):
    rng = np.random.default_rng(10)
    rates = coloured_rates(rng, N_EPOCHS)
    data = epochs(0.001 * rates ** 2, rates)
    trainer = training.BackgroundTrainer(SETTINGS)
    try:
        assert trainer.submit(data, version=1)
        wait_until(lambda: trainer.take_newer(0) is not None, 'the first model')
        trainer._process.kill()
        trainer._process.join()
        with caplog.at_level(logging.ERROR, logger=training.__name__):
            trainer.submit(data, version=2)  # taken or not: the death is found on sending it
            wait_until(lambda: not trainer.busy, 'the job to be given up')
            assert not trainer.submit(data, version=3)
            assert not trainer.busy
        assert caplog.text.count('PCI trainer process died') == 1
        assert trainer.take_newer(0).version == 1  # the model it had stays
    finally:
        trainer.close()
    assert not trainer._thread.is_alive()


def test_kfpci_without_a_usable_model_is_exactly_the_kf():
    """The safety net: until a model passes the gate, KF-PCI publishes the KF's solution."""
    drive = simulate_drive(seed=11, duration_s=400.0)
    samples = drive.samples()
    outage = OutageWindow(drive.stamp_ns(250.0), 60 * 1_000_000_000)
    config = EngineConfig(pci_min_train_s=1.0e5)  # never enough epochs to train
    kf = run_offline(samples, config, Method.KF, [outage])
    kfpci = run_offline(samples, config, Method.KFPCI, [outage])
    assert len(kf) == len(kfpci)
    for a, b in zip(kf, kfpci):
        assert (a.lat_rad, a.lon_rad, a.azimuth_rad) == (b.lat_rad, b.lon_rad, b.azimuth_rad)


def test_saved_model_loads_back_and_predicts_the_same(tmp_path):
    rng = np.random.default_rng(7)
    rates = coloured_rates(rng, N_EPOCHS)
    k = 0.2 / math.radians(30.0) ** 2 * math.radians(1.0)
    model = training.train_model(epochs(k * rates ** 2, rates), SETTINGS, version=3)
    path = tmp_path / 'pci_model.npz'
    training.save_model(model, path)
    loaded = training.load_model(path, version=9)
    assert loaded.version == 9 and loaded.usable == model.usable
    assert loaded.gain == model.gain and loaded.score == model.score
    np.testing.assert_array_equal(loaded.pci_model.predict(rates), model.pci_model.predict(rates))
    (tmp_path / 'bad.npz').write_bytes(b'not a model')
    (tmp_path / 'bad.json').write_text('{}')
    with pytest.raises(ValueError):
        training.load_model(tmp_path / 'bad.npz', version=1)


def pci_range_edges():
    """(name, value) at both ends of every ranged pci_* parameter."""
    for f in dataclasses.fields(EngineConfig):
        low, high = f.metadata['range']
        if f.name.startswith('pci_') and low is not None:
            for value in (low, high):
                yield f.name, int(value) if f.type is int else value


@pytest.mark.parametrize('name, value', list(pci_range_edges()))
def test_training_works_at_the_edges_of_every_pci_range(name, value):
    """
    No valid setting makes training raise (pci_window_s = pci_min_train_s = 60 did).

    The window is trained at its first scheduled size (min_epochs, or the whole window when
    that is smaller) and when full (capped at 5000 epochs to keep the test short).
    """
    settings = training.settings_from_config(EngineConfig(**{name: value}))
    rng = np.random.default_rng(12)
    first = min(settings.min_epochs, settings.buffer_epochs)
    for n in sorted({first, min(settings.buffer_epochs, 5000)}):
        rates = coloured_rates(rng, n)
        model = training.train_model(epochs(0.01 * rates ** 2, rates), settings, version=1)
        assert isinstance(model.reason, str) and model.n_epochs == n
        assert not model.usable or model.pci_model is not None


def test_a_window_shorter_than_the_shadow_outages_is_scored_on_what_there_is():
    settings = training.settings_from_config(EngineConfig(pci_window_s=60.0,
                                                          pci_min_train_s=60.0,
                                                          pci_input=PciInput.RATE))
    rng = np.random.default_rng(13)
    rates = coloured_rates(rng, 60)
    model = training.train_model(epochs(0.01 * rates ** 2, rates), settings, version=1)
    assert model.n_epochs == 60 and math.isfinite(model.score)  # 18 held out, 18 s shadows


PHYSICAL = training.settings_from_config(EngineConfig(pci_min_train_s=200.0,
                                                      pci_input=PciInput.PHYSICAL))


def physical_epochs(rng: np.random.Generator, n: int, scale: float, g_radps_per_mps2: float
                    ) -> tuple[training.TrainingData, np.ndarray]:
    """
    1 s epochs of a gyro with a scale-factor and a g-sensitivity error, and noisy GPS courses.

    The uncorrected heading's error grows by the structured error, a residual bias drift and
    angle random walk; the course measures it with 0.5 deg of noise.
    :return: the epochs and the structured error rate of each (rad/s).
    """
    rates = coloured_rates(rng, n)
    accel = np.convolve(rng.normal(0.0, 1.0, n) * (rng.random(n) < 0.2), np.ones(5) / 3.0,
                        mode='same')
    speed = np.clip(10.0 + np.cumsum(accel) * 0.1, 3.0, 20.0)
    structured = scale * rates + g_radps_per_mps2 * accel
    bias = np.cumsum(rng.normal(0.0, math.radians(0.0005), n))
    error = np.cumsum(structured + bias + rng.normal(0.0, math.radians(0.05), n))
    inputs = np.column_stack((rates, accel, speed, np.arange(n, dtype=float)))
    course = error + rng.normal(0.0, math.radians(0.5), n)
    ones = np.ones(n)
    data = training.TrainingData(inputs, np.full(n, math.nan), np.zeros(n), speed, np.zeros(n),
                                 ones, ones, rates, course, np.full(n, 0.05 * 10.0 / 9.0))
    return data, structured


def test_a_physical_model_learns_scale_factor_and_g_sensitivity_from_noisy_courses():
    rng = np.random.default_rng(21)
    data, structured = physical_epochs(rng, N_EPOCHS, 0.01, math.radians(0.05))
    capped = training.train_model(data, PHYSICAL, version=1)  # the default gain cap
    assert capped.usable and 0.0 < capped.gain <= PHYSICAL.max_gain, capped.reason
    # What the fit itself explains: the held-out errors made at the best scale, uncapped.
    uncapped = training.train_model(data, dataclasses.replace(PHYSICAL, max_gain=1.0), 1)
    assert uncapped.score > 0.3
    shadows = uncapped.shadows
    assert shadows.significance >= training.MIN_SIGNIFICANCE
    assert shadows.mean_max_with_m < shadows.mean_max_without_m
    # Measured over 3 data seeds: all usable at the default cap; uncapped, held-out score
    # 0.34-0.47 at 7.8-10.4 standard errors, most refused by the ratio test (a tenth of their
    # shadows 1.57x here, 1.62x, 1.83x worse: their bias drift, no longer cancelled by the
    # structured error in them, shows). The capped model follows the structured error with
    # a correlation of 0.89.
    assert uncapped.usable or 'one held-out shadow in ten' in uncapped.reason
    model = capped
    predicted = training.error_rate(model.pci_model, data.inputs, PHYSICAL)
    assert np.corrcoef(predicted, structured)[0, 1] > 0.8
    at_rest = data.inputs.copy()
    at_rest[:, :2] = 0.0  # no turn, no acceleration: no correction (the bias is the KF's)
    np.testing.assert_allclose(training.error_rate(model.pci_model, at_rest, PHYSICAL), 0.0,
                               atol=1e-15)
    # Of the turn only the part odd in the rate: the mirrored turn without acceleration gets
    # the opposite correction; with acceleration the two differ by twice the turn's part.
    turning = data.inputs.copy()
    turning[:, 1] = 0.0
    mirrored = turning.copy()
    mirrored[:, 0] *= -1.0
    np.testing.assert_allclose(training.error_rate(model.pci_model, mirrored, PHYSICAL),
                               -training.error_rate(model.pci_model, turning, PHYSICAL),
                               atol=1e-15)
    # pci_even_rate_part: the whole output less that at rest.
    both = dataclasses.replace(PHYSICAL, even_rate_part=True)
    whole = model.pci_model.predict(turning) - model.pci_model.predict(at_rest)
    limit = PHYSICAL.max_rate_error_fraction * np.abs(turning[:, 0])
    np.testing.assert_allclose(training.error_rate(model.pci_model, turning, both),
                               np.clip(whole, -limit, limit), atol=1e-15)


def test_a_gyro_without_structured_error_gets_no_physical_model():
    rng = np.random.default_rng(22)
    data, _ = physical_epochs(rng, N_EPOCHS, 0.0, 0.0)
    model = training.train_model(data, PHYSICAL, version=1)
    assert not model.usable, model.reason


def test_filter_shadows_of_the_exact_correction_remove_the_structured_error():
    rng = np.random.default_rng(23)
    data, structured = physical_epochs(rng, 600, 0.01, 0.0)
    error, made = training.smoothed_errors(data, PHYSICAL)
    exact = training.shadow_result(*training.filter_shadows(data, error, structured,
                                                            slice(400, 600), PHYSICAL))
    assert exact.n_shadows == (600 - 400 - PHYSICAL.shadow_length_epochs) // 10
    assert exact.score > 0.5 and exact.gain > 0.8
    none = training.filter_shadows(data, error, np.zeros(600), slice(400, 600), PHYSICAL)[1]
    assert np.all(none == 0.0)
    # The smoother's errors made follow the structured error at its size (with the bias drift
    # and the angle random walk on top): over 4 seeds correlation 0.28-0.63 (0.63 here) and
    # regression slope 0.36-1.26 (1.26 here; 0.21-0.54 with a tight 1 % turn fraction).
    assert np.corrcoef(made, structured)[0, 1] > 0.6
    assert 0.8 < made @ structured / (structured @ structured) < 1.4
