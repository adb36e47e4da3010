//! `rig-bridge`: the PLANT node of `dbc/suspension.dbc` for the paper's DC-motor test bench.
//!
//! `rig-bridge --can <iface> --calibration <file.toml> [--bench linux|sim] [--road rig-3]
//! [--actuator ideal|dead-zone|hysteresis] [--timing realtime|lockstep]
//! [--lockstep-timeout-ms 100] [--lockstep-start-wait-ms 0] [--lockstep-resends 0]
//! [--duration-s S] [--metrics FILE.json]`
//!
//! SIGTERM / SIGINT: motor off, final PlantStatus (STOPPED), exit 0. SIGUSR1: reset a latched
//! e-stop (only if the e-stop input is released). `--duration-s` stops after that much bus time.
//! With the simulated bench, `--metrics` writes the bench's ground-truth ride metrics (Table 5's
//! columns, plant-emulator's `RideRow`) and the shell's counters as JSON at the end.

use anyhow::{bail, Context, Result};
use clap::{Parser, ValueEnum};
use rig_bridge::bench::Bench;
use rig_bridge::calibration::{ActuatorModel, Calibration};
use rig_bridge::linux::LinuxBench;
use rig_bridge::node::{BridgeNode, RoadPlay};
use rig_bridge::shell::{run_lockstep, LockstepOptions, RunSummary, ShellOptions, StopReason};
use rig_bridge::sim::SimBench;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

