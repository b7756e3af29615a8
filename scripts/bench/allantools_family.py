"""allantools' five Allan-family calls on the data of `cargo bench --bench allan`, timed.

The traces are those of benches/allan.rs (`trace(n, seed, drift_nm)`): SplitMix64 uniforms
(Steele, Lea, Flood 2014), Box-Muller normals, an AR(1) bead with coefficient 0.8 and
innovation 8 nm, a sinusoidal drift on a 500 nm offset; 1e7 samples at 100 kHz, "before"
with seed 1 and a 30 nm drift, "after" with seed 2 and 3 nm. The averaging factors are the
ones driftlab uses: octave m = 1, 2, 4, ... <= floor(N/4) for oadev, mdev, ohdev and tdev,
<= floor(N/2) for totdev. Prints the wall time of each call and the total of the ten
(five per trace, one after the other, as allantools runs them on one core).

Run: python3 scripts/bench/allantools_family.py (needs allantools, numpy and scipy).
"""

import time

import allantools
import numpy as np
from scipy.signal import lfilter

N = 10_000_000
RATE = 1e5
GOLDEN = np.uint64(0x9E3779B97F4A7C15)


def uniforms(seed, count):
    k = np.arange(1, count + 1, dtype=np.uint64)
    with np.errstate(over="ignore"):
        z = np.uint64(seed) + k * GOLDEN
        z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
        z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    z = z ^ (z >> np.uint64(31))
    return (z >> np.uint64(11)).astype(np.float64) / float(1 << 53) + 1e-300


def trace(n, seed, drift_nm):
    u = uniforms(seed, 2 * n)
    g = np.sqrt(-2.0 * np.log(u[0::2])) * np.cos(2.0 * np.pi * u[1::2])
    ar = lfilter([8.0], [1.0, -0.8], g)
    t = np.arange(n) / n
    return 500.0 + ar + drift_nm * np.sin(2.0 * np.pi * 2.0 * t)


def octave(limit):
    m = 1
    out = []
    while m <= limit:
        out.append(m)
        m *= 2
    return np.array(out, dtype=float) / RATE


def main():
    data = {"before": trace(N, 1, 30.0), "after": trace(N, 2, 3.0)}
    calls = [
        ("oadev", allantools.oadev, octave(N // 4)),
        ("mdev", allantools.mdev, octave(N // 4)),
        ("ohdev", allantools.ohdev, octave(N // 4)),
        ("tdev", allantools.tdev, octave(N // 4)),
        ("totdev", allantools.totdev, octave(N // 2)),
    ]
    total = 0.0
    for side, y in data.items():
        for name, fn, taus in calls:
            t0 = time.perf_counter()
            fn(y, rate=RATE, data_type="freq", taus=taus)
            dt = time.perf_counter() - t0
            total += dt
            print(f"{side:<6} {name:<6} {len(taus):>2} taus {dt:8.3f} s")
    print(f"allantools {allantools.__version__}, numpy {np.__version__}: ten calls {total:.3f} s")


if __name__ == "__main__":
    main()
