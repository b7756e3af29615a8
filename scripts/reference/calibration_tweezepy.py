"""Reference values for the Allan-variance fit of a trapped bead from tweezepy 1.2.7.

tweezepy (I. L. Morgan, O. A. Saleh, PLoS ONE 16, e0262028 (2021); GPL-3.0, used here only to
compute numbers) implements the maximum-likelihood fit of Lansdorp & Saleh, Rev. Sci.
Instrum. 83, 025115 (2012): the octave overlapping Allan variance, each point a gamma
variable of shape EDF/2, fitted with their eq. 17 (`expressions.SMMAV`, continuous
averaging, here without tracking error).

Trace: the real QPD trace already committed for the power-spectrum reference
(tests/data/calibration/reference_spectrum.npz, arr_0, volts, 78,125 Hz, 39,063 samples),
converted to nm with the displacement sensitivity pylake fitted to it
(tests/data/calibration/pylake_passive.json, Rd in um/V, times 1000).

Stored (tests/data/calibration/tweezepy_allan.json): tweezepy's octave taus, overlapping
Allan variances (nm^2) and Greenhall EDFs (`edf='real'`), and its `AV.mlefit` result at
k_B T = 1.380649e-23 J x 293.15 K (in pN nm): the drag `g` (pN s/nm), the stiffness `k`
(pN/nm), their standard errors and the log-likelihood. The optimiser's tolerances are
tightened (Nelder-Mead, xatol and fatol 1e-14, relative to a start at pylake's kappa and
drag) so that the stored optimum is the likelihood's to many digits. tweezepy's standard
errors are `sqrt(diag(2 H^-1))` with H the Hessian of the negative log-likelihood (its
`MLEfit`); both the errors and H^-1 are stored.

Run: python3 scripts/reference/calibration_tweezepy.py (tweezepy==1.2.7 from PyPI; the
versions used are written into the output).
"""

import json
import pathlib

import numpy as np
import scipy
import tweezepy
from tweezepy.smmcalibration import AV

DATA = pathlib.Path(__file__).resolve().parents[2] / "tests/data/calibration"
RATE_HZ = 78125.0
KT_PN_NM = 1.380649e-23 * 293.15 * 1e21


def main():
    volts = np.load(DATA / "reference_spectrum.npz")["arr_0"]
    pylake = json.loads((DATA / "pylake_passive.json").read_text())["results"]
    nm_per_v = pylake["Rd"]["value"] * 1e3
    trace = volts * nm_per_v
    av = AV(trace, RATE_HZ, taus="octave", mode="oavar", edf="real")
    # Drag in kg/s (N s/m) to pN s/nm: x 1e12 / 1e9 = 1e3.
    guess = [pylake["gamma_0"]["value"] * 1e3, pylake["kappa"]["value"]]
    av.mlefit(
        kT=KT_PN_NM,
        guess=guess,
        # AV.mlefit splats its minimizer_kwargs into MLEfit's keywords, whose own
        # minimizer_kwargs go to scipy.optimize.minimize.
        minimizer_kwargs={"minimizer_kwargs": {"options": {
            "xatol": 1e-14, "fatol": 1e-14, "maxiter": 40000, "maxfev": 80000}}},
    )
    results = av.results
    inv_hessian = (av.cov / 2.0).tolist()
    out = {
        "generator": "scripts/reference/calibration_tweezepy.py",
        "tweezepy": tweezepy.__version__ if hasattr(tweezepy, "__version__") else "1.2.7",
        "numpy": np.__version__,
        "scipy": scipy.__version__,
        "trace": "reference_spectrum.npz (arr_0, volts) x pylake's Rd",
        "nm_per_v": nm_per_v,
        "rate_hz": RATE_HZ,
        "kt_pn_nm": KT_PN_NM,
        "taus_s": av.data_init["x"].tolist(),
        "allan_variance_nm2": av.data_init["y"].tolist(),
        "edf": (2.0 * av.data_init["shape"]).tolist(),
        "fit": {
            "converged": bool(av.success),
            "g_pn_s_per_nm": float(results["g"]),
            "g_error": float(results["g_error"]),
            "k_pn_per_nm": float(results["k"]),
            "k_error": float(results["k_error"]),
            "loglikelihood": float(av.loglikelihood),
            "inverse_hessian_g_k": inv_hessian,
        },
    }
    (DATA / "tweezepy_allan.json").write_text(json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    main()
