//! Linux bench backend: PWM through sysfs, GPIO through the character device, encoders
//! through the Linux counter subsystem, the accelerometer through IIO sysfs.
//!
//! Paths (all under the calibration's `sysfs_root`, so tests run this code against a fake
//! tree in a temp folder):
//! - PWM: `sys/class/pwm/pwmchip<N>/export` (channel number written if `pwm<M>/` is absent),
//!   `pwm<M>/period`, `pwm<M>/duty_cycle` (ns), `pwm<M>/enable` (`0`/`1`);
//! - encoders: `sys/bus/counter/devices/counter<D>/count<C>/count` (signed decimal);
//! - accelerometer: `sys/bus/iio/devices/iio:device<N>/in_accel_z_raw`, `in_accel_scale`,
//!   optional `in_accel_z_offset`; value = (raw + offset) * scale [m/s^2].
//!
//! GPIO lines (direction, enable, e-stop) sit behind the small [`GpioLines`] trait: the real
//! implementation [`CdevGpio`] uses the `gpiocdev` crate on `/dev/gpiochipN`, an ioctl interface
//! that a fake file tree cannot imitate, so tests use [`FakeGpio`].
//!
//! Every file is opened once at start-up, so a missing or unwritable file is an error naming
//! its path before the motor can move. Writes reopen with truncation (one `write(2)` per value,
//! as sysfs expects).

use crate::bench::{Bench, BenchDrive, BenchError, BenchSample, MotorDrive};
use crate::calibration::{Calibration, LinuxCalibration};
use std::fs::OpenOptions;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

/// An output line of the bench.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum OutputLine {
    /// Suspension motor direction.
    ActuatorDirection,
    /// Suspension motor driver enable.
    ActuatorEnable,
    /// Road servo direction.
    RoadDirection,
    /// Road servo driver enable.
    RoadEnable,
}

/// The GPIO lines the bench uses.
pub trait GpioLines {
    /// Drives an output line (true = high).
    fn set(&mut self, line: OutputLine, high: bool) -> Result<(), BenchError>;
    /// Reads the e-stop input level (true = high).
    fn estop_level(&mut self) -> Result<bool, BenchError>;
}

/// GPIO through the Linux character device (`gpiocdev`).
pub struct CdevGpio {
    chip: PathBuf,
    request: gpiocdev::Request,
    lines: [(OutputLine, u32); 4],
    estop_line: u32,
}

impl CdevGpio {
    /// Requests the four outputs (initially low: drivers disabled) and the e-stop input.
    pub fn open(cal: &LinuxCalibration) -> Result<CdevGpio, BenchError> {
        use gpiocdev::line::Value;
        let lines = [
            (OutputLine::ActuatorDirection, cal.actuator_direction_line),
            (OutputLine::ActuatorEnable, cal.actuator_enable_line),
            (OutputLine::RoadDirection, cal.road_direction_line),
            (OutputLine::RoadEnable, cal.road_enable_line),
        ];
        let offsets: Vec<u32> = lines.iter().map(|l| l.1).collect();
        let request = gpiocdev::Request::builder()
            .on_chip(&cal.gpio_chip)
            .with_consumer("rig-bridge")
            .with_lines(&offsets)
            .as_output(Value::Inactive)
            .with_line(cal.estop_line)
            .as_input()
            .request()
            .map_err(|e| BenchError::Gpio {
                chip: cal.gpio_chip.clone(),
                line: cal.estop_line,
                message: format!(
                    "cannot request lines {offsets:?} and {}: {e}",
                    cal.estop_line
                ),
            })?;
        Ok(CdevGpio {
            chip: cal.gpio_chip.clone(),
            request,
            lines,
            estop_line: cal.estop_line,
        })
    }
}

impl GpioLines for CdevGpio {
    fn set(&mut self, line: OutputLine, high: bool) -> Result<(), BenchError> {
        use gpiocdev::line::Value;
        let offset = self
            .lines
            .iter()
            .find(|l| l.0 == line)
            .map(|l| l.1)
            .unwrap_or(u32::MAX);
        let v = if high { Value::Active } else { Value::Inactive };
        self.request
            .set_value(offset, v)
            .map(|_| ())
            .map_err(|e| BenchError::Gpio {
                chip: self.chip.clone(),
                line: offset,
                message: format!("cannot set: {e}"),
            })
    }
    fn estop_level(&mut self) -> Result<bool, BenchError> {
        self.request
            .value(self.estop_line)
            .map(|v| v == gpiocdev::line::Value::Active)
            .map_err(|e| BenchError::Gpio {
                chip: self.chip.clone(),
                line: self.estop_line,
                message: format!("cannot read: {e}"),
            })
    }
}

