"""Reference values of the Allan family from allantools, on seeded power-law noise.

Writes tests/data/allan_family/allantools.json: for each of six series (white, flicker and
random-walk noise, each once as phase data and once as fractional-frequency data) the
samples themselves and, at octave averaging factors, allantools' overlapping Allan
deviation (oadev), modified deviation (mdev), overlapping Hadamard deviation (ohdev), time
deviation (tdev) and total deviation (totdev): tau, deviation and term count as allantools
returns them, plus Greenhall's EDF (allantools.edf_greenhall) for oadev, mdev, ohdev and
tdev and Howe's total-deviation EDF (allantools.edf_totdev) for totdev at the generating
noise's alpha, and the 68.3 % chi-squared interval allantools.confidence_interval gives for
that EDF.

Noise: white samples from numpy's PCG64 (default_rng(seed)); flicker by Kasdin & Walter's
fractional-difference filter (Proc. IEEE FCS 1992) on those samples, h_0 = 1,
h_k = h_{k-1} (k - 1 + d) / k with d = 1/2 for 1/f power, truncated at the series length;
random walk as the cumulative sum of white samples. The samples are stored, so the Rust
test needs neither numpy nor this generator.

Run: python3 scripts/reference/allan_family.py (needs allantools and numpy from PyPI; the
versions used are written into the output).
"""

import json
import pathlib

import allantools
import numpy as np

N = 1024
RATE = 1.0
SEED = 20261221
OUT = pathlib.Path(__file__).resolve().parents[2] / "tests/data/allan_family/allantools.json"


def flicker(white):
    n = len(white)
    h = np.empty(n)
    h[0] = 1.0
    for k in range(1, n):
        h[k] = h[k - 1] * (k - 1 + 0.5) / k
    return np.convolve(white, h)[:n]


def series():
    rng = np.random.default_rng(SEED)
    out = []
    for data_type in ("phase", "freq"):
        white = rng.standard_normal(N)
        out.append((f"white_{data_type}", data_type, white, 2 if data_type == "phase" else 0))
        white = rng.standard_normal(N)
        out.append((f"flicker_{data_type}", data_type, flicker(white), 1 if data_type == "phase" else -1))
        white = rng.standard_normal(N)
        out.append((f"random_walk_{data_type}", data_type, np.cumsum(white), 0 if data_type == "phase" else -2))
    return out


def interval(dev, edf):
    lo, hi = allantools.confidence_interval(dev, edf, ci=0.683)
    return [float(lo), float(hi)]


def main():
    taus = [2.0**k for k in range(0, 9)]
    cases = []
    for name, data_type, x, alpha in series():
        n_phase = len(x) + 1 if data_type == "freq" else len(x)
        case = {"name": name, "data_type": data_type, "alpha": alpha, "samples": x.tolist(), "deviations": {}}
        for dev_name, fn, d, overlapping, modified in (
            ("adev", allantools.oadev, 2, True, False),
            ("mdev", allantools.mdev, 2, True, True),
            ("hdev", allantools.ohdev, 3, True, False),
            ("tdev", allantools.tdev, 2, True, True),
            ("totdev", allantools.totdev, None, None, None),
        ):
            t, dev, _err, n = fn(x, rate=RATE, data_type=data_type, taus=taus)
            rows = []
            for tau, value, count in zip(t, dev, n):
                m = int(round(tau * RATE))
                if dev_name == "totdev":
                    edf = float(allantools.edf_totdev(n_phase, m, alpha))
                elif alpha + 2 * d > 1:
                    try:
                        edf = float(allantools.edf_greenhall(alpha, d, m, n_phase, overlapping=overlapping, modified=modified))
                    except NotImplementedError:
                        edf = None
                else:
                    edf = None
                rows.append({
                    "m": m,
                    "tau": float(tau),
                    "deviation": float(value),
                    "n": int(count),
                    "edf": edf,
                    "interval_68": interval(float(value), edf) if edf else None,
                })
            case["deviations"][dev_name] = rows
        cases.append(case)
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps({
        "generator": "scripts/reference/allan_family.py",
        "allantools": allantools.__version__,
        "numpy": np.__version__,
        "seed": SEED,
        "rate_hz": RATE,
        "conventions": "allantools 2024.06: oadev, mdev, ohdev, tdev, totdev with data_type as given; "
        "taus are octave averaging factors m = 1..256 (allantools drops those that leave no term); "
        "n is allantools' term count; edf from edf_greenhall(alpha, d, m, N_phase, overlapping, modified) "
        "(d = 2 Allan, d = 3 Hadamard; N_phase = samples + 1 for frequency data) or edf_totdev(N_phase, m, alpha); "
        "interval_68 from confidence_interval(dev, edf, ci=0.683); null where allantools defines no EDF (alpha + 2d <= 1, or a case its edf_greenhall raises NotImplementedError for)",
        "cases": cases,
    }, indent=1) + "\n")


if __name__ == "__main__":
    main()
