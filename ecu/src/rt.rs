//! The ECU on the real-time shell (`rt-shell`): event-driven on SprungSensors, with a tick
//! every period between frames (the supervisor's watchdog, status frames).
//!
//! The command is computed and sent in the wake-up of the sensor frame that triggered it: a
//! time-triggered loop would free-run against the plant's sampling clock and reach the
//! actuator 0 to 1 ms after its sample, drifting (docs/DESIGN.md). The shell wakes at
//! [`EcuNode::next_due_us`] (a missed cycle, the SAFE deadline, a status frame) or at the next
//! tick, whichever is first.

use crate::config::EcuConfig;
use crate::node::{EcuNode, Outgoing};
use crate::self_test::{SelfTestParams, SelfTestReport};
use can_protocol::{
    AppMessage, BusErrorReport, BusState, CanFrame, Command, EcuLatency, EcuMode, RxFrame,
};
use rt_shell::telemetry::LatencySummary;
use rt_shell::RtNode;

/// What the telemetry thread logs when it changes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct EcuRtStatus {
    /// Supervisor state.
    pub mode: EcuMode,
    /// CAN controller state as the node sees it.
    pub bus: BusState,
}

/// The live values the control thread publishes for diagnostics every [`LIVE_PERIOD_US`],
/// through a `triple_buffer` (wait-free for the writer, no allocation; the reader always
/// gets the latest).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct EcuLive {
    /// Incremented with every publication.
    pub seq: u64,
    /// The values, as the diagnostic server reads them. Fault flags bit 0 up: sensor
    /// timeout, sensor invalid, non-finite, overrun, transmit overflow, saturated, rate
    /// limited, degraded.
    pub data: diag::LiveData,
    /// The actuator self-test's state.
    pub self_test: SelfTestReport,
}

/// One sample of the measurements of `dbc/calibration.toml`, taken in the control thread
/// when an XCP event's message goes out (the XCP thread turns it into DAQ packets).
#[derive(Debug, Clone, Copy)]
pub struct XcpSample {
    /// Event channel.
    pub event: u16,
    /// When the message went out [us, the control loop's clock].
    pub t_us: u64,
    /// One value per measurement, in the description's order.
    pub values: [f64; xcp::description::MAX_MEASUREMENTS],
}

/// What another thread asks of the control thread, taken between two cycles.
// The ring's slots are sized once for the largest request; boxing the configuration would
// make the control thread free it.
#[allow(clippy::large_enum_variant)]
#[derive(Debug)]
pub enum ControlRequest {
    /// A configuration the validator accepted (only its on-line tunable fields are applied);
    /// `needs_safe`: a value that may change only in SAFE differs from the running one.
    Retune {
        /// The configuration.
        cfg: EcuConfig,
        /// Refused unless SAFE.
        needs_safe: bool,
    },
    /// Replace the node by this fresh one (0x11 ECUReset), only in INIT or SAFE. It was built
    /// by the requesting thread, and the node it replaces goes back in the answer, so the
    /// control thread neither allocates nor frees.
    Reset(Box<EcuNode>),
    /// Start the actuator self-test (only in SAFE with the force at zero).
    SelfTestStart(SelfTestParams),
    /// Stop it (refused when none runs).
    SelfTestStop,
}

/// A [`ControlRequest`] with its sequence number.
#[derive(Debug)]
pub struct ControlMessage {
    /// Echoed in the answer.
    pub seq: u32,
    /// The request.
    pub request: ControlRequest,
}

/// The control thread's answer to a [`ControlMessage`].
#[derive(Debug)]
pub struct ControlAck {
    /// The request's `seq`.
    pub seq: u32,
    /// Done (false: refused in this state).
    pub applied: bool,
    /// A reset's node to free: the replaced one, or the refused new one.
    pub node: Option<Box<EcuNode>>,
}

/// The control thread's end of the request link (wait-free `rtrb` rings, allocated at
/// construction).
#[derive(Debug)]
pub struct ControlLink {
    requests: rtrb::Consumer<ControlMessage>,
    acks: rtrb::Producer<ControlAck>,
}

/// The requesting end (one at a time: [`crate::authority::CalibrationAuthority`] owns it).
#[derive(Debug)]
pub struct ControlRemote {
    requests: rtrb::Producer<ControlMessage>,
    acks: rtrb::Consumer<ControlAck>,
    seq: u32,
}

/// How long a request waits for the control thread's answer (a live loop answers within a
/// period; a hung one is the watchdog's).
const CONTROL_WAIT: std::time::Duration = std::time::Duration::from_millis(200);

/// The control loop did not answer in time (or its ring was full).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct NotAnswered;

