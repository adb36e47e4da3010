//! One function per fuzz target: what it feeds, and the properties it asserts (a failed
//! assertion is a crash to libFuzzer). Every target also asserts "never a panic" by running.

use crate::records::{self, Event, Record};
use can_protocol::e2e::{spec_crc, E2eChecker, E2eSender, Verdict};
use can_protocol::frame::{CanFrame, RxFrame};
use can_protocol::messages::ALL_SPECS;
use can_protocol::spec::spec_by_id;
use can_protocol::{AppMessage, Command, EcuMode, MessageSpec, SensorSample};
use can_tools::candump::{format_line, parse_line, LogEntry, LogReader};
use can_tools::tools::{decode_signals, parse_encode_line, LogDecoder};
use can_transport::inproc::{BusConfig, FaultConfig, InprocBus};
use ecu::config::EcuConfig;
use ecu::node::EcuNode;
use ecu::supervisor::is_transition;
use embedded_can::Frame as _;
use std::path::Path;
use std::sync::OnceLock;

fn text(data: &[u8]) -> Option<&str> {
    std::str::from_utf8(data).ok()
}

fn spec_index(spec: &MessageSpec) -> usize {
    ALL_SPECS
        .iter()
        .position(|s| s.id == spec.id && s.extended == spec.extended)
        .expect("a spec found by id is in ALL_SPECS")
}

/// A correct sender per message: writes counter and CRC into a kind-1 record's frame.
struct Protector(Vec<E2eSender>);

impl Protector {
    fn new() -> Self {
        Self(ALL_SPECS.iter().map(|s| E2eSender::new(s)).collect())
    }
    fn apply(&mut self, frame: &mut CanFrame) {
        if let Some(spec) = spec_by_id(frame.id()) {
            self.0[spec_index(spec)].protect(frame.data_mut());
        }
    }
}

/// The sequence's events with their receive stamps and processing times: the processing times
/// never go back, the stamps may (`records`: backdated stamps, processing delays).
fn timeline(data: &[u8]) -> impl Iterator<Item = (u64, u64, Event)> {
    let mut t = 0u64;
    let mut now = 0u64;
    let mut protector = Protector::new();
    records::parse(data).into_iter().map(
        move |Record {
                  dt_us,
                  back_us,
                  lag_us,
                  event,
              }| {
            t += dt_us;
            let stamp = t.saturating_sub(back_us);
            now = now.max(stamp + lag_us);
            let event = match event {
                Event::Frame {
                    mut frame,
                    protect: true,
                } => {
                    protector.apply(&mut frame);
                    Event::Frame {
                        frame,
                        protect: false,
                    }
                }
                e => e,
            };
            (stamp, now, event)
        },
    )
}

