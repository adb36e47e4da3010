//! `ecu`: the active-suspension ECU on SocketCAN.
//!
//! ```text
//! ecu --can can0 --config /etc/ecu/car.toml   run (SIGINT/SIGTERM: SAFE command, exit 0)
//! ecu --check-config FILE                     validate a configuration and exit
//! ```
//!
//! Real-time timing runs the node in one control thread (`rt-shell`: SCHED_FIFO at
//! `realtime.sched_fifo_priority`, optional `realtime.cpu`, blocking receive with the deadline,
//! node and send in one wake-up); logging and statistics run on other threads. Under systemd
//! (`Type=notify`) it sends READY=1 and WATCHDOG=1 from the control loop's progress.
use anyhow::{bail, Context, Result};
use can_protocol::{AppMessage, SensorSample};
use can_transport::socketcan_transport::SocketCanTransport;
use can_transport::{BlockingSocketCan, DeadlineWait};
use clap::Parser;
use ecu::config::{EcuConfig, ReceiveWait};
use ecu::node::EcuNode;
use ecu::rt::{EcuRt, EcuRtStatus};
use std::path::PathBuf;
use tracing::{info, warn};

#[derive(Parser, Debug)]
#[command(
    name = "ecu",
    version,
    about = "Active-suspension ECU: LDO-SMC over SocketCAN"
)]
struct Cli {
    /// CAN interface (e.g. can0, vcan0).
    #[arg(long, value_name = "IFACE", required_unless_present_any = ["check_config", "a2l"])]
    can: Option<String>,
    /// Configuration file (TOML).
    #[arg(long, value_name = "FILE", required_unless_present_any = ["check_config", "a2l"])]
    config: Option<PathBuf>,
    /// Time base: `realtime` (a car, the default) or `lockstep`, the plant's virtual clock of
    /// one period per sensor frame, for closed-loop tests against `plant-emulator --timing
    /// lockstep` on a host too slow for 1 kHz (the VM test tier).
    #[arg(long, value_enum, default_value = "realtime")]
    timing: Timing,
    /// Write the control thread's latency figures (reaction percentiles, their breakdown,
    /// the loop's counters) as JSON to FILE at exit (real-time timing).
    #[arg(long, value_name = "FILE")]
    latency_report: Option<PathBuf>,
    /// Where the fault memory is kept (real-time timing; default $STATE_DIRECTORY, which
    /// systemd's StateDirectory= sets; without either it is not persisted).
    #[arg(long, value_name = "DIR")]
    state_dir: Option<PathBuf>,
    /// The 0x27 SecurityAccess secret: a file of at least 16 bytes, kept out of the
    /// repository (without it, security access and with it calibration writes and the
    /// actuator self-test are refused). Real-time timing.
    #[arg(long, value_name = "FILE")]
    security_key: Option<PathBuf>,
    /// Record everything on the CAN interface (the ECU's frames and the others') into FILE, an
    /// ASAM MDF4 bus log, on a thread of its own (real-time timing).
    #[arg(long, value_name = "FILE")]
    record_mdf4: Option<PathBuf>,
    /// Test only: the control thread hangs MS milliseconds after start (the systemd
    /// watchdog test).
    #[arg(long, value_name = "MS", hide = true)]
    stall_control_after_ms: Option<u64>,
    /// Write the A2L (ASAM MCD-2 MC) of the XCP slave, generated from dbc/calibration.toml,
    /// to FILE and exit.
    #[arg(long, value_name = "FILE", conflicts_with_all = ["can", "config"])]
    a2l: Option<PathBuf>,
    /// Validate FILE and exit (0 = valid).
    #[arg(long, value_name = "FILE", conflicts_with_all = ["can", "config"])]
    check_config: Option<PathBuf>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum Timing {
    Realtime,
    Lockstep,
}

fn main() {
    // Started under `chrt -f P`: that priority goes to the control thread alone (the log
    // thread spawned next would inherit it).
    let inherited_priority = rt_shell::thread::take_inherited_priority().unwrap_or(0);
    // Log lines go through a background thread (lossy when its queue is full): a write to
    // stderr (a pipe to journald, a file on a slow share) never blocks the control loop.
    let (log_writer, log_guard) = tracing_appender::non_blocking::NonBlockingBuilder::default()
        .lossy(true)
        .thread_name("ecu-log")
        .finish(std::io::stderr());
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .with_writer(log_writer)
        .init();
    let cli = Cli::parse();
    let result = run(cli, inherited_priority);
    drop(log_guard); // flushes the queued lines
    if let Err(e) = result {
        eprintln!("ecu: error: {e:#}");
        std::process::exit(1);
    }
}

/// `inherited_priority`: the SCHED_FIFO priority the process was started with, used when the
/// configuration sets none.
fn run(cli: Cli, inherited_priority: u8) -> Result<()> {
    if let Some(path) = cli.a2l {
        let desc = xcp::Description::shipped();
        std::fs::write(&path, xcp::a2l::generate(&desc))
            .with_context(|| format!("cannot write {}", path.display()))?;
        println!(
            "{}: A2L of {} ({} measurements, {} characteristics, {} event channels)",
            path.display(),
            desc.xcp.station,
            desc.measurements.len(),
            desc.characteristics.len(),
            desc.events.len()
        );
        return Ok(());
    }
    if let Some(path) = cli.check_config {
        let cfg = EcuConfig::load(&path)?;
        println!(
            "{}: valid ({} controller, {:?} observer, w = {} 1/s, {} estimator, period {} us)",
            path.display(),
            match cfg.controller.kind {
                ecu::config::ControllerKind::LdoSmc => "ldo-smc",
                ecu::config::ControllerKind::Passive => "passive",
                ecu::config::ControllerKind::Skyhook => "skyhook",
            },
            cfg.controller.observer,
            cfg.controller.w,
            match cfg.estimator.kind {
                ecu::config::EstimatorKind::KinematicKalman => "kinematic-kalman",
                ecu::config::EstimatorKind::ModelKalman => "model-kalman",
                ecu::config::EstimatorKind::Differentiator => "differentiator",
            },
            cfg.period_us
        );
        return Ok(());
    }
    let (Some(iface), Some(path)) = (cli.can, cli.config) else {
        bail!("--can and --config are required");
    };
    let mut cfg = EcuConfig::load(&path)?;
    info!(config = %path.display(), iface = %iface, "configuration valid");
    if cfg.realtime.sched_fifo_priority == 0 {
        cfg.realtime.sched_fifo_priority = inherited_priority;
    }
    if cli.timing == Timing::Realtime {
        let config_text =
            std::fs::read(&path).with_context(|| format!("cannot read {}", path.display()))?;
        // systemd's StateDirectory= sets $STATE_DIRECTORY; --state-dir wins.
        let state_dir = cli
            .state_dir
            .or_else(|| std::env::var_os("STATE_DIRECTORY").map(std::path::PathBuf::from));
        if state_dir.is_none() {
            warn!("no --state-dir: the fault memory is not persisted");
        }
        let security_key = cli
            .security_key
            .as_deref()
            .map(ecu::diagnostics::load_security_key)
            .transpose()
            .map_err(anyhow::Error::msg)?;
        return run_realtime(
            &cfg,
            &iface,
            &config_text,
            RealtimeOptions {
                state_dir,
                security_key,
                latency_report: cli.latency_report.as_deref(),
                stall_after_ms: cli.stall_control_after_ms,
                record_mdf4: cli.record_mdf4.as_deref(),
            },
        );
    }
    if cli.record_mdf4.is_some() {
        anyhow::bail!("--record-mdf4 needs --timing realtime (the lockstep shell does not record)");
    }
    // Lockstep (tests): the tokio shell on this thread, real-time if configured.
    if cfg.realtime.mlockall {
        warn_all(rt_shell::thread::lock_memory());
    }
    let rt_state = rt_shell::thread::enter(&rt_shell::thread::RtThreadConfig {
        priority: cfg.realtime.sched_fifo_priority,
        cpu: cfg.realtime.cpu.map(usize::from),
        prefault_stack_bytes: 0,
    });
    warn_all(rt_state.warnings);
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .context("cannot start the tokio runtime")?;
    rt.block_on(async move {
        let epoch = std::time::Instant::now();
        let mut bus =
            SocketCanTransport::open_with_epoch(&iface, &[SensorSample::SPEC.can_id()], epoch)?; // OpenError names the interface and the fix
        let mut node = EcuNode::new(&cfg);
        let shutdown = async {
            let mut term =
                tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())
                    .expect("SIGTERM handler");
            tokio::select! {
                _ = tokio::signal::ctrl_c() => info!("SIGINT: going SAFE"),
                _ = term.recv() => info!("SIGTERM: going SAFE"),
            }
        };
        warn!("lockstep timing: the supervisor runs on the plant's virtual clock (tests only)");
        let rep = ecu::shell::run_lockstep(&mut node, &mut bus, cfg.period_us, shutdown)
            .await
            .context("CAN I/O failed")?;
        let c = node.counters();
        info!(
            frames_in = rep.frames_in,
            frames_out = rep.frames_out,
            tx_dropped = rep.tx_dropped,
            overruns = rep.overruns,
            good = c.good_frames,
            rejected = c.rejected_frames,
            transitions = node.supervisor().transitions(),
            "stopped: SAFE command and final status sent"
        );
        if rt_state.sched_fifo {
            // Back to normal scheduling before the log writer's thread is flushed: on one CPU a
            // shutdown handshake with it at SCHED_FIFO holds off the plant's real-time loop.
            warn_all(rt_shell::thread::leave());
        }
        Ok(())
    })
}

