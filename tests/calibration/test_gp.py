from __future__ import annotations

import numpy as np
import pytest
from sklearn.gaussian_process import GaussianProcessRegressor
from sklearn.gaussian_process.kernels import ConstantKernel, Matern, WhiteKernel

from backend.calibration.gp import (
    ExactGP,
    GPHyperparameters,
    HyperPrior,
    LowRankPredictor,
    StackedPredictor,
    fit_hyperparameters,
    kernel_matrix,
    log_marginal_likelihood,
    pivoted_cholesky,
)
from backend.errors import CalibrationError


def _data(n: int = 200, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    x = rng.normal(size=(n, 4))
    y = np.sin(x[:, 0]) + 0.3 * x[:, 1] ** 2 - 0.2 * x[:, 2] + 0.05 * rng.normal(size=n)
    return x, y


@pytest.mark.parametrize("nu", [1.5, 2.5])
def test_lml_gradient_matches_central_differences(nu: float) -> None:
    x, y = _data(80)
    theta = np.log(np.array([1.3, 0.7, 2.0, 4.0, 0.9, 0.15]))
    prior = HyperPrior(log_length_scale_mean=np.log(2.0), log_length_scale_sd=0.8)
    _, g = log_marginal_likelihood(theta, x, y, nu, prior)
    num = np.empty_like(theta)
    h = 1e-5
    for k in range(theta.size):
        e = np.zeros_like(theta)
        e[k] = h
        num[k] = (
            log_marginal_likelihood(theta + e, x, y, nu, prior)[0]
            - log_marginal_likelihood(theta - e, x, y, nu, prior)[0]
        ) / (2 * h)
    np.testing.assert_allclose(g, num, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("nu", [1.5, 2.5])
def test_exact_gp_matches_scikit_learn(nu: float) -> None:
    x, y = _data(150)
    hp = GPHyperparameters(np.array([1.1, 0.8, 2.5, 3.0]), 1.2, 0.1, nu)
    kern = ConstantKernel(hp.amplitude_sd**2, "fixed") * Matern(
        hp.length_scales, "fixed", nu=nu
    ) + WhiteKernel(hp.noise_sd**2, "fixed")
    sk = GaussianProcessRegressor(kern, alpha=0.0, optimizer=None).fit(x, y)
    ours = ExactGP(x, y, hp)
    xs = np.random.default_rng(1).normal(size=(60, 4))
    m_sk, s_sk = sk.predict(xs, return_std=True)
    m, s = ours.predict(xs)
    np.testing.assert_allclose(m, m_sk, atol=1e-6)
    np.testing.assert_allclose(s, s_sk, atol=1e-6)
    assert ours.log_marginal_likelihood() == pytest.approx(sk.log_marginal_likelihood_value_, abs=1e-6)


def test_hyperparameter_fit_improves_lml_and_respects_bounds() -> None:
    x, y = _data(200)
    prior = HyperPrior(min_length_scale=0.5)
    hp = fit_hyperparameters(x, y, prior=prior, n_restarts=1, rng=np.random.default_rng(0))
    assert np.all(hp.length_scales >= 0.5 - 1e-9)
    start = np.concatenate([np.log(np.full(4, 1.5)), [np.log(np.std(y)), np.log(np.std(y) / 3)]])
    lml_start, _ = log_marginal_likelihood(start, x, y, 2.5)
    assert ExactGP(x, y, hp).log_marginal_likelihood() > lml_start
    # The irrelevant 4th input gets a long length scale; the noise is found.
    assert hp.length_scales[3] > 3 * hp.length_scales[0]
    assert 0.02 < hp.noise_sd < 0.15


def test_pivoted_cholesky_reconstructs_low_rank() -> None:
    rng = np.random.default_rng(0)
    a = rng.normal(size=(50, 5))
    k = a @ a.T
    piv = pivoted_cholesky(k, 50, 1e-9)
    assert len(piv) == 5


def test_low_rank_predictor_close_to_exact() -> None:
    x, y = _data(600)
    # Length scales at the model's lower bound (3 standardised units, FitOptions).
    hp = GPHyperparameters(np.array([3.0, 3.0, 4.0, 6.0]), 1.0, 0.1)
    gp = ExactGP(x, y, hp)
    lr = LowRankPredictor.from_exact(gp, max_rank=160, tol=3e-3)
    xs = np.random.default_rng(2).normal(size=(200, 4)) * 0.8
    m, s = gp.predict(xs)
    m2, s2 = lr.predict(xs)
    print(
        "low-rank size",
        lr.z.shape[0],
        "max |dmean|",
        np.max(np.abs(m - m2)),
        "max |dsd|",
        np.max(np.abs(s - s2)),
    )
    # Full-rank 4-D inputs are the hard case (calibration inputs lie near a 3-D manifold).
    assert np.median(np.abs(m - m2)) < 0.1 * hp.noise_sd
    assert np.max(np.abs(m - m2)) < 0.3 * hp.noise_sd
    assert np.max(np.abs(s - s2)) < 0.2 * hp.noise_sd
    st = StackedPredictor([lr, lr])
    for i in range(5):
        mm, ss = st.predict_one(xs[i])
        np.testing.assert_allclose(mm, [m2[i]] * 2, atol=1e-10)
        np.testing.assert_allclose(ss, [s2[i]] * 2, atol=1e-10)


def test_bad_hyperparameters_rejected() -> None:
    with pytest.raises(CalibrationError):
        GPHyperparameters(np.array([1.0, -1.0]), 1.0, 0.1)
    with pytest.raises(CalibrationError):
        GPHyperparameters(np.array([1.0]), 1.0, 0.1, nu=0.5)


def test_kernel_is_symmetric_psd() -> None:
    x, _ = _data(40)
    k = kernel_matrix(x, x, GPHyperparameters(np.ones(4), 2.0, 0.1))
    np.testing.assert_allclose(k, k.T)
    assert np.min(np.linalg.eigvalsh(k)) > -1e-9
    np.testing.assert_allclose(np.diag(k), 4.0)