/// E2E check and decode of every message, any id, any length (records, `fuzz/src/records.rs`).
/// - an accepted frame has the message's length and, if protected, the CRC of its payload;
/// - a frame the checker accepts decodes, through the signals and through its typed view, to
///   finite values inside the DBC's raw range;
/// - a typed receiver yields a value only for an accepted frame.
///
/// (`canproto decode`'s JSON of frames is `canproto_decode`'s: its text formatting would slow
/// this target several times over.)
pub fn frame_decode(data: &[u8]) {
    let mut checkers: Vec<E2eChecker> = ALL_SPECS.iter().map(|s| E2eChecker::new(s)).collect();
    let mut sensors = can_protocol::Receiver::<SensorSample>::new();
    let mut commands = can_protocol::Receiver::<Command>::new();
    for (t, _, event) in timeline(data) {
        let Event::Frame { frame, .. } = event else {
            continue;
        };
        let payload = frame.data();
        if let Some(spec) = spec_by_id(frame.id()) {
            let r = checkers[spec_index(spec)].check(payload, t);
            if r.accepted {
                assert_eq!(r.verdict, Verdict::Ok);
                assert_eq!(
                    payload.len(),
                    usize::from(spec.dlc),
                    "{}: accepted length",
                    spec.name
                );
                if let (Some(crc), Some(b)) = (spec_crc(spec, payload), spec.crc_byte()) {
                    assert_eq!(payload[b], crc, "{}: accepted with a wrong CRC", spec.name);
                }
                let signals = decode_signals(spec, payload).expect("an accepted frame decodes");
                for s in &signals {
                    assert!(
                        s.phys.is_finite(),
                        "{}.{} not finite",
                        spec.name,
                        s.spec.name
                    );
                    assert!(
                        (s.spec.raw_min..=s.spec.raw_max).contains(&s.raw),
                        "{}.{}: raw {} outside the DBC range accepted",
                        spec.name,
                        s.spec.name,
                        s.raw
                    );
                }
            }
        }
        if frame.raw_id() == SensorSample::SPEC.id && !frame.is_extended() {
            let r = sensors.receive(payload, t);
            if let Some(v) = r.value {
                assert!(r.check.accepted);
                assert!(v.position_m.is_finite() && v.accel_mps2.is_finite());
            }
        }
        if frame.raw_id() == Command::SPEC.id && !frame.is_extended() {
            let r = commands.receive(payload, t);
            if let Some(c) = r.value {
                assert!(r.check.accepted);
                assert!(c.v.is_finite());
            }
        }
    }
}

/// The in-process bus (lockstep) under arbitrary operations of three endpoints:
/// `op:u8 arg:u8 id:u16le` per step (op % 6: send, advance, flush, receive, echo, faults).
/// - receive times never go backwards at an endpoint;
/// - an endpoint without faults gets every frame the others sent exactly once (counting its
///   receive-queue overflows), in one global order;
/// - counters add up (received + overflow + fault drops = delivered + duplicates).
pub fn inproc_bus(data: &[u8]) {
    const N: usize = 3;
    let bus = InprocBus::new(BusConfig {
        tx_queue_capacity: 4,
        rx_queue_capacity: 8,
        ..BusConfig::lockstep()
    });
    let mut eps: Vec<_> = (0..N).map(|i| bus.endpoint(&format!("ep{i}"))).collect();
    let mut faulty = [false; N];
    let mut echo = [false; N];
    let mut sent_by = [0u64; N];
    let mut got = [0u64; N];
    let mut last_t = [0u64; N];
    let mut now = 0u64;
    let check = |eps: &mut Vec<can_transport::inproc::Endpoint>,
                 got: &mut [u64; N],
                 last_t: &mut [u64; N]| {
        for (i, ep) in eps.iter_mut().enumerate() {
            while let Some(rx) = ep.try_recv() {
                assert!(rx.t_us >= last_t[i], "ep{i}: receive time went back");
                last_t[i] = rx.t_us;
                got[i] += 1;
            }
        }
    };
    for step in data.chunks_exact(4) {
        let (op, arg, id) = (step[0] % 6, step[1], u16::from_le_bytes([step[2], step[3]]));
        let e = usize::from(arg) % N;
        match op {
            0 => {
                let frame = CanFrame::new_standard(id & 0x7ff, &[arg; 8][..usize::from(arg % 9)])
                    .expect("11-bit id, at most 8 bytes");
                if can_transport::transport::CanTx::try_send(&mut eps[e], &frame).is_ok() {
                    sent_by[e] += 1;
                }
            }
            1 => {
                now += u64::from(id);
                bus.advance_to(now);
            }
            2 => bus.flush(),
            3 => check(&mut eps, &mut got, &mut last_t),
            4 if sent_by.iter().all(|&n| n == 0) => {
                echo[e] = !echo[e];
                eps[e].set_echo(echo[e]);
            }
            5 if sent_by.iter().all(|&n| n == 0) => {
                faulty[e] = true;
                eps[e].set_faults(FaultConfig {
                    seed: u64::from(id),
                    drop: f64::from(arg & 3) / 8.0,
                    corrupt: f64::from((arg >> 2) & 3) / 8.0,
                    duplicate: f64::from((arg >> 4) & 3) / 8.0,
                    delay: f64::from(arg >> 6) / 8.0,
                    delay_us: u64::from(id),
                    only_ids: None,
                });
            }
            _ => {}
        }
    }
    // Everything still pending leaves, then whatever its delivery delayed.
    for _ in 0..2 {
        now += 1 << 20;
        bus.advance_to(now);
    }
    check(&mut eps, &mut got, &mut last_t);
    let total: u64 = sent_by.iter().sum();
    for (i, ep) in eps.iter().enumerate() {
        let s = ep.stats();
        let expected = total - if echo[i] { 0 } else { sent_by[i] };
        assert_eq!(s.received, got[i], "ep{i}: counted and taken differ");
        assert_eq!(
            s.received + s.rx_overflow + s.fault_dropped,
            expected + s.fault_duplicated,
            "ep{i}: frames lost without a count"
        );
        if !faulty[i] {
            assert_eq!(s.fault_dropped + s.fault_duplicated + s.fault_corrupted, 0);
        }
        assert_eq!(s.sent, sent_by[i]);
    }
}