fn warn_all(ws: impl IntoIterator<Item = String>) {
    for w in ws {
        warn!("{w}");
    }
}

/// Stack bytes touched before the loop starts (the loop's deepest call is well inside).
const PREFAULT_STACK_BYTES: usize = 256 * 1024;

/// The ECU in its control thread until SIGINT/SIGTERM.
/// The real-time shell's options from the command line.
struct RealtimeOptions<'a> {
    state_dir: Option<PathBuf>,
    security_key: Option<Vec<u8>>,
    latency_report: Option<&'a std::path::Path>,
    stall_after_ms: Option<u64>,
    record_mdf4: Option<&'a std::path::Path>,
}

fn run_realtime(
    cfg: &EcuConfig,
    iface: &str,
    config_text: &[u8],
    opts: RealtimeOptions<'_>,
) -> Result<()> {
    let RealtimeOptions {
        state_dir,
        security_key,
        latency_report,
        stall_after_ms,
        record_mdf4,
    } = opts;
    use std::sync::atomic::AtomicBool;
    use std::sync::Arc;
    let rec_stop = Arc::new(AtomicBool::new(false));
    let recorder = match record_mdf4 {
        Some(path) => {
            let h = can_tools::mdf4::recorder::spawn(iface, path, rec_stop.clone())?;
            info!(file = %path.display(), "recording the bus as MDF4");
            Some(h)
        }
        None => None,
    };
    if cfg.realtime.mlockall {
        warn_all(rt_shell::thread::lock_memory());
    }
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, stop.clone())
            .context("cannot install a signal handler")?;
    }
    let notifier = rt_shell::watchdog::Notifier::from_env().context("systemd notify socket")?;
    if let Some(n) = &notifier {
        info!(watchdog = n.watchdog_enabled(), "systemd notify socket");
    }
    let epoch = std::time::Instant::now();
    let wait = match cfg.realtime.receive {
        ReceiveWait::SignalledRead => DeadlineWait::SignalledRead,
        ReceiveWait::Ppoll => DeadlineWait::Ppoll,
    };
    // OpenError names the interface and the fix
    let bus =
        BlockingSocketCan::open_with_wait(iface, &[SensorSample::SPEC.can_id()], epoch, wait)?;
    if !bus.kernel_timestamps() {
        warn!("no kernel receive timestamps (SO_TIMESTAMPNS): reaction times start at the read");
    }
    let mut node = EcuRt::new(EcuNode::new(cfg), cfg.period_us, 0);
    if let Some(ms) = stall_after_ms {
        warn!(after_ms = ms, "test option: the control thread will hang");
        node = node.stall_at(ms * 1000);
    }
    let rt = rt_shell::thread::RtThreadConfig {
        priority: cfg.realtime.sched_fifo_priority,
        cpu: cfg.realtime.cpu.map(usize::from),
        prefault_stack_bytes: PREFAULT_STACK_BYTES,
    };
    info!(period_us = cfg.period_us, priority = rt.priority, cpu = ?rt.cpu, receive = ?wait, "running (control thread, event-driven on SprungSensors)");
    let (live_tx, live_rx) = triple_buffer::triple_buffer(&ecu::rt::EcuLive::default());
    node = node.with_live(live_tx);
    let xcp_desc = xcp::Description::shipped();
    let (xcp_link, xcp_samples) = ecu::rt::XcpLink::new(&xcp_desc).map_err(anyhow::Error::msg)?;
    let (control_link, control_remote) = ecu::rt::ControlLink::new();
    node = node.with_xcp(xcp_link).with_control(control_link);
    let authority = ecu::authority::CalibrationAuthority::new(*cfg, &xcp_desc, control_remote)
        .map_err(anyhow::Error::msg)?;
    let xcp_stop = Arc::new(AtomicBool::new(false));
    let xcp_thread = match ecu::xcp_shell::spawn(
        iface,
        xcp_desc,
        authority.clone(),
        xcp_samples,
        epoch,
        xcp_stop.clone(),
    ) {
        Ok(h) => Some(h),
        Err(e) => {
            warn!("{e}");
            None
        }
    };
    let diag_stop = stop.clone();
    let diag_thread = match ecu::diagnostics::spawn(
        iface,
        ecu::diagnostics::identification(config_text),
        state_dir,
        ecu::diagnostics::DiagnosticLinks {
            live: live_rx,
            authority,
            security_key,
        },
        epoch,
        diag_stop.clone(),
    ) {
        Ok(h) => Some(h),
        Err(e) => {
            warn!("{e}");
            None
        }
    };
    let mut last: Option<EcuRtStatus> = None;
    let fin = rt_shell::run_threaded(
        node,
        bus,
        epoch,
        rt_shell::LoopConfig {
            period_us: cfg.period_us,
        },
        rt,
        notifier,
        move |st: EcuRtStatus| {
            match last {
                None => info!(mode = ?st.mode, "supervisor state"),
                Some(p) if p.mode != st.mode => {
                    info!(from = ?p.mode, to = ?st.mode, "supervisor transition")
                }
                _ => {}
            }
            if last.is_some_and(|p| p.bus != st.bus) {
                warn!(from = ?last.map(|p| p.bus), to = ?st.bus, "CAN controller state");
            }
            last = Some(st);
        },
        stop,
    )
    .context("cannot start the control thread")?;
    diag_stop.store(true, std::sync::atomic::Ordering::Relaxed);
    if let Some(h) = diag_thread {
        let _ = h.join(); // it ends within one poll
    }
    xcp_stop.store(true, std::sync::atomic::Ordering::Relaxed);
    if let Some(h) = xcp_thread {
        if let Ok(x) = h.join() {
            info!(
                commands = x.commands,
                samples = x.samples,
                samples_dropped = fin.node.xcp().map_or(0, |l| l.dropped()),
                dtos = x.dtos,
                dtos_failed = x.dtos_failed,
                responses_failed = x.responses_failed,
                calibrations_applied = x.calibrations.0,
                calibrations_rejected = x.calibrations.1,
                "XCP"
            );
        }
    }
    rec_stop.store(true, std::sync::atomic::Ordering::Relaxed);
    if let Some(h) = recorder {
        match h.join() {
            Ok(Ok(sum)) => info!(frames = sum.frames(), "MDF4 recording closed"),
            Ok(Err(e)) => warn!("{e}"),
            Err(_) => warn!("the MDF4 recorder panicked"),
        }
    }
    warn_all(fin.thread.warnings.iter().cloned());
    let rep = fin.result.context("CAN I/O failed")?;
    let node = fin.node.node();
    let c = node.counters();
    let r = fin.latency.reaction_us;
    info!(
        frames_in = rep.frames_in,
        frames_out = rep.frames_out,
        tx_dropped = rep.tx_dropped,
        overruns = rep.overruns,
        late_wakes = rep.late_wakes,
        good = c.good_frames,
        rejected = c.rejected_frames,
        missed_cycles = c.missed_cycles,
        transitions = node.supervisor().transitions(),
        safe_entries = fin.node.safe_entries(),
        sched_fifo = fin.thread.sched_fifo,
        read_backstops = fin.bus.stats().read_backstops,
        "stopped: SAFE command and final status sent"
    );
    info!(
        count = r.count,
        p50_us = r.p50,
        p99_us = r.p99,
        p999_us = r.p999,
        max_us = r.max,
        "reaction time (kernel receive stamp to end of send)"
    );
    if let Some(path) = latency_report {
        let json = serde_json::json!({
            "reaction_us": fin.latency.reaction_us,
            "breakdown_us": fin.latency.breakdown_us,
            "wake_late_us": fin.latency.wake_late_us,
            "events_dropped": fin.latency.events_dropped,
            "loop": rep,
            "deadline_misses": c.missed_cycles,
            "overruns": c.overruns,
            "safe_entries": fin.node.safe_entries(),
            "good_frames": c.good_frames,
            "thread": {"sched_fifo": fin.thread.sched_fifo, "priority": cfg.realtime.sched_fifo_priority,
                       "pinned": fin.thread.pinned, "warnings": fin.thread.warnings},
            "kernel_timestamps": fin.bus.kernel_timestamps(),
            "socket": {"sent": fin.bus.stats().sent, "queue_full": fin.bus.stats().queue_full,
                       "received": fin.bus.stats().received, "timestamp_fallbacks": fin.bus.stats().timestamp_fallbacks,
                       "read_backstops": fin.bus.stats().read_backstops},
        });
        std::fs::write(path, serde_json::to_string_pretty(&json)?)
            .with_context(|| format!("cannot write the latency report {}", path.display()))?;
    }
    Ok(())
}
