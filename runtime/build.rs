//! Build script: decides whether the Arm DSP kernels in `src/arch/dsp.rs` are compiled.
//!
//! `cfg(target_feature = "dsp")` is never set by stable rustc, so the decision is made from
//! the target name: Armv7E-M (`thumbv7em-*`: Cortex-M4/M7) always has the DSP extension, and
//! Armv8-M Mainline (`thumbv8m.main-*`: Cortex-M33/M35P/M55) is treated as having it (the
//! extension is optional there; set `COP_NO_DSP=1` for a part without it).
//!
//! Emits `cfg(cop_arm_dsp)` when the DSP kernels are selected. `COP_NO_DSP=1` forces the
//! portable kernels everywhere (used to measure the portable path on the same image).
//! Emits `cfg(cop_thumb1)` on Armv6-M / Armv8-M Baseline (`thumbv6m-*`, `thumbv8m.base-*`),
//! where the portable kernel runs two rows per pass (eight low registers).

fn main() {
    println!("cargo::rustc-check-cfg=cfg(cop_arm_dsp)");
    println!("cargo::rustc-check-cfg=cfg(cop_thumb1)");
    println!("cargo::rerun-if-changed=build.rs");
    println!("cargo::rerun-if-env-changed=COP_NO_DSP");
    let target = std::env::var("TARGET").unwrap_or_default();
    let forced_off = std::env::var("COP_NO_DSP").is_ok_and(|v| !v.is_empty() && v != "0");
    if has_dsp_extension(&target) && !forced_off {
        println!("cargo::rustc-cfg=cop_arm_dsp");
    }
    // Armv6-M and Armv8-M Baseline (Cortex-M0/M0+/M23): most instructions reach only r0-r7,
    // so the portable layer kernel takes two rows per pass there instead of four.
    if target.starts_with("thumbv6m-") || target.starts_with("thumbv8m.base-") {
        println!("cargo::rustc-cfg=cop_thumb1");
    }
}

/// True for target names whose CPUs implement the Arm DSP extension (SXTB16, SMLAD).
fn has_dsp_extension(target: &str) -> bool {
    target.starts_with("thumbv7em-") || target.starts_with("thumbv8m.main-")
}
