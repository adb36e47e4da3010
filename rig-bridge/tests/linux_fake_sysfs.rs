//! The bridge node on the Linux backend against a fake sysfs tree (temp folder): encoder counts
//! in, SprungSensors frame out in metres; command frames in, the expected duty cycle written.
//! GPIO is the in-memory fake: the character device is ioctl-based and cannot be faked by files.

use can_protocol::{Command, EcuMode, Receiver, RxFrame, Sender, SensorSample};
use rig_bridge::bench::Bench;
use rig_bridge::calibration::{Calibration, LINUX_BENCH_TOML};
use rig_bridge::linux::{create_fake_sysfs, FakeGpio, LinuxBench};
use rig_bridge::node::{BridgeNode, RoadPlay};
use std::path::Path;

fn write(p: &Path, s: &str) {
    std::fs::write(p, s).unwrap();
}
fn read(p: &Path) -> String {
    std::fs::read_to_string(p).unwrap().trim().to_string()
}

#[test]
fn counts_become_metres_and_commands_become_duty_cycles() {
    let dir = tempfile::tempdir().unwrap();
    let mut cal = Calibration::from_toml_str(LINUX_BENCH_TOML, "linux-bench.toml").unwrap();
    let lin = cal.linux.as_mut().unwrap();
    lin.sysfs_root = dir.path().to_path_buf();
    create_fake_sysfs(dir.path(), lin, 5.985e-4).unwrap();
    let root = dir.path();
    let sprung = root.join("sys/bus/counter/devices/counter0/count0/count");
    let iio_raw = root.join("sys/bus/iio/devices/iio:device0/in_accel_z_raw");
    let duty = root.join("sys/class/pwm/pwmchip0/pwm0/duty_cycle");
    let enable = root.join("sys/class/pwm/pwmchip0/pwm0/enable");
    // Counters at an arbitrary start value: that is the static equilibrium.
    write(&sprung, "1000\n");
    let gpio = FakeGpio::default();
    gpio.state.lock().unwrap().estop_level = true; // active-low e-stop released
    let mut bench = LinuxBench::with_gpio(&cal, gpio.clone()).unwrap();
    let mut node = BridgeNode::new(cal.clone(), 1000, RoadPlay::Hold);
    let mut rx = Receiver::<SensorSample>::new();
    let mut tx = Sender::<Command>::new();

    let s = bench.sample().unwrap();
    let f = node.sense(0, &s);
    let got = rx.receive_frame(f.iter().next().unwrap(), 0).value.unwrap();
    assert_eq!(got.position_m, 0.0);
    assert!(
        got.accel_mps2.abs() < 1e-3,
        "gravity removed: {}",
        got.accel_mps2
    );

    // +257 counts = 10.01 mm up; the accelerometer reads +0.5 m/s^2 above 1 g.
    write(&sprung, "1257\n");
    let raw = ((9.80665 + 0.5) / 5.985e-4_f64).round() as i64;
    write(&iio_raw, &format!("{raw}\n"));
    let s = bench.sample().unwrap();
    let f = node.sense(1000, &s);
    let got = rx
        .receive_frame(f.iter().next().unwrap(), 1000)
        .value
        .unwrap();
    let expect = 257.0 / cal.encoders.sprung_counts_per_metre;
    assert!(
        (got.position_m - expect).abs() <= 1e-6,
        "{} vs {expect}",
        got.position_m
    );
    assert!((got.accel_mps2 - 0.5).abs() < 1e-3, "{}", got.accel_mps2);
    // v = 4 (ideal actuator: N = 1.8 v = 7.2 N) -> I = 7.2 / k_F, V = R I (+ back-EMF of the
    // measured relative motion), duty = V / supply, period 50 us.
    let cmd = tx
        .encode(&Command {
            mode: EcuMode::Active,
            sensor_counter_echo: 1,
            v: 4.0,
        })
        .unwrap();
    node.on_frame(&RxFrame {
        frame: cmd,
        t_us: 1000,
    });
    let (act, _) = node.actuate(1000);
    bench.apply(&act.drive).unwrap();
    let m = &cal.motor;
    let i_expect = 7.2 / m.force_per_amp();
    let emf = act.drive_report.voltage_v - m.armature_resistance_ohm * i_expect;
    let v = m.armature_resistance_ohm * i_expect + emf;
    let ns_expect = (v / cal.drive.supply_voltage_v * 50_000.0).round() as u64;
    assert_eq!(read(&duty), ns_expect.to_string());
    assert_eq!(read(&enable), "1");
    let st = gpio.state.lock().unwrap().clone();
    assert!(st.actuator_enable && st.actuator_direction);
    assert!((act.drive_report.current_a - 7.2 / m.force_per_amp()).abs() < 1e-12);
    // The sprung plate moved up 10 mm in 1 ms: the filtered relative velocity is positive, so
    // the back-EMF compensation adds to the voltage.
    assert!(emf > 0.0);

    // E-stop pressed (line low): motor off on the very next cycle, both PWMs disabled.
    gpio.state.lock().unwrap().estop_level = false;
    let s = bench.sample().unwrap();
    node.sense(2000, &s);
    let (act, _) = node.actuate(2000);
    bench.apply(&act.drive).unwrap();
    assert_eq!(read(&duty), "0");
    assert_eq!(read(&enable), "0");
    assert!(!gpio.state.lock().unwrap().actuator_enable);
}
