"""Reference values for the structural drift model from statsmodels' UnobservedComponents.

The model y(t) = b(t) + d(t) + e(t): a bead b as AR(1), a drift d as a random walk (local
level) or a local linear trend, and white detector noise e. statsmodels' parametrisation:
UnobservedComponents(y, level='llevel' | 'lltrend', autoregressive=1, irregular=True), with
parameters in statsmodels' order (sigma2.irregular, sigma2.level[, sigma2.trend], sigma2.ar,
ar.L1).

The series: 1e5 samples at 100 kHz of an AR(1) bead with corner frequency 500 Hz
(phi = exp(-2 pi 500 / 1e5)) and 14 nm standard deviation, a random-walk drift of
diffusion 10 nm^2/s (1e-4 nm^2 per sample) from 0 nm, and 1 nm white noise, drawn from
numpy's PCG64 (default_rng(SEED)); stored as tests/data/drift/uc_series.npy (float64), so the
Rust test needs neither numpy nor this generator.

Written to tests/data/drift/uc_llevel_ar1.json:
- `truth`: the generating parameters;
- `loglike_at_truth`: the log-likelihood at them, under statsmodels' default initialisation
  (approximate diffuse, variance 1e6, for the level and trend states, the stationary
  covariance for the AR state; the first `loglikelihood_burn` observations, one per diffuse
  state, left out of the sum) and under the exact diffuse initialisation
  (use_exact_diffuse=True);
- `fit`: statsmodels' maximum-likelihood fit from its start parameters (L-BFGS, default
  initialisation): parameters, standard errors from the numerical Hessian (cov_type='approx'),
  the log-likelihood at the maximum, and the optimiser's convergence flag;
- `smoothed_level`: the smoothed drift state at the fitted parameters, every STRIDE-th
  sample (index k, value), and its smoothed variance at those samples;
- `lltrend_loglike`: the local-linear-trend model's log-likelihood at stated parameters
  (default initialisation), a check of the trend states' likelihood without a fit; beside it
  the same with statsmodels' switch to a frozen covariance turned off (`ssm.tolerance = 0`)
  under the default (`loglike_full_recursion`) and the exact diffuse initialisation
  (`exact_diffuse_full_recursion`). The switch fires when the covariance changes by less than
  an absolute 1e-19 between samples, which the slope's variance (near 1e-10 nm^2, shrinking
  slowly) does long before it has converged; the default value is then off by about 2.5e-8
  relative. The full-recursion values are the exact Kalman filter's.
- `drift_free`: the drift-free models of the likelihood-ratio test, the level (and slope) as
  constants with an exact diffuse prior: UnobservedComponents(y, level='dconstant' |
  'dtrend', autoregressive=1, irregular=True, use_exact_diffuse=True); the log-likelihood at
  the truth's bead and noise parameters for both, and the 'dconstant' model's
  maximum-likelihood fit (L-BFGS).

Run: python3 scripts/reference/drift_uc.py (statsmodels and numpy from PyPI; the versions used
are written into the output).
"""

import json
import pathlib

import numpy as np
import statsmodels
from statsmodels.tsa.statespace.structural import UnobservedComponents

SEED = 2014
N = 100_000
RATE_HZ = 100_000.0
FC_HZ = 500.0
BEAD_SD_NM = 14.0
DRIFT_VAR_PER_SAMPLE = 1e-4
NOISE_SD_NM = 1.0
STRIDE = 100
OUT = pathlib.Path(__file__).resolve().parents[2] / "tests/data/drift"


def simulate():
    rng = np.random.default_rng(SEED)
    phi = float(np.exp(-2 * np.pi * FC_HZ / RATE_HZ))
    sigma2_ar = BEAD_SD_NM**2 * (1 - phi**2)
    bead = np.empty(N)
    bead[0] = rng.standard_normal() * BEAD_SD_NM
    shocks = rng.standard_normal(N) * np.sqrt(sigma2_ar)
    for k in range(1, N):
        bead[k] = phi * bead[k - 1] + shocks[k]
    drift = np.cumsum(rng.standard_normal(N) * np.sqrt(DRIFT_VAR_PER_SAMPLE))
    noise = rng.standard_normal(N) * NOISE_SD_NM
    truth = {
        "sigma2.irregular": NOISE_SD_NM**2,
        "sigma2.level": DRIFT_VAR_PER_SAMPLE,
        "sigma2.ar": sigma2_ar,
        "ar.L1": phi,
    }
    return bead + drift + noise, truth