/// In-memory GPIO for tests: shared state so a test can watch outputs and press the e-stop.
#[derive(Debug, Clone, Default)]
pub struct FakeGpio {
    /// Shared line state.
    pub state: Arc<Mutex<FakeGpioState>>,
}

/// State of [`FakeGpio`].
#[derive(Debug, Clone, Default)]
pub struct FakeGpioState {
    /// Suspension motor direction line.
    pub actuator_direction: bool,
    /// Suspension motor enable line.
    pub actuator_enable: bool,
    /// Road servo direction line.
    pub road_direction: bool,
    /// Road servo enable line.
    pub road_enable: bool,
    /// E-stop input level.
    pub estop_level: bool,
}

impl GpioLines for FakeGpio {
    fn set(&mut self, line: OutputLine, high: bool) -> Result<(), BenchError> {
        let mut s = self.state.lock().map_err(|_| BenchError::Gpio {
            chip: PathBuf::from("fake"),
            line: 0,
            message: "poisoned".into(),
        })?;
        match line {
            OutputLine::ActuatorDirection => s.actuator_direction = high,
            OutputLine::ActuatorEnable => s.actuator_enable = high,
            OutputLine::RoadDirection => s.road_direction = high,
            OutputLine::RoadEnable => s.road_enable = high,
        }
        Ok(())
    }
    fn estop_level(&mut self) -> Result<bool, BenchError> {
        Ok(self.state.lock().map(|s| s.estop_level).unwrap_or(true))
    }
}

fn io_err<'a>(
    what: &'static str,
    path: &'a Path,
) -> impl FnOnce(std::io::Error) -> BenchError + 'a {
    move |source| BenchError::Io {
        what,
        path: path.to_path_buf(),
        source,
    }
}

/// Writes `value` to an existing sysfs attribute in one write.
fn write_attr(path: &Path, value: &str) -> Result<(), BenchError> {
    let mut f = OpenOptions::new()
        .write(true)
        .truncate(true)
        .open(path)
        .map_err(io_err("cannot open for writing", path))?;
    f.write_all(value.as_bytes())
        .map_err(io_err("cannot write", path))
}

fn read_attr(path: &Path) -> Result<String, BenchError> {
    std::fs::read_to_string(path).map_err(io_err("cannot read", path))
}

fn read_i64(path: &Path) -> Result<i64, BenchError> {
    let s = read_attr(path)?;
    s.trim().parse::<i64>().map_err(|_| BenchError::BadValue {
        path: path.to_path_buf(),
        found: s.trim().to_string(),
        expected: "a signed decimal integer",
    })
}

fn read_f64(path: &Path) -> Result<f64, BenchError> {
    let s = read_attr(path)?;
    match s.trim().parse::<f64>() {
        Ok(v) if v.is_finite() => Ok(v),
        _ => Err(BenchError::BadValue {
            path: path.to_path_buf(),
            found: s.trim().to_string(),
            expected: "a finite decimal number",
        }),
    }
}

/// Checks at start-up that `path` can be opened for writing (without changing it).
fn check_writable(path: &Path) -> Result<(), BenchError> {
    OpenOptions::new()
        .write(true)
        .open(path)
        .map(|_| ())
        .map_err(io_err("cannot open for writing", path))
}

/// One sysfs PWM channel.
#[derive(Debug, Clone)]
pub struct SysfsPwm {
    dir: PathBuf,
    period_ns: u64,
    last_duty_ns: Option<u64>,
    last_enable: Option<bool>,
}

impl SysfsPwm {
    /// Exports (if needed) and configures channel `channel` of `pwmchip<chip>` at
    /// `frequency_hz`, duty 0, disabled.
    pub fn open(
        root: &Path,
        chip: u32,
        channel: u32,
        frequency_hz: f64,
    ) -> Result<SysfsPwm, BenchError> {
        let chip_dir = root.join(format!("sys/class/pwm/pwmchip{chip}"));
        let dir = chip_dir.join(format!("pwm{channel}"));
        if !dir.is_dir() {
            write_attr(&chip_dir.join("export"), &channel.to_string())?;
            if !dir.is_dir() {
                return Err(BenchError::Io {
                    what: "PWM channel did not appear after export",
                    path: dir,
                    source: std::io::Error::from(std::io::ErrorKind::NotFound),
                });
            }
        }
        for a in ["period", "duty_cycle", "enable"] {
            check_writable(&dir.join(a))?;
        }
        let period_ns = (1e9 / frequency_hz).round() as u64;
        let mut pwm = SysfsPwm {
            dir,
            period_ns,
            last_duty_ns: None,
            last_enable: None,
        };
        // Disable, zero duty first (duty must never exceed the period), then the period.
        pwm.set_enable(false)?;
        pwm.set_duty_ns(0)?;
        write_attr(&pwm.dir.join("period"), &period_ns.to_string())?;
        Ok(pwm)
    }