impl ControlLink {
    /// Both ends.
    pub fn new() -> (Self, ControlRemote) {
        let (requests_tx, requests) = rtrb::RingBuffer::new(4);
        let (acks, acks_rx) = rtrb::RingBuffer::new(4);
        (
            Self { requests, acks },
            ControlRemote {
                requests: requests_tx,
                acks: acks_rx,
                seq: 0,
            },
        )
    }
}

impl ControlRemote {
    /// Queues `request` without waiting; returns its sequence number (answers to earlier
    /// requests still waiting are dropped here, in this thread).
    pub fn send(&mut self, request: ControlRequest) -> Result<u32, NotAnswered> {
        self.seq = self.seq.wrapping_add(1);
        while self.acks.pop().is_ok() {}
        self.requests
            .push(ControlMessage {
                seq: self.seq,
                request,
            })
            .map_err(|_| NotAnswered)?;
        Ok(self.seq)
    }

    /// An answer, if one has come.
    pub fn try_ack(&mut self) -> Option<ControlAck> {
        self.acks.pop().ok()
    }

    /// Sends `request` and waits for its answer.
    pub fn request(&mut self, request: ControlRequest) -> Result<ControlAck, NotAnswered> {
        let seq = self.send(request)?;
        let until = std::time::Instant::now() + CONTROL_WAIT;
        while std::time::Instant::now() < until {
            match self.try_ack() {
                Some(a) if a.seq == seq => return Ok(a),
                Some(_) => {}
                None => std::thread::sleep(std::time::Duration::from_micros(200)),
            }
        }
        Err(NotAnswered)
    }
}

/// What the control thread samples for a measurement.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MeasurementSource {
    /// Estimate x1 [m].
    X1Hat,
    /// Estimate x2 [m/s].
    X2Hat,
    /// d1_hat [m/s^2].
    D1Hat,
    /// sigma [m/s].
    Sigma,
    /// The law's command before the limits.
    VRequest,
    /// The command sent.
    VApplied,
    /// Measured acceleration [m/s^2].
    Accel,
    /// Measured position [m].
    Position,
    /// Reaction time p99 [us].
    ReactionP99,
    /// Control cycles (command frames sent) since start.
    Cycle,
    /// Fault flags (as the live values).
    FaultFlags,
    /// Supervisor state.
    Mode,
}

impl MeasurementSource {
    /// The source of the measurement called `name` in `dbc/calibration.toml`.
    pub fn from_name(name: &str) -> Option<Self> {
        Some(match name {
            "x1_hat" => Self::X1Hat,
            "x2_hat" => Self::X2Hat,
            "d1_hat" => Self::D1Hat,
            "sigma" => Self::Sigma,
            "v_request" => Self::VRequest,
            "v_applied" => Self::VApplied,
            "accel" => Self::Accel,
            "position" => Self::Position,
            "reaction_p99_us" => Self::ReactionP99,
            "cycle" => Self::Cycle,
            "fault_flags" => Self::FaultFlags,
            "mode" => Self::Mode,
            _ => return None,
        })
    }
}

/// The control thread's end of the XCP link: samples out, validated configurations in.
/// Wait-free rings (`rtrb`), allocated at construction; a full sample ring drops the sample
/// (counted), it never waits.
#[derive(Debug)]
pub struct XcpLink {
    sources: Vec<MeasurementSource>,
    /// (event channel, CAN id of the message that fires it).
    events: Vec<(u16, u32)>,
    samples: rtrb::Producer<XcpSample>,
    cycles: u64,
    dropped: u64,
}

/// The XCP thread's end of the link: samples from the control thread.
pub type XcpLinkRemote = rtrb::Consumer<XcpSample>;

/// Samples the ring holds (0.25 s of 1 kHz events): the XCP thread drains it every poll.
pub const XCP_SAMPLE_RING: usize = 256;

impl XcpLink {
    /// Both ends for `desc`; an error names a measurement the control thread has no source for.
    pub fn new(desc: &xcp::Description) -> Result<(Self, XcpLinkRemote), String> {
        let sources = desc
            .measurements
            .iter()
            .map(|m| {
                MeasurementSource::from_name(&m.name).ok_or_else(|| {
                    format!(
                        "dbc/calibration.toml: measurement `{}` has no source in the ECU",
                        m.name
                    )
                })
            })
            .collect::<Result<Vec<_>, _>>()?;
        let events = desc
            .events
            .iter()
            .map(|e| (e.channel, e.message.id))
            .collect();
        let (samples, samples_rx) = rtrb::RingBuffer::new(XCP_SAMPLE_RING);
        Ok((
            Self {
                sources,
                events,
                samples,
                cycles: 0,
                dropped: 0,
            },
            samples_rx,
        ))
    }

    /// Samples dropped because the ring was full.
    pub fn dropped(&self) -> u64 {
        self.dropped
    }
}

