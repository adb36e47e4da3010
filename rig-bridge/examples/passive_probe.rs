//! Prints the Table 5 rows of the simulated bench (development probe).
use rig_bridge::table5::{run_case, Case, CoreEcu, Options};
fn env(k: &str) -> Option<f64> {
    std::env::var(k).ok().and_then(|v| v.parse().ok())
}
fn main() {
    let mut opts = Options::default();
    if let Some(c) = env("CPM") {
        opts.calibration.encoders.sprung_counts_per_metre = c;
        opts.calibration.encoders.unsprung_counts_per_metre = c;
        opts.calibration.encoders.road_counts_per_metre = c;
    }
    if env("NOEMF").is_some() {
        opts.calibration.drive.back_emf_compensation = false;
    }
    if let Some(n) = env("NOISE") {
        opts.calibration.sim.accel_noise_density = n;
    }
    if let Some(d) = env("DUR") {
        opts.duration_s = d;
    }
    let p = run_case(Case::Passive, &opts, None).unwrap();
    println!(
        "passive rms {:.4} peak {:.4}",
        p.ours.rms_accel_mps2, p.ours.peak_accel_mps2
    );
    let q = 1.0 / opts.calibration.encoders.sprung_counts_per_metre;
    for case in [Case::DeadZone, Case::Hysteresis] {
        let mut params = ecu::controller::LdoSmcParams::rig();
        if let Some(w) = env("W") {
            params.w = w;
        }
        if let Some(k) = env("K1") {
            params.k1 = k;
        }
        let mut ecu = CoreEcu::with_params(params, q);
        let r = run_case(case, &opts, Some(&mut ecu)).unwrap();
        println!(
            "{:?}: rms {:.4} peak {:.4} peak_v {:.3} rms_v {:.3} rsd {:.4} rtf {:.4}/{:.4} imax {:.2} off {} -> cut {:.1} %",
            case, r.ours.rms_accel_mps2, r.ours.peak_accel_mps2, r.ours.peak_v, r.ours.rms_v, r.ours.peak_rsd,
            r.ours.peak_rtf, r.ours.rms_rtf, r.peak_motor_current_a, r.motor_off_cycles,
            100.0 * rig_bridge::table5::rms_reduction(&p, &r)
        );
    }
}
