//! Prints the passive Table 5 row of the simulated bench (development probe).
fn main() {
    let opts = rig_bridge::table5::Options::default();
    let r = rig_bridge::table5::run_case(rig_bridge::table5::Case::Passive, &opts, None).unwrap();
    println!("{:?}", r);
    let (row, _) = plant_emulator::passive::passive_row(
        plant_emulator::params::QuarterCarParams::rig(),
        &opts.road,
        15.0,
        10,
    )
    .unwrap();
    println!("plant-emulator passive (exact road): {row:?}");
}

#[allow(dead_code)]
fn reference() {}
