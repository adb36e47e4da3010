//! Property tests: round trips for every message, the checker on arbitrary input, counter wrap.
use can_protocol::messages::ALL_SPECS;
use can_protocol::*;
use proptest::prelude::*;

fn close(a: f64, b: f64, step: f64) -> bool {
    (a - b).abs() <= step / 2.0 + 1e-9 * b.abs().max(1.0)
}

/// A physical value in [min, max] of a signal, drawn uniformly from its raw range.
fn within(s: &'static SignalSpec) -> impl Strategy<Value = f64> {
    (s.raw_min as f64 * s.factor + s.offset..=s.raw_max as f64 * s.factor + s.offset)
        .prop_map(|v| v)
}

proptest! {
    /// The table's shift-and-mask raw setters write exactly what dbc-codegen's setters write.
    #[test]
    fn fast_raw_setters_equal_dbc_codegen(bytes in any::<[u8; 8]>(), raws in any::<[i64; 16]>()) {
        for (spec, codegen) in ALL_SPECS.iter().zip(can_protocol::messages::CODEGEN_RAW_SETTERS) {
            let n = usize::from(spec.dlc);
            for (k, (s, set)) in spec.signals.iter().zip(codegen.iter()).enumerate() {
                let raw = raws[k % 16] % (1i64 << s.size);
                let raw = if s.signed { raw.clamp(-(1i64 << (s.size - 1)), (1i64 << (s.size - 1)) - 1) } else { raw.abs() };
                let (mut a, mut b) = (bytes, bytes);
                prop_assert!((s.set_raw)(&mut a[..n], raw));
                prop_assert!(set(&mut b[..n], raw));
                prop_assert_eq!(a, b, "{}.{} raw {}", spec.name, s.name, raw);
                prop_assert_eq!((s.get_raw)(&a[..n]), Some(raw));
            }
            prop_assert!(!(spec.signals[0].set_raw)(&mut [0u8; 9], 0));
        }
    }

    /// The shift-and-mask raw getters equal dbc-codegen's bitvec getters, for every signal.
    #[test]
    fn fast_raw_getters_equal_dbc_codegen(bytes in any::<[u8; 8]>()) {
        for (spec, codegen) in ALL_SPECS.iter().zip(can_protocol::messages::CODEGEN_RAW_GETTERS) {
            let data = &bytes[..usize::from(spec.dlc)];
            prop_assert_eq!(spec.signals.len(), codegen.len());
            for (s, g) in spec.signals.iter().zip(codegen.iter()) {
                prop_assert_eq!((s.get_raw)(data), g(data), "{}.{}", spec.name, s.name);
            }
            prop_assert_eq!((spec.signals[0].get_raw)(&bytes[..0]), None);
        }
    }

    #[test]
    fn sensor_sample_round_trips(p in within(can_protocol::messages::SprungSensors::SPEC.signal("SprungPosition").unwrap()),
                                 a in within(can_protocol::messages::SprungSensors::SPEC.signal("SprungAccel").unwrap())) {
        let x = SensorSample { position_m: p, accel_mps2: a };
        let mut tx = Sender::<SensorSample>::new();
        let mut rx = Receiver::<SensorSample>::new();
        let y = rx.receive_frame(&tx.encode(&x).unwrap(), 0).value.unwrap();
        prop_assert!(close(y.position_m, p, 2e-6) && close(y.accel_mps2, a, 1e-4), "{x:?} {y:?}");
    }

    #[test]
    fn command_round_trips(mode in 0u8..5, echo in 0u8..16, v in -2000.0f64..=2000.0) {
        let x = Command { mode: EcuMode::from_raw(mode).unwrap(), sensor_counter_echo: echo, v };
        let mut tx = Sender::<Command>::new();
        let mut rx = Receiver::<Command>::new();
        let y = rx.receive_frame(&tx.encode(&x).unwrap(), 0).value.unwrap();
        prop_assert_eq!((y.mode, y.sensor_counter_echo), (x.mode, x.sensor_counter_echo));
        prop_assert!(close(y.v, v, 0.002));
    }

    #[test]
    fn status_views_round_trip(state in 0u8..5, flags in any::<u8>(), d1 in -32.0f64..=32.0, sigma in -0.32f64..=0.32, rej in any::<u8>(), ovr in any::<u8>(),
                               pstate in 0u8..6, pflags in any::<u8>(), stats in any::<[u16; 4]>(),
                               up in -0.25f64..=0.25, uv in -3.2f64..=3.2, rh in -0.25f64..=0.25) {
        let bit = |f: u8, i: u8| f & (1 << i) != 0;
        let s = EcuStatus { state: EcuMode::from_raw(state).unwrap(), fault_sensor_timeout: bit(flags, 0), fault_sensor_invalid: bit(flags, 1), fault_non_finite: bit(flags, 2),
            fault_overrun: bit(flags, 3), fault_tx_overflow: bit(flags, 4), fault_saturated: bit(flags, 5), fault_rate_limited: bit(flags, 6), fault_degraded: bit(flags, 7),
            d1_hat: d1, sigma, rejected_frames: rej, overruns: ovr };
        let y = Receiver::<EcuStatus>::new().receive_frame(&Sender::<EcuStatus>::new().encode(&s).unwrap(), 0).value.unwrap();
        prop_assert!(close(y.d1_hat, d1, 0.001) && close(y.sigma, sigma, 1e-5));
        prop_assert_eq!(EcuStatus { d1_hat: s.d1_hat, sigma: s.sigma, ..y }, s);
        let p = PlantStatus { state: PlantState::from_raw(pstate).unwrap(), flag_cmd_timeout: bit(pflags, 0), flag_cmd_invalid: bit(pflags, 1), flag_spoof_detected: bit(pflags, 2),
            flag_e_stop: bit(pflags, 3), flag_actuator_saturated: bit(pflags, 4), flag_travel_limit: bit(pflags, 5), flag_current_limit: bit(pflags, 6), flag_deadline_miss: bit(pflags, 7),
            rejected_commands: rej, deadline_misses: ovr, flag_error_passive: bit(stats[0] as u8, 0), flag_bus_off: bit(stats[0] as u8, 1), flag_stationary: bit(stats[0] as u8, 2), error_frames: rej };
        prop_assert_eq!(Receiver::<PlantStatus>::new().receive_frame(&Sender::<PlantStatus>::new().encode(&p).unwrap(), 0).value.unwrap(), p);
        let e = EcuStats { state_transitions: stats[0], rejected_total: stats[1], overruns_total: stats[2], tx_dropped: stats[3] };
        prop_assert_eq!(Receiver::<EcuStats>::new().receive_frame(&Sender::<EcuStats>::new().encode(&e).unwrap(), 0).value.unwrap(), e);
        let u = UnsprungMonitor { unsprung_position_m: up, unsprung_velocity_mps: uv, road_height_m: rh };
        let y = Receiver::<UnsprungMonitor>::new().receive_frame(&Sender::<UnsprungMonitor>::new().encode(&u).unwrap(), 0).value.unwrap();
        prop_assert!(close(y.unsprung_position_m, up, 2e-6) && close(y.unsprung_velocity_mps, uv, 1e-4) && close(y.road_height_m, rh, 2e-6));
    }

    /// The checker never panics and never accepts a frame of the wrong length or bad CRC.
    #[test]
    fn checker_never_panics(frames in prop::collection::vec((prop::collection::vec(any::<u8>(), 0..=72), any::<u64>()), 1..40)) {
        for spec in ALL_SPECS {
            let mut ch = E2eChecker::new(spec);
            let mut r = Receiver::<SensorSample>::new();
            for (data, now) in &frames {
                let res = ch.check(data, *now);
                if data.len() != usize::from(spec.dlc) {
                    prop_assert!(!res.accepted);
                    let wrong_length = matches!(res.verdict, Verdict::WrongLength { .. });
                    prop_assert!(wrong_length);
                }
                if res.accepted && spec.has_crc() {
                    let b = spec.crc_byte().unwrap();
                    prop_assert_eq!(data[b], e2e_crc(spec.e2e_data_id, b, data));
                }
                let _ = ch.status(*now);
                let _ = ch.since_last_good_us(*now);
                let got = r.receive(data, *now);
                prop_assert_eq!(got.value.is_some(), got.check.accepted);
            }
        }
    }

    /// Any starting counter, any number of consecutive frames: wrap-around 15 -> 0 is never an error.
    #[test]
    fn counter_wrap_is_not_an_error(start in 0u8..16, n in 17usize..60) {
        let mut tx = Sender::<Command>::new();
        for _ in 0..start { let _ = tx.encode(&Command { mode: EcuMode::Init, sensor_counter_echo: 0, v: 0.0 }); }
        let mut rx = Receiver::<Command>::new();
        for i in 0..n {
            let f = tx.encode(&Command { mode: EcuMode::Active, sensor_counter_echo: (i % 16) as u8, v: i as f64 }).unwrap();
            let r = rx.receive_frame(&f, i as u64 * 1000);
            prop_assert_eq!(r.check.verdict, Verdict::Ok, "frame {} counter {:?}", i, r.check.counter);
            prop_assert!(r.value.is_some());
        }
    }
}