    /// PWM period [ns].
    pub fn period_ns(&self) -> u64 {
        self.period_ns
    }

    fn set_duty_ns(&mut self, ns: u64) -> Result<(), BenchError> {
        if self.last_duty_ns != Some(ns) {
            write_attr(&self.dir.join("duty_cycle"), &ns.to_string())?;
            self.last_duty_ns = Some(ns);
        }
        Ok(())
    }

    fn set_enable(&mut self, on: bool) -> Result<(), BenchError> {
        if self.last_enable != Some(on) {
            write_attr(&self.dir.join("enable"), if on { "1" } else { "0" })?;
            self.last_enable = Some(on);
        }
        Ok(())
    }

    /// Sets the duty cycle (0..=1 of the period) and the enable state.
    pub fn set(&mut self, duty: f64, enabled: bool) -> Result<(), BenchError> {
        let duty = if duty.is_finite() {
            duty.clamp(0.0, 1.0)
        } else {
            0.0
        };
        let ns = (duty * self.period_ns as f64).round() as u64;
        if enabled {
            self.set_duty_ns(ns)?;
            self.set_enable(true)
        } else {
            self.set_duty_ns(0)?;
            self.set_enable(false)
        }
    }
}

/// The Linux bench.
pub struct LinuxBench<G: GpioLines> {
    gpio: G,
    estop_active_low: bool,
    actuator_pwm: SysfsPwm,
    road_pwm: SysfsPwm,
    sprung_count: PathBuf,
    unsprung_count: PathBuf,
    road_count: PathBuf,
    accel_raw: PathBuf,
    accel_scale: f64,
    accel_offset: f64,
}

impl LinuxBench<CdevGpio> {
    /// Opens the bench with the real GPIO character device.
    pub fn open(cal: &Calibration) -> Result<LinuxBench<CdevGpio>, BenchError> {
        let lin = linux_section(cal)?;
        let gpio = CdevGpio::open(lin)?;
        LinuxBench::with_gpio(cal, gpio)
    }
}

fn linux_section(cal: &Calibration) -> Result<&LinuxCalibration, BenchError> {
    cal.linux.as_ref().ok_or_else(|| {
        BenchError::Config("the [linux] section is required for --bench linux".into())
    })
}

impl<G: GpioLines> LinuxBench<G> {
    /// Opens every sysfs file (checking it exists and is readable or writable), configures
    /// the PWM channels (disabled, duty 0) and drives both enables low.
    pub fn with_gpio(cal: &Calibration, mut gpio: G) -> Result<LinuxBench<G>, BenchError> {
        let lin = linux_section(cal)?;
        let root = lin.sysfs_root.as_path();
        gpio.set(OutputLine::ActuatorEnable, false)?;
        gpio.set(OutputLine::RoadEnable, false)?;
        let f = cal.drive.pwm_frequency_hz;
        let actuator_pwm = SysfsPwm::open(root, lin.pwm_chip, lin.actuator_pwm_channel, f)?;
        let road_pwm = SysfsPwm::open(root, lin.pwm_chip, lin.road_pwm_channel, f)?;
        let count = |c: [u32; 2]| {
            root.join(format!(
                "sys/bus/counter/devices/counter{}/count{}/count",
                c[0], c[1]
            ))
        };
        let sprung_count = count(lin.sprung_counter);
        let unsprung_count = count(lin.unsprung_counter);
        let road_count = count(lin.road_counter);
        for p in [&sprung_count, &unsprung_count, &road_count] {
            read_i64(p)?;
        }
        let iio = root.join(format!("sys/bus/iio/devices/iio:device{}", lin.iio_device));
        let accel_raw = iio.join("in_accel_z_raw");
        read_i64(&accel_raw)?;
        let accel_scale = read_f64(&iio.join("in_accel_scale"))?;
        let offset_path = iio.join("in_accel_z_offset");
        let accel_offset = if offset_path.exists() {
            read_f64(&offset_path)?
        } else {
            0.0
        };
        Ok(LinuxBench {
            gpio,
            estop_active_low: lin.estop_active_low,
            actuator_pwm,
            road_pwm,
            sprung_count,
            unsprung_count,
            road_count,
            accel_raw,
            accel_scale,
            accel_offset,
        })
    }

