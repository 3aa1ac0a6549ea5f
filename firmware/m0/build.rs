//! Writes the nRF51822 (BBC micro:bit) memory map to OUT_DIR/memory.x (never a `memory.x` in the package
//! root: the linker would find that one first) and links with cortex-m-rt's `link.x`.
use std::{env, fs, path::PathBuf};

/// FLASH 256K at 0, RAM 16K at 0x2000_0000: the nRF51822 of the micro:bit (v1), as QEMU's
/// `microbit` machine models it. 16 KB of RAM is the budget of the smallest agent computers.
const MEMORY_X: &str = "MEMORY
{
  FLASH : ORIGIN = 0x00000000, LENGTH = 256K
  RAM   : ORIGIN = 0x20000000, LENGTH = 16K
}
";

fn main() {
    let out = PathBuf::from(env::var_os("OUT_DIR").expect("OUT_DIR"));
    fs::write(out.join("memory.x"), MEMORY_X).expect("writing memory.x");
    println!("cargo::rustc-link-search={}", out.display());
    println!("cargo::rustc-link-arg-bins=-Tlink.x");
    println!("cargo::rerun-if-changed=build.rs");
    // The model as Rust source in OUT_DIR/cop_model.rs (the only model path of the M0 image);
    // `embed` prints rerun-if-changed for the model file, so a new model rebuilds the image.
    {
        let model = PathBuf::from(env::var_os("CARGO_MANIFEST_DIR").expect("CARGO_MANIFEST_DIR"))
            .join("../data/model.cop");
        if let Err(e) = codegen::build::embed(&model) {
            panic!(
                "generating the model source from {}: {}",
                model.display(),
                e.display_chain()
            );
        }
    }
}
