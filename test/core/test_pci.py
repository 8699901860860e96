"""
Tests of parallel cascade identification: known Wiener, Hammerstein, LNL and Volterra systems.

Inputs are coloured, non-Gaussian (uniform noise through a first-order low-pass filter), seeded.
"""

import dataclasses

import numpy as np
import pytest
from scipy.signal import lfilter

from riss_kfpci.core.pci import (
    chance_level,
    fit,
    FitReport,
    PciConfig,
    PciError,
    PciModel,
    significance_threshold,
    StopReason,
)

N_TRAIN = 3000
N_TEST = 2000
MEMORY = 12  # covers the longest system memory below (LNL: 8 + 5 - 1 taps)
CONFIG = PciConfig(memory_length=MEMORY, polynomial_degree=5, max_order=2, max_cascades=60,
                   max_candidates=1200)

H1 = np.exp(-np.arange(8) / 2.0) * np.cos(np.arange(8))
H2 = np.array([0.5, 1.0, 0.6, 0.3, 0.1])
K2 = np.array([[0.8, 0.3, -0.2, 0.0, 0.1],
               [0.3, -0.5, 0.4, 0.1, 0.0],
               [-0.2, 0.4, 0.3, -0.3, 0.2],
               [0.0, 0.1, -0.3, 0.6, -0.1],
               [0.1, 0.0, 0.2, -0.1, -0.4]])


def variance_explained(model: PciModel, x: np.ndarray, y: np.ndarray) -> float:
    """
    Fraction of the variance of y the model explains over the samples with full memory.

    ``1 - sum((y - y_hat)^2) / sum((y - mean(y))^2)`` for n >= R (the first R outputs lack
    history).
    """
    y_hat = model.predict(x)[model.memory_length:]
    y = np.asarray(y, dtype=float)[model.memory_length:]
    return 1.0 - float(np.sum((y - y_hat) ** 2)) / float(np.sum((y - y.mean()) ** 2))


def coloured_input(rng: np.random.Generator, n: int) -> np.ndarray:
    return lfilter([1.0], [1.0, -0.5], rng.uniform(-1.0, 1.0, n))


def causal_filter(h: np.ndarray, x: np.ndarray) -> np.ndarray:
    return np.convolve(x, h)[:x.size]


def static_cubic(v: np.ndarray) -> np.ndarray:
    return v + 0.5 * v ** 2 - 0.3 * v ** 3


def wiener(x):
    return static_cubic(causal_filter(H1, x))


def hammerstein(x):
    return causal_filter(H2, x + 0.4 * x ** 2 - 0.2 * x ** 3)


def lnl(x):
    return causal_filter(H2, static_cubic(causal_filter(H1, x)))


def volterra(x):
    """First- and second-order kernels of memory 5 plus one third-order term."""
    lagged = np.stack([np.concatenate((np.zeros(j), x[:x.size - j])) for j in range(5)], axis=1)
    return (lagged @ H2 + np.einsum('ni,ij,nj->n', lagged, K2, lagged)
            + 0.5 * lagged[:, 0] * lagged[:, 1] * lagged[:, 3])


SYSTEMS = {'wiener': wiener, 'hammerstein': hammerstein, 'lnl': lnl, 'volterra': volterra}


def dataset(system, seed: int = 1, noise_fraction: float = 0.0):
    """(x, y_noisy, y_clean, noise_var) over N_TRAIN + N_TEST samples."""
    rng = np.random.default_rng(seed)
    x = coloured_input(rng, N_TRAIN + N_TEST)
    y = system(x)
    noise_var = noise_fraction * float(np.var(y))
    noisy = y + rng.normal(0.0, np.sqrt(noise_var), y.size)
    return x, noisy, y, noise_var


def split(a):
    return a[:N_TRAIN], a[N_TRAIN:]


def lag_rows(x_normalized: np.ndarray, memory: int) -> np.ndarray:
    """Rows n = R.. of [x(n), ..., x(n - R)], written out without stride tricks."""
    return np.stack([x_normalized[memory - j:x_normalized.size - j] for j in range(memory + 1)],
                    axis=1)