#[derive(Debug, Clone, Copy, ValueEnum)]
enum BenchKind {
    /// sysfs PWM, GPIO character device, Linux counter, IIO.
    Linux,
    /// Simulated bench (Table 4 plant, DC motor, road servo) in real time.
    Sim,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
enum Timing {
    /// Absolute 1 ms deadlines on the wall clock.
    Realtime,
    /// Virtual time (simulated bench only): the next sensor frame goes out once the command
    /// answering the last one arrived, or after --lockstep-timeout-ms. For machines too slow
    /// for 1 kHz (the emulated VM of the vcan tier).
    Lockstep,
}

#[derive(Debug, Clone, Copy, ValueEnum)]
enum ActuatorArg {
    Ideal,
    DeadZone,
    Hysteresis,
}

/// CAN bridge to the active-suspension DC-motor test bench (the DBC's PLANT node).
#[derive(Debug, Parser)]
#[command(version)]
struct Args {
    /// CAN interface (SocketCAN), e.g. can0 or vcan0.
    #[arg(long)]
    can: String,
    /// Bench calibration (TOML), e.g. rig-bridge/config/sim-bench.toml.
    #[arg(long)]
    calibration: PathBuf,
    /// Bench backend.
    #[arg(long, value_enum, default_value = "linux")]
    bench: BenchKind,
    /// Road played on the road servo: any plant-emulator road (rig-3, bump-dip, iso-c, sine,
    /// csv:FILE) or `none` to hold the road plate.
    #[arg(long, default_value = "rig-3")]
    road: String,
    /// Override the calibration's emulated actuator non-ideality.
    #[arg(long, value_enum)]
    actuator: Option<ActuatorArg>,
    /// Seed of the random roads.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Timing of the bus cycle.
    #[arg(long, value_enum, default_value = "realtime")]
    timing: Timing,
    /// Lockstep: wall time to wait for the answering command before advancing anyway [ms]
    /// (0: never wait, for a run without an ECU such as the passive row).
    #[arg(long, default_value_t = 100, value_parser = clap::value_parser!(u64).range(0..=60_000))]
    lockstep_timeout_ms: u64,
    /// Lockstep: wait up to this long [ms] for the ECU's first answer before the bench moves,
    /// re-sending cycle 0's sensor frame every --lockstep-timeout-ms (0: no wait).
    #[arg(long, default_value_t = 0, value_parser = clap::value_parser!(u64).range(0..=600_000))]
    lockstep_start_wait_ms: u64,
    /// Lockstep: after a timeout without an answer, re-send the cycle's sensor frame (bench
    /// not advanced) up to this many times before advancing anyway (0: advance at once).
    #[arg(long, default_value_t = 0, value_parser = clap::value_parser!(u32).range(0..=i64::from(rig_bridge::shell::MAX_RESENDS)))]
    lockstep_resends: u32,
    /// Stop after this much bus time [s] (default: run until SIGTERM).
    #[arg(long)]
    duration_s: Option<f64>,
    /// Simulated bench: write the ride metrics and the shell's counters to this JSON file at
    /// the end.
    #[arg(long)]
    metrics: Option<PathBuf>,
    /// Real time: record everything on the CAN interface into FILE, an ASAM MDF4 bus log, on a
    /// thread of its own.
    #[arg(long, value_name = "FILE")]
    record_mdf4: Option<PathBuf>,
}

/// Bus period [us] (DBC: SprungSensors every 1 ms).
const CYCLE_US: u64 = 1000;

fn main() -> Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .with_writer(std::io::stderr)
        .init();
    let args = Args::parse();
    let max_cycles = match args.duration_s {
        None => None,
        Some(d) if d.is_finite() && d > 0.0 && d <= 86_400.0 => {
            Some((d * 1e6 / CYCLE_US as f64).round() as u64)
        }
        Some(d) => bail!("--duration-s {d}: allowed 0 < S <= 86400"),
    };
    if matches!(args.bench, BenchKind::Linux) {
        if args.timing == Timing::Lockstep {
            bail!("--timing lockstep needs --bench sim (a physical bench runs in real time)");
        }
        if args.metrics.is_some() {
            bail!(
                "--metrics needs --bench sim (the metrics are the simulated bench's ground truth)"
            );
        }
    }
    let mut cal = Calibration::load(&args.calibration)
        .with_context(|| format!("loading calibration {}", args.calibration.display()))?;
    if let Some(a) = args.actuator {
        cal.actuator_model = match a {
            ActuatorArg::Ideal => ActuatorModel::Ideal,
            ActuatorArg::DeadZone => ActuatorModel::DeadZone,
            ActuatorArg::Hysteresis => ActuatorModel::Hysteresis,
        };
    }
    let road = if args.road == "none" {
        RoadPlay::Hold
    } else {
        let spec = plant_emulator::road::RoadSpec::from_name(&args.road, args.seed)
            .with_context(|| format!("--road {}", args.road))?;
        RoadPlay::Profile(
            spec.build(None)
                .with_context(|| format!("--road {}", args.road))?,
        )
    };
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .context("starting the tokio runtime")?;
    if args.record_mdf4.is_some() && args.timing != Timing::Realtime {
        anyhow::bail!("--record-mdf4 needs --timing realtime (the lockstep shell does not record)");
    }
    let opts = RunOptions {
        timing: args.timing,
        lockstep_timeout: std::time::Duration::from_millis(args.lockstep_timeout_ms),
        start_wait: std::time::Duration::from_millis(args.lockstep_start_wait_ms),
        max_resends: args.lockstep_resends,
        max_cycles,
        record_mdf4: args.record_mdf4.clone(),
    };
    match args.bench {
        BenchKind::Linux => {
            let mut bench = LinuxBench::open(&cal).context("opening the Linux bench")?;
            match opts.timing {
                Timing::Realtime => run_rt(&mut bench, cal, road, &args.can, opts, &mut |_, _| {})?,
                Timing::Lockstep => {
                    rt.block_on(run(&mut bench, cal, road, &args.can, opts, &mut |_, _| {}))?
                }
            };
            Ok(())
        }
        BenchKind::Sim => {
            let mut bench = SimBench::new(
                plant_emulator::params::QuarterCarParams::rig(),
                &cal,
                CYCLE_US as f64 * 1e-6,
            )
            .context("building the simulated bench")?;
            let actuator = cal.actuator_model;
            // The metrics' v column is the input the bridge applied (as in Table 5).
            let mut note =
                |b: &mut SimBench, act: &rig_bridge::node::Actuation| b.note_command(act.v_applied);
            let (summary, rejected) = match opts.timing {
                Timing::Realtime => run_rt(&mut bench, cal, road, &args.can, opts, &mut note)?,
                Timing::Lockstep => {
                    rt.block_on(run(&mut bench, cal, road, &args.can, opts, &mut note))?
                }
            };
            if let Some(path) = &args.metrics {
                let json = metrics_json(&bench, &summary, rejected, &args, actuator)?;
                std::fs::write(path, json)
                    .with_context(|| format!("writing {}", path.display()))?;
            }
            Ok(())
        }
    }
}

