//! `ecu`: the active-suspension ECU on SocketCAN.
//!
//! ```text
//! ecu --can can0 --config /etc/ecu/car.toml   run (SIGINT/SIGTERM: SAFE command, exit 0)
//! ecu --check-config FILE                     validate a configuration and exit
//! ```
use anyhow::{bail, Context, Result};
use can_protocol::{AppMessage, SensorSample};
use can_transport::socketcan_transport::SocketCanTransport;
use clap::Parser;
use ecu::config::EcuConfig;
use ecu::node::EcuNode;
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
    #[arg(long, value_name = "IFACE", required_unless_present = "check_config")]
    can: Option<String>,
    /// Configuration file (TOML).
    #[arg(long, value_name = "FILE", required_unless_present = "check_config")]
    config: Option<PathBuf>,
    /// Time base: `realtime` (a car, the default) or `lockstep`, the plant's virtual clock of
    /// one period per sensor frame, for closed-loop tests against `plant-emulator --timing
    /// lockstep` on a host too slow for 1 kHz (the VM test tier).
    #[arg(long, value_enum, default_value = "realtime")]
    timing: Timing,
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
    let result = run(cli);
    drop(log_guard); // flushes the queued lines
    if let Err(e) = result {
        eprintln!("ecu: error: {e:#}");
        std::process::exit(1);
    }
}

fn run(cli: Cli) -> Result<()> {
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
    let cfg = EcuConfig::load(&path)?;
    info!(config = %path.display(), iface = %iface, "configuration valid");
    for w in ecu::shell::setup_realtime(cfg.realtime.sched_fifo_priority, cfg.realtime.mlockall) {
        warn!("{w}");
    }
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .context("cannot start the tokio runtime")?;
    rt.block_on(async move {
        let epoch = std::time::Instant::now();
        let mut bus =
            SocketCanTransport::open_with_epoch(&iface, &[SensorSample::SPEC.can_id()], epoch)?; // OpenError names the interface and the fix
        let mut node = EcuNode::new(&cfg);
        let now_us = move || epoch.elapsed().as_micros() as u64;
        let shutdown = async {
            let mut term =
                tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())
                    .expect("SIGTERM handler");
            tokio::select! {
                _ = tokio::signal::ctrl_c() => info!("SIGINT: going SAFE"),
                _ = term.recv() => info!("SIGTERM: going SAFE"),
            }
        };
        info!(
            period_us = cfg.period_us,
            "running (event-driven on SprungSensors)"
        );
        let rep = match cli.timing {
            Timing::Realtime => {
                ecu::shell::run_realtime(&mut node, &mut bus, now_us, cfg.period_us, shutdown)
                    .await
            }
            Timing::Lockstep => {
                warn!("lockstep timing: the supervisor runs on the plant's virtual clock (tests only)");
                ecu::shell::run_lockstep(&mut node, &mut bus, cfg.period_us, shutdown).await
            }
        }
        .context("CAN I/O failed")?;
        let c = node.counters();
        info!(
            frames_in = rep.frames_in,
            frames_out = rep.frames_out,
            tx_dropped = rep.tx_dropped,
            overruns = rep.overruns,
            max_latency_us = rep.max_latency_us,
            max_wake_late_us = rep.max_wake_late_us,
            late_wakes = rep.late_wakes,
            mean_latency_us = rep.mean_latency_us,
            good = c.good_frames,
            rejected = c.rejected_frames,
            transitions = node.supervisor().transitions(),
            "stopped: SAFE command and final status sent"
        );
        if let Some(w) = ecu::shell::leave_realtime() {
            warn!("{w}");
        }
        Ok(())
    })
}
