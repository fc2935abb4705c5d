//! hmdkit's choice of tract's f32 matrix-product kernel, where it measured a better one than
//! tract's own choice (docs/model.md, "Speed").
//!
//! tract 0.23 asks a ladder of "tiers" which kernel to run for each product (m, k, n known at
//! load time), and lets other crates add tiers. Its AMD tier is a cost model fitted on a Zen 2
//! CPU. On Zen 1 (AMD family 17h, models 00h-2Fh: 128-bit FMA units) the 24x4 kernel ran the
//! network's pointwise convolutions of 192 to 768 pixels and 64 or more output channels 3-30 %
//! faster than tract's pick (`hmdkit bench run --profile`, every kernel forced in turn). This
//! tier answers for those products on those CPUs only and leaves every other one to tract.
//!
//! `HMDKIT_MMM_KERNEL=<tract kernel name>` (for example `fma_mmm_f32_16x6`) forces one kernel
//! for every f32 product with more than one column, on any x86-64 CPU: that is how the choice
//! above was measured. A name a product cannot run leaves it to tract, with a warning (once)
//! that lists the kernels that can.

use std::sync::OnceLock;
use tract_linalg::isa::{Arch, IsaSet};
use tract_linalg::mmm::{Query, Suitable};
use tract_linalg::mmm_tiers::MmmTier;
use tract_onnx::prelude::DatumType;

/// The kernel the Zen 1 rule picks.
const ZEN1_KERNEL: &str = "fma_mmm_f32_24x4";

/// Whether this CPU is an AMD Zen or Zen+ (family 17h, model below 30h).
fn is_zen1() -> bool {
    static ZEN1: OnceLock<bool> = OnceLock::new();
    *ZEN1.get_or_init(|| {
        #[cfg(target_arch = "x86_64")]
        {
            #[allow(unused_unsafe)]
            // SAFETY: CPUID leaves 0 and 1 exist on every x86-64 CPU.
            let (l0, l1) =
                unsafe { (std::arch::x86_64::__cpuid(0), std::arch::x86_64::__cpuid(1)) };
            let vendor: Vec<u8> = [l0.ebx, l0.edx, l0.ecx]
                .iter()
                .flat_map(|r| r.to_le_bytes())
                .collect();
            let base_family = (l1.eax >> 8) & 0xf;
            let family = if base_family == 0xf {
                base_family + ((l1.eax >> 20) & 0xff)
            } else {
                base_family
            };
            let model = ((l1.eax >> 4) & 0xf) | (((l1.eax >> 16) & 0xf) << 4);
            &vendor[..] == b"AuthenticAMD" && family == 0x17 && model < 0x30
        }
        #[cfg(not(target_arch = "x86_64"))]
        false
    })
}

/// The kernel forced by `HMDKIT_MMM_KERNEL`, if set.
fn forced() -> Option<&'static str> {
    static NAME: OnceLock<Option<String>> = OnceLock::new();
    NAME.get_or_init(|| std::env::var("HMDKIT_MMM_KERNEL").ok())
        .as_deref()
}

/// The Zen 1 rule: f32 products of 192 to 768 rows (tract puts a pointwise convolution's
/// pixels on m) and 64 or more columns (its output channels).
fn zen1_choice(query: &Query) -> Option<&'static str> {
    let (m, n) = (query.m?, query.n?);
    ((192..=768).contains(&m) && n >= 64).then_some(ZEN1_KERNEL)
}

/// Say once that the forced kernel cannot run a product, and which ones can.
fn warn_unsuitable(name: &str, suitable: &[Suitable]) {
    static WARNED: std::sync::Once = std::sync::Once::new();
    WARNED.call_once(|| {
        let names: Vec<String> = suitable
            .iter()
            .map(|(k, _, _)| k.name().to_string())
            .collect();
        log::warn!(
            "HMDKIT_MMM_KERNEL={name} cannot run a matrix product of this model, so \
             tract chooses for it (and for any other it cannot run); kernels that can run it: {}",
            names.join(", ")
        );
    });
}

fn preferred(
    _isa: &IsaSet,
    accumulator: DatumType,
    query: &Query,
    suitable: &[Suitable],
) -> Option<&'static str> {
    if accumulator != DatumType::F32 || query.n == Some(1) {
        return None;
    }
    if let Some(name) = forced() {
        if tract_linalg::mmm::suitable_named(suitable, name).is_none() {
            warn_unsuitable(name, suitable);
        }
        return Some(name);
    }
    if is_zen1() { zen1_choice(query) } else { None }
}

inventory::submit! {
    MmmTier {
        arch: Some(Arch::X86_64),
        // Above every tier of tract 0.23 (1 to 8), so that it is asked first.
        precedence: 40,
        name: "hmdkit-zen1",
        applies: |_| true,
        preferred,
    }
}

/// Called by the model loader: the linker keeps this module's object, and with it the tier,
/// only if something refers to it.
#[inline(never)]
pub fn linked() {
    std::hint::black_box(ZEN1_KERNEL);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_tier_is_on_tracts_ladder_and_answers_only_its_products() {
        linked();
        assert!(
            tract_linalg::mmm_tiers::declared().any(|t| t.name == "hmdkit-zen1"),
            "the tier did not link"
        );
        let q = |m, n| Query::plain(DatumType::F32, Some(m), Some(64), Some(n));
        assert_eq!(zen1_choice(&q(768, 64)), Some(ZEN1_KERNEL));
        assert_eq!(zen1_choice(&q(192, 128)), Some(ZEN1_KERNEL));
        assert_eq!(zen1_choice(&q(3072, 64)), None);
        assert_eq!(zen1_choice(&q(768, 32)), None);
        assert_eq!(
            zen1_choice(&Query::plain(DatumType::F32, None, None, None)),
            None
        );
    }
}