#[derive(Debug, Clone)]
struct RunOptions {
    timing: Timing,
    lockstep_timeout: std::time::Duration,
    start_wait: std::time::Duration,
    max_resends: u32,
    max_cycles: Option<u64>,
    record_mdf4: Option<PathBuf>,
}

/// The metrics file: `{"summary": {"row", "extras", "bridge", ...}, "shell": {...}}`, the same
/// layout and `RideRow` / `RideExtras` fields as plant-emulator's `--metrics`.
fn metrics_json(
    bench: &SimBench,
    s: &RunSummary,
    rejected_commands: u32,
    args: &Args,
    actuator: ActuatorModel,
) -> Result<String> {
    let m = bench.metrics();
    let v = serde_json::json!({
        "summary": {
            "road": args.road,
            "actuator": format!("{actuator:?}"),
            "timing": format!("{:?}", args.timing),
            "row": m.row(),
            "extras": m.extras(),
            "bridge": { "rejected_commands": rejected_commands },
        },
        "shell": {
            "stopped_by": format!("{:?}", s.reason),
            "cycles": s.cycles,
            "deadline_misses": s.deadline_misses,
            "lockstep_timeouts": s.lockstep_timeouts,
            "resends": s.resends,
            "bench_errors": s.bench_errors,
            "frames_sent": s.tx.sent,
            "tx_queue_full": s.tx.queue_full,
            "final_status_sent": s.final_status_sent,
        },
    });
    Ok(serde_json::to_string_pretty(&v)?)
}

/// Lockstep (the simulated bench on a slow host): the tokio shell on the plant's virtual clock.
async fn run<B: Bench>(
    bench: &mut B,
    cal: Calibration,
    road: RoadPlay,
    iface: &str,
    opts: RunOptions,
    on_cycle: &mut dyn FnMut(&mut B, &rig_bridge::node::Actuation),
) -> Result<(RunSummary, u32)> {
    let cmd_id = can_protocol::messages::ActuatorCommand::SPEC.can_id();
    let mut transport = can_transport::SocketCanTransport::open(iface, &[cmd_id])
        .with_context(|| format!("opening CAN interface {iface}"))?;
    let mut node = BridgeNode::new(cal, CYCLE_US, road);
    let reset = Arc::new(AtomicBool::new(false));
    let reset_flag = reset.clone();
    let mut usr1 = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::user_defined1())
        .context("installing the SIGUSR1 handler")?;
    tokio::spawn(async move {
        while usr1.recv().await.is_some() {
            reset_flag.store(true, Ordering::SeqCst);
        }
    });
    let mut term = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())
        .context("installing the SIGTERM handler")?;
    let shutdown = async move {
        tokio::select! {
            _ = term.recv() => {}
            _ = tokio::signal::ctrl_c() => {}
        }
    };
    tracing::info!("rig-bridge running on {iface} (lockstep)");
    let reset_estop = || reset.swap(false, Ordering::SeqCst);
    let summary = run_lockstep(
        &mut node,
        bench,
        &mut transport,
        shutdown,
        reset_estop,
        LockstepOptions {
            cycle_us: CYCLE_US,
            timeout: opts.lockstep_timeout,
            max_cycles: opts.max_cycles,
            start_wait: opts.start_wait,
            max_resends: opts.max_resends,
        },
        on_cycle,
    )
    .await;
    log_stopped(&summary);
    Ok((summary, node.rejected_commands()))
}

fn log_stopped(summary: &RunSummary) {
    tracing::info!(
        "stopped ({:?}) after {} cycles: {} deadline misses, {} lockstep timeouts, {} re-sent sensor frames, {} bench errors, {} frames sent, {} dropped (queue full), final status sent: {}",
        summary.reason,
        summary.cycles,
        summary.deadline_misses,
        summary.lockstep_timeouts,
        summary.resends,
        summary.bench_errors,
        summary.tx.sent,
        summary.tx.queue_full,
        summary.final_status_sent
    );
}

