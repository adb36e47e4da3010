//! The XCP shell: the `xcp` slave on its own thread (never the control thread), on a raw CAN
//! socket filtered to the master's id of `dbc/calibration.toml`.
//!
//! Measurement: the control thread pushes one [`XcpSample`](crate::rt::XcpSample) per event
//! (the command frame, the status frame) into a wait-free ring; this thread drains it every
//! poll, encodes the measurement image and lets the slave send the DAQ packets. A DTO the
//! socket refuses (its queue full) is counted, never waited for.
//!
//! Calibration: the slave's [`Calibrate`] is [`EcuCalibrator`]: the values the tool changed
//! go to the calibration authority ([`crate::authority`], shared with the diagnostics), which
//! sets them in a copy of the running configuration, runs the full validator (range,
//! discrete-time stability) and sends only an accepted configuration to the control thread;
//! that applies it between two cycles (or refuses a SAFE-only change while not SAFE) and
//! answers; the XCP response waits for that answer.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use can_protocol::CanFrame;
use can_transport::{BlockingRx, BlockingSocketCan, CanTx};
use tracing::{info, warn};
use xcp::{Calibrate, Description, Refusal, XcpSlave};

use crate::authority::{characteristic_tunables, AuthorityError, SharedAuthority};
use crate::calibration::Tunable;
use crate::rt::XcpLinkRemote;

/// How long a poll waits for a command before the sample ring is drained again [ms].
const POLL: Duration = Duration::from_millis(1);

/// What the XCP thread counted, at exit.
#[derive(Debug, Clone, Copy, Default)]
pub struct XcpReport {
    /// Command packets answered.
    pub commands: u64,
    /// Samples turned into DAQ events.
    pub samples: u64,
    /// DAQ packets sent.
    pub dtos: u64,
    /// DAQ packets the socket refused.
    pub dtos_failed: u64,
    /// Responses the socket refused.
    pub responses_failed: u64,
    /// Calibrations applied / refused.
    pub calibrations: (u64, u64),
}

/// The ECU's side of calibration (see the module docs).
pub struct EcuCalibrator {
    chars: Vec<&'static Tunable>,
    authority: SharedAuthority,
    /// The page as the XCP tool last set it: a value that differs from it is a change (the
    /// others may have been changed meanwhile by another tool, and are left as they are).
    page: Vec<f32>,
    /// The authority's generation `page` reflects.
    generation: u64,
    samples: XcpLinkRemote,
    applied: u64,
    refused: u64,
}

impl EcuCalibrator {
    /// For `desc`'s characteristics (an error names a key that cannot change on line).
    pub fn new(
        desc: &Description,
        authority: SharedAuthority,
        samples: XcpLinkRemote,
    ) -> Result<Self, String> {
        let chars: Vec<&'static Tunable> = characteristic_tunables(desc)?
            .into_iter()
            .map(|(t, _)| t)
            .collect();
        let page = {
            let a = authority
                .lock()
                .map_err(|_| "calibration authority poisoned")?;
            chars.iter().map(|t| (t.get)(a.running()) as f32).collect()
        };
        Ok(Self {
            chars,
            authority,
            page,
            generation: 0,
            samples,
            applied: 0,
            refused: 0,
        })
    }

    /// The running values as a calibration page (f32).
    pub fn page(&self) -> Vec<f32> {
        self.page.clone()
    }

    /// The running values, if another tool changed them since the last call (never waits for
    /// the lock: a busy authority is looked at again in the next poll).
    fn take_external_change(&mut self) -> Option<Vec<f32>> {
        let a = self.authority.try_lock().ok()?;
        if a.generation() == self.generation {
            return None;
        }
        self.generation = a.generation();
        self.page = self
            .chars
            .iter()
            .map(|t| (t.get)(a.running()) as f32)
            .collect();
        Some(self.page.clone())
    }
}

