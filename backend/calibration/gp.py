"""Gaussian-process regression as paper 000 uses it, plus a fast low-rank predictor.

Paper 000 sec. III: "The GP model selected for the system was run with settings (1) Linear
Mean, (2) Matérn covariance, (3) Gaussian Likelihood and (4) Exact Inference method";
"the training method retrieves the optimal intrinsic constant hyperparameters". Sec. II-A
gives the predictive equations

    E(f*) = mu(x*) + K*^T K^-1 (f - mu(x)),    sigma*^2 = K** - K*^T K^-1 K*

and "we trained 3 independent regressors, one for each 3D coordinate".

This module is the zero-mean GP on one output (the parametric mean is handled by the
caller, ``backend.calibration.model``, which fits it first and gives the GP the residual):

* covariance: Matérn nu = 5/2 (or 3/2) with one length scale per input (ARD), amplitude
  s^2, plus Gaussian noise sigma_n^2 on the diagonal (the Gaussian likelihood);
* exact inference: Cholesky of K + sigma_n^2 I (Rasmussen & Williams, Alg. 2.1);
* hyperparameters maximise the log marginal likelihood (R&W eq. 2.30)
  log p(y|X) = -1/2 y^T K^-1 y - 1/2 log|K| - n/2 log 2 pi, with its analytic gradient
  (R&W eq. 5.9) 1/2 tr((alpha alpha^T - K^-1) dK/dtheta), by scipy's L-BFGS-B in log
  space, optionally plus a log-normal prior on the length scales (MAP);
* the predictive sd includes the noise term (as scikit-learn's with a WhiteKernel): it is
  the sd of a new *measurement*, which is what a new eye sample's target error is.

``LowRankPredictor`` approximates the exact posterior through m inducing points chosen
by a pivoted Cholesky of the kernel matrix over the training inputs and points covering
the input domain (a Nystrom projection of the cross-covariance): with m << n points the
per-sample cost is O(m^2) instead of the exact variance's O(n^2). The pivoting stops
when the Nystrom residual variance at every candidate is below ``tol`` times the noise
variance; the difference from the exact posterior is checked in the tests and reported
by the benchmark.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg as sla
from numpy.typing import NDArray
from scipy.optimize import minimize

from backend.errors import CalibrationError

FloatArray = NDArray[np.float64]

log = logging.getLogger(__name__)

_LOG_2PI = math.log(2.0 * math.pi)


@dataclass(frozen=True, eq=False)
class GPHyperparameters:
    """Matérn ARD hyperparameters of one output: k(x, x') = amplitude_sd^2 m_nu(r) + noise."""

    length_scales: FloatArray  # (d,) in input units
    amplitude_sd: float
    noise_sd: float
    nu: float = 2.5

    def __post_init__(self) -> None:
        if self.nu not in (1.5, 2.5):
            raise CalibrationError(f"nu must be 1.5 or 2.5, got {self.nu}")
        ls = np.asarray(self.length_scales, dtype=np.float64)
        if ls.ndim != 1 or not np.all(ls > 0) or not self.amplitude_sd > 0 or not self.noise_sd > 0:
            raise CalibrationError("length scales, amplitude and noise must be positive")
        object.__setattr__(self, "length_scales", ls)

    def to_dict(self) -> dict[str, object]:
        return {
            "length_scales": [float(v) for v in self.length_scales],
            "amplitude_sd": self.amplitude_sd,
            "noise_sd": self.noise_sd,
            "nu": self.nu,
        }

    @staticmethod
    def from_dict(d: dict[str, object]) -> GPHyperparameters:
        return GPHyperparameters(
            np.asarray(d["length_scales"], dtype=np.float64),
            float(d["amplitude_sd"]),  # type: ignore[arg-type]
            float(d["noise_sd"]),  # type: ignore[arg-type]
            float(d["nu"]),  # type: ignore[arg-type]
        )


def _scaled_sqdist(x1: FloatArray, x2: FloatArray, length_scales: FloatArray) -> FloatArray:
    a = x1 / length_scales
    b = x2 / length_scales
    d2 = np.sum(a * a, axis=1)[:, None] + np.sum(b * b, axis=1)[None, :] - 2.0 * (a @ b.T)
    return np.maximum(d2, 0.0)


def matern(r: FloatArray, nu: float) -> FloatArray:
    """Unit-amplitude Matérn correlation of the scaled distance r (R&W eq. 4.17)."""
    if nu == 2.5:
        s = math.sqrt(5.0) * r
        return (1.0 + s + s * s / 3.0) * np.exp(-s)
    s = math.sqrt(3.0) * r
    return (1.0 + s) * np.exp(-s)


def kernel_matrix(x1: FloatArray, x2: FloatArray, hp: GPHyperparameters) -> FloatArray:
    """Noise-free covariance amplitude^2 * Matérn_nu(r) between the rows of x1 and x2."""
    r = np.sqrt(_scaled_sqdist(x1, x2, hp.length_scales))
    return hp.amplitude_sd**2 * matern(r, hp.nu)


@dataclass(frozen=True, slots=True)
class HyperPrior:
    """Bounds and an optional log-normal prior on the length scales (input units).

    The bounds stop the optimiser from interpolating only along the calibration path
    (length scales far below the spacing between the trajectory's passes): off the path
    such a GP falls back to its mean and does worse than a polynomial (STACK-NOTES).
    """

    min_length_scale: FloatArray | float = 0.3
    max_length_scale: FloatArray | float = 100.0
    log_length_scale_mean: FloatArray | float | None = None  # prior centre, log of input units
    log_length_scale_sd: float = 1.0
    min_noise_ratio: float = 1e-3  # noise sd / output sd
    max_noise_ratio: float = 2.0
    min_amplitude_ratio: float = 1e-3  # amplitude / output sd
    max_amplitude_ratio: float = 30.0

    @staticmethod
    def for_residual(min_length_scale: float, max_length_scale: float = 100.0) -> HyperPrior:
        """Bounds for a GP on the residual of a parametric mean: the mean carries the
        trends, so the GP's prior sd stays within 1.5x the residual's sd and its noise at
        least 0.2x (a GP whose amplitude dwarfs its noise models trends by delicate
        cancellations: it extrapolates wildly off the path and no low-rank form follows it)."""
        return HyperPrior(
            min_length_scale=min_length_scale,
            max_length_scale=max_length_scale,
            min_noise_ratio=0.2,
            max_amplitude_ratio=1.5,
        )


def _unpack(theta: FloatArray, d: int, nu: float) -> GPHyperparameters:
    return GPHyperparameters(np.exp(theta[:d]), float(np.exp(theta[d])), float(np.exp(theta[d + 1])), nu)


def log_marginal_likelihood(
    theta: FloatArray, x: FloatArray, y: FloatArray, nu: float, prior: HyperPrior | None = None
) -> tuple[float, FloatArray]:
    """Log marginal likelihood (+ log prior) and its gradient in theta = log(ls..., amp, noise)."""
    n, d = x.shape
    ls = np.exp(theta[:d])
    amp2 = math.exp(2.0 * theta[d])
    noise2 = math.exp(2.0 * theta[d + 1])
    a = x / ls
    sq = np.maximum(np.sum(a * a, axis=1)[:, None] + np.sum(a * a, axis=1)[None, :] - 2.0 * (a @ a.T), 0.0)
    r = np.sqrt(sq)
    if nu == 2.5:
        s = math.sqrt(5.0) * r
        e = np.exp(-s)
        kf = amp2 * (1.0 + s + s * s / 3.0) * e
        gfac = amp2 * (5.0 / 3.0) * (1.0 + s) * e  # dk/dlog(l_d) = gfac * D_d
    else:
        s = math.sqrt(3.0) * r
        e = np.exp(-s)
        kf = amp2 * (1.0 + s) * e
        gfac = amp2 * 3.0 * e
    k = kf.copy()
    k[np.diag_indices_from(k)] += noise2
    try:
        chol = sla.cholesky(k, lower=True, check_finite=False)
    except np.linalg.LinAlgError:
        return -1e25, np.zeros_like(theta)
    alpha = sla.cho_solve((chol, True), y, check_finite=False)
    lml = -0.5 * float(y @ alpha) - float(np.sum(np.log(np.diag(chol)))) - 0.5 * n * _LOG_2PI
    # K^-1 from the Cholesky factor (LAPACK potri: a third of a general solve's flops).
    kinv, info = sla.lapack.dpotri(chol, lower=1)
    if info != 0:
        return -1e25, np.zeros_like(theta)
    kinv = np.tril(kinv) + np.tril(kinv, -1).T
    w = np.outer(alpha, alpha) - kinv
    grad = np.empty_like(theta)
    wg = w * gfac
    # sum_ij Wg_ij (a_id - a_jd)^2 = 2 sum_i a_id^2 (Wg 1)_i - 2 a_d^T Wg a_d  (Wg symmetric)
    wa = wg @ a
    rows = wg.sum(axis=1)
    grad[:d] = 0.5 * (2.0 * (rows @ (a * a)) - 2.0 * np.sum(a * wa, axis=0))
    grad[d] = float(np.sum(w * kf))  # 0.5 * tr(W * 2 Kf)
    grad[d + 1] = float(np.trace(w)) * noise2  # 0.5 * tr(W * 2 sigma^2 I)
    if prior is not None and prior.log_length_scale_mean is not None:
        mu = np.broadcast_to(np.asarray(prior.log_length_scale_mean, dtype=np.float64), (d,))
        z = (theta[:d] - mu) / prior.log_length_scale_sd
        lml -= 0.5 * float(z @ z)
        grad[:d] -= z / prior.log_length_scale_sd
    return lml, grad


def fit_hyperparameters(
    x: FloatArray,
    y: FloatArray,
    *,
    nu: float = 2.5,
    prior: HyperPrior = HyperPrior(),
    init_length_scales: FloatArray | None = None,
    n_restarts: int = 1,
    rng: np.random.Generator | None = None,
    max_iter: int = 80,
) -> GPHyperparameters:
    """Maximise the log marginal likelihood (+ prior) over the hyperparameters by L-BFGS-B.

    Starts from ``init_length_scales`` (default: 1.5 per input, for standardised inputs),
    amplitude = output sd, noise = output sd / 3, plus ``n_restarts`` random starts.
    """
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    n, d = x.shape
    if y.shape != (n,):
        raise CalibrationError(f"y must have shape ({n},), got {y.shape}")
    if n < 5:
        raise CalibrationError(f"need at least 5 points to fit GP hyperparameters, got {n}")
    sd = float(np.std(y))
    if not sd > 0:
        sd = 1e-6
    lo = np.concatenate(
        [
            np.log(np.broadcast_to(np.asarray(prior.min_length_scale, dtype=np.float64), (d,))),
            [math.log(prior.min_amplitude_ratio * sd), math.log(prior.min_noise_ratio * sd)],
        ]
    )
    hi = np.concatenate(
        [
            np.log(np.broadcast_to(np.asarray(prior.max_length_scale, dtype=np.float64), (d,))),
            [math.log(prior.max_amplitude_ratio * sd), math.log(prior.max_noise_ratio * sd)],
        ]
    )
    ls0 = np.full(d, 1.5) if init_length_scales is None else np.asarray(init_length_scales, dtype=np.float64)
    starts = [np.concatenate([np.log(ls0), [math.log(sd), math.log(sd / 3.0)]])]
    gen = rng if rng is not None else np.random.default_rng(0)
    for _ in range(n_restarts):
        starts.append(lo + gen.random(d + 2) * (hi - lo))
    best: tuple[float, FloatArray] | None = None

    def objective(theta: FloatArray) -> tuple[float, FloatArray]:
        v, g = log_marginal_likelihood(theta, x, y, nu, prior)
        return -v, -g

    for th0 in starts:
        th0 = np.clip(th0, lo, hi)
        res = minimize(
            objective,
            th0,
            jac=True,
            method="L-BFGS-B",
            bounds=list(zip(lo, hi, strict=True)),
            options={"maxiter": max_iter},
        )
        if best is None or res.fun < best[0]:
            best = (float(res.fun), res.x)
    assert best is not None
    hp = _unpack(best[1], d, nu)
    log.debug(
        "GP hyperparameters: ls %s amp %.4g noise %.4g (-lml %.4g)",
        hp.length_scales,
        hp.amplitude_sd,
        hp.noise_sd,
        best[0],
    )
    return hp


@dataclass(frozen=True, eq=False)
class ExactGP:
    """Exact zero-mean GP posterior on training data (x (n, d), y (n,))."""

    x: FloatArray
    y: FloatArray
    hp: GPHyperparameters
    chol: FloatArray = field(init=False, repr=False)
    alpha: FloatArray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        x = np.ascontiguousarray(self.x, dtype=np.float64)
        y = np.ascontiguousarray(self.y, dtype=np.float64)
        k = kernel_matrix(x, x, self.hp)
        k[np.diag_indices_from(k)] += self.hp.noise_sd**2
        try:
            chol = sla.cholesky(k, lower=True, check_finite=False)
        except np.linalg.LinAlgError as exc:
            raise CalibrationError(
                "the GP covariance is not positive definite; refit the hyperparameters"
            ) from exc
        object.__setattr__(self, "x", x)
        object.__setattr__(self, "y", y)
        object.__setattr__(self, "chol", chol)
        object.__setattr__(self, "alpha", sla.cho_solve((chol, True), y, check_finite=False))

    def log_marginal_likelihood(self) -> float:
        n = self.y.shape[0]
        return (
            -0.5 * float(self.y @ self.alpha) - float(np.sum(np.log(np.diag(self.chol)))) - 0.5 * n * _LOG_2PI
        )

    def predict_mean(self, xs: FloatArray, chunk: int = 8192) -> FloatArray:
        """Posterior mean only (O(n) per row)."""
        xs = np.atleast_2d(np.asarray(xs, dtype=np.float64))
        out = np.empty(xs.shape[0])
        for a in range(0, xs.shape[0], chunk):
            out[a : a + chunk] = kernel_matrix(xs[a : a + chunk], self.x, self.hp) @ self.alpha
        return out

    def predict(self, xs: FloatArray, chunk: int = 4096) -> tuple[FloatArray, FloatArray]:
        """Mean and sd (noise included) at the rows of ``xs``; R&W Alg. 2.1."""
        xs = np.atleast_2d(np.asarray(xs, dtype=np.float64))
        mean = np.empty(xs.shape[0])
        var = np.empty(xs.shape[0])
        prior_var = self.hp.amplitude_sd**2 + self.hp.noise_sd**2
        for a in range(0, xs.shape[0], chunk):
            ks = kernel_matrix(xs[a : a + chunk], self.x, self.hp)
            mean[a : a + chunk] = ks @ self.alpha
            v = sla.solve_triangular(self.chol, ks.T, lower=True, check_finite=False)
            var[a : a + chunk] = prior_var - np.sum(v * v, axis=0)
        return mean, np.sqrt(np.maximum(var, 0.0))


def pivoted_cholesky(k: FloatArray, max_rank: int, tol: float) -> NDArray[np.intp]:
    """Pivot indices of a greedy pivoted Cholesky of the PSD matrix ``k``: stops when the
    largest residual diagonal entry is <= ``tol`` or after ``max_rank`` pivots."""
    n = k.shape[0]
    diag = np.diag(k).astype(np.float64).copy()
    rows = np.zeros((min(max_rank, n), n))
    piv: list[int] = []
    for j in range(min(max_rank, n)):
        i = int(np.argmax(diag))
        if diag[i] <= tol:
            break
        piv.append(i)
        row = k[i] - rows[:j, i] @ rows[:j]
        row /= math.sqrt(diag[i])
        rows[j] = row
        diag -= row * row
        diag[i] = 0.0
    return np.array(piv, dtype=np.intp)


@dataclass(frozen=True, eq=False)
class LowRankPredictor:
    """Low-rank form of an exact GP posterior on m inducing points z (m, d):

        mean(x) = k_m(x) . w,   var(x) = s^2 + sigma_n^2 - k_m(x)^T Q k_m(x),

    with the Nystrom projection k(x, X) ~ k_m(x) K_mm^-1 K_mX of the cross-covariance
    (w = K_mm^-1 K_mX alpha, Q = K_mm^-1 K_mX K^-1 K_Xm K_mm^-1): an approximation of the
    *exact* posterior (not of a different, sparse model), exact wherever the Nystrom
    residual vanishes. The inducing points are chosen by pivoted Cholesky over the
    training inputs *and* ``cover`` points spread over the input domain, so the
    projection holds off the calibration path too. ``max_residual_var`` is the largest
    Nystrom residual over the candidates (the prior variance the inducing points miss).
    """

    z: FloatArray
    w: FloatArray
    q: FloatArray
    hp: GPHyperparameters
    max_residual_var: float

    @staticmethod
    def from_exact(
        gp: ExactGP, max_rank: int = 256, tol: float = 1e-3, cover: FloatArray | None = None
    ) -> LowRankPredictor:
        """Inducing points by pivoted Cholesky of the noise-free kernel over the training
        inputs and ``cover`` (to ``tol`` * noise variance, at most ``max_rank``)."""
        hp = gp.hp
        cand = gp.x if cover is None else np.vstack([gp.x, np.asarray(cover, dtype=np.float64)])
        kc = kernel_matrix(cand, cand, hp)
        piv = pivoted_cholesky(kc, max_rank, tol * hp.noise_sd**2)
        z = cand[piv]
        m = len(piv)
        kmm = kc[np.ix_(piv, piv)] + (1e-10 * hp.amplitude_sd**2 * max(m, 1)) * np.eye(m)
        kmx = kernel_matrix(z, gp.x, hp)
        lm = sla.cholesky(kmm, lower=True, check_finite=False)
        a = sla.cho_solve((lm, True), kmx, check_finite=False)  # K_mm^-1 K_mX (m, n)
        w = a @ gp.alpha
        # Q = A K^-1 A^T = V^T V with V = L^-1 A^T: one triangular solve, half a cho_solve.
        v_a = sla.solve_triangular(gp.chol, a.T, lower=True, check_finite=False)  # (n, m)
        q = v_a.T @ v_a
        # Nystrom residual on the candidates: diag(K) - diag(K_cm K_mm^-1 K_mc).
        kcm = kc[:, piv]
        v = sla.solve_triangular(lm, kcm.T, lower=True, check_finite=False)
        resid = float(np.max(hp.amplitude_sd**2 - np.sum(v * v, axis=0))) if m else hp.amplitude_sd**2
        return LowRankPredictor(z, w, q, hp, max(resid, 0.0))

    def predict(self, xs: FloatArray) -> tuple[FloatArray, FloatArray]:
        xs = np.atleast_2d(np.asarray(xs, dtype=np.float64))
        ks = kernel_matrix(xs, self.z, self.hp)
        mean = ks @ self.w
        var = self.hp.amplitude_sd**2 + self.hp.noise_sd**2 - np.sum((ks @ self.q) * ks, axis=1)
        return mean, np.sqrt(np.maximum(var, 0.0))


def cover_points(x: FloatArray, n: int = 512, margin: float = 0.1, seed: int = 0) -> FloatArray:
    """``n`` points spread uniformly over the bounding box of ``x`` widened by ``margin``
    of its size per side (a fixed seed: a reloaded model rebuilds the same predictor)."""
    lo = x.min(axis=0)
    hi = x.max(axis=0)
    pad = margin * (hi - lo)
    u = np.random.default_rng(seed).random((n, x.shape[1]))
    return lo - pad + u * (hi - lo + 2 * pad)


class StackedPredictor:
    """Several outputs' predictors evaluated together for one input (the live path).

    The mean is the *exact* posterior mean k(x, X) alpha (O(n) per output: a few tens of
    microseconds for n = 1500, so live and batch predictions agree to rounding); the
    variance comes from the ``LowRankPredictor`` s (O(m^2)), whose inducing sets are padded
    to a common size (padding rows get zero weight).
    """

    def __init__(self, predictors: list[LowRankPredictor], exact: list[ExactGP] | None = None) -> None:
        if not predictors:
            raise CalibrationError("need at least one predictor")
        nu = {p.hp.nu for p in predictors}
        if len(nu) != 1:
            raise CalibrationError("all outputs must share nu")
        self.nu = nu.pop()
        m = max(1, max(p.z.shape[0] for p in predictors))
        k = len(predictors)
        d = predictors[0].hp.length_scales.shape[0]
        self.z_scaled = np.zeros((k, m, d))
        self.w = np.zeros((k, m))
        self.q = np.zeros((k, m, m))
        self.inv_ls = np.zeros((k, 1, d))
        self.amp2 = np.zeros((k, 1))
        self.prior_var = np.zeros(k)
        for i, p in enumerate(predictors):
            mi = p.z.shape[0]
            inv = 1.0 / p.hp.length_scales
            self.inv_ls[i, 0] = inv
            self.z_scaled[i, :mi] = p.z * inv
            self.w[i, :mi] = p.w
            self.q[i, :mi, :mi] = p.q
            self.amp2[i, 0] = p.hp.amplitude_sd**2
            self.prior_var[i] = p.hp.amplitude_sd**2 + p.hp.noise_sd**2
        self.x_scaled: FloatArray | None = None
        self.alpha: FloatArray | None = None
        if exact is not None:
            if len(exact) != k or any(e.x.shape != exact[0].x.shape for e in exact):
                raise CalibrationError("exact GPs must match the predictors and share the training inputs")
            self.x_scaled = np.stack([e.x / e.hp.length_scales for e in exact])  # (k, n, d)
            self.alpha = np.stack([e.alpha for e in exact])  # (k, n)
        self._c = math.sqrt(5.0) if self.nu == 2.5 else math.sqrt(3.0)

        # |x - z|^2 = |x|^2 + |z|^2 - 2 x.z per output, with z pre-scaled: one batched matvec.
        self.z_sq = np.einsum("kmd,kmd->km", self.z_scaled, self.z_scaled)
        self.z_scaled_t = np.ascontiguousarray(np.transpose(self.z_scaled, (0, 2, 1)))  # (k, d, m)

    def _k(self, diff: FloatArray) -> FloatArray:
        s = self._c * np.sqrt(np.einsum("kmd,kmd->km", diff, diff))
        if self.nu == 2.5:
            return self.amp2 * (1.0 + s + s * s * (1.0 / 3.0)) * np.exp(-s)
        return self.amp2 * (1.0 + s) * np.exp(-s)

    def predict_one(self, x: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Mean (k,) and sd (k,) for one input x (d,)."""
        xs = x * self.inv_ls  # (k, 1, d)
        if self.x_scaled is not None and self.alpha is not None:
            mean = np.einsum("kn,kn->k", self._k(xs - self.x_scaled), self.alpha)
            kv = self._k(xs - self.z_scaled)
        else:
            d2 = np.matmul(xs, self.z_scaled_t)[:, 0, :]  # (k, m)
            d2 *= -2.0
            d2 += self.z_sq
            d2 += np.einsum("kod,kod->k", xs, xs)[:, None]
            np.maximum(d2, 0.0, out=d2)
            s = np.sqrt(d2)
            s *= self._c
            if self.nu == 2.5:
                kv = self.amp2 * (1.0 + s + s * s * (1.0 / 3.0)) * np.exp(-s)
            else:
                kv = self.amp2 * (1.0 + s) * np.exp(-s)
            mean = np.einsum("km,km->k", kv, self.w)
        qk = np.matmul(self.q, kv[:, :, None])[:, :, 0]
        var = self.prior_var - np.einsum("km,km->k", kv, qk)
        return mean, np.sqrt(np.maximum(var, 0.0))