@pytest.fixture(scope='module')
def wiener_model():
    x, y, _, _ = dataset(wiener)
    return fit(x[:N_TRAIN], y[:N_TRAIN], CONFIG, np.random.default_rng(7)), x, y


@pytest.mark.parametrize('name', sorted(SYSTEMS))
def test_identifies_noise_free_system(name):
    x, y, _, _ = dataset(SYSTEMS[name])
    x_train, x_test = split(x)
    y_train, y_test = split(y)
    model = fit(x_train, y_train, CONFIG, np.random.default_rng(7))
    assert variance_explained(model, x_test, y_test) >= 0.95
    assert 1 <= model.n_cascades <= CONFIG.max_cascades


@pytest.mark.parametrize('name', sorted(SYSTEMS))
def test_reaches_noise_ceiling(name):
    x, y, clean, noise_var = dataset(SYSTEMS[name], seed=2, noise_fraction=0.1)
    x_train, x_test = split(x)
    y_train, y_test = split(y)
    model = fit(x_train, y_train, CONFIG, np.random.default_rng(7))
    ceiling = 1.0 - noise_var / float(np.var(y_test[MEMORY:]))
    explained = variance_explained(model, x_test, y_test)
    # Measured over 4 data seeds: 0.005 to 0.035 below the ceiling, mostly the 2-3 % of the
    # noise-free output that the noisy fit leaves unexplained.
    assert ceiling - 0.05 <= explained <= ceiling + 0.02
    # Against the noise-free output the model is far better than the noisy target suggests.
    assert variance_explained(model, x_test, split(clean)[1]) >= 0.95


def noise_records(seed: int):
    rng = np.random.default_rng(seed)
    x = coloured_input(rng, N_TRAIN + N_TEST)
    return x, rng.normal(size=x.size)   # target independent of the input


def test_pure_noise_keeps_no_cascade():
    for seed in range(3):
        x, y = noise_records(100 + seed)
        model = fit(x[:N_TRAIN], y[:N_TRAIN], CONFIG, np.random.default_rng(seed))
        assert model.n_cascades == 0
        assert model.report.stop_reason is StopReason.NO_REDUCTION
        np.testing.assert_array_equal(model.predict(x), np.zeros(x.size))
    # The same thresholds still identify a real system from the same amount of data.
    x, y, _, _ = dataset(wiener)
    model = fit(x[:N_TRAIN], y[:N_TRAIN], CONFIG, np.random.default_rng(7))
    assert variance_explained(model, x[N_TRAIN:], y[N_TRAIN:]) >= 0.95


def test_eq10_alone_admits_small_chance_cascades():
    # chance_multiple = 0: eq. (10) as printed, a 2-sigma test for one fitted term, while each
    # cascade fits R + D + 2 values to the residual (module docstring).
    config = dataclasses.replace(CONFIG, chance_multiple=0.0)
    for seed in range(3):
        x, y = noise_records(100 + seed)
        model = fit(x[:N_TRAIN], y[:N_TRAIN], config, np.random.default_rng(seed))
        assert 1 <= model.n_cascades <= 20
        assert model.report.relative_mse >= 0.9
        assert -0.06 <= variance_explained(model, x[N_TRAIN:], y[N_TRAIN:]) <= 0.01


def test_every_kept_cascade_passes_eq10(wiener_model):
    model, _, _ = wiener_model
    report = model.report
    mse = np.array(report.mse_history)
    assert len(mse) == model.n_cascades + 1 == report.n_accepted + 1
    reductions = mse[:-1] - mse[1:]   # = mean(z_k^2) for a least-squares polynomial
    assert np.all(reductions > significance_threshold(mse[:-1], report.n_terms))
    assert np.all(reductions >= CONFIG.min_relative_reduction * mse[0])
    assert np.all(reductions >= chance_level(mse[:-1], report.n_terms, MEMORY + 1, 5) * (1 - 1e-9))
    assert report.n_terms == N_TRAIN - MEMORY
    assert report.n_accepted <= report.n_tested <= CONFIG.max_candidates
    assert set(report.cascade_orders) <= {1, 2}
    assert report.cascade_orders[0] == 1   # the deterministic first-order slice comes first


