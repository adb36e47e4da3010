use std::{env, fs, path::PathBuf};

fn main() {
    let dbc_path = PathBuf::from(env::var("CARGO_MANIFEST_DIR").unwrap()).join("../dbc/suspension.dbc");
    println!("cargo:rerun-if-changed={}", dbc_path.display());
    let text = fs::read_to_string(&dbc_path).expect("read dbc");
    let out = PathBuf::from(env::var("OUT_DIR").unwrap());
    let cfg = dbc_codegen::Config::builder()
        .dbc_name("suspension.dbc")
        .dbc_content(&text)
        .build();
    cfg.write_to_file(out.join("messages.rs")).expect("codegen");
}
