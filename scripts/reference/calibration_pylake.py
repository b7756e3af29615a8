"""Reference values for trap calibration from pylake 1.8.0 on the QPD trace it ships.

pylake's wheel carries a real quadrant-photodiode voltage trace
(`lumicks/pylake/force_calibration/tests/data/reference_spectrum.npz`, array `arr_0`,
Apache-2.0, copyright LUMICKS B.V.). This script copies it to
tests/data/calibration/reference_spectrum.npz and writes
tests/data/calibration/pylake_passive.json with pylake's passive power-spectrum calibration
of it under the settings of pylake's own reference test:
78,125 Hz, bead diameter 4.4 um, 20 C, viscosity 1.002 mPa s, 100 points per block, fit
range 100-23,000 Hz, diode filter fitted, no bias correction, hydrodynamically simple model
(aliased Lorentzian times the diode filter g(f) = alpha^2 + (1 - alpha^2)/(1 + (f/f_diode)^2)),
no distance to the surface.

Stored: every entry of pylake's CalibrationResults (value and unit), and the blocked
spectrum pylake fitted (frequencies in Hz, power in V^2/Hz, points per block), so the
blocking can be checked apart from the fit.

Run: python3 scripts/reference/calibration_pylake.py (lumicks.pylake==1.8.0 from PyPI; the
versions used are written into the output).
"""

import json
import os
import pathlib
import shutil

import lumicks.pylake as lk
import numpy as np
from lumicks.pylake.force_calibration import power_spectrum_calibration as psc
from lumicks.pylake.force_calibration.calibration_models import PassiveCalibrationModel

OUT = pathlib.Path(__file__).resolve().parents[2] / "tests/data/calibration"
SETTINGS = {
    "sample_rate_hz": 78125.0,
    "bead_diameter_um": 4.4,
    "temperature_c": 20.0,
    "viscosity_pa_s": 0.001002,
    "num_points_per_block": 100,
    "fit_range_hz": [100.0, 23000.0],
    "bias_correction": False,
    "diode": "fitted",
    "hydrodynamically_correct": False,
}


def main():
    source = pathlib.Path(os.path.dirname(psc.__file__)) / "tests/data/reference_spectrum.npz"
    OUT.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(source, OUT / "reference_spectrum.npz")
    volts = np.load(source)["arr_0"]

    model = PassiveCalibrationModel(
        SETTINGS["bead_diameter_um"],
        temperature=SETTINGS["temperature_c"],
        viscosity=SETTINGS["viscosity_pa_s"],
    )
    spectrum = psc.calculate_power_spectrum(
        volts,
        sample_rate=SETTINGS["sample_rate_hz"],
        num_points_per_block=SETTINGS["num_points_per_block"],
        fit_range=tuple(SETTINGS["fit_range_hz"]),
    )
    fit = psc.fit_power_spectrum(power_spectrum=spectrum, model=model, bias_correction=False)

    results = {}
    for name, entry in fit.results.items():
        value = entry.value
        results[name] = {
            "value": value if isinstance(value, str) else float(value),
            "unit": entry.unit,
        }
    (OUT / "pylake_passive.json").write_text(json.dumps({
        "generator": "scripts/reference/calibration_pylake.py",
        "pylake": lk.__version__,
        "numpy": np.__version__,
        "trace": "reference_spectrum.npz (arr_0, volts)",
        "samples": int(volts.size),
        "settings": SETTINGS,
        "results": results,
        "blocked_spectrum": {
            "frequency_hz": spectrum.frequency.tolist(),
            "power_v2_per_hz": spectrum.power.tolist(),
            "num_points_per_block": int(spectrum.num_points_per_block),
        },
    }, indent=1) + "\n")


if __name__ == "__main__":
    main()
