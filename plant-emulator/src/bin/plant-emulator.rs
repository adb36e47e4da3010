//! `plant-emulator`: the quarter-car plant as a CAN node on SocketCAN, and the passive tables.
//!
//! ```text
//! plant-emulator --can vcan0 --scenario scenarios/road1-dead-zone.toml [--timing realtime|lockstep]
//!                [--trace trace.csv] [--metrics metrics.json]
//! plant-emulator passive-table [--seeds 20] [--json]
//! plant-emulator check-scenario scenarios/*.toml
//! ```
//! On SIGINT/SIGTERM it sends a final PlantStatus with state STOPPED and exits 0.

use anyhow::{bail, Context, Result};
use can_protocol::{AppMessage, Command};
use can_transport::SocketCanTransport;
use clap::{Parser, Subcommand, ValueEnum};
use plant_emulator::node::PlantNode;
use plant_emulator::passive::{passive_tables, render_tables};
use plant_emulator::scenario::{Scenario, TimingMode};
use plant_emulator::shell::{run_lockstep, run_realtime};
use plant_emulator::trace::{RunSummary, TraceWriter};
use std::io::BufWriter;
use std::path::PathBuf;
use std::time::Duration;

#[derive(Parser, Debug)]
#[command(
    name = "plant-emulator",
    version,
    about = "Quarter-car plant emulator (LDO-SMC paper) as a CAN node"
)]
#[command(args_conflicts_with_subcommands = true)]
struct Cli {
    #[command(subcommand)]
    cmd: Option<Cmd>,
    /// SocketCAN interface (e.g. vcan0).
    #[arg(long)]
    can: Option<String>,
    /// Scenario file (TOML).
    #[arg(long)]
    scenario: Option<PathBuf>,
    /// Override the scenario's timing mode.
    #[arg(long, value_enum)]
    timing: Option<Timing>,
    /// Per-cycle CSV trace.
    #[arg(long)]
    trace: Option<PathBuf>,
    /// Metrics JSON (default: printed to stdout at the end).
    #[arg(long)]
    metrics: Option<PathBuf>,
    /// Realtime only: stand still (sensor frames of the resting car) until the ECU's commands
    /// say ACTIVE, at most this long [ms], then start the road (exit status 1 if it never does).
    #[arg(long, value_name = "MS")]
    hold_until_active_ms: Option<u64>,
}

#[derive(Copy, Clone, Debug, ValueEnum)]
enum Timing {
    Realtime,
    Lockstep,
}

#[derive(Subcommand, Debug)]
enum Cmd {
    /// Print the passive rows of Tables 2, 3 and 5 beside ours.
    PassiveTable {
        /// Seeds for the random roads.
        #[arg(long, default_value_t = 20)]
        seeds: u64,
        /// RK4 sub-steps per 1 ms cycle.
        #[arg(long, default_value_t = plant_emulator::sim::DEFAULT_SUBSTEPS)]
        substeps: u32,
        /// JSON instead of text.
        #[arg(long)]
        json: bool,
    },
    /// Validate scenario files and print what they resolve to.
    CheckScenario {
        /// Files.
        files: Vec<PathBuf>,
    },
}