/// The candump reader on any bytes: every line parses or is an error naming its line, and a
/// parsed line written back parses to the same entry.
pub fn candump_reader(data: &[u8]) {
    for (i, entry) in LogReader::new(data).enumerate() {
        match entry {
            Ok(e) => {
                let line = format_line(&e);
                let again = parse_line(&line, i + 1).unwrap_or_else(|err| {
                    panic!("{line:?} written from a parsed entry does not parse: {err}")
                });
                assert_eq!(again, e, "round trip of {line:?}");
            }
            Err(err) => assert!(err.line >= 1 && !err.msg.is_empty()),
        }
    }
}

/// `canproto decode` on any candump text: every line's JSON serialises, `accepted` only with
/// the verdict `ok`, and its signals are finite.
pub fn canproto_decode(data: &[u8]) {
    let mut dec = LogDecoder::new();
    for e in LogReader::new(data).flatten() {
        let v = dec.decode_json(&e);
        if v["accepted"] == serde_json::Value::Bool(true) {
            assert_eq!(v["e2e"], "ok");
        }
        if let Some(sigs) = v["signals"].as_object() {
            for (k, x) in sigs {
                assert!(x.as_f64().is_some_and(f64::is_finite), "signal {k} = {x}");
            }
        }
        serde_json::to_string(&v).expect("serialises");
    }
}

/// `canproto encode` on any JSON lines: a request that parses encodes (plain and protected) to a
/// frame of the message's length whose signals read back as requested.
pub fn canproto_encode(data: &[u8]) {
    let Some(text) = text(data) else { return };
    for line in text.lines() {
        let Ok(req) = parse_encode_line(line) else {
            continue;
        };
        for protect in [None, Some(3)] {
            let Ok(frame) = req.to_frame(protect) else {
                continue;
            };
            let spec = req.spec;
            assert_eq!(frame.data().len(), usize::from(spec.dlc));
            let got = decode_signals(spec, frame.data()).expect("the message's length");
            for (i, want) in req.raw.iter().enumerate() {
                let auto = protect.is_some() && Some(i) == spec.crc_signal;
                if let (Some(w), false) = (want, auto) {
                    let mask = if spec.signals[i].size >= 64 {
                        u64::MAX
                    } else {
                        (1 << spec.signals[i].size) - 1
                    };
                    let wrapped = if Some(i) == spec.counter_signal {
                        *w as u64 & mask
                    } else {
                        *w as u64
                    };
                    assert_eq!(
                        got[i].raw as u64 & mask,
                        wrapped & mask,
                        "{}.{}",
                        spec.name,
                        spec.signals[i].name
                    );
                }
            }
        }
    }
}

