//! Closed-loop cases for the cross-crate tests: plant-emulator's `PlantNode` and the `EcuNode`
//! exchanging real frames (E2E, supervisor, estimator) through the one lockstep harness.
#![allow(dead_code)]

use ecu::config::EcuConfig;
use ecu::controller::{LdoSmcContinuous, LdoSmcParams};
use ecu::node::{EcuNode, NodeCounters};
use plant_emulator::node::{PlantNode, PlantNodeConfig};
use plant_emulator::prelude::*;
use suspension::harness::{self, Lockstep, SENSOR_CYCLE_US};

/// The loop period [s] (the DBC's sensor cycle).
pub const DT_S: f64 = SENSOR_CYCLE_US as f64 * 1e-6;

/// A closed-loop case.
#[derive(Clone)]
pub struct Case {
    pub road: RoadSpec,
    pub actuator: ActuatorConfig,
    pub sensors: SensorConfig,
    pub params: QuarterCarParams,
    pub duration_s: f64,
    pub seed: u64,
}

impl Case {
    pub fn road1(actuator: ActuatorConfig) -> Self {
        Case {
            road: RoadSpec::from_name("bump-dip", 0).unwrap(),
            actuator,
            sensors: SensorConfig {
                seed: 7,
                ..SensorConfig::default()
            },
            params: QuarterCarParams::car(),
            duration_s: 15.0,
            seed: 1,
        }
    }
    pub fn with_road(mut self, road: RoadSpec, duration_s: f64) -> Self {
        self.road = road;
        self.duration_s = duration_s;
        self
    }
    fn cycles(&self) -> u64 {
        Lockstep::for_duration(self.duration_s, SENSOR_CYCLE_US).cycles
    }
    fn sim(&self, sensors: SensorConfig) -> QuarterCarSim {
        QuarterCarSim::new(
            self.params,
            self.actuator.build().unwrap(),
            self.road.build(None).unwrap(),
            sensors,
            DT_S / DEFAULT_SUBSTEPS as f64,
        )
        .unwrap()
    }
}

pub struct StackResult {
    pub row: RideRow,
    pub counters: NodeCounters,
    pub transitions: u32,
}

/// Plant node and ECU node over the in-process bus, lockstep ([`suspension::harness`]).
pub fn run_stack(cfg: &EcuConfig, case: &Case) -> StackResult {
    let mut plant = PlantNode::new(case.sim(case.sensors), PlantNodeConfig::default());
    let mut ecu = EcuNode::new(cfg);
    let run = Lockstep::for_duration(case.duration_s, SENSOR_CYCLE_US);
    let Ok(sent) = harness::run_lockstep(&mut plant, Some(&mut ecu), run, |_, _| {});
    assert_eq!(sent.plant.dropped + sent.ecu.dropped, 0, "no frame dropped");
    StackResult {
        row: plant.sim().metrics().row(),
        counters: *ecu.counters(),
        transitions: ecu.supervisor().transitions(),
    }
}

/// v = 0 on the same plant and road.
pub fn run_passive(case: &Case) -> RideRow {
    let mut sim = case.sim(case.sensors);
    for _ in 0..case.cycles() {
        sim.step(0.0, DT_S);
    }
    sim.metrics().row()
}

/// The ideal path: continuous-time LDO-SMC (paper-fit, w = 900) on exact states.
pub fn run_ideal(case: &Case) -> RideRow {
    let mut sim = case.sim(SensorConfig::ideal());
    let law = LdoSmcContinuous::new(LdoSmcParams::car());
    let mut c = OneStateController {
        law: |t: f64, x: &State, p: f64| law.v_and_p_dot(t, x[0], x[1], p),
        z: law.p0(),
    };
    for _ in 0..case.cycles() {
        sim.step_with_controller(&mut c, DT_S);
    }
    sim.metrics().row()
}

pub fn cut(active: &RideRow, passive: &RideRow) -> f64 {
    100.0 * (1.0 - active.rms_accel_mps2 / passive.rms_accel_mps2)
}
