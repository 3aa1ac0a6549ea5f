//! With the `torch` feature: embeds an rpath to libtorch's lib directory (reported by torch-sys
//! through its `links = "tch"` metadata as `DEP_TCH_LIBTORCH_LIB`), so the trainer's binaries and
//! tests run without `LD_LIBRARY_PATH`; with `cuda` also links `libtorch_cuda` (which rustc's
//! default `--as-needed` would drop, no symbol of it being referenced), so libtorch can find a GPU.
//! Without features nothing is linked: the build needs no libtorch.
fn main() {
    println!("cargo:rerun-if-env-changed=DEP_TCH_LIBTORCH_LIB");
    if std::env::var_os("CARGO_FEATURE_TORCH").is_none() {
        return;
    }
    let Ok(dir) = std::env::var("DEP_TCH_LIBTORCH_LIB") else {
        return;
    };
    println!("cargo:rustc-link-arg=-Wl,-rpath,{dir}");
    if std::env::var_os("CARGO_FEATURE_CUDA").is_some() {
        let lib = std::path::Path::new(&dir).join("libtorch_cuda.so");
        if !lib.exists() {
            panic!(
                "feature `cuda`: {} does not exist (a CPU-only libtorch?); build without `cuda`",
                lib.display()
            );
        }
        println!("cargo:rustc-link-arg=-Wl,--no-as-needed");
        println!("cargo:rustc-link-arg={}", lib.display());
        println!("cargo:rustc-link-arg=-Wl,--as-needed");
    }
}
