//! The sans-IO node from synthetic frame sequences in virtual time: every supervisor
//! transition and timeout, status frames, no command from a bad or stale frame.
use can_protocol::{
    AppMessage, CanFrame, Command, EcuMode, EcuStats, EcuStatus, RxFrame, Sender, SensorSample,
};
use ecu::config::EcuConfig;
use ecu::controller::{LdoSmc, LdoSmcParams, ObserverForm};
use ecu::core::{AnyController, EcuCore};
use ecu::node::{EcuNode, Outgoing};
use embedded_can::Frame as _;

fn cfg() -> EcuConfig {
    let mut c = EcuConfig::car();
    c.supervisor.init_good_frames = 5;
    c.supervisor.max_hold_cycles = 2;
    c.supervisor.recover_good_frames = 8;
    // These streams hold the body still whatever the command (the law saturates against it):
    // the plausibility monitor rightly calls that implausible. It is tested in tests/safety.rs
    // and below, not here.
    c.monitor.plausibility = false;
    c
}

struct Rig {
    node: EcuNode,
    tx: Sender<SensorSample>,
    t: u64,
}

impl Rig {
    fn new(c: &EcuConfig) -> Self {
        Rig {
            node: EcuNode::new(c),
            tx: Sender::new(),
            t: 0,
        }
    }
    fn frame(&mut self, x: f64) -> CanFrame {
        self.tx
            .encode(&SensorSample {
                position_m: x,
                accel_mps2: 0.0,
            })
            .unwrap()
    }
    /// One 1 ms cycle with a good frame: the commands and the tick's frames.
    fn good(&mut self) -> (Vec<Command>, Outgoing) {
        self.t += 1000;
        let f = self.frame(0.001);
        let out = self.node.on_frame(&RxFrame {
            frame: f,
            t_us: self.t,
        });
        let tick = self.node.on_tick(self.t + 10);
        (commands(&out), tick)
    }
    /// One cycle whose frame is processed 2 ms after its receive stamp (stale).
    fn stale(&mut self) -> Outgoing {
        self.t += 1000;
        let f = self.frame(0.001);
        self.node.on_frame_at(
            &RxFrame {
                frame: f,
                t_us: self.t,
            },
            self.t + 2000,
        )
    }
    /// One cycle without a frame, ticked after the frame's deadline (period + 500 us slack).
    fn silent(&mut self) -> Vec<Command> {
        self.t += 1000;
        commands(&self.node.on_tick(self.t + 600))
    }
}

fn commands(o: &Outgoing) -> Vec<Command> {
    o.as_slice()
        .iter()
        .filter(|f| f.raw_id() == Command::SPEC.id)
        .map(|f| Command::decode_unchecked(f.data()).unwrap())
        .collect()
}

fn active_rig() -> Rig {
    let mut r = Rig::new(&cfg());
    for _ in 0..5 {
        r.good();
    }
    assert_eq!(r.node.mode(), EcuMode::Active);
    r
}

#[test]
fn init_sends_zero_commands_until_n_good_frames() {
    let mut r = Rig::new(&cfg());
    for k in 0..4 {
        let (c, _) = r.good();
        assert_eq!(c.len(), 1, "one command per good frame");
        assert_eq!((c[0].mode, c[0].v), (EcuMode::Init, 0.0), "frame {k}");
    }
    let (c, _) = r.good();
    assert_eq!(c[0].mode, EcuMode::Active);
    assert_eq!(r.node.supervisor().transitions(), 1);
}

#[test]
fn command_echoes_the_sensor_counter() {
    let mut r = Rig::new(&cfg());
    for k in 0..20u8 {
        let (c, _) = r.good();
        assert_eq!(c[0].sensor_counter_echo, k % 16);
    }
}

