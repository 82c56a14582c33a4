//! The build script of every crate whose binaries or tests link libtorch (named by `build` in
//! their Cargo.toml): bakes libtorch's library folder into the run path, so the binaries run
//! without LD_LIBRARY_PATH. `scripts/env.sh` exports LIBTORCH.
fn main() {
    println!("cargo:rerun-if-env-changed=LIBTORCH");
    if let Ok(dir) = std::env::var("LIBTORCH") {
        println!("cargo:rustc-link-arg=-Wl,-rpath,{dir}/lib");
    }
}