/// A correct sensor stream at the period (`n` frames of a small sine), for the targets that
/// check a configuration by running it.
fn nominal_sensor_frames(n: u32) -> impl Iterator<Item = CanFrame> {
    (0..n).map(|k| {
        let x = f64::from(k) * 0.05;
        SensorSample {
            position_m: 0.01 * x.sin(),
            accel_mps2: -0.01 * x.sin(),
        }
        .encode_with_counter(k as u8)
        .expect("in range")
    })
}

/// The ECU configuration parser on any text: a configuration it accepts runs, and its node
/// commands finite values within its own `limits.v_max` on a nominal sensor stream.
pub fn ecu_config(data: &[u8]) {
    let Some(text) = text(data) else { return };
    let Ok(cfg) = EcuConfig::from_toml_str(text, "fuzz.toml") else {
        return;
    };
    let mut node = EcuNode::new(&cfg);
    for (k, frame) in nominal_sensor_frames(20).enumerate() {
        let t = (k as u64 + 1) * cfg.period_us;
        node.on_tick(t);
        node.on_frame(&RxFrame { frame, t_us: t });
        let v = node.v_applied();
        assert!(
            v.is_finite() && v.abs() <= cfg.limits.v_max * (1.0 + 1e-9),
            "v = {v}"
        );
        assert_ne!(
            node.mode(),
            EcuMode::Fault,
            "an accepted configuration went FAULT"
        );
    }
}

/// The rig calibration parser on any text: what it accepts validates again (validation is a
/// function of the value), and builds a bench node.
pub fn rig_calibration(data: &[u8]) {
    let Some(text) = text(data) else { return };
    let Ok(cal) = rig_bridge::calibration::Calibration::from_toml_str(text, "fuzz.toml") else {
        return;
    };
    cal.validate("fuzz.toml")
        .expect("an accepted calibration validates again");
    let _ = rig_bridge::node::BridgeNode::new(cal, 1000, rig_bridge::node::RoadPlay::Hold);
}

/// The plant scenario parser on any text: a scenario it accepts builds its simulation, which
/// runs 200 cycles with a finite state.
pub fn plant_scenario(data: &[u8]) {
    let Some(text) = text(data) else { return };
    // A directory that does not exist: a relative `csv:` road is not found, never read.
    let path = Path::new("/nonexistent/fuzz/scenario.toml");
    let Ok(sc) = plant_emulator::scenario::Scenario::parse(text, path) else {
        return;
    };
    let Ok(mut sim) = sc.build_sim() else { return };
    let dt = sc.cycle_s();
    for _ in 0..200 {
        let o = sim.step(0.0, dt);
        assert!(o.state.iter().all(|x| x.is_finite()), "state {:?}", o.state);
    }
}

