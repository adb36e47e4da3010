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
use can_transport::BlockingSocketCan;
use can_transport::SocketCanTransport;
use clap::{Parser, Subcommand, ValueEnum};
use plant_emulator::node::PlantNode;
use plant_emulator::passive::{passive_tables, render_tables};
use plant_emulator::rt::{PlantRt, PlantRtStatus};
use plant_emulator::scenario::{Scenario, TimingMode};
use plant_emulator::shell::{run_lockstep, ShellError, ShellReport};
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
    /// Realtime only: record everything on the CAN interface into FILE, an ASAM MDF4 bus log,
    /// on a thread of its own.
    #[arg(long, value_name = "FILE")]
    record_mdf4: Option<PathBuf>,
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
            let hold_cycles = match (cli.hold_until_active_ms, mode) {
                (Some(_), TimingMode::Lockstep) => {
                    bail!("--hold-until-active-ms is for --timing realtime (lockstep waits for the ECU anyway)")
                }
                (Some(ms), TimingMode::Realtime) => Some(ms * 1000 / sc.raw.timing.cycle_us),
                (None, _) => None,
            };
            if mode == TimingMode::Realtime {
                return run_node_realtime(
                    sc,
                    &can,
                    hold_cycles,
                    cli.trace,
                    cli.metrics,
                    cli.record_mdf4,
                );
            }
            if cli.record_mdf4.is_some() {
                anyhow::bail!(
                    "--record-mdf4 needs the realtime timing (the lockstep shell does not record)"
                );
            }
            let rt = tokio::runtime::Builder::new_current_thread()
                .enable_all()
                .build()
                .context("tokio runtime")?;
            rt.block_on(run_node_lockstep(sc, &can, cli.trace, cli.metrics))
        }
    }
}

/// Lockstep (tests on slow hosts): the tokio shell on the plant's virtual clock.
async fn run_node_lockstep(
    sc: Scenario,
    can: &str,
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
    let report = run_lockstep(
        &mut node,
        &mut io,
        sc.cycles(),
        Duration::from_millis(sc.raw.timing.lockstep_timeout_ms),
        stop_rx,
        &mut on_cycle,
    )
    .await?;
    if let Some(e) = trace_err {
        return Err(e).context("writing trace");
    }
    if let Some(w) = writer {
        w.finish().context("flushing trace")?;
    }
    report_run(&sc, &node, &report, metrics)
}

/// The run's summary and the shell's report: JSON to `metrics` (stdout without), one line to
/// stderr.
fn report_run(
    sc: &Scenario,
    node: &PlantNode,
    report: &ShellReport,
    metrics: Option<PathBuf>,
) -> Result<()> {
    let summary = RunSummary {
        scenario: sc.file.display().to_string(),
        row: node.sim().metrics().row(),
        extras: node.sim().metrics().extras(),
        node: node.stats(),
    };
    let json = format!(
        "{{\"summary\": {}, \"shell\": {}}}",
        summary.to_json(),
        serde_json::to_string_pretty(report)?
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

/// Real time: the plant in rt-shell's control thread (at the priority it was started with,
/// `chrt -f P`), the trace written by the telemetry thread.
fn run_node_realtime(
    sc: Scenario,
    can: &str,
    hold_cycles: Option<u64>,
    trace: Option<PathBuf>,
    metrics: Option<PathBuf>,
    record_mdf4: Option<PathBuf>,
) -> Result<()> {
    use std::sync::atomic::{AtomicBool, Ordering};
    use std::sync::{Arc, Mutex};
    let rec_stop = Arc::new(AtomicBool::new(false));
    let recorder = match &record_mdf4 {
        Some(p) => Some(can_tools::mdf4::recorder::spawn(can, p, rec_stop.clone())?),
        None => None,
    };
    let priority = rt_shell::thread::take_inherited_priority().unwrap_or(0);
    // Started real-time (`chrt -f`): memory locked, present and future, so that no page fault
    // (the road cycle's first run, its code paged in) delays a cycle; a warning if refused.
    if priority > 0 {
        if let Some(w) = rt_shell::thread::lock_memory() {
            eprintln!("plant-emulator: warning: {w}");
        }
    }
    let node: PlantNode = sc.build_node()?;
    let cycle_us = node.config().cycle_us;
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, stop.clone()).context("signal handler")?;
    }
    let epoch = std::time::Instant::now();
    let bus = BlockingSocketCan::open(can, &[Command::SPEC.can_id()], epoch)
        .with_context(|| format!("opening CAN interface {can}"))?;
    let writer = match &trace {
        Some(p) => Some(TraceWriter::new(BufWriter::new(
            std::fs::File::create(p).with_context(|| format!("creating trace {}", p.display()))?,
        ))?),
        None => None,
    };
    // The trace's writer and first error, shared by the telemetry thread (the writer) and this
    // thread after both threads are joined; the control thread never touches it.
    type TraceState = (
        Option<TraceWriter<BufWriter<std::fs::File>>>,
        Option<std::io::Error>,
    );
    let trace_state: Arc<Mutex<TraceState>> = Arc::new(Mutex::new((writer, None)));
    let ts = trace_state.clone();
    let mut last_cycles = 0u64;
    let on_status = move |st: PlantRtStatus| {
        if st.cycles == last_cycles {
            return; // a hold cycle or a state change: no new road row
        }
        last_cycles = st.cycles;
        let mut guard = ts.lock().unwrap_or_else(|e| e.into_inner());
        let (w, err) = &mut *guard;
        if let (Some(w), Some(o), None) = (w.as_mut(), st.output, err.as_ref()) {
            if let Err(e) = w.write(&o, st.actuator_enabled, st.state as u8) {
                *err = Some(e);
            }
        }
    };
    let fin = rt_shell::run_threaded(
        PlantRt::new(node, sc.cycles(), hold_cycles),
        bus,
        epoch,
        rt_shell::LoopConfig {
            period_us: cycle_us,
        },
        rt_shell::thread::RtThreadConfig {
            priority,
            cpu: None,
            prefault_stack_bytes: 256 * 1024,
        },
        None,
        on_status,
        stop.clone(),
    )
    .context("cannot start the control thread")?;
    for w in &fin.thread.warnings {
        eprintln!("plant-emulator: warning: {w}");
    }
    rec_stop.store(true, Ordering::Relaxed);
    if let Some(h) = recorder {
        match h.join() {
            Ok(Ok(sum)) => eprintln!(
                "plant-emulator: MDF4 recording closed: {} frames",
                sum.frames()
            ),
            Ok(Err(e)) => eprintln!("plant-emulator: warning: {e}"),
            Err(_) => eprintln!("plant-emulator: warning: the MDF4 recorder panicked"),
        }
    }
    let lp = fin.result.context("CAN I/O failed")?;
    let plant = fin.node;
    if plant.hold_timed_out() {
        return Err(ShellError::HoldTimeout {
            cycles: plant.total_cycles(),
        }
        .into());
    }
    let mut report = plant.report();
    report.frames_sent = lp.frames_out;
    report.tx_queue_full = lp.tx_dropped;
    report.stopped_early = stop.load(Ordering::Relaxed);
    let (writer, err) = std::mem::take(&mut *trace_state.lock().unwrap_or_else(|e| e.into_inner()));
    if let Some(e) = err {
        return Err(e).context("writing trace");
    }
    if let Some(w) = writer {
        w.finish().context("flushing trace")?;
    }
    report_run(&sc, plant.node(), &report, metrics)
}