def test_report_matches_training_residual(wiener_model):
    model, x, y = wiener_model
    residual = y[MEMORY:N_TRAIN] - model.predict(x[:N_TRAIN])[MEMORY:]
    assert np.mean(residual ** 2) == pytest.approx(model.report.mse_history[-1], rel=1e-9)
    assert model.report.mse_history[0] == pytest.approx(np.mean(y[MEMORY:N_TRAIN] ** 2))


def test_linear_elements_have_unit_mean_square_output(wiener_model):
    model, x, _ = wiener_model
    x_train = x[:N_TRAIN]
    assert model.input_mean == pytest.approx(np.mean(x_train))
    assert model.input_scale == pytest.approx(np.std(x_train))
    u = lag_rows((x_train - model.input_mean) / model.input_scale, MEMORY) @ model.kernels.T
    np.testing.assert_allclose(np.mean(u ** 2, axis=0), 1.0, rtol=1e-12)
    np.testing.assert_allclose(u.min(axis=0), model.u_low, rtol=1e-12)
    np.testing.assert_allclose(u.max(axis=0), model.u_high, rtol=1e-12)


def test_first_order_slice_recovers_linear_kernel_for_white_input():
    # For white input the cross-correlation phi_xy(j) (item b) is proportional to h(j).
    rng = np.random.default_rng(3)
    x = rng.uniform(-1.0, 1.0, 20000)
    y = causal_filter(H1, x)
    config = PciConfig(memory_length=10, polynomial_degree=1, max_order=1, max_cascades=1)
    model = fit(x, y, config, np.random.default_rng(0))
    kernel = model.kernels[0] * model.coefficients[0, 1] / model.input_scale
    np.testing.assert_allclose(kernel[:H1.size], H1, atol=0.03)
    np.testing.assert_allclose(kernel[H1.size:], 0.0, atol=0.03)


def test_static_polynomial_is_exact_and_stops_on_small_mse():
    rng = np.random.default_rng(4)
    x = rng.uniform(-2.0, 3.0, 500)
    y = 0.5 - x + 0.25 * x ** 3
    config = PciConfig(memory_length=0, polynomial_degree=3, max_order=1)
    model = fit(x, y, config, np.random.default_rng(0))
    assert model.n_cascades == 1
    assert model.report.stop_reason is StopReason.MSE_SMALL
    np.testing.assert_allclose(model.predict(x), y, atol=1e-9)


def test_stops_on_max_cascades_and_max_candidates():
    x, y, _, _ = dataset(lnl)
    x_train, y_train = split(x)[0], split(y)[0]
    model = fit(x_train, y_train, dataclasses.replace(CONFIG, max_cascades=3),
                np.random.default_rng(0))
    assert model.n_cascades == 3
    assert model.report.stop_reason is StopReason.MAX_CASCADES
    model = fit(x_train, y_train, dataclasses.replace(CONFIG, max_candidates=5),
                np.random.default_rng(0))
    assert model.report.n_tested == 5
    assert model.report.stop_reason is StopReason.MAX_CANDIDATES


def test_sequential_candidates_also_identify():
    config = dataclasses.replace(CONFIG, candidates_per_cascade=1, max_cascades=100)
    x, y, _, _ = dataset(hammerstein)
    model = fit(x[:N_TRAIN], y[:N_TRAIN], config, np.random.default_rng(7))
    assert variance_explained(model, x[N_TRAIN:], y[N_TRAIN:]) >= 0.95


def test_third_order_slices_identify_volterra():
    config = dataclasses.replace(CONFIG, max_order=3)
    x, y, _, _ = dataset(volterra)
    model = fit(x[:N_TRAIN], y[:N_TRAIN], config, np.random.default_rng(7))
    assert 3 in model.report.cascade_orders
    assert variance_explained(model, x[N_TRAIN:], y[N_TRAIN:]) >= 0.95


def test_fit_uses_only_samples_with_full_memory(wiener_model):
    model, x, y = wiener_model
    changed = y[:N_TRAIN].copy()
    changed[:MEMORY] = 1.0e3
    other = fit(x[:N_TRAIN], changed, CONFIG, np.random.default_rng(7))
    np.testing.assert_array_equal(other.kernels, model.kernels)
    np.testing.assert_array_equal(other.coefficients, model.coefficients)


