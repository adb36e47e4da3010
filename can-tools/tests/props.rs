//! Property test of the table-driven encoder and decoder: every signal of every message.
use can_protocol::messages::ALL_SPECS;
use can_tools::tools::{decode_signals, EncodeRequest};
use embedded_can::Frame as _;
use proptest::prelude::*;

fn close(a: f64, b: f64, step: f64) -> bool {
    (a - b).abs() <= step / 2.0 + 1e-9 * b.abs().max(1.0)
}

proptest! {
    /// Generic, table-driven: every signal of every message, physical in -> frame -> physical out.
    #[test]
    fn every_message_round_trips_through_the_spec_table(idx in 0..ALL_SPECS.len(), seed in any::<u64>()) {
        let spec = ALL_SPECS[idx];
        let mut rng = seed;
        let mut next = || { rng = rng.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407); (rng >> 11) as f64 / (1u64 << 53) as f64 };
        let phys: Vec<f64> = spec.signals.iter().map(|s| {
            let lo = s.raw_min as f64 * s.factor + s.offset;
            let hi = s.raw_max as f64 * s.factor + s.offset;
            lo + (hi - lo) * next()
        }).collect();
        let raw: Vec<Option<i64>> = spec.signals.iter().zip(&phys).map(|(s, v)| Some(s.to_raw(*v).unwrap())).collect();
        let req = EncodeRequest { spec, raw, timestamp: None, channel: None };
        let f = req.to_frame(None).unwrap();
        prop_assert_eq!(f.dlc(), usize::from(spec.dlc));
        let back = decode_signals(spec, f.data()).unwrap();
        for (v, x) in back.iter().zip(&phys) {
            prop_assert!(close(v.phys, *x, v.spec.factor), "{}.{}: {} vs {}", spec.name, v.spec.name, v.phys, x);
        }
    }
}
