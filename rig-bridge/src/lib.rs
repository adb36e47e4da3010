//! Rig bridge: the PLANT node of `dbc/suspension.dbc` for the paper's DC-motor test bench
//! (Section 6, Table 4), and a simulated bench to run Table 5 without hardware.
//!
//! Pure core, thin shell: [`calibration`] (validated TOML), [`drive`] (force to PWM through the
//! motor constants and gearing), [`safety`] (command timeout, travel, e-stop, current limit,
//! stop) and [`road_servo`] (the road plate's position loop) are deterministic functions of their
//! inputs. [`bench`] is the I/O boundary with two backends: [`linux`] (sysfs PWM, GPIO character
//! device, Linux counter, IIO) and [`sim`] (Table 4 plant + DC-motor model + road servo).
#![deny(missing_docs)]

pub mod bench;
pub mod calibration;
pub mod drive;
#[cfg(feature = "shell")]
pub mod linux;
pub mod node;
pub mod road_servo;
#[cfg(feature = "shell")]
pub mod rt;
pub mod safety;
#[cfg(feature = "shell")]
pub mod shell;
pub mod sim;