def test_affine_changes_of_units_are_absorbed():
    x, y, _, _ = dataset(hammerstein)
    x_train, y_train = x[:600], y[:600]
    config = dataclasses.replace(CONFIG, max_cascades=10)
    model = fit(x_train, y_train, config, np.random.default_rng(5))
    # A positive output scale: the random deltas do not change sign with the target.
    scaled = fit(250.0 + 1e-3 * x_train, 40.0 * y_train, config, np.random.default_rng(5))
    assert scaled.n_cascades == model.n_cascades
    np.testing.assert_allclose(scaled.predict(250.0 + 1e-3 * x), 40.0 * model.predict(x),
                               rtol=1e-6, atol=1e-6 * np.max(np.abs(y)))


def test_predict_history_convention_and_streaming(wiener_model):
    model, x, _ = wiener_model
    x_new = x[N_TRAIN:]
    full = model.predict(x_new)
    assert full.shape == x_new.shape
    # Before the first sample the input is taken as the training mean.
    padded = np.concatenate((np.full(MEMORY, model.input_mean), x_new))
    np.testing.assert_allclose(model.predict(padded)[MEMORY:], full, rtol=1e-12, atol=1e-12)
    # Streaming: each chunk predicted with the R preceding samples reproduces the whole run.
    chunks = [model.predict(x_new[max(start - MEMORY, 0):start + 250])[min(start, MEMORY):]
              for start in range(0, x_new.size, 250)]
    np.testing.assert_allclose(np.concatenate(chunks), full, rtol=1e-12, atol=1e-12)
    assert model.predict(np.array([])).shape == (0,)


def test_clipping_bounds_extrapolation(wiener_model):
    model, x, _ = wiener_model
    wild = np.concatenate((x[N_TRAIN:N_TRAIN + 100], 50.0 * np.ones(100)))
    grid = np.linspace(model.u_low, model.u_high, 2001)   # (2001, K)
    powers = grid[:, :, None] ** np.arange(model.coefficients.shape[1])
    bound = np.sum(np.max(np.abs(np.sum(powers * model.coefficients, axis=2)), axis=0))
    assert np.max(np.abs(model.predict(wild))) <= bound * (1.0 + 1e-9)
    unclipped = dataclasses.replace(model, config=dataclasses.replace(
        model.config, clip_to_training_range=False))
    assert np.max(np.abs(unclipped.predict(wild))) > 10.0 * bound


def test_deterministic_for_a_seed(wiener_model):
    model, x, y = wiener_model
    again = fit(x[:N_TRAIN], y[:N_TRAIN], CONFIG, np.random.default_rng(7))
    np.testing.assert_array_equal(again.kernels, model.kernels)
    np.testing.assert_array_equal(again.coefficients, model.coefficients)
    assert again.report == model.report
    other = fit(x[:N_TRAIN], y[:N_TRAIN], CONFIG, np.random.default_rng(8))
    assert other.report.mse_history != model.report.mse_history
    assert variance_explained(other, x[N_TRAIN:], y[N_TRAIN:]) >= 0.95


def test_save_load_round_trip(wiener_model, tmp_path):
    model, x, _ = wiener_model
    path = tmp_path / 'azimuth_pci.npz'
    model.save(path)
    assert sorted(p.name for p in tmp_path.iterdir()) == ['azimuth_pci.npz']
    loaded = PciModel.load(path)
    np.testing.assert_array_equal(loaded.predict(x), model.predict(x))
    assert loaded.config == model.config
    assert loaded.report == model.report
    assert (loaded.input_mean, loaded.input_scale) == (model.input_mean, model.input_scale)
    assert path.stat().st_size < 20000


def test_empty_model_round_trip(tmp_path):
    x = np.linspace(-1.0, 1.0, 100)
    model = fit(x, np.zeros(100), PciConfig(memory_length=5), np.random.default_rng(0))
    assert model.n_cascades == 0
    assert model.report.stop_reason is StopReason.MSE_SMALL
    assert model.report.relative_mse == 0.0
    model.save(tmp_path / 'empty.npz')
    loaded = PciModel.load(tmp_path / 'empty.npz')
    np.testing.assert_array_equal(loaded.predict(x), np.zeros(100))


