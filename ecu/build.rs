//! The source revision for the diagnostic identification (DID 0xF1A0): `git rev-parse`, or
//! `unknown` outside a git checkout.
fn main() {
    let rev = std::process::Command::new("git")
        .args(["rev-parse", "--short=12", "HEAD"])
        .output()
        .ok()
        .filter(|o| o.status.success())
        .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string())
        .unwrap_or_else(|| "unknown".to_string());
    println!("cargo:rustc-env=ECU_GIT_REVISION={rev}");
    // Every commit appends to the HEAD log; without a checkout, run once.
    let log = std::path::Path::new("../.git/logs/HEAD");
    if log.exists() {
        println!("cargo:rerun-if-changed=../.git/logs/HEAD");
    } else {
        println!("cargo:rerun-if-changed=build.rs");
    }
}