    /// The GPIO implementation (tests inspect the fake).
    pub fn gpio(&self) -> &G {
        &self.gpio
    }

    /// PWM period of the suspension motor [ns].
    pub fn pwm_period_ns(&self) -> u64 {
        self.actuator_pwm.period_ns()
    }

    fn write_motor(
        gpio: &mut G,
        pwm: &mut SysfsPwm,
        dir_line: OutputLine,
        en_line: OutputLine,
        d: &MotorDrive,
    ) -> Result<(), BenchError> {
        if d.enabled {
            // Direction before duty so a reversal never drives the old way at the new duty.
            gpio.set(dir_line, d.forward)?;
            pwm.set(d.duty, true)?;
            gpio.set(en_line, true)
        } else {
            // Enable low first: the H-bridge goes high-impedance at once.
            let a = gpio.set(en_line, false);
            let b = pwm.set(0.0, false);
            a.and(b)
        }
    }
}

impl<G: GpioLines> Bench for LinuxBench<G> {
    fn sample(&mut self) -> Result<BenchSample, BenchError> {
        let raw = read_i64(&self.accel_raw)? as f64;
        let level = self.gpio.estop_level()?;
        Ok(BenchSample {
            sprung_counts: read_i64(&self.sprung_count)?,
            unsprung_counts: read_i64(&self.unsprung_count)?,
            road_counts: read_i64(&self.road_count)?,
            accel_mps2: (raw + self.accel_offset) * self.accel_scale,
            estop_active: level != self.estop_active_low,
            motor_current_a: None,
        })
    }

    fn apply(&mut self, drive: &BenchDrive) -> Result<(), BenchError> {
        let a = Self::write_motor(
            &mut self.gpio,
            &mut self.actuator_pwm,
            OutputLine::ActuatorDirection,
            OutputLine::ActuatorEnable,
            &drive.actuator,
        );
        let b = Self::write_motor(
            &mut self.gpio,
            &mut self.road_pwm,
            OutputLine::RoadDirection,
            OutputLine::RoadEnable,
            &drive.road,
        );
        a.and(b)
    }
}

