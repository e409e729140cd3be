"""Honest noise, held-out calibration of the latent variance, and the scaled map."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.gp.calibration import (
    TWO_SIGMA_MASS,
    CalibrationError,
    correlated_noise,
    coverage,
    coverage_if_calibrated,
    cross_validate,
    difference_noise,
    error_statistics,
    fold_labels,
    variance_scale,
)
from companion.gp.disturbance import DisturbanceSamples
from companion.gp.model import GPMap
from companion.mpcc.sim import constant_wind, synthetic_gp


def test_difference_noise_recovers_white_noise_on_a_smooth_signal() -> None:
    rng = np.random.default_rng(0)
    t = 0.25 * np.arange(4000)
    smooth = np.column_stack([np.sin(0.05 * t), 0.5 * np.cos(0.03 * t)])
    std = np.array([0.1, 0.05])
    est = difference_noise(t, smooth + std * rng.standard_normal((t.size, 2)))
    assert est == pytest.approx(std**2, rel=0.08)


def test_difference_noise_skips_gaps_between_flights() -> None:
    t = np.concatenate([0.25 * np.arange(50), 0.25 * np.arange(50)])  # two flights
    d = np.concatenate([np.zeros((50, 2)), np.full((50, 2), 3.0)])  # a jump between them
    assert np.allclose(difference_noise(t, d), 1e-4)  # the jump is no noise (floor)
    with pytest.raises(CalibrationError, match="pairs"):
        difference_noise(np.array([0.0, 5.0]), np.zeros((2, 2)))


def test_error_statistics_recover_a_biased_first_order_process() -> None:
    """AR(1) errors, phi 0.7 and 0 per output, with a bias: lag-1 correlation phi, sd the
    stationary sqrt(s^2 / (1 - phi^2)); a gap between flights is no pair."""
    rng = np.random.default_rng(1)
    n, phi, s = 20000, np.array([0.7, 0.0]), np.array([0.1, 0.05])
    e = np.zeros((n, 2))
    for i in range(1, n):
        e[i] = phi * e[i - 1] + s * rng.standard_normal(2)
    t = 0.25 * np.arange(n)
    t[n // 2 :] += 100.0  # a second flight
    got = error_statistics(t, e + np.array([0.02, -0.01]))
    assert got["lag1"] == pytest.approx(phi, abs=0.02)
    assert got["sd"] == pytest.approx(s / np.sqrt(1.0 - phi**2), rel=0.05)
    assert got["bias"] == pytest.approx([0.02, -0.01], abs=0.01)
    flat = error_statistics(t[:10], np.zeros((10, 2)))
    assert flat["lag1"].tolist() == [0.0, 0.0]  # constant errors: no correlation to speak of
    with pytest.raises(CalibrationError, match="pairs"):
        error_statistics(np.array([0.0, 5.0]), np.zeros((2, 2)))


def test_correlated_noise_inflates_by_the_information_lost() -> None:
    """Known answers: lag-1 0.5 counts a third of the samples, 3x the noise; 0 and negative
    correlations leave it; the bound keeps a near-1 correlation finite."""
    got = correlated_noise([0.01, 0.02], [0.5, -0.3])
    assert got == pytest.approx([0.03, 0.02])
    assert correlated_noise([0.01, 0.01], [1.0, 0.0])[0] == pytest.approx(0.01 * 1.95 / 0.05)
    with pytest.raises(CalibrationError, match="expected"):
        correlated_noise([0.01], [0.5, 0.5])


def test_fold_labels_are_contiguous_blocks_dealt_round_robin() -> None:
    labels = fold_labels(20, folds=2, blocks_per_fold=2)
    assert labels.tolist() == [0] * 5 + [1] * 5 + [0] * 5 + [1] * 5
    with pytest.raises(CalibrationError, match="folds"):
        fold_labels(3, folds=2, blocks_per_fold=2)


def test_variance_scale_recovers_an_underestimate() -> None:
    rng = np.random.default_rng(1)
    n = 20000
    var_f = np.full((n, 2), 0.01)
    noise = np.array([0.0, 0.02])
    true_q = np.array([4.0, 9.0])
    resid = rng.standard_normal((n, 2)) * np.sqrt(true_q * var_f + noise)
    q = variance_scale(resid, var_f, noise)
    assert q == pytest.approx(true_q, rel=0.06)
    assert coverage(resid, q * var_f + noise) == pytest.approx([TWO_SIGMA_MASS] * 2, abs=1e-3)


@settings(max_examples=30, deadline=None)
@given(st.floats(0.1, 10.0), st.integers(0, 1000))
def test_variance_scale_reaches_the_level(scale: float, seed: int) -> None:
    rng = np.random.default_rng(seed)
    resid = scale * rng.standard_normal((200, 2))
    var_f = rng.uniform(0.01, 1.0, (200, 2))
    q = variance_scale(resid, var_f, np.zeros(2), q_min=1e-9)
    assert np.all(coverage(resid, q * var_f) >= TWO_SIGMA_MASS)


def test_scaled_map_scales_the_latent_variance_only() -> None:
    gp = synthetic_gp(constant_wind(0.5, -0.2))
    q = np.array([3.0, 0.5])
    cal = gp.with_variance_scale(q)
    xy = np.random.default_rng(2).uniform(-8, 8, (50, 2))
    m0, v0 = gp.predict(xy)
    m1, v1 = cal.predict(xy)
    assert np.allclose(m0, m1) and np.allclose(v1, q * v0)
    _, n1 = cal.predict(xy, include_noise=True)
    assert np.allclose(n1, q * v0 + gp.noise)
    fn = cal.casadi_functions().var  # the CasADi variance carries the same scale
    p = cal.casadi_params()
    got = np.array([np.asarray(fn(x, p)).ravel() for x in xy])
    assert np.allclose(got, v1, rtol=1e-9, atol=1e-12)


def test_latent_covariance_diagonal_is_the_predicted_variance() -> None:
    gp = synthetic_gp(constant_wind(0.5, -0.2)).with_variance_scale([2.0, 0.5])
    xy = np.random.default_rng(3).uniform(-8, 8, (40, 2))
    _, var = gp.predict(xy)
    for o in (0, 1):
        cov = gp.latent_covariance(xy, o)
        assert np.allclose(cov, cov.T)
        assert np.allclose(np.diag(cov), var[:, o], rtol=1e-9)
        assert np.linalg.eigvalsh(cov).min() > -1e-9
    with pytest.raises(ValueError, match="output = 2"):
        gp.latent_covariance(xy, 2)


def test_coverage_if_calibrated_independent_points_are_binomial() -> None:
    m = 400
    c = coverage_if_calibrated(np.diag(np.linspace(0.1, 3.0, m)), draws=4000, seed=1)
    sd = np.sqrt(TWO_SIGMA_MASS * (1 - TWO_SIGMA_MASS) / m)
    assert abs(c.mean() - TWO_SIGMA_MASS) < 4 * sd / np.sqrt(4000)
    assert abs(c.std() - sd) < 0.1 * sd


def test_coverage_if_calibrated_fully_correlated_points_are_all_or_nothing() -> None:
    v = np.array([1.0, 2.0, 0.5])
    c = coverage_if_calibrated(np.outer(v, v), draws=4000, seed=2)
    assert set(np.unique(c)) <= {0.0, 1.0}
    assert abs(c.mean() - TWO_SIGMA_MASS) < 4 * np.sqrt(0.045 / 4000)


@settings(max_examples=25, deadline=None)
@given(st.integers(2, 30), st.integers(1, 5), st.integers(0, 2**31 - 1))
def test_coverage_if_calibrated_averages_the_two_sigma_mass(m: int, rank: int, seed: int) -> None:
    rng = np.random.default_rng(seed)
    root = rng.normal(size=(m, rank))
    cov = root @ root.T + 1e-3 * np.eye(m)
    c = coverage_if_calibrated(cov, draws=3000, seed=seed)
    assert c.shape == (3000,) and np.all((c >= 0) & (c <= 1))
    assert abs(c.mean() - TWO_SIGMA_MASS) < 4 * np.sqrt(TWO_SIGMA_MASS * 0.0455 / 3000)


def test_coverage_if_calibrated_rejects_bad_input() -> None:
    with pytest.raises(CalibrationError, match="square"):
        coverage_if_calibrated(np.ones((2, 3)))
    with pytest.raises(CalibrationError, match="draws"):
        coverage_if_calibrated(np.eye(2), draws=0)


def test_scaled_map_round_trips(tmp_path: object) -> None:
    from pathlib import Path

    gp = synthetic_gp(constant_wind(0.5, -0.2)).with_variance_scale([2.0, 5.0])
    path = gp.save(Path(str(tmp_path)) / "gp.npz")
    back = GPMap.load(path)
    assert back.variance_scale.tolist() == [2.0, 5.0]
    assert back.header()["variance_scale"] == [2.0, 5.0]
    with pytest.raises(ValueError, match="variance_scale"):
        gp.with_variance_scale([0.0, 1.0])


def test_cross_validation_inflates_an_overconfident_model() -> None:
    """A 'model' that predicts the true field with a variance 16x too small is scaled up by
    about 16 on held-out data; the noise is the measurement noise of the samples."""
    rng = np.random.default_rng(3)
    n = 2000
    xy = rng.uniform(-5, 5, (n, 2))
    field_err = 0.2  # the model's mean is off by N(0, 0.2^2) (its misfit)
    d = field_err * rng.standard_normal((n, 2)) + 0.05 * rng.standard_normal((n, 2))

    class Overconfident:
        def predict(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            return np.zeros((len(x), 2)), np.full((len(x), 2), field_err**2 / 16)

    cal = cross_validate(
        xy,
        d,
        np.array([0.05**2] * 2),
        lambda _x, _d, _s: Overconfident(),
        folds=5,  # type: ignore[arg-type,return-value]
    )
    assert cal.variance_scale == pytest.approx([16.0, 16.0], rel=0.15)
    assert np.all(cal.heldout_raw < 0.6) and np.allclose(cal.heldout, TWO_SIGMA_MASS, atol=0.01)


def _ar1_lawnmower() -> DisturbanceSamples:
    """Samples along a lawnmower path (0.25 s, 0.5 m apart) of a smooth field with AR(1) errors
    (lag-1 0.7)."""
    from companion.gp.disturbance import DisturbanceSamples

    rng = np.random.default_rng(5)
    lanes = [np.column_stack([np.linspace(-5, 5, 21)[:: 1 if k % 2 else -1], np.full(21, y)])
             for k, y in enumerate(np.linspace(-5, 5, 11))]  # fmt: skip
    xy = np.concatenate(lanes)
    n = len(xy)
    e = np.zeros((n, 2))
    for i in range(1, n):
        e[i] = 0.7 * e[i - 1] + 0.1 * rng.standard_normal(2)
    d = np.column_stack([np.sin(0.4 * xy[:, 0]), 0.5 * np.cos(0.3 * xy[:, 1])]) + e
    return DisturbanceSamples(0.25 * np.arange(n), xy, d)


def test_correlated_uncertainty_inflates_the_noise_and_applies_no_scale() -> None:
    """AR(1) samples (:func:`_ar1_lawnmower`): the first fit's residuals show the correlation,
    the map is trained with the noise inflated by it, its variance scale stays 1 (the held-out
    fit is reported only), and its latent variance is larger than the white-noise map's."""
    from companion.modes.train import TrainModeError, fit_map

    samples = _ar1_lawnmower()
    xy = samples.xy
    white = fit_map(samples, "matern15", seed=0, iterations=4, uncertainty="scaled")
    corr = fit_map(samples, "matern15", seed=0, iterations=4, uncertainty="correlated")
    assert corr.residual_lag1 is not None and np.all(corr.residual_lag1 > 0.3)
    assert corr.config is not None and white.config is not None
    assert np.all(np.array(corr.config.fixed_noise) > 2.0 * np.array(white.config.fixed_noise))
    assert corr.gp.variance_scale.tolist() == [1.0, 1.0]
    summary = corr.calibration_summary()
    assert summary["uncertainty"] == "correlated" and not summary["variance_scale_applied"]
    _, v_white = white.gp.with_variance_scale([1.0, 1.0]).predict(xy)
    _, v_corr = corr.gp.predict(xy)
    assert np.median(v_corr) > 1.3 * np.median(v_white)
    with pytest.raises(TrainModeError, match="uncertainty"):
        fit_map(samples, uncertainty="sometimes")  # type: ignore[arg-type]
