//! The ECU on rt-shell's control loop (the binary's real-time path), on a virtual-time bus:
//! every sensor frame is answered by a command sent at the frame's own instant, a silent bus
//! is SAFE within T_safe plus a period, and the stop flag ends with a SAFE command.
use can_protocol::{AppMessage, Command, EcuMode, EcuStatus, Sender, SensorSample};
use ecu::config::EcuConfig;
use ecu::node::EcuNode;
use ecu::rt::EcuRt;
use embedded_can::Frame as _;
use rt_shell::virtual_bus::VirtualBus;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;

#[test]
fn answers_each_frame_at_its_instant_goes_safe_on_silence_and_on_stop() {
    let cfg = EcuConfig::car();
    let epoch = std::time::Instant::now();
    let mut bus = VirtualBus::new(epoch);
    let mut tx = Sender::<SensorSample>::new();
    let frames = 300u64;
    for k in 1..=frames {
        let f = tx
            .encode(&SensorSample {
                position_m: 0.0, // a car at rest: plausible to the monitor
                accel_mps2: 0.0,
            })
            .unwrap();
        bus.schedule(k * 1_000_000, f);
    }
    let stop = Arc::new(AtomicBool::new(false));
    bus.stop_at(400_000_000, stop.clone()); // 100 ms of silence after the last frame
    let modes = Arc::new(std::sync::Mutex::new(Vec::new()));
    let seen = modes.clone();
    let fin = rt_shell::run_threaded(
        EcuRt::new(EcuNode::new(&cfg), cfg.period_us, 0),
        bus,
        epoch,
        rt_shell::LoopConfig {
            period_us: cfg.period_us,
        },
        rt_shell::thread::RtThreadConfig::default(),
        None,
        // Status events also carry the live values (every 10 ms): record the mode changes.
        move |st: ecu::rt::EcuRtStatus| {
            let mut v = seen.lock().unwrap();
            if v.last() != Some(&st.mode) {
                v.push(st.mode);
            }
        },
        stop,
    )
    .unwrap();
    let rep = fin.result.as_ref().unwrap();
    assert_eq!(rep.frames_in, frames);
    let sent = fin.bus.sent();
    let commands: Vec<_> = sent
        .iter()
        .filter(|(_, f)| f.raw_id() == Command::SPEC.id)
        .map(|(t, f)| (*t, Command::decode_unchecked(f.data()).unwrap()))
        .collect();
    // One command per frame, sent at the frame's instant (virtual time does not advance in
    // the node), then the SAFE command of the silence and the one of the stop.
    for k in 1..=frames {
        assert!(
            commands.iter().any(|(t, _)| *t == k * 1_000_000),
            "no command at frame {k}'s instant"
        );
    }
    let t_last = frames * 1_000_000;
    let t_safe_ns = (cfg.supervisor.t_safe_us + cfg.period_us) * 1000;
    let safe = commands
        .iter()
        .find(|(t, c)| *t > t_last && c.mode == EcuMode::Safe)
        .expect("a SAFE command after the silence");
    assert!(
        safe.0 - t_last <= t_safe_ns,
        "SAFE {} us after the last frame (T_safe + one period: {} us)",
        (safe.0 - t_last) / 1000,
        t_safe_ns / 1000
    );
    let (t_end, last) = commands.last().unwrap();
    assert!(*t_end >= 400_000_000 && last.mode == EcuMode::Safe && last.v == 0.0);
    let status = sent
        .iter()
        .filter(|(_, f)| f.raw_id() == EcuStatus::SPEC.id)
        .count();
    assert!(status >= 39, "{status} EcuStatus frames in 400 ms");
    assert_eq!(fin.node.safe_entries(), 1, "SAFE once: on the silence");
    // the telemetry thread was told every state, in order
    assert_eq!(
        *modes.lock().unwrap(),
        vec![
            EcuMode::Init,
            EcuMode::Active,
            EcuMode::Degraded,
            EcuMode::Safe
        ]
    );
    assert_eq!(fin.node.node().counters().good_frames, frames);
}
