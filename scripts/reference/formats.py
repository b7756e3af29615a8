"""Instrument-format fixtures written by third-party writers, and the samples they hold.

Writes into tests/data/formats/:
- `qpd.tdms` by npTDMS's TdmsWriter, in two segments (the second appends to every channel):
  group "QPD" with channels "x" (float64, nm), "y" (float32, nm) and "sum" (int16 with a
  linear NI scale, V), group "Reference" with channel "x" (int32 with a linear NI scale, nm).
  Every channel has `wf_increment` = 1e-5 s (100 kHz), `wf_start_offset` 0 and
  `unit_string`; the NI scale is the standard property set (`NI_Number_Of_Scales` 1,
  `NI_Scale[0]_Scale_Type` "Linear", `NI_Scale[0]_Linear_Slope`,
  `NI_Scale[0]_Linear_Y_Intercept`).
- `bluelake.h5` by h5py, in the layout LUMICKS Bluelake writes: group "Force HF" with
  datasets "Force 1x", "Force 1y", "Force 2x" (float64, contiguous), each with attributes
  "Sample rate (Hz)" 78125, "Start time (ns)", "Stop time (ns)" and "Kind" "Continuous";
  root attributes "Bluelake version" and "File format version".
- `bluelake_chunked.h5`: the same datasets stored chunked (no compression).
- For each channel, `<file stem>__<group>__<channel>.npy`: the samples as npTDMS or h5py read
  them back (float64 after the NI scaling), which a reader must reproduce bit for bit.
- `mixed_rates.tdms`: two channels in one group with different `wf_increment`.

Samples: seeded (numpy PCG64) Gaussian positions, 4096 per channel, split 2500 + 1596 over
the two TDMS segments.

Run: python3 scripts/reference/formats.py (npTDMS, h5py, numpy from PyPI; versions written
to tests/data/formats/versions.json).
"""

import json
import pathlib

import h5py
import nptdms
import numpy as np
from nptdms import ChannelObject, GroupObject, RootObject, TdmsFile, TdmsWriter

OUT = pathlib.Path(__file__).resolve().parents[2] / "tests/data/formats"
N = 4096
SPLIT = 2500
SEED = 20
RATE_HZ = 100_000.0


def scale_props(slope, intercept, unit):
    return {
        "wf_increment": 1.0 / RATE_HZ,
        "wf_start_offset": 0.0,
        "unit_string": unit,
        "NI_Number_Of_Scales": np.int32(1),
        "NI_Scale[0]_Scale_Type": "Linear",
        "NI_Scale[0]_Linear_Slope": float(slope),
        "NI_Scale[0]_Linear_Y_Intercept": float(intercept),
    }


def plain_props(unit):
    return {"wf_increment": 1.0 / RATE_HZ, "wf_start_offset": 0.0, "unit_string": unit}


def write_tdms(rng):
    x = rng.standard_normal(N) * 14.0 + 250.0
    y = (rng.standard_normal(N) * 11.0 - 40.0).astype(np.float32)
    total = np.round(rng.standard_normal(N) * 300.0 + 8000.0).astype(np.int16)
    ref = np.round(rng.standard_normal(N) * 2000.0).astype(np.int32)
    channels = [
        ("QPD", "x", x, plain_props("nm")),
        ("QPD", "y", y, plain_props("nm")),
        ("QPD", "sum", total, scale_props(1.25e-3, -0.5, "V")),
        ("Reference", "x", ref, scale_props(0.01, 3.0, "nm")),
    ]
    path = OUT / "qpd.tdms"
    with TdmsWriter(str(path)) as writer:
        for part in (slice(0, SPLIT), slice(SPLIT, N)):
            writer.write_segment(
                [RootObject({"name": "driftlab fixture"}), GroupObject("QPD"), GroupObject("Reference")]
                + [ChannelObject(g, c, data[part], properties=p) for g, c, data, p in channels]
            )
    back = TdmsFile.read(str(path))
    for g, c, _, _ in channels:
        np.save(OUT / f"qpd__{g}__{c}.npy", np.asarray(back[g][c][:], dtype=np.float64))

    with TdmsWriter(str(OUT / "mixed_rates.tdms")) as writer:
        writer.write_segment([
            GroupObject("QPD"),
            ChannelObject("QPD", "x", x[:100], properties=plain_props("nm")),
            ChannelObject("QPD", "y", x[:50], properties=dict(plain_props("nm"), wf_increment=2.0 / RATE_HZ)),
        ])


def write_hdf5(rng, name, chunked):
    rate = 78125
    data = {
        "Force 1x": rng.standard_normal(N) * 2.0,
        "Force 1y": rng.standard_normal(N) * 2.0 + 0.3,
        "Force 2x": rng.standard_normal(N) * 1.5 - 0.1,
    }
    path = OUT / f"{name}.h5"
    start = 1_700_000_000_000_000_000
    with h5py.File(path, "w") as f:
        f.attrs["Bluelake version"] = "2.5.0"
        f.attrs["File format version"] = 2
        group = f.create_group("Force HF")
        for channel, values in data.items():
            kwargs = {"chunks": (1024,)} if chunked else {}
            ds = group.create_dataset(channel, data=values, **kwargs)
            ds.attrs["Sample rate (Hz)"] = rate
            ds.attrs["Start time (ns)"] = start
            ds.attrs["Stop time (ns)"] = start + int(N * 1e9 / rate)
            ds.attrs["Kind"] = "Continuous"
    with h5py.File(path, "r") as f:
        for channel in data:
            np.save(OUT / f"{name}__Force HF__{channel}.npy", np.asarray(f["Force HF"][channel][:], dtype=np.float64))


def main():
    OUT.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(SEED)
    write_tdms(rng)
    write_hdf5(rng, "bluelake", chunked=False)
    write_hdf5(rng, "bluelake_chunked", chunked=True)
    (OUT / "versions.json").write_text(json.dumps({
        "generator": "scripts/reference/formats.py",
        "npTDMS": nptdms.__version__,
        "h5py": h5py.__version__,
        "hdf5": h5py.version.hdf5_version,
        "numpy": np.__version__,
    }, indent=1) + "\n")


if __name__ == "__main__":
    main()