/// How often the live values are refreshed [us] (the EcuStatus period).
pub const LIVE_PERIOD_US: u64 = 10_000;

/// An [`EcuNode`] as the control loop runs it.
#[derive(Debug)]
pub struct EcuRt {
    node: EcuNode,
    period_us: u64,
    next_tick_us: u64,
    last_mode: EcuMode,
    safe_entries: u64,
    stall_at_us: Option<u64>,
    live_tx: Option<triple_buffer::Input<EcuLive>>,
    live_seq: u64,
    next_live_us: u64,
    reaction_p99_us: f64,
    xcp: Option<XcpLink>,
    control: Option<ControlLink>,
}

impl EcuRt {
    /// `node`, ticked every `period_us` from `start_us`.
    pub fn new(node: EcuNode, period_us: u64, start_us: u64) -> Self {
        let last_mode = node.mode();
        Self {
            node,
            period_us,
            next_tick_us: start_us,
            last_mode,
            safe_entries: 0,
            stall_at_us: None,
            live_tx: None,
            live_seq: 0,
            next_live_us: start_us,
            reaction_p99_us: 0.0,
            xcp: None,
            control: None,
        }
    }

    /// For the watchdog test only: from `at_us` on, the loop hangs in its next due call (the
    /// thread sleeps for ever, the process and its other threads live on), as a loop stuck on
    /// a bug would.
    pub fn stall_at(mut self, at_us: u64) -> Self {
        self.stall_at_us = Some(at_us);
        self
    }

    /// Publishes the live values every [`LIVE_PERIOD_US`] into `tx` (the diagnostics read
    /// the other end).
    pub fn with_live(mut self, tx: triple_buffer::Input<EcuLive>) -> Self {
        self.live_tx = Some(tx);
        self
    }

    /// Samples the XCP measurements into `link`.
    pub fn with_xcp(mut self, link: XcpLink) -> Self {
        self.xcp = Some(link);
        self
    }

    /// Takes the requests of `link` (calibrations, resets, the self-test) between cycles.
    pub fn with_control(mut self, link: ControlLink) -> Self {
        self.control = Some(link);
        self
    }

    /// The XCP link, if any.
    pub fn xcp(&self) -> Option<&XcpLink> {
        self.xcp.as_ref()
    }

    /// Takes the other threads' requests before the cycle runs (so a change lands between two
    /// cycles). Wait-free pops and pushes; nothing allocated or freed here.
    fn take_requests(&mut self) {
        let Some(link) = self.control.as_mut() else {
            return;
        };
        while let Ok(m) = link.requests.pop() {
            let mode = self.node.mode();
            let (applied, node) = match m.request {
                ControlRequest::Retune { cfg, needs_safe } => {
                    let ok = !needs_safe || mode == EcuMode::Safe;
                    if ok {
                        self.node.retune(&cfg);
                    }
                    (ok, None)
                }
                ControlRequest::Reset(mut fresh) => {
                    let ok = matches!(mode, EcuMode::Safe | EcuMode::Init);
                    if ok {
                        std::mem::swap(&mut self.node, &mut *fresh); // `fresh` now the old one
                        self.last_mode = self.node.mode();
                    }
                    (ok, Some(fresh))
                }
                ControlRequest::SelfTestStart(p) => (self.node.start_self_test(p), None),
                ControlRequest::SelfTestStop => (self.node.stop_self_test(), None),
            };
            // 4 slots, one request at a time; were it full, a reset's node would be freed here.
            let _ = link.acks.push(ControlAck {
                seq: m.seq,
                applied,
                node,
            });
        }
    }

    fn sample_xcp(&mut self, out: &Outgoing, now_us: u64) {
        let Some(link) = self.xcp.as_mut() else {
            return;
        };
        for f in out.as_slice() {
            let id = f.raw_id();
            if id == Command::SPEC.id {
                link.cycles += 1;
            }
            let Some(&(event, _)) = link.events.iter().find(|&&(_, eid)| eid == id) else {
                continue;
            };
            let st = self.node.status();
            let (y, est) = self.node.last_sample();
            let control = self.node.last_control();
            let mut values = [0.0; xcp::description::MAX_MEASUREMENTS];
            for (v, s) in values.iter_mut().zip(&link.sources) {
                *v = match s {
                    MeasurementSource::X1Hat => est.x1,
                    MeasurementSource::X2Hat => est.x2,
                    MeasurementSource::D1Hat => control.d1_hat,
                    MeasurementSource::Sigma => control.sigma,
                    MeasurementSource::VRequest => control.v,
                    MeasurementSource::VApplied => self.node.v_applied(),
                    MeasurementSource::Accel => y.accel_mps2,
                    MeasurementSource::Position => y.position_m,
                    MeasurementSource::ReactionP99 => self.reaction_p99_us,
                    MeasurementSource::Cycle => link.cycles as f64,
                    MeasurementSource::FaultFlags => f64::from(fault_flags(&st)),
                    MeasurementSource::Mode => f64::from(u8::from(self.node.mode())),
                };
            }
            if link
                .samples
                .push(XcpSample {
                    event,
                    t_us: now_us,
                    values,
                })
                .is_err()
            {
                link.dropped += 1;
            }
        }
    }