/// Real time: the bridge and its bench in rt-shell's control thread (at the priority the
/// process was started with, `chrt -f P`); SIGUSR1 resets the e-stop latch, SIGTERM/SIGINT
/// stop (motor off, final PlantStatus STOPPED).
fn run_rt<B: Bench + Send>(
    bench: &mut B,
    cal: Calibration,
    road: RoadPlay,
    iface: &str,
    opts: RunOptions,
    on_cycle: &mut (dyn FnMut(&mut B, &rig_bridge::node::Actuation) + Send),
) -> Result<(RunSummary, u32)> {
    let priority = rt_shell::thread::take_inherited_priority().unwrap_or(0);
    // Started real-time: memory locked, as the plant emulator's (no first-touch page fault in
    // a cycle); a warning if refused.
    if priority > 0 {
        if let Some(w) = rt_shell::thread::lock_memory() {
            eprintln!("rig-bridge: warning: {w}");
        }
    }
    let stop = Arc::new(AtomicBool::new(false));
    let reset = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, stop.clone()).context("installing a signal handler")?;
    }
    signal_hook::flag::register(signal_hook::consts::SIGUSR1, reset.clone())
        .context("installing the SIGUSR1 handler")?;
    let rec_stop = Arc::new(AtomicBool::new(false));
    let recorder = match &opts.record_mdf4 {
        Some(p) => Some(can_tools::mdf4::recorder::spawn(
            iface,
            p,
            rec_stop.clone(),
        )?),
        None => None,
    };
    let cmd_id = can_protocol::messages::ActuatorCommand::SPEC.can_id();
    let epoch = std::time::Instant::now();
    let bus = can_transport::BlockingSocketCan::open(iface, &[cmd_id], epoch)
        .with_context(|| format!("opening CAN interface {iface}"))?;
    let node = BridgeNode::new(cal, CYCLE_US, road);
    let shell_opts = ShellOptions {
        max_cycles: opts.max_cycles,
        ..ShellOptions::default()
    };
    tracing::info!("rig-bridge running on {iface} (real time, control thread)");
    let mut last = rig_bridge::rt::RigRtStatus {
        bench_errors: 0,
        deadline_misses: 0,
    };
    let fin = rt_shell::run_threaded(
        rig_bridge::rt::RigRt::new(node, bench, on_cycle, &reset, shell_opts),
        bus,
        epoch,
        rt_shell::LoopConfig {
            period_us: CYCLE_US,
        },
        rt_shell::thread::RtThreadConfig {
            priority,
            cpu: None,
            prefault_stack_bytes: 256 * 1024,
        },
        None,
        move |st: rig_bridge::rt::RigRtStatus| {
            if st.bench_errors > last.bench_errors {
                tracing::error!(
                    errors = st.bench_errors,
                    "bench I/O failed, motor off (FAULT latched)"
                );
            }
            last = st;
        },
        stop,
    )
    .context("cannot start the control thread")?;
    rec_stop.store(true, std::sync::atomic::Ordering::Relaxed);
    if let Some(h) = recorder {
        match h.join() {
            Ok(Ok(sum)) => tracing::info!(frames = sum.frames(), "MDF4 recording closed"),
            Ok(Err(e)) => tracing::warn!("{e}"),
            Err(_) => tracing::warn!("the MDF4 recorder panicked"),
        }
    }
    for w in &fin.thread.warnings {
        tracing::warn!("{w}");
    }
    let rig = fin.node;
    if let Some(e) = rig.last_error() {
        tracing::error!("last bench error: {e}");
    }
    let mut summary = rig.summary();
    match fin.result {
        Ok(lp) => {
            summary.tx.sent = lp.frames_out;
            summary.tx.queue_full = lp.tx_dropped;
        }
        Err(e) => {
            tracing::error!("CAN I/O failed: {e}");
            summary.reason = StopReason::TransportClosed;
            summary.final_status_sent = false;
        }
    }
    log_stopped(&summary);
    Ok((summary, rig.node().rejected_commands()))
}
