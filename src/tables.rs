//! `tables`: the paper's Tables 2 and 3 (and 5 with `--rig`) from the real stack and from the
//! ideal path, beside the paper's figures, and the plots of Figs. 5-10.
use std::path::Path;

use anyhow::{Context, Result};
use plant_emulator::prelude::*;

use crate::cli::{ActuatorArg, ParamsArg};
use crate::closed_loop::{self, ControllerChoice, PathChoice, RunResult, RunSpec, Trace};
use crate::paper::{self, PaperRow};
use crate::plot::{plot_panels, Panel, Series};
use crate::report::{header, line, ours_cells, paper_cells, ratio_cells};
use crate::spec::{actuator_config, preset, PAPER_RECORD_S};

/// One case of a table.
#[derive(Debug, Clone, Copy)]
pub struct Case {
    /// The paper's row label (for the reference values), or our own label.
    pub label: &'static str,
    /// Controller.
    pub controller: ControllerChoice,
    /// Actuator.
    pub actuator: ActuatorArg,
}

/// The rows of Tables 2 and 3, skyhook added.
pub const CASES: [Case; 4] = [
    Case {
        label: "Passive",
        controller: ControllerChoice::Passive,
        actuator: ActuatorArg::DeadZone,
    },
    Case {
        label: "Dead-zone LDO-SMC",
        controller: ControllerChoice::LdoSmc,
        actuator: ActuatorArg::DeadZone,
    },
    Case {
        label: "Hysteresis LDO-SMC",
        controller: ControllerChoice::LdoSmc,
        actuator: ActuatorArg::Hysteresis,
    },
    Case {
        label: "Dead-zone Skyhook",
        controller: ControllerChoice::Skyhook,
        actuator: ActuatorArg::DeadZone,
    },
];

/// The spec of one case on one road (car preset, default sensors).
pub fn case_spec(case: &Case, road: &str, path: PathChoice, seed: u64) -> Result<RunSpec> {
    let p = preset(ParamsArg::Car);
    Ok(RunSpec {
        road_name: road.to_string(),
        road: RoadSpec::from_name(road, seed).map_err(|e| anyhow::anyhow!("road {road}: {e}"))?,
        actuator: actuator_config(case.actuator),
        params: p.params,
        params_name: p.name.to_string(),
        sensors: SensorConfig {
            seed,
            ..SensorConfig::default()
        },
        controller: case.controller,
        ecu: p.ecu,
        ideal_law: p.ideal_law,
        path,
        duration_s: PAPER_RECORD_S,
        substeps: DEFAULT_SUBSTEPS,
        cycle_us: closed_loop::CYCLE_US,
        plant_node: Default::default(),
        seed,
    })
}

/// Results of one table: per case, stack and ideal.
pub struct TableResult {
    /// Title.
    pub title: String,
    /// Road name.
    pub road: String,
    /// (case, stack, ideal).
    pub rows: Vec<(Case, RunResult, RunResult)>,
}

/// Run every case of a table on both paths, the runs spread over the machine's cores.
pub fn run_table(title: &str, road: &str, seed: u64, keep_trace: bool) -> Result<TableResult> {
    let mut jobs = Vec::new();
    for case in CASES {
        for path in [PathChoice::Stack, PathChoice::Ideal] {
            jobs.push((case, path));
        }
    }
    let results = parallel_map(&jobs, |(case, path)| {
        let spec = case_spec(case, road, *path, seed)?;
        closed_loop::run(&spec, keep_trace, None)
            .with_context(|| format!("{} on {road}, {:?} path", case.label, path))
    })?;
    let mut rows = Vec::new();
    let mut it = results.into_iter();
    for case in CASES {
        let stack = it.next().expect("one result per job");
        let ideal = it.next().expect("one result per job");
        rows.push((case, stack, ideal));
    }
    Ok(TableResult {
        title: title.to_string(),
        road: road.to_string(),
        rows,
    })
}

/// Maps `f` over `items` on all cores (std threads; each run is independent and deterministic).
pub fn parallel_map<T: Sync, R: Send>(
    items: &[T],
    f: impl Fn(&T) -> Result<R> + Sync,
) -> Result<Vec<R>> {
    let workers = std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(1);
    let next = std::sync::atomic::AtomicUsize::new(0);
    let slots: Vec<std::sync::Mutex<Option<Result<R>>>> =
        items.iter().map(|_| std::sync::Mutex::new(None)).collect();
    std::thread::scope(|s| {
        for _ in 0..workers.min(items.len().max(1)) {
            s.spawn(|| loop {
                let i = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                if i >= items.len() {
                    break;
                }
                let r = f(&items[i]);
                *slots[i].lock().unwrap_or_else(|e| e.into_inner()) = Some(r);
            });
        }
    });
    slots
        .into_iter()
        .map(|m| {
            m.into_inner()
                .unwrap_or_else(|e| e.into_inner())
                .expect("every job ran")
        })
        .collect()
}

/// RMS-acceleration cut against passive, in percent.
pub fn cut_pct(passive: &RunResult, r: &RunResult) -> f64 {
    100.0 * (1.0 - r.metrics.rms_accel_mps2 / passive.metrics.rms_accel_mps2)
}

