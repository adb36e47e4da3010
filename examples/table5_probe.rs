//! Development probe: Table 5 rows of the simulated bench with knobs from the environment
//! (`W` observer pole, `DUR` record [s], `CPM` encoder counts/m, `NOISE` accel density, `VOLTAGE=1` plain
//! H-bridge, `KE` back-EMF constant, `TABLE=1` print the formatted table).
//! `cargo run --release --example table5_probe`
use rig_bridge::calibration::{ActuatorModel, DriveMode};
use suspension::table5::{format_rows, rig_ecu_config, run, run_with_actuator, Case, Options};

fn env(k: &str) -> Option<f64> {
    std::env::var(k).ok().and_then(|v| v.parse().ok())
}

fn main() {
    let mut opts = Options::default();
    let c = &mut opts.calibration;
    if let Some(v) = env("CPM") {
        c.encoders.sprung_counts_per_metre = v;
        c.encoders.unsprung_counts_per_metre = v;
        c.encoders.road_counts_per_metre = v;
    }
    if let Some(v) = env("DUR") {
        opts.duration_s = v;
    }
    if let Some(v) = env("NOISE") {
        c.sim.accel_noise_density = v;
    }
    if env("VOLTAGE").is_some() {
        c.drive.mode = DriveMode::Voltage;
    }
    if let Some(v) = env("KE") {
        c.motor.back_emf_v_s_per_rad = v;
    }
    let mut cfg = rig_ecu_config(&opts.calibration);
    if let Some(w) = env("W") {
        cfg.controller.w = w;
    }
    // Dead-zone inverse in the ECU (DZC=1), its assumed m, b_l, b_r scaled by DZM, DZL, DZR,
    // BLEND its band; HYSTC=1 keeps it on for the hysteresis row too.
    let mut comp = ecu::config::ActuatorCompensationConfig::rig_dead_zone();
    comp.m *= env("DZM").unwrap_or(1.0);
    comp.b_l *= env("DZL").unwrap_or(1.0);
    comp.b_r *= env("DZR").unwrap_or(1.0);
    if let Some(b) = env("BLEND") {
        comp.blend = b;
    }
    if let Some(r) = env("ADAPT") {
        comp.adapt_gain = r;
    }
    let dzc = env("DZC").is_some();
    let hystc = env("HYSTC").is_some();
    if env("TABLE").is_some() {
        print!("{}", format_rows(&run(&opts, &cfg).unwrap()));
        return;
    }
    let p = run_with_actuator(Case::Passive, ActuatorModel::Ideal, &opts, None).unwrap();
    println!("passive rms {:.4}", p.ours.rms_accel_mps2);
    for (case, am) in [
        (Case::Passive, ActuatorModel::Ideal),
        (Case::DeadZone, ActuatorModel::DeadZone),
        (Case::Hysteresis, ActuatorModel::Hysteresis),
    ] {
        let mut cfg = cfg;
        if (dzc && am == ActuatorModel::DeadZone) || (hystc && am == ActuatorModel::Hysteresis) {
            cfg.actuator_compensation = Some(comp);
        }
        cfg.validate().unwrap();
        let mut ecu = ecu::node::EcuNode::new(&cfg);
        let r = run_with_actuator(case, am, &opts, Some(&mut ecu)).unwrap();
        println!(
            "{am}: rms {:.4} peak {:.4} peak_v {:.2} rms_v {:.2} imax {:.2} A off {} -> cut {:.1} %",
            r.ours.rms_accel_mps2,
            r.ours.peak_accel_mps2,
            r.ours.peak_v,
            r.ours.rms_v,
            r.peak_motor_current_a,
            r.motor_off_cycles,
            100.0 * suspension::table5::rms_reduction(&p, &r)
        );
    }
}