    /// The node.
    pub fn node(&self) -> &EcuNode {
        &self.node
    }

    /// Entries into SAFE since start.
    pub fn safe_entries(&self) -> u64 {
        self.safe_entries
    }

    fn track(&mut self, out: &Outgoing, now_us: u64) {
        self.sample_xcp(out, now_us);
        if self.live_tx.is_some() && now_us >= self.next_live_us {
            self.next_live_us = now_us + LIVE_PERIOD_US;
            self.live_seq += 1;
            let st = self.node.status();
            let c = self.node.counters();
            let live = EcuLive {
                seq: self.live_seq,
                data: diag::LiveData {
                    ecu_mode: u8::from(self.node.mode()),
                    fault_flags: fault_flags(&st),
                    d1_hat: st.d1_hat,
                    sigma: st.sigma,
                    command: self.node.v_applied(),
                    good_frames: c.good_frames,
                    rejected_frames: c.rejected_frames,
                    reaction_p99_us: self.reaction_p99_us,
                    safe_reason: u8::from(self.node.supervisor().reason()),
                },
                self_test: self.node.self_test_report(),
            };
            if let Some(tx) = self.live_tx.as_mut() {
                tx.write(live);
            }
        }
        let mode = self.node.mode();
        if mode != self.last_mode && mode == EcuMode::Safe {
            self.safe_entries += 1;
        }
        self.last_mode = mode;
    }
}

impl RtNode for EcuRt {
    type Out = Outgoing;
    type Status = EcuRtStatus;

    fn on_frame(&mut self, rx: &RxFrame, now_us: u64) -> Outgoing {
        // The reaction: the command goes out before the services' work (after_send).
        self.node.on_frame_at(rx, now_us)
    }

    fn on_bus_error(&mut self, report: &BusErrorReport, t_us: u64) -> Outgoing {
        self.node.on_bus_error(report, t_us)
    }

    fn after_send(&mut self, out: &Outgoing, now_us: u64) {
        self.track(out, now_us);
        // Requests that arrived meanwhile apply from the next call on.
        self.take_requests();
    }

    fn next_due_us(&self) -> u64 {
        self.node
            .next_due_us()
            .map_or(self.next_tick_us, |d| d.min(self.next_tick_us))
    }

    fn on_due(&mut self, now_us: u64) -> Outgoing {
        if self.stall_at_us.is_some_and(|t| now_us >= t) {
            loop {
                std::thread::park();
            }
        }
        let out = self.node.on_tick(now_us);
        if now_us >= self.next_tick_us {
            self.next_tick_us += self.period_us;
            if self.next_tick_us <= now_us {
                self.next_tick_us = now_us + self.period_us; // fell behind: do not burst
            }
        }
        out
    }

    fn is_reaction(&self, frame: &CanFrame) -> bool {
        frame.raw_id() == Command::SPEC.id
    }

    fn on_tx_dropped(&mut self) {
        self.node.record_tx_dropped();
    }

    fn on_overrun(&mut self) {
        self.node.record_overrun();
    }

    fn set_latency(&mut self, s: LatencySummary) {
        if s.count > 0 {
            self.reaction_p99_us = s.p99_us;
            self.node.set_latency(EcuLatency {
                p50_us: s.p50_us,
                p99_us: s.p99_us,
                p999_us: s.p999_us,
                max_us: s.max_us,
            });
        }
    }

    fn status(&self) -> EcuRtStatus {
        EcuRtStatus {
            mode: self.node.mode(),
            bus: self.node.bus_health().state(),
        }
    }

    fn shutdown(&mut self) -> Outgoing {
        self.node.shutdown()
    }
}

/// The fault flags of `st`, bit 0 up: sensor timeout, sensor invalid, non-finite, overrun,
/// transmit overflow, saturated, rate limited, degraded.
fn fault_flags(st: &can_protocol::EcuStatus) -> u16 {
    [
        st.fault_sensor_timeout,
        st.fault_sensor_invalid,
        st.fault_non_finite,
        st.fault_overrun,
        st.fault_tx_overflow,
        st.fault_saturated,
        st.fault_rate_limited,
        st.fault_degraded,
    ]
    .iter()
    .enumerate()
    .fold(0, |acc, (i, &f)| acc | (u16::from(f) << i))
}
