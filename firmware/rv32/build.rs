//! Writes the QEMU `virt` memory map to OUT_DIR/memory.x (never a `memory.x` in the package
//! root: the linker would find that one first) and links with riscv-rt's `link.x`.
use std::{env, fs, path::PathBuf};

/// Everything in the virt machine's RAM at 0x8000_0000 (`-bios none` jumps there); the
/// region is sized like the Cortex-M4 board so both images face the same limits.
const MEMORY_X: &str = "MEMORY
{
  FLASH : ORIGIN = 0x80000000, LENGTH = 256K
  RAM   : ORIGIN = 0x80040000, LENGTH = 64K
}
REGION_ALIAS(\"REGION_TEXT\", FLASH);
REGION_ALIAS(\"REGION_RODATA\", FLASH);
REGION_ALIAS(\"REGION_DATA\", RAM);
REGION_ALIAS(\"REGION_BSS\", RAM);
REGION_ALIAS(\"REGION_HEAP\", RAM);
REGION_ALIAS(\"REGION_STACK\", RAM);
";

fn main() {
    let out = PathBuf::from(env::var_os("OUT_DIR").expect("OUT_DIR"));
    fs::write(out.join("memory.x"), MEMORY_X).expect("writing memory.x");
    println!("cargo::rustc-link-search={}", out.display());
    println!("cargo::rustc-link-arg-bins=-Tmemory.x");
    println!("cargo::rustc-link-arg-bins=-Tlink.x");
    println!("cargo::rerun-if-changed=build.rs");
    // Feature `generated`: the model as Rust source in OUT_DIR/cop_model.rs; `embed` prints
    // rerun-if-changed for the model file, so a new model rebuilds the image.
    #[cfg(feature = "generated")]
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