#[test]
fn corrupted_frame_yields_no_command_and_degrades() {
    let mut r = active_rig();
    r.t += 1000;
    let mut f = r.frame(0.001);
    f.data_mut()[3] ^= 0x40; // CRC no longer matches
    let out = r.node.on_frame(&RxFrame {
        frame: f,
        t_us: r.t,
    });
    assert!(commands(&out).is_empty());
    assert_eq!(r.node.mode(), EcuMode::Degraded);
    assert_eq!(r.node.counters().rejected_frames, 1);
    // the missed cycle is covered by a held command from the watchdog
    let held = commands(&r.node.on_tick(r.t + 600));
    assert_eq!(held.len(), 1);
    assert_eq!(held[0].mode, EcuMode::Degraded);
    // E2E (E2EMaxDeltaCounter 5): the frame after a lost one is in sequence and answered
    let (c, _) = r.good();
    assert_eq!(c.len(), 1);
    assert_eq!(c[0].mode, EcuMode::Active);
    assert_eq!(r.node.counters().rejected_frames, 1);
}

#[test]
fn stale_frame_is_rejected() {
    let mut r = active_rig();
    let out = r.stale();
    assert!(commands(&out).is_empty());
    assert_eq!(r.node.counters().stale_frames, 1);
    assert_eq!(r.node.mode(), EcuMode::Degraded);
}

#[test]
fn a_stale_frame_does_not_make_the_next_fresh_frame_a_counter_jump() {
    let mut r = active_rig();
    let stale = r.stale();
    assert!(commands(&stale).is_empty());
    let rejected = r.node.counters().rejected_frames;
    let (c, _) = r.good();
    assert_eq!(c.len(), 1, "the fresh frame after a stale one is answered");
    assert_eq!(
        r.node.counters().rejected_frames,
        rejected,
        "and not rejected"
    );
}

#[test]
fn missed_frames_hold_k_cycles_then_zero_then_safe_after_t_safe() {
    let mut r = active_rig();
    let (last, _) = r.good();
    let v_last = last[0].v;
    let c1 = r.silent();
    let c2 = r.silent();
    assert_eq!(c1.len(), 1);
    assert_eq!((c1[0].mode, c1[0].v), (EcuMode::Degraded, v_last));
    assert_eq!((c2[0].mode, c2[0].v), (EcuMode::Degraded, v_last));
    let c3 = r.silent();
    assert_eq!(
        (c3[0].mode, c3[0].v),
        (EcuMode::Degraded, 0.0),
        "past K: zero"
    );
    let mut safe_at = None;
    for k in 4..10 {
        let c = r.silent();
        if c.iter().any(|c| c.mode == EcuMode::Safe) {
            safe_at = Some(k);
            assert!(c.iter().all(|c| c.v == 0.0));
            break;
        }
    }
    // last good frame at t0, ticks at t0 + k ms + 0.6 ms: SAFE once more than T_safe = 5 ms
    // passed, at the 5th silent cycle (t0 + 5.6 ms)
    assert_eq!(safe_at, Some(5));
    assert_eq!(r.node.mode(), EcuMode::Safe);
    assert!(r.node.status().fault_sensor_timeout);
    assert!(
        r.silent().is_empty(),
        "SAFE: nothing without a sensor frame"
    );
}

#[test]
fn safe_recovers_after_m_good_frames_bumplessly() {
    let mut r = active_rig();
    for _ in 0..8 {
        r.silent();
    }
    assert_eq!(r.node.mode(), EcuMode::Safe);
    for k in 0..7 {
        let (c, _) = r.good();
        assert_eq!((c[0].mode, c[0].v), (EcuMode::Safe, 0.0), "frame {k}");
    }
    let (c, _) = r.good();
    assert_eq!(c[0].mode, EcuMode::Active);
    // bumpless: the observer was re-initialised on this frame, so the first active command
    // is what the same measurement gives a freshly started controller, not a wound-up value
    assert!(c[0].v.abs() < 50.0, "first command after SAFE: {}", c[0].v);
    assert_eq!(
        r.node
            .supervisor()
            .transitions_between(EcuMode::Safe, EcuMode::Active),
        1
    );
}

