//! Embeds an rpath to libtorch's lib directory (reported by torch-sys through its
//! `links = "tch"` metadata as `DEP_TCH_LIBTORCH_LIB`), so the trainer's binaries and tests run
//! without `LD_LIBRARY_PATH`.
fn main() {
    if let Ok(dir) = std::env::var("DEP_TCH_LIBTORCH_LIB") {
        println!("cargo:rustc-link-arg=-Wl,-rpath,{dir}");
    }
    println!("cargo:rerun-if-env-changed=DEP_TCH_LIBTORCH_LIB");
}
