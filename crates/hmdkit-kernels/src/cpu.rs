//! The one CPU probe of the kernels: which instruction sets this CPU runs, read once per
//! process. Every kernel's dispatch asks here, so that one place decides (and one variable,
//! `HMDKIT_AVX512=0`, overrides) which kernels run.

use std::sync::OnceLock;

/// AVX2 with FMA: the AVX2 tiles and every vector kernel. `false` off x86-64.
pub fn avx2_fma() -> bool {
    static ON: OnceLock<bool> = OnceLock::new();
    *ON.get_or_init(|| {
        #[cfg(target_arch = "x86_64")]
        {
            std::arch::is_x86_feature_detected!("avx2")
                && std::arch::is_x86_feature_detected!("fma")
        }
        #[cfg(not(target_arch = "x86_64"))]
        {
            false
        }
    })
}

/// AVX-512F as well: the 16-lane tiles and strips, unless `HMDKIT_AVX512=0` keeps the AVX2
/// ones (for comparing the two on one machine).
pub fn avx512() -> bool {
    static ON: OnceLock<bool> = OnceLock::new();
    *ON.get_or_init(|| {
        #[cfg(target_arch = "x86_64")]
        {
            avx2_fma()
                && std::arch::is_x86_feature_detected!("avx512f")
                && std::env::var_os("HMDKIT_AVX512").is_none_or(|v| v != "0")
        }
        #[cfg(not(target_arch = "x86_64"))]
        {
            false
        }
    })
}

/// The kernels this CPU runs, as `hmdkit --version` names them: AVX-512 tiles, AVX2 with
/// FMA, or tract's own portable ones.
pub fn kernel_path() -> &'static str {
    if avx512() {
        "AVX-512 (with AVX2+FMA)"
    } else if avx2_fma() {
        "AVX2+FMA"
    } else {
        "portable (no AVX2+FMA: tract's own kernels)"
    }
}
