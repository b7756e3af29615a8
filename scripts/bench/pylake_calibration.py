"""Times pylake 1.8.0's passive calibration on the trace of `cargo bench --bench calibration`.

Run the bench with DRIFTLAB_CALIBRATION_TRACE_OUT=FILE (raw little-endian f64 volts, 1e7
samples at 78,125 Hz), then `python3 scripts/bench/pylake_calibration.py FILE` with
lumicks.pylake==1.8.0 installed. Settings as the bench's plain model: 4.4 um bead, 20 C,
water (pylake's default viscosity at 20 C), 100 points per block, 100-23,000 Hz, diode
fitted, no bias correction. Prints the best of five wall times of
`calculate_power_spectrum` alone and of it plus `fit_power_spectrum`, and the fitted fc.
"""

import sys
import time

import numpy as np
from lumicks.pylake.force_calibration import power_spectrum_calibration as psc
from lumicks.pylake.force_calibration.calibration_models import PassiveCalibrationModel

RATE_HZ = 78125.0


def best(runs, f):
    times = []
    for _ in range(runs):
        t0 = time.perf_counter()
        out = f()
        times.append(time.perf_counter() - t0)
    return min(times), out


def main():
    volts = np.fromfile(sys.argv[1], dtype="<f8")
    model = PassiveCalibrationModel(4.4, temperature=20.0)

    def spectrum():
        return psc.calculate_power_spectrum(
            volts, sample_rate=RATE_HZ, num_points_per_block=100, fit_range=(100.0, 23000.0))

    def whole():
        return psc.fit_power_spectrum(spectrum(), model, bias_correction=False)

    t_spectrum, _ = best(5, spectrum)
    t_whole, fit = best(5, whole)
    print(f"pylake {len(volts)} samples: power spectrum {t_spectrum:.3f} s, "
          f"spectrum + fit {t_whole:.3f} s (fc {fit['fc'].value:.1f} Hz)")


if __name__ == "__main__":
    main()
