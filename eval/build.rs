//! Bakes libtorch's library folder into the run path of every binary and test of this crate,
//! so `opg-learner` runs without LD_LIBRARY_PATH. `scripts/env.sh` exports LIBTORCH.
fn main() {
    println!("cargo:rerun-if-env-changed=LIBTORCH");
    if let Ok(dir) = std::env::var("LIBTORCH") {
        println!("cargo:rustc-link-arg=-Wl,-rpath,{dir}/lib");
    }
}