/// The ECU node (car preset) fed any frame sequence with any timestamps, ticked when due as the
/// shell does:
/// - never a command in answer to a rejected (or stale) frame;
/// - every command frame decodes to a finite v within the configured limit;
/// - never a transition outside the supervisor's graph (`ecu::supervisor::TRANSITIONS`);
/// - never FAULT: frames carry bounded integers, so FAULT would mean a NaN entered the state.
pub fn ecu_node(data: &[u8]) {
    // Parsed and validated once: each execution starts from a copy of the fresh node.
    static FRESH: OnceLock<(EcuConfig, EcuNode)> = OnceLock::new();
    let (cfg, fresh) = FRESH.get_or_init(|| {
        let cfg = EcuConfig::car();
        let node = EcuNode::new(&cfg);
        (cfg, node)
    });
    let mut node = fresh.clone();
    let assert_commands = |out: &ecu::node::Outgoing, node: &EcuNode| {
        for f in out.as_slice() {
            if f.raw_id() == Command::SPEC.id {
                let c =
                    Command::decode_unchecked(f.data()).expect("a command the ECU sent decodes");
                assert!(
                    c.v.is_finite() && c.v.abs() <= cfg.limits.v_max + 1e-9,
                    "v = {}",
                    c.v
                );
            }
        }
        assert!(node.v_applied().is_finite());
        assert_ne!(node.mode(), EcuMode::Fault, "FAULT from frames");
    };
    let mut clock = 0u64; // the last time handed to the node: the shell's clock never goes back
    for (t_rx, now, event) in timeline(data) {
        // The shell's due calls before this wake-up (bounded, as the shell's per wake-up).
        for _ in 0..4 {
            match node.next_due_us() {
                Some(due) if due <= now => {
                    clock = clock.max(due);
                    let out = node.on_tick(clock);
                    assert_commands(&out, &node);
                }
                _ => break,
            }
        }
        let out = match event {
            Event::Frame { frame, .. } => {
                let rejected = node.counters().rejected_frames;
                let out = node.on_frame_at(&RxFrame { frame, t_us: t_rx }, now);
                if node.counters().rejected_frames > rejected {
                    assert!(
                        out.as_slice()
                            .iter()
                            .all(|f| f.raw_id() != Command::SPEC.id),
                        "a command answered a rejected frame"
                    );
                }
                out
            }
            Event::Tick => node.on_tick(now),
            Event::BusError(report) => node.on_bus_error(&report, now),
        };
        assert_commands(&out, &node);
    }
    let sup = node.supervisor();
    for from in EcuMode::ALL {
        for to in EcuMode::ALL {
            if sup.transitions_between(*from, *to) > 0 {
                assert!(is_transition(*from, *to), "{from:?} -> {to:?}");
            }
        }
    }
}

/// The plant node (road 1, dead-zone) fed any frame sequence, cycled at every period boundary
/// the timeline passes (at most 8 per record, then it skips ahead, as a stalled shell would;
/// at most 128 per input, more than the node's longest period (UnsprungMonitor's), which bounds
/// an execution's time): the simulated state stays finite, and the force it applies comes from
/// an accepted command.
pub fn plant_node(data: &[u8]) {
    static SCENARIO: OnceLock<plant_emulator::scenario::Scenario> = OnceLock::new();
    let sc = SCENARIO.get_or_init(|| {
        plant_emulator::scenario::Scenario::parse(
            include_str!("../../scenarios/road1-dead-zone.toml"),
            Path::new("scenarios/road1-dead-zone.toml"),
        )
        .expect("the shipped scenario")
    });
    let cycle_us = (sc.cycle_s() * 1e6).round() as u64;
    let mut node = sc.build_node().expect("the shipped scenario builds");
    let mut accepted_v: Vec<f64> = vec![0.0];
    let mut next_cycle_us = cycle_us;
    let mut budget = 128u32;
    for (t_rx, now, event) in timeline(data) {
        for _ in 0..8 {
            if next_cycle_us > now || budget == 0 {
                break;
            }
            budget -= 1;
            node.cycle(next_cycle_us);
            next_cycle_us += cycle_us;
            if let Some(o) = node.last_output() {
                assert!(o.state.iter().all(|x| x.is_finite()), "state {:?}", o.state);
                assert!(
                    accepted_v.iter().any(|v| (v - o.command_v).abs() < 1e-9),
                    "applied v = {} was never commanded",
                    o.command_v
                );
            }
        }
        next_cycle_us = next_cycle_us.max(now.next_multiple_of(cycle_us));
        match event {
            Event::Frame { frame, .. } => {
                if let plant_emulator::node::FrameEvent::Accepted(c) =
                    node.on_frame(&RxFrame { frame, t_us: t_rx })
                {
                    accepted_v.push(c.v);
                }
            }
            Event::Tick => {}
            Event::BusError(report) => {
                node.on_bus_error(&report, now);
            }
        }
    }
}

/// A CAN error report as a record (kind 3), for seeds: `class` as in `linux/can/error.h`.
pub fn bus_error_record(dt_us: u16, class: u16, data: [u8; 8]) -> Vec<u8> {
    let mut r = vec![3];
    r.extend_from_slice(&dt_us.to_le_bytes());
    r.extend_from_slice(&class.to_le_bytes());
    r.extend_from_slice(&data);
    r
}

