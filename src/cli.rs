//! Command-line interface of the closed-loop tool.
use std::path::PathBuf;

use clap::{Parser, Subcommand, ValueEnum};

/// LDO-SMC active suspension: the plant emulator and the ECU in closed loop.
#[derive(Debug, Parser)]
#[command(name = "suspension", version, about)]
pub struct Cli {
    /// What to do.
    #[command(subcommand)]
    pub command: Command,
}

/// Subcommands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// One closed-loop run (road 1, dead-zone, LDO-SMC, car parameters, through the stack by default).
    Run(RunArgs),
    /// Reproduce the paper's Tables 2 and 3 (and 5 with --rig) and write Figs. 5-10.
    Tables(TablesArgs),
    /// Robustness runs over a grid, the controller never retuned.
    Sweep(SweepArgs),
    /// Sensor-set study: each accelerometer class on every road, the ECU told its noise.
    Sensors(SensorsArgs),
    /// The safety fault matrix in process: sensor faults E2E cannot see, a second sender.
    Faults(FaultsArgs),
}

/// `sensors` options.
#[derive(Debug, clap::Args)]
pub struct SensorsArgs {
    /// Print JSON instead of the table.
    #[arg(long)]
    pub json: bool,
}

/// `faults` options.
#[derive(Debug, clap::Args)]
pub struct FaultsArgs {
    /// Print JSON instead of the table.
    #[arg(long)]
    pub json: bool,
    /// Override `[monitor] safe_ramp_ms` (study).
    #[arg(long)]
    pub safe_ramp_ms: Option<f64>,
    /// Release plausibility detections after `[monitor] recover_ms` instead of latching them
    /// until restart (study).
    #[arg(long)]
    pub no_latch: bool,
}

/// Road profiles.
#[derive(Debug, Clone, PartialEq)]
pub enum RoadArg {
    /// Road 1, eq. (45).
    BumpDip,
    /// ISO class C at 30 m/s with the noise calibrated to Table 3's passive row.
    PaperRoad2,
    /// ISO 8608 class 'a'..'h' at the standard intensity.
    Iso(char),
    /// Road 1 scaled for the laboratory rig (road 3).
    Rig3,
    /// Sine sweep.
    Sine,
    /// Road from a CSV file (t, z_r).
    Csv(PathBuf),
}

impl std::str::FromStr for RoadArg {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Ok(match s {
            "bump-dip" => RoadArg::BumpDip,
            "paper-road-2" => RoadArg::PaperRoad2,
            "rig-3" => RoadArg::Rig3,
            "sine" => RoadArg::Sine,
            _ => {
                if let Some(file) = s.strip_prefix("csv:") {
                    if file.is_empty() {
                        return Err("csv: needs a file name, e.g. csv:road.csv".into());
                    }
                    RoadArg::Csv(PathBuf::from(file))
                } else if let Some(class) = s.strip_prefix("iso-") {
                    match class.chars().collect::<Vec<_>>().as_slice() {
                        [c @ 'a'..='h'] => RoadArg::Iso(*c),
                        _ => {
                            return Err(format!(
                                "unknown ISO 8608 class '{class}': use iso-a .. iso-h"
                            ))
                        }
                    }
                } else {
                    return Err(format!(
                        "unknown road '{s}': use bump-dip, paper-road-2, iso-a..iso-h, rig-3, sine or csv:FILE"
                    ));
                }
            }
        })
    }
}

/// Actuator defects.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum ActuatorArg {
    /// N(v) = v.
    Ideal,
    /// Dead-zone, eqs. (11)-(12).
    DeadZone,
    /// Hysteresis, eqs. (13)-(14).
    Hysteresis,
    /// Dead-zone and hysteresis.
    Both,
}

/// Controllers.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum ControllerArg {
    /// The paper's LDO-SMC with this project's estimator.
    LdoSmc,
    /// v = 0.
    Passive,
    /// Skyhook damper baseline.
    Skyhook,
}

/// Parameter presets.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum ParamsArg {
    /// Paper-fit car (x_r = 0.15 m, b_t = 145 N s/m, observer pole 900 rad/s).
    Car,
    /// Table 1 literally (and w as printed).
    CarAsPrinted,
    /// The laboratory rig, Table 4 and Section 6.
    Rig,
}

/// Where the controller runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum PathArg {
    /// Plant emulator and ECU as two CAN nodes: frames, E2E, supervisor, estimator.
    Stack,
    /// Controller in continuous time on exact states (the paper's setting).
    Ideal,
}

/// Timing of the two nodes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum TimingArg {
    /// Deterministic: the plant waits for the answer to each sensor frame.
    Lockstep,
    /// Wall-clock 1 kHz with absolute deadlines.
    Realtime,
}

/// Bus choice: `inproc` or `socketcan:IFACE`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum BusArg {
    /// In-process virtual bus.
    Inproc,
    /// A SocketCAN interface.
    SocketCan(String),
}

