//! `rig-bridge`: the PLANT node of `dbc/suspension.dbc` for the paper's DC-motor test bench.
//!
//! `rig-bridge --can <iface> --calibration <file.toml> [--bench linux|sim] [--road rig-3]
//! [--actuator ideal|dead-zone|hysteresis]`
//!
//! SIGTERM / SIGINT: motor off, final PlantStatus (STOPPED), exit 0. SIGUSR1: reset a latched
//! e-stop (only if the e-stop input is released).

use anyhow::{Context, Result};
use clap::{Parser, ValueEnum};
use rig_bridge::bench::Bench;
use rig_bridge::calibration::{ActuatorModel, Calibration};
use rig_bridge::linux::LinuxBench;
use rig_bridge::node::{BridgeNode, RoadPlay};
use rig_bridge::shell::{run_realtime, ShellOptions};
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
}

fn main() -> Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .with_writer(std::io::stderr)
        .init();
    let args = Args::parse();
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
    match args.bench {
        BenchKind::Linux => {
            let bench = LinuxBench::open(&cal).context("opening the Linux bench")?;
            rt.block_on(run(bench, cal, road, &args.can))
        }
        BenchKind::Sim => {
            let bench = SimBench::new(plant_emulator::params::QuarterCarParams::rig(), &cal, 1e-3)
                .context("building the simulated bench")?;
            rt.block_on(run(bench, cal, road, &args.can))
        }
    }
}

async fn run<B: Bench>(mut bench: B, cal: Calibration, road: RoadPlay, iface: &str) -> Result<()> {
    let cmd_id = can_protocol::messages::ActuatorCommand::SPEC.can_id();
    let mut transport = can_protocol::SocketCanTransport::open(iface, &[cmd_id])
        .with_context(|| format!("opening CAN interface {iface}"))?;
    let mut node = BridgeNode::new(cal, 1000, road);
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
    tracing::info!("rig-bridge running on {iface}");
    let summary = run_realtime(
        &mut node,
        &mut bench,
        &mut transport,
        shutdown,
        || reset.swap(false, Ordering::SeqCst),
        ShellOptions::default(),
    )
    .await;
    tracing::info!(
        "stopped ({:?}) after {} cycles: {} deadline misses, {} bench errors, {} frames sent, {} dropped (queue full), final status sent: {}",
        summary.reason,
        summary.cycles,
        summary.deadline_misses,
        summary.bench_errors,
        summary.tx.sent,
        summary.tx.queue_full,
        summary.final_status_sent
    );
    Ok(())
}
