//! Trap calibration against pylake 1.8.0 on the QPD trace pylake ships
//! (`tests/data/calibration/reference_spectrum.npz`; the reference values in
//! `tests/data/calibration/pylake_passive.json`, written by
//! `scripts/reference/calibration_pylake.py` with the settings read back here): the blocked
//! spectrum point by point, and fc, D, f_diode, alpha, kappa, Rd, Rf within 0.1 %.

use std::io::Read;

use driftlab::analysis::calibration::{
    CalibrationOptions, Diode, blocked_spectrum, calibrate, water_viscosity_pa_s,
};
use driftlab::analysis::interrupt::Interrupt;
use serde_json::Value;

/// The volts of `arr_0.npy` inside the committed .npz (a zip archive).
fn reference_volts() -> Vec<f64> {
    let file = std::fs::File::open("tests/data/calibration/reference_spectrum.npz").expect("npz");
    let mut archive = zip::ZipArchive::new(file).expect("zip archive");
    let mut entry = archive.by_name("arr_0.npy").expect("arr_0.npy");
    let mut bytes = Vec::new();
    entry.read_to_end(&mut bytes).expect("inflate");
    let npy = npyz::NpyFile::new(&bytes[..]).expect("npy header");
    npy.into_vec::<f64>().expect("f64 data")
}

fn reference() -> Value {
    let text = std::fs::read_to_string("tests/data/calibration/pylake_passive.json").expect("json");
    serde_json::from_str(&text).expect("valid JSON")
}

fn value(r: &Value, name: &str) -> f64 {
    r["results"][name]["value"]
        .as_f64()
        .unwrap_or_else(|| panic!("{name}"))
}

fn options(r: &Value) -> CalibrationOptions {
    let s = &r["settings"];
    let range = s["fit_range_hz"].as_array().expect("range");
    CalibrationOptions {
        bead_diameter_um: s["bead_diameter_um"].as_f64().unwrap(),
        temperature_c: s["temperature_c"].as_f64().unwrap(),
        viscosity_pa_s: s["viscosity_pa_s"].as_f64(),
        fit_range_hz: Some([range[0].as_f64().unwrap(), range[1].as_f64().unwrap()]),
        points_per_block: s["num_points_per_block"].as_u64().unwrap() as usize,
        diode: Diode::Fitted,
        bias_correction: s["bias_correction"].as_bool().unwrap(),
        ..CalibrationOptions::default()
    }
}

fn assert_rel(name: &str, got: f64, want: f64, tol: f64) {
    let rel = ((got - want) / want).abs();
    assert!(
        rel <= tol,
        "{name}: got {got}, pylake {want}, relative error {rel:.2e} > {tol}"
    );
}

#[test]
fn blocked_spectrum_matches_pylake_point_by_point() {
    let r = reference();
    let volts = reference_volts();
    assert_eq!(volts.len() as u64, r["samples"].as_u64().unwrap());
    let o = options(&r);
    let fs = r["settings"]["sample_rate_hz"].as_f64().unwrap();
    let got = blocked_spectrum(
        &volts,
        fs,
        o.fit_range(fs),
        &[],
        o.points_per_block,
        Interrupt::NEVER,
    )
    .unwrap();
    let want = &r["blocked_spectrum"];
    let wf: Vec<f64> = serde_json::from_value(want["frequency_hz"].clone()).unwrap();
    let wp: Vec<f64> = serde_json::from_value(want["power_v2_per_hz"].clone()).unwrap();
    assert_eq!(got.frequency_hz.len(), wf.len());
    for k in 0..wf.len() {
        assert_rel("frequency", got.frequency_hz[k], wf[k], 1e-12);
        assert_rel("power", got.power[k], wp[k], 1e-9);
    }
}

#[test]
fn passive_calibration_matches_pylake() {
    let r = reference();
    let volts = reference_volts();
    let fs = r["settings"]["sample_rate_hz"].as_f64().unwrap();
    let c = calibrate(&volts, fs, false, &options(&r)).unwrap();
    let s = c.sensitivity.expect("volt trace");
    eprintln!("{c:#?}");
    let tol = 1e-3;
    assert_rel("fc", c.fc_hz, value(&r, "fc"), tol);
    assert_rel("D", c.diffusion, value(&r, "D"), tol);
    assert_rel("f_diode", c.f_diode_hz.unwrap(), value(&r, "f_diode"), tol);
    assert_rel("alpha", c.alpha.unwrap(), value(&r, "alpha"), tol);
    assert_rel("kappa", c.physics.kappa_pn_per_nm, value(&r, "kappa"), tol);
    assert_rel("Rd", s.rd_um_per_v, value(&r, "Rd"), tol);
    assert_rel("Rf", s.rf_pn_per_v, value(&r, "Rf"), tol);
    assert_rel(
        "gamma_0",
        c.physics.gamma_kg_per_s,
        value(&r, "gamma_0"),
        tol,
    );
    // Standard errors, chi^2 and the support follow from the same minimum and weights.
    assert_rel("err_fc", c.fc_std_error, value(&r, "err_fc"), 1e-2);
    assert_rel("err_D", c.diffusion_std_error, value(&r, "err_D"), 1e-2);
    assert_rel(
        "err_f_diode",
        c.f_diode_std_error.unwrap(),
        value(&r, "err_f_diode"),
        1e-2,
    );
    assert_rel(
        "err_alpha",
        c.alpha_std_error.unwrap(),
        value(&r, "err_alpha"),
        1e-2,
    );
    assert_rel(
        "err_kappa",
        c.physics.kappa_std_error,
        value(&r, "err_kappa"),
        1e-2,
    );
    assert_rel("err_Rd", s.rd_std_error, value(&r, "err_Rd"), 1e-2);
    assert_rel(
        "chi2/dof",
        c.chi2_per_dof,
        value(&r, "chi_squared_per_deg"),
        1e-3,
    );
    assert_rel("support", c.support * 100.0, value(&r, "backing"), 1e-2);
}

/// IAPWS 2008 (Huber et al., J. Phys. Chem. Ref. Data 38, 101 (2009), table of
/// recommended values at 0.1 MPa): 25 C 0.89002 mPa s, 40 C 0.65272 mPa s; and the
/// correlation's anchor 1.002 mPa s at 20 C.
#[test]
fn water_viscosity_matches_iapws() {
    assert_rel("eta(20 C)", water_viscosity_pa_s(20.0), 1.002e-3, 1e-12);
    assert_rel("eta(25 C)", water_viscosity_pa_s(25.0), 0.89002e-3, 1e-3);
    assert_rel("eta(40 C)", water_viscosity_pa_s(40.0), 0.65272e-3, 1e-3);
}