/// The corpus seeds of a frame-sequence target from a candump capture.
pub fn seed_from_capture(text: &str, channel: &str) -> Vec<u8> {
    let entries: Vec<LogEntry> = LogReader::new(text.as_bytes()).flatten().collect();
    records::from_capture(&entries, channel)
}

/// The UDS server (`diag`) on request sequences: a record is `[len, flags, dt_ms, bytes...]`
/// (bit 0 of `flags`: functional addressing; bit 1: a live sample first, its SAFE reason and
/// fault flags from the upper bits, which moves the fault memory; bit 2: a new operation
/// cycle; `dt_ms` the time since the previous request). Any
/// response is a positive one (its service id + 0x40) or `[0x7F, sid, nrc]` with an NRC of
/// ISO 14229-1; none is longer than an ISO-TP message (4095 bytes); a functional request never
/// gets 0x11, 0x12, 0x31, 0x7E or 0x7F; the session is always a declared one. With a secret
/// the input cannot know, security never unlocks: no sendKey, no write (0x2E) and no routine
/// (0x31) is ever answered positively, and the application never sees a write or a routine.
pub fn uds_server(data: &[u8]) {
    use diag::{
        Application, Description, Identification, LiveData, Refusal, Reply, Routine, RoutineOp,
        RoutineReply, Security, UdsServer,
    };
    /// Counts what reaches it; accepts everything.
    struct Counting(u32);
    impl Application for Counting {
        fn read_value(&self, _key: &str) -> Option<f64> {
            Some(1.0)
        }
        fn write_value(&mut self, _key: &str, _value: f64) -> Result<(), Refusal> {
            self.0 += 1;
            Ok(())
        }
        fn reset(&mut self) -> Result<(), Refusal> {
            Ok(())
        }
        fn routine(&mut self, _r: &Routine, _op: RoutineOp) -> Result<RoutineReply, Refusal> {
            self.0 += 1;
            Ok(RoutineReply::Running)
        }
        fn fill_seed(&mut self, seed: &mut [u8]) {
            seed.fill(0xA5);
        }
    }
    static DESC: OnceLock<Description> = OnceLock::new();
    let desc = DESC.get_or_init(|| Description::shipped().expect("shipped description"));
    let mut server = UdsServer::new(desc.clone(), Identification::default())
        .with_security(Some(b"not-in-the-input-0123".to_vec()), Security::new(desc));
    let mut app = Counting(0);
    let live = LiveData {
        d1_hat: f64::NAN,
        sigma: -1e9,
        ..LiveData::default()
    };
    let (mut rest, mut now_us) = (data, 0u64);
    while rest.len() >= 3 {
        let (len, flags, dt) = (rest[0] as usize, rest[1], rest[2]);
        let end = (3 + len).min(rest.len());
        let req = &rest[3..end];
        rest = &rest[end..];
        now_us += u64::from(dt) * 1000;
        let functional = flags & 1 != 0;
        if flags & 2 != 0 {
            server.sample(&LiveData {
                safe_reason: flags >> 5,
                fault_flags: u16::from(flags >> 3) << 1,
                ..live
            });
        }
        if flags & 4 != 0 {
            server.memory_mut().start_cycle();
        }
        if let Reply::Send(r) = server.handle(req, functional, now_us, &live, &mut app) {
            assert!(
                !matches!(r[..], [0x6E, ..] | [0x71, ..] | [0x67, 0x02, ..]),
                "{r:02x?} without the secret"
            );
            assert!(
                !r.is_empty() && r.len() <= 4095,
                "response of {} bytes",
                r.len()
            );
            if r[0] == 0x7F {
                assert_eq!(r.len(), 3);
                assert_eq!(r[1], req[0], "negative response to another service");
                assert!(
                    [
                        0x10, 0x11, 0x12, 0x13, 0x14, 0x21, 0x22, 0x24, 0x31, 0x33, 0x35, 0x36,
                        0x37, 0x78, 0x7E, 0x7F
                    ]
                    .contains(&r[2]),
                    "NRC {:#04x}",
                    r[2]
                );
                if functional {
                    assert!(
                        ![0x11, 0x12, 0x31, 0x7E, 0x7F].contains(&r[2]),
                        "functional NRC {:#04x}",
                        r[2]
                    );
                }
            } else {
                assert_eq!(
                    r[0],
                    req[0].wrapping_add(0x40),
                    "positive response to another service"
                );
            }
        }
        assert!(desc.sessions.iter().any(|s| s.id == server.session()));
        assert_eq!(app.0, 0, "a write or a routine reached the application while locked");
    }
    // The memory's bytes always restore to the same memory (once per input: JSON is slow).
    let m = server.memory();
    let back = diag::FaultMemory::from_bytes(desc, &m.to_bytes()).expect("own bytes restore");
    assert!(back.iter().zip(m.iter()).all(|(a, b)| a.1 == b.1));
}

