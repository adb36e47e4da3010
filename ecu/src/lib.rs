//! Active-suspension ECU: the paper's LDO-SMC (eqs (25)-(32)) with state estimation, a safety
//! supervisor and a sans-IO node core for CAN; the `ecu` binary runs it on SocketCAN.
//!
//! # Layers
//! - [`controller`]: LDO-SMC with the paper's names ([`controller::LdoSmcParams`]: k0, m_s0,
//!   k_s0, b_s0, k1, S, w), discretised at the ECU period; passive and skyhook baselines; all
//!   behind [`controller::Controller`]. [`controller::LdoSmcContinuous`] is the continuous-time
//!   law for the ideal path (`eval(t, x1, x2, p) -> (v, p_dot)`, called at every RK4 stage).
//! - [`estimator`]: encoder + accelerometer fusion ([`estimator::KinematicKalman`], shipped),
//!   a model-based Kalman filter, and the paper's position-only differentiator.
//! - [`stability`]: discrete closed-loop spectral radius of the gains at the period; the
//!   config refuses unstable gains (w as printed, 315,000 1/s at 1 ms: radius 628, "stable
//!   for w <= 991 1/s at this period, or a period <= 3.2 us for this w").
//! - [`core`]: estimate -> control -> protect (saturation, rate limit) -> commit the applied
//!   command to eq (32) and the estimator. [`supervisor`]: INIT/ACTIVE/DEGRADED/SAFE/FAULT.
//! - [`compensation`]: optional dead-zone inverse after the limits (`[actuator_compensation]`,
//!   off unless configured; it assumes the dead-zone is known), its width optionally
//!   corrected on line. The core sends the inverse and feeds eq (32) the force its model
//!   gives for what was sent.
//! - [`node`]: [`node::EcuNode`] (`on_frame`, `on_tick`, fixed-capacity output, no heap per
//!   cycle), [`config`]: TOML, [`shell`]: tokio loop on any transport.
//!
//! # The estimation problem and the shipped design
//! At 1 kHz with the DBC's sensors (2 um encoder; accelerometer 1e-3 (m/s^2)/sqrt(Hz),
//! 500 Hz 2nd-order anti-alias, 1e-4 steps) the paper's observer fed by a differentiated
//! encoder makes road 1 280 % *worse* than passive (w = 900), 19 % better at w = 300, 70 % at
//! w = 100 (`tests/closed_loop.rs`). The shipped configuration (`config/car.toml`,
//! [`config::EcuConfig::car`]) instead
//! 1. takes velocity from a kinematic Kalman filter with the accelerometer as input and the
//!    encoder as measurement (RMS velocity error on recorded road-1 traces 6.4e-5 m/s against
//!    4.8e-4 for the paper's 100 Hz differentiator, `tests/estimators.rs`);
//! 2. builds d1 from the measured acceleration and the nominal model (eq 23) and filters it
//!    with a steady-state Kalman filter whose d1 model is an internal model of the road's
//!    suspension force: a drift (integrated random walk) plus a lightly damped oscillator at
//!    the wheel hop with the body held, sqrt(k_t/m_us) = 56.7 rad/s
//!    ([`controller::ObserverForm::InternalModel`]), its measurement noise the
//!    accelerometer's; the estimate is predicted 0.75 ms into the zero-order hold (eq 29);
//! 3. feeds the applied command (after limits and safe state) to eq (23)/(32).
//!
//! Measured through the real frames against plant-emulator (`tests/closed_loop.rs`, one
//! configuration for every case): road 1 RMS acceleration cut against passive 94.0 %
//! (dead-zone and hysteresis); noise-free sensors 1.45x (dead-zone) and 1.36x (hysteresis)
//! the continuous-time ideal path; calibrated ISO D at 20/30 m/s 86-87 % (85 % floor);
//! paper road 2 about 80-81 % (goal 85 %: the accelerometer noise sets it); sprung mass
//! +-20 %, spring and damper +-30 %, dead-zone twice as wide: 92.8-94.7 %. The previous type-2
//! observer (`observer = "measured-accel-2"`, w = 230, damping 0.4) gave 94.1 %, 1.36x/1.14x,
//! 81-82 % and 77 %: `docs/random-roads.md`.
#![deny(missing_docs)]

pub mod compensation;
pub mod config;
pub mod controller;
pub mod core;
pub mod estimator;
pub mod node;
#[cfg(feature = "shell")]
pub mod shell;
pub mod stability;
pub mod supervisor;