impl Calibrate for EcuCalibrator {
    fn calibrate(&mut self, values: &[f32], apply: bool) -> Result<(), Refusal> {
        let changes: Vec<(&'static Tunable, f64)> = self
            .chars
            .iter()
            .zip(values.iter().zip(&self.page))
            .filter(|(_, (v, old))| v != old) // unchanged: keep the running f64 value
            .map(|(t, (v, _))| (*t, f64::from(*v)))
            .collect();
        let Ok(mut authority) = self.authority.lock() else {
            return Err(Refusal::Busy);
        };
        match authority.set(&changes, apply, "XCP calibration") {
            Ok(()) => {
                if apply {
                    self.page = values.to_vec();
                    self.applied += 1;
                }
                Ok(())
            }
            Err(e) => {
                self.refused += 1;
                Err(match e {
                    AuthorityError::Invalid(m) => Refusal::Invalid(m),
                    AuthorityError::WrongState => Refusal::NotSafe,
                    AuthorityError::NotAnswered => Refusal::Busy,
                })
            }
        }
    }
}

/// Starts the XCP thread on `iface` (an error says why there is no XCP: no such interface,
/// a description the ECU cannot serve).
pub fn spawn(
    iface: &str,
    desc: Description,
    authority: SharedAuthority,
    samples: XcpLinkRemote,
    epoch: Instant,
    stop: Arc<AtomicBool>,
) -> Result<std::thread::JoinHandle<XcpReport>, String> {
    let master = can_protocol::frame::make_id(u32::from(desc.xcp.master_id), false)
        .ok_or("xcp.master_id")?;
    let sock =
        BlockingSocketCan::open(iface, &[master], epoch).map_err(|e| format!("XCP off: {e}"))?;
    let cal = EcuCalibrator::new(&desc, authority, samples)?;
    let slave = XcpSlave::new(desc, &cal.page());
    std::thread::Builder::new()
        .name("xcp".into())
        .spawn(move || serve(sock, slave, cal, stop))
        .map_err(|e| format!("cannot start the XCP thread: {e}"))
}

fn serve(
    mut sock: BlockingSocketCan,
    mut slave: XcpSlave,
    mut cal: EcuCalibrator,
    stop: Arc<AtomicBool>,
) -> XcpReport {
    let desc = slave.description().clone();
    let (master, slave_id) = (u32::from(desc.xcp.master_id), desc.xcp.slave_id);
    info!(master = format_args!("{master:#x}"), slave = format_args!("{slave_id:#x}"), station = %desc.xcp.station, "XCP slave listening");
    let mut image = vec![0u8; desc.measurement_size as usize];
    let mut rep = XcpReport::default();
    while !stop.load(Ordering::Relaxed) {
        match sock.recv_deadline(Instant::now() + POLL) {
            Ok(Some(r)) if r.rx.frame.raw_id() == master => {
                let now_us = sock.now_ns() / 1000;
                if let Some(resp) =
                    slave.command(embedded_can::Frame::data(&r.rx.frame), &mut cal, now_us)
                {
                    rep.commands += 1;
                    if let Some(load) = slave.take_refused_load() {
                        let bitrate = f64::from(desc.xcp.bitrate);
                        warn!(
                            load_bit_s = load.round(),
                            load_percent = format_args!("{:.2}", 100.0 * load / bitrate),
                            budget_percent = format_args!("{:.2}", 100.0 * desc.xcp.daq_bus_share),
                            "DAQ start refused: beyond the DAQ bus budget"
                        );
                    }
                    let f = CanFrame::new_standard(slave_id, &resp)
                        .expect("responses are at most 8 bytes");
                    if send_retrying(&mut sock, &f).is_err() {
                        rep.responses_failed += 1;
                    }
                }
            }
            Ok(_) => {}
            Err(e) => {
                warn!(error = %e, "XCP socket");
                std::thread::sleep(POLL);
            }
        }
        if let Some(values) = cal.take_external_change() {
            slave.set_working_values(&values); // a diagnostic write: uploads show it
        }
        while let Ok(s) = cal.samples.pop() {
            rep.samples += 1;
            desc.encode_measurements(&s.values[..desc.measurements.len()], &mut image);
            slave.set_measurements(&image);
            slave.fire_event(s.event, s.t_us, &mut |dto: &[u8]| {
                CanFrame::new_standard(slave_id, dto).is_some_and(|f| sock.try_send(&f).is_ok())
            });
        }
    }
    let c = slave.counters();
    rep.dtos = c.dtos;
    rep.dtos_failed = c.failed;
    rep.calibrations = (cal.applied, cal.refused);
    rep
}

/// A response is worth a short wait for queue space (a DTO is not).
fn send_retrying(sock: &mut BlockingSocketCan, f: &CanFrame) -> Result<(), ()> {
    for _ in 0..20 {
        if sock.try_send(f).is_ok() {
            return Ok(());
        }
        std::thread::sleep(Duration::from_micros(500));
    }
    Err(())
}
