//! Link settings of the binaries (`stictiond`, `plantsim`).
//!
//! On Linux with glibc, the binaries are linked with packed relative relocations
//! (`-z pack-relative-relocs`, DT_RELR; GNU ld ≥ 2.38 or lld ≥ 15, glibc ≥ 2.36 to run). A
//! position-independent Rust executable has tens of thousands of relative relocations; as classic
//! `.rela.dyn` entries (24 bytes each) they are 1.5 MiB that the dynamic loader reads at every
//! start, which stayed resident: about 2.3 MiB of the daemon's resident memory with one loop
//! (bench/RESULTS.md). Packed, they are 17 KiB. An older GNU ld ignores the option with a warning.

fn main() {
    let os = std::env::var("CARGO_CFG_TARGET_OS").unwrap_or_default();
    let env = std::env::var("CARGO_CFG_TARGET_ENV").unwrap_or_default();
    if os == "linux" && env == "gnu" {
        println!("cargo:rustc-link-arg-bins=-Wl,-z,pack-relative-relocs");
    }
    println!("cargo:rerun-if-changed=build.rs");
}