/// The table as text: for each case the paper's row (where it has one), ours through the
/// stack and on the ideal path, and the ratios ours/paper.
pub fn render(t: &TableResult, paper_table: &[PaperRow]) -> String {
    let mut s = format!("{}\n{}\n", t.title, header());
    let passive = t
        .rows
        .iter()
        .find(|(c, _, _)| c.controller == ControllerChoice::Passive);
    for (case, stack, ideal) in &t.rows {
        let with_v = case.controller != ControllerChoice::Passive;
        let ours_s = ours_cells(&stack.metrics, with_v);
        let ours_i = ours_cells(&ideal.metrics, with_v);
        let p = paper::find(paper_table, case.label);
        if let Some(p) = &p {
            s.push_str(&line(&format!("{} (paper)", case.label), &paper_cells(p)));
            s.push('\n');
        }
        s.push_str(&line(&format!("{} (stack)", case.label), &ours_s));
        s.push('\n');
        s.push_str(&line(&format!("{} (ideal)", case.label), &ours_i));
        s.push('\n');
        if let Some(p) = &p {
            let pc = paper_cells(p);
            s.push_str(&line("  ratio stack/paper", &ratio_cells(&ours_s, &pc)));
            s.push('\n');
            s.push_str(&line("  ratio ideal/paper", &ratio_cells(&ours_i, &pc)));
            s.push('\n');
        }
        if let (Some((_, ps, pi)), true) = (passive, with_v) {
            s.push_str(&format!(
                "  RMS-acceleration cut vs passive: stack {:.1} %, ideal {:.1} %; stack/ideal RMS {:.2}x\n",
                cut_pct(ps, stack),
                cut_pct(pi, ideal),
                stack.metrics.rms_accel_mps2 / ideal.metrics.rms_accel_mps2
            ));
        }
    }
    for p in paper_table.iter().filter(|p| p.label.ends_with("ATC")) {
        s.push_str(&line(
            &format!("{} (paper, reference)", p.label),
            &paper_cells(p),
        ));
        s.push('\n');
    }
    s
}

/// Figs. 5-10 of the paper for one table: per active case, six panels (deflection,
/// acceleration, control, actuator output, RSD, RTF) passive vs active through the stack,
/// plus the acceleration-only comparison (Figs. 9, 10).
pub fn plots(
    t: &TableResult,
    out: &Path,
    fig_first: u32,
    fig_accel: u32,
) -> Result<Vec<std::path::PathBuf>> {
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let passive = t
        .rows
        .iter()
        .find(|(c, _, _)| c.controller == ControllerChoice::Passive)
        .and_then(|(_, s, _)| s.trace.as_ref());
    let mut written = Vec::new();
    let mut accel_panels: Vec<(String, &Trace)> = Vec::new();
    let mut fig = fig_first;
    for (case, stack, _) in t
        .rows
        .iter()
        .filter(|(c, _, _)| c.controller == ControllerChoice::LdoSmc)
    {
        let (Some(tr), Some(pt)) = (stack.trace.as_ref(), passive) else {
            continue;
        };
        let quantities: [(&str, &str, &Vec<f64>, &Vec<f64>); 6] = [
            ("(a) sprung mass deflection", "x1 [m]", &pt.x1_m, &tr.x1_m),
            (
                "(b) sprung mass acceleration",
                "x2' [m/s^2]",
                &pt.accel_mps2,
                &tr.accel_mps2,
            ),
            ("(c) control input", "v", &pt.v, &tr.v),
            ("(d) actuator output", "N(v) [N]", &pt.force_n, &tr.force_n),
            ("(e) RSD", "xi [-]", &pt.rsd, &tr.rsd),
            ("(f) RTF", "psi [-]", &pt.rtf, &tr.rtf),
        ];
        let panels: Vec<Panel<'_>> = quantities
            .iter()
            .map(|(title, y, p, a)| Panel {
                title,
                y_label: y,
                series: vec![
                    Series {
                        label: "passive",
                        values: p,
                    },
                    Series {
                        label: "LDO-SMC (stack)",
                        values: a,
                    },
                ],
            })
            .collect();
        let stem = out.join(format!("fig{fig}"));
        written.extend(plot_panels(
            &stem,
            &format!(
                "Fig. {fig}: {} on {} (through the CAN stack)",
                case.label, t.road
            ),
            &tr.t_s,
            &panels,
            2,
        )?);
        accel_panels.push((case.label.to_string(), tr));
        fig += 1;
    }
    if let Some(pt) = passive {
        let panels: Vec<Panel<'_>> = accel_panels
            .iter()
            .map(|(label, tr)| Panel {
                title: label.as_str(),
                y_label: "x2' [m/s^2]",
                series: vec![
                    Series {
                        label: "passive",
                        values: &pt.accel_mps2,
                    },
                    Series {
                        label: "LDO-SMC (stack)",
                        values: &tr.accel_mps2,
                    },
                ],
            })
            .collect();
        let stem = out.join(format!("fig{fig_accel}"));
        written.extend(plot_panels(
            &stem,
            &format!(
                "Fig. {fig_accel}: sprung-mass acceleration on {}, passive vs active",
                t.road
            ),
            &pt.t_s,
            &panels,
            1,
        )?);
    }
    Ok(written)
}
