//! Which instruction sets the numerical kernels may use, decided once per process.
//!
//! Every SIMD kernel in `analysis` asks [`features`] instead of detecting the CPU itself, so
//! that one switch reaches all of them: with the environment variable `DRIFTLAB_PORTABLE`
//! set to anything but `0` or an empty string when the process first asks, every kernel takes
//! its portable twin. The suites run once with and once without it, which is how each kernel
//! is held to its twin.
//!
//! Contract: the answer never changes during a process (a kernel chosen for one block of a
//! series is the kernel chosen for every block). Cost: one detection and one environment
//! read, then a load of a cached value.

use std::sync::OnceLock;

/// The instruction sets a kernel may use on this CPU.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Features {
    /// AVX2 together with FMA3.
    pub avx2_fma: bool,
    /// AVX-512 F and DQ (with FMA3).
    pub avx512: bool,
    /// Scalar FMA3 (fused multiply-add of `f64`).
    pub fma: bool,
}

/// The name of the environment variable that forces the portable path.
pub const PORTABLE_ENV: &str = "DRIFTLAB_PORTABLE";

/// The features the kernels may use: none when the portable path is forced.
pub fn features() -> Features {
    static CACHED: OnceLock<Features> = OnceLock::new();
    *CACHED.get_or_init(|| {
        if portable_forced() {
            Features::default()
        } else {
            detected()
        }
    })
}

/// The features this CPU has, whatever `DRIFTLAB_PORTABLE` says: for the tests that hold
/// each kernel to its portable twin, which run in both modes.
pub fn detected() -> Features {
    static CACHED: OnceLock<Features> = OnceLock::new();
    *CACHED.get_or_init(detect)
}

/// Whether `DRIFTLAB_PORTABLE` asks for the portable path.
pub fn portable_forced() -> bool {
    std::env::var_os(PORTABLE_ENV).is_some_and(|v| !v.is_empty() && v != "0")
}

#[cfg(target_arch = "x86_64")]
fn detect() -> Features {
    let fma = std::arch::is_x86_feature_detected!("fma");
    Features {
        avx2_fma: fma && std::arch::is_x86_feature_detected!("avx2"),
        avx512: fma
            && std::arch::is_x86_feature_detected!("avx512f")
            && std::arch::is_x86_feature_detected!("avx512dq"),
        fma,
    }
}

#[cfg(not(target_arch = "x86_64"))]
fn detect() -> Features {
    Features::default()
}