/// The diagnostic description parser (`dbc/diagnostics.toml`'s schema) on any text: an
/// accepted description has unique, sorted DIDs of a valid length and 11-bit ISO-TP ids, and
/// serves a read of every DID it declares.
pub fn diag_description(data: &[u8]) {
    use diag::{Description, Identification, LiveData, Reply, UdsServer};
    let Some(text) = text(data) else { return };
    let Ok(desc) = Description::parse(text, "fuzz.toml") else {
        return;
    };
    assert!(desc.dids.windows(2).all(|w| w[0].id < w[1].id));
    assert!(desc.isotp.physical_request <= 0x7FF && desc.isotp.physical_response <= 0x7FF);
    let mut server = UdsServer::new(desc.clone(), Identification::default());
    for did in &desc.dids {
        assert!((1..=64).contains(&did.length));
        if did.session_mask & 1 == 0 {
            continue; // not in the default session
        }
        let [hi, lo] = did.id.to_be_bytes();
        let mut app = diag::NoApplication;
        match server.handle(&[0x22, hi, lo], false, 0, &LiveData::default(), &mut app) {
            Reply::Send(r) => assert_eq!(r.len(), 3 + did.length, "DID {:#06x}", did.id),
            Reply::Nothing | Reply::Pending(_) => panic!("no response to a declared DID"),
        }
    }
}