def main():
    y, truth = simulate()
    OUT.mkdir(parents=True, exist_ok=True)
    np.save(OUT / "uc_series.npy", y)

    model = UnobservedComponents(y, level="llevel", autoregressive=1, irregular=True)
    names = list(model.param_names)
    truth_vec = np.array([truth[n] for n in names])
    exact = UnobservedComponents(y, level="llevel", autoregressive=1, irregular=True, use_exact_diffuse=True)

    fit = model.fit(method="lbfgs", maxiter=500, disp=False, cov_type="approx")
    smoothed = model.smooth(fit.params)
    level = smoothed.smoothed_state[0]
    level_var = smoothed.smoothed_state_cov[0, 0]
    idx = list(range(0, N, STRIDE)) + [N - 1]

    trend = UnobservedComponents(y, level="lltrend", autoregressive=1, irregular=True)
    trend_params = dict(truth)
    trend_params["sigma2.trend"] = 1e-10
    trend_vec = np.array([trend_params[n] for n in trend.param_names])
    trend_default_ll = float(trend.loglike(trend_vec))
    trend.ssm.tolerance = 0
    trend_exact = UnobservedComponents(
        y, level="lltrend", autoregressive=1, irregular=True, use_exact_diffuse=True
    )
    trend_exact.ssm.tolerance = 0

    free_params = [truth["sigma2.irregular"], truth["sigma2.ar"], truth["ar.L1"]]
    drift_free = {}
    for spec in ("dconstant", "dtrend"):
        free = UnobservedComponents(
            y, level=spec, autoregressive=1, irregular=True, use_exact_diffuse=True
        )
        entry = {
            "param_names": list(free.param_names),
            "loglike_at_truth": float(free.loglike(np.array(free_params))),
        }
        if spec == "dconstant":
            free_fit = free.fit(method="lbfgs", maxiter=500, disp=False, cov_type="approx")
            entry["fit"] = {
                "params": dict(zip(free.param_names, map(float, free_fit.params))),
                "loglike": float(free_fit.llf),
                "converged": bool(free_fit.mle_retvals.get("converged", False)),
            }
        drift_free[spec] = entry

    result = {
        "generator": "scripts/reference/drift_uc.py",
        "statsmodels": statsmodels.__version__,
        "numpy": np.__version__,
        "seed": SEED,
        "series": "uc_series.npy",
        "rate_hz": RATE_HZ,
        "conventions": "UnobservedComponents(y, level='llevel', autoregressive=1, irregular=True); "
        "default initialisation: level approximate diffuse (variance 1e6), AR state stationary, "
        "loglikelihood_burn = number of diffuse states (1 for llevel, 2 for lltrend); exact: "
        "use_exact_diffuse=True; variances per sample in nm^2; standard errors from the numerical "
        "Hessian (cov_type='approx')",
        "param_names": names,
        "truth": truth,
        "loglike_at_truth": {
            "approximate_diffuse": float(model.loglike(truth_vec)),
            "exact_diffuse": float(exact.loglike(truth_vec)),
            "loglikelihood_burn": int(model.loglikelihood_burn),
        },
        "fit": {
            "params": dict(zip(names, map(float, fit.params))),
            "bse": dict(zip(names, map(float, fit.bse))),
            "loglike": float(fit.llf),
            "converged": bool(fit.mle_retvals.get("converged", False)),
            "start_params": dict(zip(names, map(float, model.start_params))),
        },
        "smoothed_level": {
            "index": idx,
            "value_nm": [float(level[k]) for k in idx],
            "variance_nm2": [float(level_var[k]) for k in idx],
        },
        "lltrend_loglike": {
            "param_names": list(trend.param_names),
            "params": dict(zip(trend.param_names, map(float, trend_vec))),
            "loglike": trend_default_ll,
            "loglikelihood_burn": int(trend.loglikelihood_burn),
            "loglike_full_recursion": float(trend.loglike(trend_vec)),
            "exact_diffuse_full_recursion": float(trend_exact.loglike(trend_vec)),
        },
        "drift_free": drift_free,
    }
    (OUT / "uc_llevel_ar1.json").write_text(json.dumps(result, indent=1) + "\n")


if __name__ == "__main__":
    main()
