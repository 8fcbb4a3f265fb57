//! Links libtorch with an rpath, so binaries and tests run without LD_LIBRARY_PATH.
//! `DEP_TCH_LIBTORCH_LIB` is exported by torch-sys to crates that depend on it directly.
fn main() {
    if let Ok(lib) = std::env::var("DEP_TCH_LIBTORCH_LIB") {
        println!("cargo:rustc-link-arg=-Wl,-rpath,{lib}");
    }
    println!("cargo:rustc-link-arg=-Wl,--no-as-needed");
    println!("cargo:rustc-link-arg=-ltorch");
    println!("cargo:rerun-if-env-changed=DEP_TCH_LIBTORCH_LIB");
}