/// Command packets to the XCP slave (each: a length byte 0..=8 and that many bytes, a flags
/// byte: bit 0 fire the control event, bit 1 the status event), with a calibration target that
/// refuses S above 50. Every response is at most 8 bytes and either positive (0xFF) or an
/// error packet with an XCP error code; an error changes no calibration page; no page ever
/// holds a refused value; every DAQ packet is 1..=8 bytes; the running DAQ lists stay within
/// the bus budget.
pub fn xcp_slave(data: &[u8]) {
    use xcp::{Calibrate, Description, Refusal, XcpSlave};
    static DESC: OnceLock<Description> = OnceLock::new();
    struct Cal;
    impl Calibrate for Cal {
        fn calibrate(&mut self, values: &[f32], _apply: bool) -> Result<(), Refusal> {
            if values[0] > 50.0 {
                Err(Refusal::Invalid("S".into()))
            } else {
                Ok(())
            }
        }
    }
    let desc = DESC.get_or_init(Description::shipped);
    let initial: Vec<f32> = (0..desc.characteristics.len()).map(|i| i as f32).collect();
    let mut s = XcpSlave::new(desc.clone(), &initial);
    let mut cal = Cal;
    let _ = s.command(&[0xFF, 0], &mut cal, 0);
    let image: Vec<u8> = (0..desc.measurement_size).map(|i| i as u8).collect();
    s.set_measurements(&image);
    let (mut rest, mut now_us) = (data, 0u64);
    while !rest.is_empty() {
        let len = usize::from(rest[0] % 9);
        let end = (1 + len).min(rest.len());
        let cto = &rest[1..end];
        let flags = rest.get(end).copied().unwrap_or(0);
        rest = &rest[(end + 1).min(rest.len())..];
        now_us += 1000;
        let pages = [s.page_values(0), s.page_values(1)];
        if let Some(r) = s.command(cto, &mut cal, now_us) {
            assert!(!r.is_empty() && r.len() <= 8, "response {r:02x?}");
            match r[0] {
                0xFF => {}
                0xFE => {
                    assert_eq!(r.len(), 2);
                    assert!(
                        [
                            0x00, 0x10, 0x11, 0x20, 0x21, 0x22, 0x23, 0x24, 0x26, 0x27, 0x28, 0x29,
                            0x2A, 0x30, 0x31
                        ]
                        .contains(&r[1]),
                        "error code {:#04x}",
                        r[1]
                    );
                    assert_eq!(
                        [s.page_values(0), s.page_values(1)],
                        pages,
                        "an error changed a page"
                    );
                }
                other => panic!("PID {other:#04x}"),
            }
        }
        assert!(
            s.page_values(0)[0] <= 50.0 && s.page_values(1)[0] <= 50.0,
            "a refused value on a page"
        );
        for ev in [0u16, 1] {
            if flags & (1 << ev) != 0 {
                s.fire_event(ev, now_us, &mut |dto: &[u8]| {
                    assert!((1..=8).contains(&dto.len()), "DTO of {} bytes", dto.len());
                    true
                });
            }
        }
        assert!(s.daq_bits_per_s() <= s.daq_budget_bits_per_s() + 1e-6);
    }
}

/// Any text as `dbc/calibration.toml`. An accepted description has its measurements aligned
/// and packed without overlap inside the measurement area, the characteristics outside it, and
/// a slave on it serves GET_ID's name and every measurement's bytes by SHORT_UPLOAD.
pub fn calibration_description(data: &[u8]) {
    use xcp::{Calibrate, Description, Refusal, XcpSlave};
    struct Any;
    impl Calibrate for Any {
        fn calibrate(&mut self, _: &[f32], _: bool) -> Result<(), Refusal> {
            Ok(())
        }
    }
    let Some(text) = text(data) else { return };
    let Ok(desc) = Description::parse(text, "fuzz.toml") else {
        return;
    };
    let (mb, ms) = (
        u64::from(desc.memory.measurement_base),
        u64::from(desc.measurement_size),
    );
    let mut end = mb;
    for m in &desc.measurements {
        let a = u64::from(m.address);
        assert!(a >= end && a % u64::from(m.ty.size()) == 0, "{}", m.name);
        end = a + u64::from(m.ty.size());
    }
    assert_eq!(end, mb + ms);
    for c in &desc.characteristics {
        let a = u64::from(c.address);
        assert!(
            a + 4 <= mb || a >= mb + ms,
            "{} inside the measurements",
            c.name
        );
    }
    let mut s = XcpSlave::new(desc.clone(), &vec![0.0; desc.characteristics.len()]);
    assert!(s
        .command(&[0xFF, 0], &mut Any, 0)
        .is_some_and(|r| r[0] == 0xFF));
    let r = s.command(&[0xFA, 1], &mut Any, 0).expect("GET_ID answered");
    assert_eq!(r[0], 0xFF);
    for m in &desc.measurements {
        let [a0, a1, a2, a3] = m.address.to_le_bytes();
        let n = m.ty.size() as u8;
        let r = s
            .command(&[0xF4, n, 0, 0, a0, a1, a2, a3], &mut Any, 0)
            .expect("answered");
        assert_eq!((r[0], r.len()), (0xFF, 1 + usize::from(n)), "{}", m.name);
    }
}
