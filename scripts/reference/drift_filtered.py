"""Reference values for the online (filtered) drift of the structural drift model, from
statsmodels' UnobservedComponents.

The series and the level model's parameters are those of drift_uc.py: the committed
tests/data/drift/uc_series.npy and statsmodels' maximum-likelihood fit recorded in
tests/data/drift/uc_llevel_ar1.json (`fit.params`). The trend model runs at the stated
parameters of that file's `lltrend_loglike`.

The filtered drift is the level state's filtered estimate E[level(t) | y(0..t)]
(`filtered_state[0]`) and its variance (`filtered_state_cov[0, 0]`) under statsmodels' default
initialisation: the level (and slope) approximate diffuse with variance 1e6, the AR state at
its stationary covariance, every mean 0. The trend model runs with `ssm.tolerance = 0` (no
switch to a frozen covariance; see drift_uc.py for why), the level model with the default.

Written to tests/data/drift/uc_filtered_level.json: for each model, every STRIDE-th sample
and the first FIRST samples (index k, value, variance).

Run: python3 scripts/reference/drift_filtered.py (statsmodels and numpy from PyPI; the
versions used are written into the output).
"""

import json
import pathlib

import numpy as np
import statsmodels
from statsmodels.tsa.statespace.structural import UnobservedComponents

STRIDE = 100
FIRST = 20
DATA = pathlib.Path(__file__).resolve().parents[2] / "tests/data/drift"


def filtered(model, params):
    res = model.filter(np.array(params))
    level = res.filtered_state[0]
    var = res.filtered_state_cov[0, 0]
    n = len(level)
    idx = sorted(set(range(FIRST)) | set(range(0, n, STRIDE)) | {n - 1})
    return {
        "param_names": list(model.param_names),
        "params": dict(zip(model.param_names, map(float, params))),
        "index": idx,
        "value_nm": [float(level[k]) for k in idx],
        "variance_nm2": [float(var[k]) for k in idx],
    }


def main():
    y = np.load(DATA / "uc_series.npy")
    ref = json.loads((DATA / "uc_llevel_ar1.json").read_text())

    level = UnobservedComponents(y, level="llevel", autoregressive=1, irregular=True)
    level_params = [ref["fit"]["params"][n] for n in level.param_names]

    trend = UnobservedComponents(y, level="lltrend", autoregressive=1, irregular=True)
    trend.ssm.tolerance = 0
    trend_params = [ref["lltrend_loglike"]["params"][n] for n in trend.param_names]

    result = {
        "generator": "scripts/reference/drift_filtered.py",
        "statsmodels": statsmodels.__version__,
        "numpy": np.__version__,
        "series": "uc_series.npy",
        "conventions": "filtered_state[0] and filtered_state_cov[0, 0] of "
        "UnobservedComponents(y, level=..., autoregressive=1, irregular=True) under the default "
        "initialisation (drift states approximate diffuse, variance 1e6; AR state stationary); "
        "variances in nm^2",
        "llevel": filtered(level, level_params),
        "lltrend": filtered(trend, trend_params),
    }
    (DATA / "uc_filtered_level.json").write_text(json.dumps(result, indent=1) + "\n")


if __name__ == "__main__":
    main()