def test_load_rejects_bad_files(wiener_model, tmp_path):
    with pytest.raises(PciError, match='cannot load'):
        PciModel.load(tmp_path / 'missing.npz')
    garbage = tmp_path / 'garbage.npz'
    garbage.write_bytes(b'not a zip file')
    with pytest.raises(PciError, match='cannot load'):
        PciModel.load(garbage)
    other = tmp_path / 'other.npz'
    np.savez(other, weights=np.ones(3))
    with pytest.raises(PciError, match='cannot load'):
        PciModel.load(other)
    model, _, _ = wiener_model
    model.save(tmp_path / 'good.npz')
    with np.load(tmp_path / 'good.npz') as data:
        contents = dict(data)
    contents['format_version'] = np.array(99)
    np.savez(tmp_path / 'future.npz', **contents)
    with pytest.raises(PciError, match='format version 99'):
        PciModel.load(tmp_path / 'future.npz')
    contents['format_version'] = np.array(1)
    contents['kernels'] = contents['kernels'][:, :-1]
    np.savez(tmp_path / 'short.npz', **contents)
    with pytest.raises(PciError, match='kernels: shape'):
        PciModel.load(tmp_path / 'short.npz')


@pytest.mark.parametrize('x, y, match', [
    (np.r_[np.nan, np.ones(99)], np.ones(100), 'x: 1 non-finite'),
    (np.arange(100.0), np.r_[np.ones(99), np.inf], 'y: 1 non-finite'),
    (np.arange(100.0), np.arange(99.0), 'differ in length'),
    (np.arange(20.0), np.arange(20.0), 'need at least 27'),
    (np.ones((100, 2, 1)), np.ones(100), '1-D array or'),
    (np.ones(100), np.arange(100.0), 'constant'),
    (['a'] * 100, np.ones(100), 'not a numeric array'),
])
def test_fit_rejects_bad_data(x, y, match):
    with pytest.raises(PciError, match=match):
        fit(x, y, PciConfig(), np.random.default_rng(0))


def test_fit_rejects_bad_arguments():
    x = np.arange(100.0)
    with pytest.raises(PciError, match='Generator'):
        fit(x, x, PciConfig(), 0)
    with pytest.raises(PciError, match='PciConfig'):
        fit(x, x, {'memory_length': 3}, np.random.default_rng(0))


def test_predict_and_score_reject_bad_input(wiener_model):
    model, x, y = wiener_model
    with pytest.raises(PciError, match='non-finite'):
        model.predict(np.r_[x[:10], np.nan])
    with pytest.raises(PciError, match='3 input'):
        model.predict(np.ones((3, 3)))


@pytest.mark.parametrize('changes, match', [
    ({'memory_length': -1}, 'memory_length'),
    ({'polynomial_degree': 0}, 'polynomial_degree'),
    ({'polynomial_degree': 2.5}, 'integer'),
    ({'max_order': 4}, 'max_order'),
    ({'max_cascades': True}, 'number'),
    ({'min_relative_mse': float('nan')}, 'finite'),
    ({'threshold_factor': -1.0}, 'threshold_factor'),
    ({'normalize_input': 'yes'}, 'bool'),
])
def test_config_validation(changes, match):
    with pytest.raises(PciError, match=match):
        PciConfig(**changes)


def test_config_mapping_round_trip():
    config = PciConfig(memory_length=np.int64(7), min_relative_mse=1)
    assert isinstance(config.memory_length, int) and isinstance(config.min_relative_mse, float)
    assert PciConfig.from_mapping(config.to_mapping()) == config
    with pytest.raises(PciError, match='unknown'):
        PciConfig.from_mapping({'memory': 3})


