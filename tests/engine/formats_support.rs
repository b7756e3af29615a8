//! Shared helpers of the instrument-format tests: the fixtures of tests/data/formats (written
//! by npTDMS and h5py, see scripts/reference/formats.py) and a reader of the `.npy` files
//! holding the samples as those tools read them back, parsed here from the NPY 1.0 layout
//! (magic, u16 header length, ASCII dict, raw `<f8` data) so the comparison does not go
//! through the reader under test.

use std::path::PathBuf;

pub fn fixture(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data/formats")
        .join(name)
}

pub fn bytes(name: &str) -> Vec<u8> {
    std::fs::read(fixture(name)).expect("fixture")
}

/// The `<f8` samples of a 1-D `.npy` written by NumPy.
pub fn npy_f64(name: &str) -> Vec<f64> {
    let raw = bytes(name);
    assert_eq!(&raw[..8], b"\x93NUMPY\x01\x00", "{name}: NPY 1.0 expected");
    let header_len = u16::from_le_bytes([raw[8], raw[9]]) as usize;
    let header = std::str::from_utf8(&raw[10..10 + header_len]).expect("ascii header");
    assert!(header.contains("'descr': '<f8'"), "{header}");
    assert!(header.contains("'fortran_order': False"), "{header}");
    raw[10 + header_len..]
        .chunks_exact(8)
        .map(|c| f64::from_le_bytes(c.try_into().expect("8 bytes")))
        .collect()
}

/// Asserts two sample vectors are equal bit for bit.
pub fn assert_bits(got: &[f64], want: &[f64], what: &str) {
    assert_eq!(got.len(), want.len(), "{what}: length");
    if let Some(i) = (0..got.len()).find(|&i| got[i].to_bits() != want[i].to_bits()) {
        panic!(
            "{what}: sample {i} is {} but the reference has {}",
            got[i], want[i]
        );
    }
}

/// `haystack` with every occurrence of `from` replaced by `to` (same length); panics when
/// `from` does not occur, so a patch that misses is not a silent pass.
pub fn patch_all(haystack: &[u8], from: &[u8], to: &[u8]) -> Vec<u8> {
    assert_eq!(from.len(), to.len());
    let mut out = haystack.to_vec();
    let mut hits = 0;
    let mut i = 0;
    while i + from.len() <= out.len() {
        if &out[i..i + from.len()] == from {
            out[i..i + from.len()].copy_from_slice(to);
            hits += 1;
            i += from.len();
        } else {
            i += 1;
        }
    }
    assert!(hits > 0, "patch target not found");
    out
}

/// Writes `data` to a fresh file under the target directory and returns its path.
pub fn temp_file(stem: &str, data: &[u8]) -> PathBuf {
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("formats");
    std::fs::create_dir_all(&dir).expect("temp dir");
    let path = dir.join(stem);
    std::fs::write(&path, data).expect("write temp");
    path
}
