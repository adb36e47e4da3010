//! Closed-loop tool for the LDO-SMC active-suspension stack.
fn main() {
    println!("suspension: closed-loop tool (subcommands arrive with the plant and ECU crates)");
}