#[test]
fn non_finite_output_latches_fault() {
    let c = cfg();
    let p = LdoSmcParams {
        k0: 1e-320,
        ..LdoSmcParams::car()
    }; // v overflows
    let mut core = c.build_core();
    core.controller = AnyController::LdoSmc(LdoSmc::new(p, ObserverForm::MeasuredAccel2, 1e-3));
    let core: EcuCore = core;
    let mut r = Rig {
        node: EcuNode::from_core(core, &c),
        tx: Sender::new(),
        t: 0,
    };
    for _ in 0..5 {
        r.good();
    }
    assert_eq!(r.node.mode(), EcuMode::Fault);
    for _ in 0..20 {
        let (c, _) = r.good();
        assert_eq!((c[0].mode, c[0].v), (EcuMode::Fault, 0.0));
    }
    assert!(r.node.status().fault_non_finite);
}

#[test]
fn status_every_10_ms_and_stats_every_100_ms_show_transitions() {
    let mut r = Rig::new(&cfg());
    let (mut n_status, mut n_stats) = (0, 0);
    let mut last_status = None;
    let mut last_stats = None;
    for _ in 0..1000 {
        let (_, tick) = r.good();
        for f in tick.as_slice() {
            if f.raw_id() == EcuStatus::SPEC.id {
                n_status += 1;
                last_status = EcuStatus::decode_unchecked(f.data());
            }
            if f.raw_id() == EcuStats::SPEC.id {
                n_stats += 1;
                last_stats = EcuStats::decode_unchecked(f.data());
            }
        }
    }
    assert_eq!((n_status, n_stats), (100, 10));
    assert_eq!(last_status.unwrap().state, EcuMode::Active);
    assert_eq!(last_stats.unwrap().state_transitions, 1);
}

#[test]
fn shutdown_sends_safe_command_and_final_status() {
    let mut r = active_rig();
    let out = r.node.shutdown();
    let c = commands(&out);
    assert_eq!((c[0].mode, c[0].v), (EcuMode::Safe, 0.0));
    let st = out
        .as_slice()
        .iter()
        .find(|f| f.raw_id() == EcuStatus::SPEC.id)
        .and_then(|f| EcuStatus::decode_unchecked(f.data()))
        .unwrap();
    assert_eq!(st.state, EcuMode::Safe);
}

#[test]
fn waking_only_when_due_reaches_safe_exactly_at_t_safe_after_the_last_good_frame() {
    // The shell sleeps until next_due_us (or a frame): after the last good frame, following
    // only those wake-ups must put SAFE on the bus at last_good + T_safe (+1 us), not later.
    let c = cfg();
    let mut r = active_rig();
    let (_, _) = r.good();
    let last_good = r.t;
    let mut safe_at = None;
    for _ in 0..50 {
        let due = r.node.next_due_us().expect("a deadline is pending");
        assert!(due > last_good, "due {due} not after the last good frame");
        let out = commands(&r.node.on_tick(due));
        if out.iter().any(|c| c.mode == EcuMode::Safe) {
            safe_at = Some(due);
            break;
        }
    }
    assert_eq!(safe_at, Some(last_good + c.supervisor.t_safe_us + 1));
    assert_eq!(r.node.mode(), EcuMode::Safe);
}

#[test]
fn a_late_tick_sends_no_hold_for_a_cycle_that_is_over() {
    // cfg(): deadline = last good + period + 500 us slack. Ticked 1.7 ms after the first
    // missed deadline: that cycle is over (no command for it), the second one is current.
    let mut r = active_rig();
    let (_, _) = r.good();
    let t = r.t;
    let late = commands(&r.node.on_tick(t + 1500 + 1700));
    assert_eq!(late.len(), 1, "{late:?}");
    assert_eq!(late[0].mode, EcuMode::Degraded);
    assert_eq!(r.node.counters().late_holds_skipped, 1);
    assert_eq!(r.node.counters().held_commands, 1);
    assert_eq!(r.node.counters().missed_cycles, 2);
}