fn main() -> Result<()> {
    let cli = Cli::parse();
    match cli.cmd {
        Some(Cmd::PassiveTable {
            seeds,
            substeps,
            json,
        }) => {
            let blocks = passive_tables(seeds, substeps)?;
            if json {
                println!("{}", serde_json::to_string_pretty(&blocks)?);
            } else {
                print!("{}", render_tables(&blocks));
            }
            Ok(())
        }
        Some(Cmd::CheckScenario { files }) => {
            let mut bad = 0;
            for f in files {
                match Scenario::load(&f) {
                    Ok(s) => println!(
                        "ok   {}: {} cycles, road {:?}, actuator {:?}, timing {:?}",
                        f.display(),
                        s.cycles(),
                        s.road,
                        s.raw.actuator,
                        s.raw.timing.mode
                    ),
                    Err(e) => {
                        bad += 1;
                        eprintln!("FAIL {e}");
                    }
                }
            }
            if bad > 0 {
                bail!("{bad} scenario file(s) invalid");
            }
            Ok(())
        }
        None => {
            let (Some(can), Some(scenario)) = (cli.can, cli.scenario) else {
                bail!("need --can IFACE and --scenario FILE (or a subcommand; see --help)");
            };
            let sc = Scenario::load(&scenario)?;
            let mode = match cli.timing {
                Some(Timing::Realtime) => TimingMode::Realtime,
                Some(Timing::Lockstep) => TimingMode::Lockstep,
                None => sc.raw.timing.mode,
            };
            let rt = tokio::runtime::Builder::new_current_thread()
                .enable_all()
                .build()
                .context("tokio runtime")?;
            let hold_cycles = match (cli.hold_until_active_ms, mode) {
                (Some(_), TimingMode::Lockstep) => {
                    bail!("--hold-until-active-ms is for --timing realtime (lockstep waits for the ECU anyway)")
                }
                (Some(ms), TimingMode::Realtime) => Some(ms * 1000 / sc.raw.timing.cycle_us),
                (None, _) => None,
            };
            rt.block_on(run_node(
                sc,
                &can,
                mode,
                hold_cycles,
                cli.trace,
                cli.metrics,
            ))
        }
    }
}

async fn run_node(
    sc: Scenario,
    can: &str,
    mode: TimingMode,
    hold_cycles: Option<u64>,
    trace: Option<PathBuf>,
    metrics: Option<PathBuf>,
) -> Result<()> {
    let mut node: PlantNode = sc.build_node()?;
    let epoch = std::time::Instant::now();
    let mut io = SocketCanTransport::open_with_epoch(can, &[Command::SPEC.can_id()], epoch)
        .with_context(|| format!("opening CAN interface {can}"))?;
    let (stop_tx, stop_rx) = tokio::sync::watch::channel(false);
    tokio::spawn(async move {
        let mut term =
            match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
                Ok(s) => s,
                Err(_) => return,
            };
        tokio::select! {
            _ = tokio::signal::ctrl_c() => {}
            _ = term.recv() => {}
        }
        let _ = stop_tx.send(true);
    });
    let mut writer = match &trace {
        Some(p) => Some(TraceWriter::new(BufWriter::new(
            std::fs::File::create(p).with_context(|| format!("creating trace {}", p.display()))?,
        ))?),
        None => None,
    };
    let mut trace_err: Option<std::io::Error> = None;
    let mut on_cycle = |n: &PlantNode| {
        if let (Some(w), Some(o)) = (writer.as_mut(), n.last_output()) {
            if trace_err.is_none() {
                if let Err(e) = w.write(o, n.sim().actuator_enabled(), n.state() as u8) {
                    trace_err = Some(e);
                }
            }
        }
    };
    let report = match mode {
        TimingMode::Realtime => {
            run_realtime(
                &mut node,
                &mut io,
                epoch,
                sc.cycles(),
                hold_cycles,
                stop_rx,
                &mut on_cycle,
            )
            .await?
        }
        TimingMode::Lockstep => {
            run_lockstep(
                &mut node,
                &mut io,
                sc.cycles(),
                Duration::from_millis(sc.raw.timing.lockstep_timeout_ms),
                stop_rx,
                &mut on_cycle,
            )
            .await?
        }
    };
    if let Some(e) = trace_err {
        return Err(e).context("writing trace");
    }
    if let Some(w) = writer {
        w.finish().context("flushing trace")?;
    }
    let summary = RunSummary {
        scenario: sc.file.display().to_string(),
        row: node.sim().metrics().row(),
        extras: node.sim().metrics().extras(),
        node: node.stats(),
    };
    let json = format!(
        "{{\"summary\": {}, \"shell\": {}}}",
        summary.to_json(),
        serde_json::to_string_pretty(&report)?
    );
    match metrics {
        Some(p) => std::fs::write(&p, json).with_context(|| format!("writing {}", p.display()))?,
        None => println!("{json}"),
    }
    eprintln!(
        "plant-emulator: {} cycles, {} deadline misses (max lateness {} us, mean {:.0} us), {} lockstep timeouts{}",
        report.cycles,
        report.deadline_misses,
        report.max_lateness_us,
        report.mean_lateness_us,
        report.lockstep_timeouts,
        if report.stopped_early {
            ", stopped by signal"
        } else {
            ""
        }
    );
    Ok(())
}
