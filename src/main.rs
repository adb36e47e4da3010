//! `suspension`: the closed-loop tool. `cargo run --release -- run` is the main job.
use std::io::Write as _;
use std::path::Path;

use anyhow::{bail, Context, Result};
use clap::Parser;
use indicatif::{ProgressBar, ProgressStyle};

use suspension::cli::{
    BusArg, Cli, Command, FaultsArgs, RunArgs, SweepArgs, TablesArgs, TimingArg,
};
use suspension::closed_loop::{self, RunResult, RunSpec};
use suspension::{paper, report, spec, sweep, tables};

fn main() {
    let cli = Cli::parse();
    let r = match cli.command {
        Command::Run(a) => cmd_run(&a),
        Command::Tables(a) => cmd_tables(&a),
        Command::Sweep(a) => cmd_sweep(&a),
        Command::Sensors(a) => cmd_sensors(&a),
        Command::Faults(a) => cmd_faults(&a),
    };
    if let Err(e) = r {
        eprintln!("error: {e:#}");
        std::process::exit(1);
    }
}

/// A progress bar on stderr that only shows itself for runs over a second.
fn progress_bar() -> ProgressBar {
    let pb = ProgressBar::hidden();
    pb.set_style(
        ProgressStyle::with_template("{spinner} {msg} [{bar:40}] {pos}/{len} cycles ({eta})")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    pb
}

fn run_with_progress(spec: &RunSpec, keep_trace: bool) -> Result<RunResult> {
    let pb = progress_bar();
    let started = std::time::Instant::now();
    let mut shown = false;
    let mut cb = |done: u64, total: u64| {
        if !shown && started.elapsed().as_secs_f64() > 1.0 {
            pb.set_draw_target(indicatif::ProgressDrawTarget::stderr());
            pb.set_length(total);
            pb.set_message("simulating");
            shown = true;
        }
        if shown {
            pb.set_position(done);
        }
    };
    let r = closed_loop::run(spec, keep_trace, Some(&mut cb));
    pb.finish_and_clear();
    r
}

fn cmd_run(a: &RunArgs) -> Result<()> {
    let spec = spec::spec_from_args(a)?;
    let keep_trace = a.out.is_some();
    let r = match (&a.bus, a.timing) {
        (BusArg::Inproc, TimingArg::Lockstep) => run_with_progress(&spec, keep_trace)?,
        (bus, TimingArg::Realtime) if spec.path == closed_loop::PathChoice::Stack => {
            let rb = match bus {
                BusArg::Inproc => closed_loop::RealtimeBus::Inproc,
                BusArg::SocketCan(i) => closed_loop::RealtimeBus::SocketCan(i.clone()),
            };
            eprintln!("running {} s in real time...", spec.duration_s);
            closed_loop::run_stack_realtime(&spec, &rb, keep_trace)?
        }
        (bus, timing) => bail!(
            "--bus {bus:?} --timing {timing:?} --path {:?}: supported are lockstep on the in-process bus, and \
             real time (stack path) on the in-process bus or socketcan:IFACE; for lockstep over SocketCAN run \
             the plant-emulator and ecu binaries as separate processes (README, \"Run on vcan0\")",
            spec.path
        ),
    };
    if let Some(out) = &a.out {
        write_outputs(out, &spec, &r)?;
    }
    if a.json {
        println!("{}", serde_json::to_string(&report::run_json(&spec, &r))?);
    } else {
        print!("{}", report::run_text(&spec, &r));
        let p = paper::find(&paper::TABLE2, "Passive").map(|p| p.rms_accel);
        if let (Some(p), "bump-dip", "car") =
            (p, spec.road_name.as_str(), spec.params_name.as_str())
        {
            println!(
                "RMS acceleration {:.5} m/s^2 vs the paper's passive {p} m/s^2 (Table 2): {:.1} % cut",
                r.metrics.rms_accel_mps2,
                100.0 * (1.0 - r.metrics.rms_accel_mps2 / p)
            );
        }
    }
    Ok(())
}

fn write_outputs(out: &Path, spec: &RunSpec, r: &RunResult) -> Result<()> {
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let json = out.join("metrics.json");
    std::fs::write(
        &json,
        serde_json::to_string_pretty(&report::run_json(spec, r))?,
    )
    .with_context(|| format!("writing {}", json.display()))?;
    if let Some(tr) = &r.trace {
        let csv = out.join("trace.csv");
        let mut f = std::io::BufWriter::new(
            std::fs::File::create(&csv).with_context(|| format!("creating {}", csv.display()))?,
        );
        writeln!(f, "t_s,x1_m,accel_mps2,v,force_n,rsd,rtf,road_m")?;
        for i in 0..tr.t_s.len() {
            writeln!(
                f,
                "{},{},{},{},{},{},{},{}",
                tr.t_s[i],
                tr.x1_m[i],
                tr.accel_mps2[i],
                tr.v[i],
                tr.force_n[i],
                tr.rsd[i],
                tr.rtf[i],
                tr.road_m[i]
            )?;
        }
        f.flush()?;
        use suspension::plot::{plot_panels, Panel, Series};
        let panels = [
            ("sprung mass deflection", "x1 [m]", &tr.x1_m),
            ("sprung mass acceleration", "x2' [m/s^2]", &tr.accel_mps2),
            ("control input", "v", &tr.v),
            ("actuator output", "N(v) [N]", &tr.force_n),
            ("RSD", "xi [-]", &tr.rsd),
            ("RTF", "psi [-]", &tr.rtf),
        ]
        .map(|(title, y, v)| Panel {
            title,
            y_label: y,
            series: vec![Series {
                label: spec.controller.label(),
                values: v,
            }],
        });
        plot_panels(
            &out.join("run"),
            &format!("{} on {}", spec.controller.label(), spec.road_name),
            &tr.t_s,
            &panels,
            2,
        )?;
    }
    eprintln!("wrote {}", out.display());
    Ok(())
}

fn cmd_tables(a: &TablesArgs) -> Result<()> {
    let t0 = std::time::Instant::now();
    if a.rig {
        let rows = suspension::table5::run_default().context("Table 5 with the simulated bench")?;
        println!("{}", suspension::table5::format_rows(&rows));
        eprintln!(
            "tables --rig finished in {:.1} s",
            t0.elapsed().as_secs_f64()
        );
        return Ok(());
    }
    let keep = !a.no_plots;
    let t2 = tables::run_table(
        "Table 2: road 1 (bump and dip), car, 15 s",
        "bump-dip",
        a.seed,
        keep,
    )?;
    println!("{}", tables::render(&t2, &paper::TABLE2));
    let t3 = tables::run_table(
        "Table 3: paper road 2 (ISO class C, 30 m/s, calibrated to the passive row), car, 15 s",
        "paper-road-2",
        a.seed,
        keep,
    )?;
    println!("{}", tables::render(&t3, &paper::TABLE3));
    if keep {
        let mut files = tables::plots(&t2, &a.out, 5, 9)?;
        files.extend(tables::plots(&t3, &a.out, 7, 10)?);
        eprintln!("wrote {} plot files into {}", files.len(), a.out.display());
    }
    eprintln!("tables finished in {:.1} s", t0.elapsed().as_secs_f64());
    Ok(())
}

fn cmd_faults(a: &FaultsArgs) -> Result<()> {
    let t0 = std::time::Instant::now();
    let mut cfg = ecu::config::EcuConfig::car();
    if let Some(r) = a.safe_ramp_ms {
        cfg.monitor.safe_ramp_ms = r;
    }
    if a.no_latch {
        cfg.monitor.latch_until_restart = false;
    }
    let rows = suspension::safety_matrix::run_matrix(&cfg)?;
    if a.json {
        println!("{}", serde_json::to_string(&rows)?);
    } else {
        print!("{}", suspension::safety_matrix::render(&rows));
    }
    eprintln!(
        "faults: {} cases in {:.1} s",
        rows.len(),
        t0.elapsed().as_secs_f64()
    );
    Ok(())
}

fn cmd_sensors(a: &suspension::cli::SensorsArgs) -> Result<()> {
    let t0 = std::time::Instant::now();
    let rows = suspension::sensor_study::run_study(1)?;
    if a.json {
        println!("{}", serde_json::to_string(&rows)?);
    } else {
        print!("{}", suspension::sensor_study::render(&rows));
    }
    eprintln!(
        "sensors: {} rows in {:.1} s",
        rows.len(),
        t0.elapsed().as_secs_f64()
    );
    Ok(())
}

fn cmd_sweep(a: &SweepArgs) -> Result<()> {
    let t0 = std::time::Instant::now();
    let ecu = ecu::config::EcuConfig::validated_preset(&a.ecu_preset)?;
    let cells = sweep::run_sweep(a.full, a.accel_noise, 1, &ecu)?;
    if a.json {
        println!("{}", serde_json::to_string(&cells)?);
    } else {
        print!("{}", sweep::render(&cells));
    }
    eprintln!(
        "sweep: {} runs in {:.1} s",
        cells.len() * 2,
        t0.elapsed().as_secs_f64()
    );
    Ok(())
}