/// Builds a fake sysfs tree under `root` matching `cal`'s `[linux]` section (PWM channels
/// already exported, counters at 0, accelerometer at rest reading +1 g). For tests and dry runs.
pub fn create_fake_sysfs(
    root: &Path,
    cal: &LinuxCalibration,
    accel_scale: f64,
) -> std::io::Result<()> {
    use std::fs;
    let chip = root.join(format!("sys/class/pwm/pwmchip{}", cal.pwm_chip));
    fs::create_dir_all(&chip)?;
    fs::write(chip.join("export"), "")?;
    fs::write(chip.join("npwm"), "2\n")?;
    for ch in [cal.actuator_pwm_channel, cal.road_pwm_channel] {
        let d = chip.join(format!("pwm{ch}"));
        fs::create_dir_all(&d)?;
        fs::write(d.join("period"), "0\n")?;
        fs::write(d.join("duty_cycle"), "0\n")?;
        fs::write(d.join("enable"), "0\n")?;
    }
    for c in [cal.sprung_counter, cal.unsprung_counter, cal.road_counter] {
        let d = root.join(format!(
            "sys/bus/counter/devices/counter{}/count{}",
            c[0], c[1]
        ));
        fs::create_dir_all(&d)?;
        fs::write(d.join("count"), "0\n")?;
    }
    let iio = root.join(format!("sys/bus/iio/devices/iio:device{}", cal.iio_device));
    fs::create_dir_all(&iio)?;
    let raw = (9.80665 / accel_scale).round() as i64;
    fs::write(iio.join("in_accel_z_raw"), format!("{raw}\n"))?;
    fs::write(iio.join("in_accel_scale"), format!("{accel_scale}\n"))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::calibration::LINUX_BENCH_TOML;

    fn setup() -> (tempfile::TempDir, Calibration) {
        let dir = tempfile::tempdir().unwrap();
        let mut cal = Calibration::from_toml_str(LINUX_BENCH_TOML, "linux").unwrap();
        let lin = cal.linux.as_mut().unwrap();
        lin.sysfs_root = dir.path().to_path_buf();
        create_fake_sysfs(dir.path(), lin, 5.985e-4).unwrap();
        (dir, cal)
    }

    fn read(p: PathBuf) -> String {
        std::fs::read_to_string(p).unwrap().trim().to_string()
    }

    #[test]
    fn opens_configures_pwm_and_reads_sensors() {
        let (dir, cal) = setup();
        let gpio = FakeGpio::default();
        let mut bench = LinuxBench::with_gpio(&cal, gpio.clone()).unwrap();
        let pwm0 = dir.path().join("sys/class/pwm/pwmchip0/pwm0");
        assert_eq!(read(pwm0.join("period")), "50000"); // 20 kHz
        assert_eq!(read(pwm0.join("enable")), "0");
        let c = dir
            .path()
            .join("sys/bus/counter/devices/counter0/count0/count");
        std::fs::write(&c, "-1234\n").unwrap();
        let s = bench.sample().unwrap();
        assert_eq!(s.sprung_counts, -1234);
        assert!((s.accel_mps2 - 9.80665).abs() < 6e-4);
        // Active-low e-stop: level low means pressed.
        assert!(s.estop_active);
        gpio.state.lock().unwrap().estop_level = true;
        assert!(!bench.sample().unwrap().estop_active);
        let drive = BenchDrive {
            actuator: MotorDrive {
                enabled: true,
                forward: false,
                duty: 0.25,
            },
            road: MotorDrive::OFF,
        };
        bench.apply(&drive).unwrap();
        assert_eq!(read(pwm0.join("duty_cycle")), "12500");
        assert_eq!(read(pwm0.join("enable")), "1");
        let st = gpio.state.lock().unwrap().clone();
        assert!(st.actuator_enable && !st.actuator_direction && !st.road_enable);
        bench.motor_off().unwrap();
        assert_eq!(read(pwm0.join("duty_cycle")), "0");
        assert_eq!(read(pwm0.join("enable")), "0");
        assert!(!gpio.state.lock().unwrap().actuator_enable);
    }

    #[test]
    fn missing_file_is_named_at_startup() {
        let (dir, cal) = setup();
        let p = dir
            .path()
            .join("sys/bus/counter/devices/counter1/count0/count");
        std::fs::remove_file(&p).unwrap();
        let e = LinuxBench::with_gpio(&cal, FakeGpio::default())
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains(&p.display().to_string()), "{e}");
        let (dir, cal) = setup();
        let p = dir
            .path()
            .join("sys/bus/iio/devices/iio:device0/in_accel_scale");
        std::fs::remove_file(&p).unwrap();
        let e = LinuxBench::with_gpio(&cal, FakeGpio::default())
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains("in_accel_scale"), "{e}");
    }

    #[test]
    fn unexported_pwm_without_kernel_is_a_clear_error() {
        let (dir, cal) = setup();
        let d = dir.path().join("sys/class/pwm/pwmchip0/pwm1");
        std::fs::remove_dir_all(&d).unwrap();
        let e = LinuxBench::with_gpio(&cal, FakeGpio::default())
            .err()
            .unwrap()
            .to_string();
        assert!(
            e.contains("did not appear after export") && e.contains("pwm1"),
            "{e}"
        );
        // The export was attempted with the channel number.
        let exp = dir.path().join("sys/class/pwm/pwmchip0/export");
        assert_eq!(read(exp), "1");
    }

    #[test]
    fn unwritable_file_is_named_at_startup() {
        use std::os::unix::fs::PermissionsExt;
        let (dir, cal) = setup();
        let p = dir.path().join("sys/class/pwm/pwmchip0/pwm0/duty_cycle");
        std::fs::set_permissions(&p, std::fs::Permissions::from_mode(0o444)).unwrap();
        // root ignores file modes; replace the file with a directory to make it unwritable.
        if OpenOptions::new().write(true).open(&p).is_ok() {
            std::fs::remove_file(&p).unwrap();
            std::fs::create_dir(&p).unwrap();
        }
        let e = LinuxBench::with_gpio(&cal, FakeGpio::default())
            .err()
            .unwrap()
            .to_string();
        assert!(
            e.contains("cannot open for writing") && e.contains("duty_cycle"),
            "{e}"
        );
    }

    #[test]
    fn garbage_in_counter_is_a_bad_value() {
        let (dir, cal) = setup();
        let mut bench = LinuxBench::with_gpio(&cal, FakeGpio::default()).unwrap();
        let p = dir
            .path()
            .join("sys/bus/counter/devices/counter2/count0/count");
        std::fs::write(&p, "12x\n").unwrap();
        let e = bench.sample().unwrap_err().to_string();
        assert!(e.contains("count2") || e.contains("counter2"), "{e}");
        assert!(e.contains("12x"), "{e}");
    }

    #[test]
    fn missing_linux_section_is_a_config_error() {
        let cal = Calibration::sim_default();
        let e = LinuxBench::with_gpio(&cal, FakeGpio::default())
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains("[linux]"), "{e}");
    }
}
