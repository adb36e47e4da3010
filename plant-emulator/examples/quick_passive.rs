use plant_emulator::passive::*;
use plant_emulator::prelude::*;
use plant_emulator::road::IsoParams;
fn main() {
    for div in [150.0, 200.0, 250.0] {
        let rows: Vec<RideRow> = (0..20u64)
            .map(|s| {
                let p = IsoParams {
                    intensity_divisor: div,
                    ..IsoParams::paper_road_2(s)
                };
                passive_row(QuarterCarParams::car(), &RoadSpec::Iso(p), 15.0, 4)
                    .unwrap()
                    .0
            })
            .collect();
        let st = row_stats(&rows);
        println!(
            "div {div}: mean {:?}\n   std {:?}",
            st.mean.as_array(),
            st.std.as_array()
        );
    }
    println!("paper: {:?}", TABLE3_PASSIVE.as_array());
    for scale in [0.2, 0.25, 0.3] {
        let (r, _) = passive_row(
            QuarterCarParams::rig(),
            &RoadSpec::BumpDip { scale },
            15.0,
            4,
        )
        .unwrap();
        println!("rig scale {scale}: {:?}", r.as_array());
    }
    println!("paper: {:?}", TABLE5_PASSIVE.as_array());
}