impl std::str::FromStr for BusArg {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "inproc" => Ok(BusArg::Inproc),
            _ => match s.strip_prefix("socketcan:") {
                Some(iface) if !iface.is_empty() => Ok(BusArg::SocketCan(iface.to_string())),
                _ => Err(format!(
                    "unknown bus '{s}': use inproc or socketcan:IFACE (e.g. socketcan:vcan0)"
                )),
            },
        }
    }
}

/// Arguments of `run`.
#[derive(Debug, Clone, clap::Args)]
pub struct RunArgs {
    /// Road profile: bump-dip, paper-road-2, iso-a..iso-h, rig-3, sine, csv:FILE.
    #[arg(long, default_value = "bump-dip")]
    pub road: RoadArg,
    /// Actuator model.
    #[arg(long, value_enum, default_value = "dead-zone")]
    pub actuator: ActuatorArg,
    /// Controller.
    #[arg(long, value_enum, default_value = "ldo-smc")]
    pub controller: ControllerArg,
    /// Parameter preset.
    #[arg(long, value_enum, default_value = "car")]
    pub params: ParamsArg,
    /// Through the CAN stack or the ideal continuous-time path.
    #[arg(long, value_enum, default_value = "stack")]
    pub path: PathArg,
    /// Accelerometer white-noise density [(m/s^2)/sqrt(Hz)]; 0 = noise-free.
    #[arg(long, default_value_t = 1e-3)]
    pub accel_noise: f64,
    /// ECU configuration preset (default: the one of --params; `car-production` for the
    /// production observer).
    #[arg(long)]
    pub ecu_preset: Option<String>,
    /// The accelerometer noise density the ECU is told (`[estimator] accel_noise_density`, the
    /// part's data sheet) [(m/s^2)/sqrt(Hz)]; default: the ECU preset's.
    #[arg(long)]
    pub ecu_accel_noise: Option<f64>,
    /// Bus: inproc or socketcan:IFACE.
    #[arg(long, default_value = "inproc")]
    pub bus: BusArg,
    /// Node timing.
    #[arg(long, value_enum, default_value = "lockstep")]
    pub timing: TimingArg,
    /// Duration [s] (default: the road's own, 15 s for road 1).
    #[arg(long)]
    pub duration: Option<f64>,
    /// Seed for random roads and sensor noise.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Scenario TOML file (overrides the preset; command-line flags given explicitly win).
    #[arg(long)]
    pub scenario: Option<PathBuf>,
    /// Write trace CSV, metrics JSON and plots into this folder.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Print one JSON object instead of a table.
    #[arg(long)]
    pub json: bool,
}

/// Arguments of `tables`.
#[derive(Debug, Clone, clap::Args)]
pub struct TablesArgs {
    /// Output folder for the plots.
    #[arg(long, default_value = "results")]
    pub out: PathBuf,
    /// Only the rig's Table 5: the ECU against the rig bridge's simulated bench.
    #[arg(long)]
    pub rig: bool,
    /// Seed of the random road and the sensor noise.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Skip the plots.
    #[arg(long)]
    pub no_plots: bool,
}

/// Arguments of `sweep`.
#[derive(Debug, Clone, clap::Args)]
pub struct SweepArgs {
    /// Accelerometer white-noise density [(m/s^2)/sqrt(Hz)].
    #[arg(long, default_value_t = 1e-3)]
    pub accel_noise: f64,
    /// Worker threads (default: all cores).
    #[arg(long)]
    pub jobs: Option<usize>,
    /// Only the acceptance grid of issue 5 (default), or the full grid.
    #[arg(long)]
    pub full: bool,
    /// ECU configuration preset: `car` (the paper's tables) or `car-production` (the
    /// observer's severity schedule on); the grid's own changes (period, lead) apply on top.
    #[arg(long, default_value = "car")]
    pub ecu_preset: String,
    /// Print one JSON object instead of a table.
    #[arg(long)]
    pub json: bool,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn roads_parse_and_bad_roads_say_what_is_allowed() {
        assert_eq!("iso-c".parse::<RoadArg>(), Ok(RoadArg::Iso('c')));
        assert_eq!(
            "csv:r.csv".parse::<RoadArg>(),
            Ok(RoadArg::Csv("r.csv".into()))
        );
        assert!("iso-z"
            .parse::<RoadArg>()
            .unwrap_err()
            .contains("iso-a .. iso-h"));
        assert!("gravel"
            .parse::<RoadArg>()
            .unwrap_err()
            .contains("bump-dip"));
        assert!("csv:".parse::<RoadArg>().is_err());
    }

    #[test]
    fn bus_parses() {
        assert_eq!(
            "socketcan:vcan0".parse::<BusArg>(),
            Ok(BusArg::SocketCan("vcan0".into()))
        );
        assert!("socketcan:".parse::<BusArg>().is_err());
    }
}