def test_thresholds_closed_form():
    assert significance_threshold(2.0, 100) == pytest.approx(0.08)
    assert significance_threshold(2.0, 100, factor=10.0) == pytest.approx(0.2)
    assert chance_level(2.0, 100, n_kernel_values=21, degree=5) == pytest.approx(0.52)
    report = FitReport(mse_history=(4.0, 1.0), cascade_orders=(1,), n_tested=3, n_accepted=1,
                       n_terms=50, stop_reason=StopReason.NO_REDUCTION)
    assert report.relative_mse == pytest.approx(0.25)


# --------------------------------------------------------------------------- several inputs

H3 = np.array([0.9, -0.4, 0.2])


def two_inputs(seed: int) -> np.ndarray:
    """(N, 2) coloured inputs of different scales and means."""
    rng = np.random.default_rng(seed)
    n = N_TRAIN + N_TEST
    return np.column_stack((coloured_input(rng, n), 3.0 + 5.0 * coloured_input(rng, n)))


def standardized(x: np.ndarray) -> np.ndarray:
    return (x - x[:N_TRAIN].mean(axis=0)) / x[:N_TRAIN].std(axis=0)


def two_input_wiener(x: np.ndarray) -> np.ndarray:
    """One linear element per input, summed, then a static cubic: cross terms of the inputs."""
    z = standardized(x)
    return static_cubic(0.6 * causal_filter(H1, z[:, 0]) + 0.5 * causal_filter(H3, z[:, 1]))


def two_input_hammerstein(x: np.ndarray) -> np.ndarray:
    """A static polynomial of each input, each through its own linear element, summed."""
    z = standardized(x)
    return (causal_filter(H2, z[:, 0] + 0.4 * z[:, 0] ** 2 - 0.2 * z[:, 0] ** 3)
            + causal_filter(H3, 0.5 * z[:, 1] ** 2 - 0.3 * z[:, 1]))


def gyro_like(x: np.ndarray) -> np.ndarray:
    """A rate-dependent error with memory on input 1, static in input 2, and their product."""
    z = standardized(x)
    rate, speed = causal_filter(np.array([0.7, 0.3]), z[:, 0]), z[:, 1]
    return 0.8 * rate + 0.3 * rate ** 2 + 0.4 * speed + 0.5 * rate * speed


# Held-out variance explained, measured over 4 data seeds x 2 fit seeds: 0.925-0.961 (Wiener,
# whose cubic of a sum of two filtered inputs is a 26-lag Volterra series), 0.950-0.968
# (Hammerstein), 0.993-0.997 (gyro-like).
MULTI_SYSTEMS = {'wiener': (two_input_wiener, 0.92), 'hammerstein': (two_input_hammerstein, 0.94),
                 'gyro_like': (gyro_like, 0.99)}


@pytest.mark.parametrize('name', sorted(MULTI_SYSTEMS))
def test_identifies_noise_free_two_input_systems(name):
    system, bound = MULTI_SYSTEMS[name]
    x = two_inputs(11)
    y = system(x)
    model = fit(x[:N_TRAIN], y[:N_TRAIN], CONFIG, np.random.default_rng(7))
    assert model.n_inputs == 2 and model.memory_lengths == (MEMORY, MEMORY)
    assert model.kernels.shape == (model.n_cascades, 2 * (MEMORY + 1))
    assert variance_explained(model, x[N_TRAIN:], y[N_TRAIN:]) >= bound


def test_two_input_system_with_noise_reaches_its_ceiling():
    x = two_inputs(12)
    clean = two_input_wiener(x)
    rng = np.random.default_rng(3)
    noise_var = 0.1 * float(np.var(clean))
    y = clean + rng.normal(0.0, np.sqrt(noise_var), clean.size)
    model = fit(x[:N_TRAIN], y[:N_TRAIN], CONFIG, np.random.default_rng(7))
    ceiling = 1.0 - noise_var / float(np.var(y[N_TRAIN + MEMORY:]))
    explained = variance_explained(model, x[N_TRAIN:], y[N_TRAIN:])
    # Measured over 3 data seeds: 0.07-0.09 below the ceiling (the noise-free fit leaves 5 %).
    assert ceiling - 0.1 <= explained <= ceiling + 0.02
    assert variance_explained(model, x[N_TRAIN:], clean[N_TRAIN:]) >= 0.89


