//! The `canproto` binary's interfaces, as the Python cross-check uses them.
use std::io::Write;
use std::process::{Command, Stdio};

fn run(args: &[&str], stdin: &str) -> (i32, String, String) {
    let mut c = Command::new(env!("CARGO_BIN_EXE_canproto"))
        .args(args)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    c.stdin.take().unwrap().write_all(stdin.as_bytes()).unwrap();
    let o = c.wait_with_output().unwrap();
    (
        o.status.code().unwrap_or(-1),
        String::from_utf8(o.stdout).unwrap(),
        String::from_utf8(o.stderr).unwrap(),
    )
}

#[test]
fn decode_json_reports_bad_lines_and_continues() {
    let log = "(1.000000) vcan0 110#D4D381015AF1\n(1.001000) vcan0 110#D4D381015AF1\nthis is not candump\n(1.002000) vcan0 120#53950177F8\n(1.003000) vcan0 110#D4D3810100\n";
    let (code, out, err) = run(&["decode", "-", "--json"], log);
    assert_eq!(code, 2);
    assert!(err.contains("line 3"), "{err}");
    let lines: Vec<serde_json::Value> = out
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), 4);
    assert_eq!(lines[0]["timestamp"], 1.0);
    assert_eq!(lines[0]["channel"], "vcan0");
    assert_eq!(lines[0]["id"], 272);
    assert_eq!(lines[0]["message"], "SprungSensors");
    assert_eq!(lines[0]["signals"]["SprungPosition"], 0.012346);
    assert_eq!(lines[0]["signals"]["Crc"], 212);
    assert_eq!(lines[0]["e2e"], "ok");
    assert_eq!(lines[1]["e2e"], "repeated");
    assert_eq!(lines[2]["message"], "ActuatorCommand");
    assert_eq!(lines[2]["signals"]["EcuMode"], 1);
    assert_eq!(lines[2]["labels"]["EcuMode"], "ACTIVE");
    assert_eq!(lines[2]["signals"]["ControlInput"], -123.456);
    assert_eq!(lines[3]["e2e"], "wrong_length");
    let (code, out, _) = run(&["decode", "-"], "(1.000000) vcan0 110#D4D381015AF1\n");
    assert_eq!(code, 0);
    assert!(
        out.contains("SprungSensors")
            && out.contains("SprungPosition=0.012346")
            && out.contains("[ok]"),
        "{out}"
    );
}

#[test]
fn encode_then_decode() {
    let input = concat!(
        r#"{"message": "SprungSensors", "signals": {"SprungPosition": 0.0123456, "SprungAccel": -1.23456}}"#,
        "\n",
        r#"{"message": "SprungSensors", "timestamp": 5.25, "channel": "vcan1", "signals": {"SprungPosition": -0.2, "SprungAccel": 12.99}}"#,
        "\n",
        r#"{"message": "Bogus", "signals": {}}"#,
        "\n",
        r#"{"message": "ActuatorCommand", "signals": {"EcuMode": "DEGRADED", "SensorCounterEcho": 9, "ControlInput": 1999.9989}}"#,
        "\n"
    );
    let (code, log, err) = run(&["encode", "--protect"], input);
    assert_eq!(code, 2, "unknown message is an error");
    assert!(err.contains("line 3") && err.contains("Bogus"), "{err}");
    assert_eq!(log.lines().count(), 3);
    assert!(
        log.lines()
            .nth(1)
            .unwrap()
            .starts_with("(5.250000) vcan1 110#"),
        "{log}"
    );
    let (code, out, err) = run(&["decode", "-", "--json"], &log);
    assert_eq!(code, 0, "{err}");
    let v: Vec<serde_json::Value> = out
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert!(v.iter().all(|x| x["e2e"] == "ok"), "{out}");
    assert_eq!(
        v[0]["signals"]["SprungPosition"], 0.012346,
        "rounded to nearest"
    );
    assert_eq!(v[0]["signals"]["SprungAccel"], -1.2346);
    assert_eq!(v[1]["signals"]["SprungAccel"], 12.99);
    assert_eq!(v[2]["signals"]["EcuMode"], 2);
    assert_eq!(
        v[2]["signals"]["ControlInput"], 1999.998,
        "999999.45 steps round down"
    );
    // Without --protect the counter and CRC must be given and are written as given.
    let (code, _, err) = run(
        &["encode"],
        r#"{"message": "SprungSensors", "signals": {"SprungPosition": 0, "SprungAccel": 0}}"#,
    );
    assert_eq!(code, 2);
    assert!(err.contains("Crc missing"), "{err}");
    let (code, log, _) = run(
        &["encode"],
        r#"{"message": "SprungSensors", "signals": {"Crc": 0, "AliveCounter": 7, "SprungPosition": 0, "SprungAccel": 0}}"#,
    );
    assert_eq!(code, 0);
    assert_eq!(log.trim(), "(0.000000) vcan0 110#000700000000");
}

#[test]
fn busload_is_printed_and_within_budget() {
    let (code, out, _) = run(&["busload"], "");
    assert_eq!(code, 0);
    let last = out
        .lines()
        .find(|l| l.starts_with("worst-case bus load:"))
        .unwrap_or_else(|| panic!("no load line: {out}"));
    let daq = out.lines().last().unwrap();
    assert!(
        daq.starts_with("XCP DAQ budget") && daq.contains("30.00 %"),
        "the DAQ budget is the last line: {out}"
    );
    let pct: f64 = last
        .split('=')
        .nth(1)
        .unwrap()
        .trim()
        .split(' ')
        .next()
        .unwrap()
        .parse()
        .unwrap();
    assert!(pct > 0.0 && pct <= 50.0, "{pct}");
}

#[test]
fn busload_with_the_test_daq_plan_is_within_budget_and_a_larger_one_is_refused() {
    let plan = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../tests/python/scenarios/xcp-daq-1khz.toml"
    );
    let (code, out, err) = run(&["busload", "--daq", plan], "");
    assert_eq!(code, 0, "{out}{err}");
    let last = out.lines().last().unwrap();
    assert!(
        last.contains("147000 bit/s = 29.40 % (within the 30.00 % budget)"),
        "{last}"
    );
    // two DTOs every millisecond: 42 % worst case, beyond the budget: exit 2
    let dir = std::env::temp_dir().join(format!("canproto-daq-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let big = dir.join("two-per-ms.toml");
    std::fs::write(
        &big,
        "[[list]]\nevent = \"control\"\nodts = [[\"cycle\"], [\"sigma\"]]\n",
    )
    .unwrap();
    let (code, out, _) = run(&["busload", "--daq", big.to_str().unwrap()], "");
    assert_eq!(code, 2, "{out}");
    assert!(
        out.lines()
            .last()
            .unwrap()
            .contains("BEYOND the 30.00 % budget"),
        "{out}"
    );
    // an unknown measurement: an error naming the file, the key and the value
    std::fs::write(
        &big,
        "[[list]]\nevent = \"control\"\nodts = [[\"nosuch\"]]\n",
    )
    .unwrap();
    let (code, _, err) = run(&["busload", "--daq", big.to_str().unwrap()], "");
    assert_eq!(code, 1);
    assert!(err.contains("list[0].odts[0] = nosuch"), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}
