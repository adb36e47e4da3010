use plant_emulator::passive::*;
use plant_emulator::prelude::*;
fn main() {
    for (name, p) in [
        ("car", QuarterCarParams::car()),
        ("printed", QuarterCarParams::car_as_printed()),
    ] {
        for sub in [1u32, 2, 4, 8] {
            let (r, e) =
                passive_row(p, &RoadSpec::from_name("bump-dip", 0).unwrap(), 15.0, sub).unwrap();
            println!(
                "{name} sub {sub}: {:?} {:?}",
                r.as_array(),
                e.lift_off_events
            );
        }
    }
    println!("paper: {:?}", TABLE2_PASSIVE.as_array());
}