def test_memory_per_input():
    # A static second input needs one kernel value, and the fit uses n >= max R_i only.
    x = two_inputs(13)
    y = gyro_like(x)
    model = fit(x[:N_TRAIN], y[:N_TRAIN], CONFIG, np.random.default_rng(7),
                memory_lengths=(3, 0))
    assert model.memory_lengths == (3, 0) and model.memory_length == 3
    assert model.kernels.shape[1] == 4 + 1
    assert model.report.n_terms == N_TRAIN - 3
    assert variance_explained(model, x[N_TRAIN:], y[N_TRAIN:]) >= 0.99
    # Too short a memory for input 1 (its filter has two taps) cannot explain it all
    # (measured 0.92-0.93 on two data seeds).
    short = fit(x[:N_TRAIN], y[:N_TRAIN], CONFIG, np.random.default_rng(7),
                memory_lengths=(0, 0))
    assert variance_explained(short, x[N_TRAIN:], y[N_TRAIN:]) < 0.95
    with pytest.raises(PciError, match='2 memory lengths for 1 input'):
        fit(x[:, 0], y, CONFIG, np.random.default_rng(0), memory_lengths=(3, 0))
    with pytest.raises(PciError, match='memory lengths must be integers'):
        fit(x, y, CONFIG, np.random.default_rng(0), memory_lengths=(3, -1))


def test_an_irrelevant_input_is_left_out_and_noise_keeps_no_cascade():
    x = two_inputs(14)
    y = wiener(x[:, 0])
    model = fit(x[:N_TRAIN], y[:N_TRAIN], CONFIG, np.random.default_rng(7))
    assert variance_explained(model, x[N_TRAIN:], y[N_TRAIN:]) >= 0.95
    rng = np.random.default_rng(15)
    for seed in range(2):
        noise = rng.normal(size=N_TRAIN)
        empty = fit(x[:N_TRAIN], noise, CONFIG, np.random.default_rng(seed))
        assert empty.n_cascades == 0


def test_one_input_as_a_column_is_the_single_input_fit(wiener_model):
    model, x, y = wiener_model
    column = fit(x[:N_TRAIN, None], y[:N_TRAIN], CONFIG, np.random.default_rng(7))
    np.testing.assert_array_equal(column.kernels, model.kernels)
    np.testing.assert_array_equal(column.predict(x[:, None]), model.predict(x))


def test_a_constant_input_contributes_nothing():
    x = two_inputs(16)
    x[:, 1] = 4.0
    y = wiener(x[:, 0])
    model = fit(x[:N_TRAIN], y[:N_TRAIN], CONFIG, np.random.default_rng(7))
    assert model.input_scale[1] == 1.0 and model.input_mean[1] == 4.0
    np.testing.assert_allclose(model.kernels[:, MEMORY + 1:], 0.0, atol=1e-12)
    assert variance_explained(model, x[N_TRAIN:], y[N_TRAIN:]) >= 0.95


def test_two_input_model_round_trip_and_format_1_files(wiener_model, tmp_path):
    x = two_inputs(17)
    y = two_input_hammerstein(x)
    model = fit(x[:N_TRAIN], y[:N_TRAIN], CONFIG, np.random.default_rng(7),
                memory_lengths=(MEMORY, 4))
    model.save(tmp_path / 'two.npz')
    loaded = PciModel.load(tmp_path / 'two.npz')
    assert loaded.memory_lengths == (MEMORY, 4)
    np.testing.assert_array_equal(loaded.predict(x), model.predict(x))
    with pytest.raises(PciError, match='1 input'):
        loaded.predict(x[:, 0])
    # A file of format 1 (one input, scalar normalization, the config's memory) still loads.
    single, x1, _ = wiener_model
    single.save(tmp_path / 'v2.npz')
    with np.load(tmp_path / 'v2.npz') as data:
        contents = dict(data)
    del contents['memory_lengths']
    contents.update(format_version=np.array(1), input_mean=np.array(single.input_mean[0]),
                    input_scale=np.array(single.input_scale[0]))
    np.savez(tmp_path / 'v1.npz', **contents)
    np.testing.assert_array_equal(PciModel.load(tmp_path / 'v1.npz').predict(x1),
                                  single.predict(x1))
