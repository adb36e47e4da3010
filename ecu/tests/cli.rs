//! The `ecu` binary: shipped configs pass `--check-config`; bad config files (each kind) give
//! a clear error naming the key and a non-zero exit.
use std::process::Command;

fn ecu() -> Command {
    Command::new(env!("CARGO_BIN_EXE_ecu"))
}

fn check(text: &str) -> (bool, String) {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("bad.toml");
    std::fs::write(&p, text).unwrap();
    let out = ecu().arg("--check-config").arg(&p).output().unwrap();
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn shipped_configs_are_valid() {
    for f in ["config/car.toml", "config/rig.toml"] {
        let p = concat!(env!("CARGO_MANIFEST_DIR"), "/").to_string() + f;
        let out = ecu().arg("--check-config").arg(&p).output().unwrap();
        assert!(
            out.status.success(),
            "{f}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        assert!(String::from_utf8_lossy(&out.stdout).contains("valid"));
    }
}

#[test]
fn bad_configs_fail_with_a_clear_message() {
    let cases: &[(&str, &str, &[&str])] = &[
        (
            "unknown key",
            "[controller]\nwx = 900.0\n",
            &["unknown field", "wx"],
        ),
        (
            "out of range",
            "[controller]\nk1 = -5.0\n",
            &["bad.toml: controller.k1 = -5: must be in 0 <= x <= 10000"],
        ),
        (
            "wrong type",
            "[controller]\nw = \"fast\"\n",
            &["w", "invalid type"],
        ),
        ("syntax", "[controller\nw = 1\n", &["bad.toml"]),
        (
            "unstable w as printed",
            "[controller]\nobserver = \"paper\"\nw = 315000.0\n",
            &["unstable", "315000", "stable for w <="],
        ),
        (
            "unknown enum",
            "[estimator]\nkind = \"magic\"\n",
            &["unknown variant", "magic"],
        ),
        (
            "incompatible estimator",
            "[estimator]\nkind = \"differentiator\"\n",
            &["controller.observer", "paper"],
        ),
        (
            "t_safe below period",
            "[supervisor]\nt_safe_us = 10\n",
            &["supervisor.t_safe_us", "10"],
        ),
        (
            "unknown section",
            "[cannon]\nx = 1\n",
            &["unknown field", "cannon"],
        ),
    ];
    for (what, text, needles) in cases {
        let (ok, err) = check(text);
        assert!(!ok, "{what}: accepted");
        for n in *needles {
            assert!(err.contains(n), "{what}: `{n}` not in: {err}");
        }
    }
}

#[test]
fn missing_file_and_missing_args_fail() {
    let out = ecu()
        .arg("--check-config")
        .arg("/nonexistent/ecu.toml")
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("/nonexistent/ecu.toml"));
    let out = ecu().output().unwrap();
    assert!(!out.status.success());
}
