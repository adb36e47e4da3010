//! `canproto mdf4`: a candump log to an MDF4 bus-logging file, read back with mdf4-rs' reader.
use mdf4_rs::{DecodedValue, MDF};
use std::process::Command;

fn canproto(args: &[&str]) -> (i32, String, String) {
    let o = Command::new(env!("CARGO_BIN_EXE_canproto"))
        .args(args)
        .output()
        .unwrap();
    (
        o.status.code().unwrap_or(-1),
        String::from_utf8(o.stdout).unwrap(),
        String::from_utf8(o.stderr).unwrap(),
    )
}

/// (timestamp us, channel, id, extended, data or None for a remote frame with that dlc)
type Frame = (u64, &'static str, u32, bool, Result<Vec<u8>, usize>);

/// 120 frames: SprungSensors and ActuatorCommand on vcan0 every ms, an extended-id frame on
/// vcan1 every 10 ms, 3 remote frames; odd microseconds so that truncation would show.
fn frames() -> Vec<Frame> {
    let t0 = 1_700_000_000_000_007u64;
    let mut v = Vec::new();
    for i in 0..40u64 {
        let b = i as u8;
        v.push((
            t0 + i * 1000,
            "vcan0",
            0x110,
            false,
            Ok(vec![b, 1, 2, 3, 4, b ^ 0xFF]),
        ));
        v.push((
            t0 + i * 1000 + 313,
            "vcan0",
            0x120,
            false,
            Ok(vec![b, 9, 8, 7, 6]),
        ));
        if i % 10 == 0 {
            v.push((
                t0 + i * 1000 + 501,
                "vcan1",
                0x1ABC_DEF0,
                true,
                Ok(vec![b; 8]),
            ));
        }
        if i % 20 == 7 {
            v.push((t0 + i * 1000 + 777, "vcan0", 0x7FF, false, Err(3)));
        }
    }
    while v.len() < 120 {
        let t = v.last().unwrap().0 + 1;
        v.push((t, "vcan0", 0x300, false, Ok(vec![])));
    }
    v
}

fn candump(f: &[Frame]) -> String {
    let mut s = String::new();
    for (t, ch, id, ext, d) in f {
        let id = if *ext {
            format!("{id:08X}")
        } else {
            format!("{id:03X}")
        };
        let body = match d {
            Ok(d) => d.iter().map(|b| format!("{b:02X}")).collect::<String>(),
            Err(dlc) => format!("R{dlc}"),
        };
        s.push_str(&format!(
            "({}.{:06}) {ch} {id}#{body}\n",
            t / 1_000_000,
            t % 1_000_000
        ));
    }
    s
}

fn column(cg: &mdf4_rs::ChannelGroup<'_>, name: &str) -> Vec<DecodedValue> {
    let ch = cg
        .channels()
        .into_iter()
        .find(|c| c.name().unwrap().as_deref() == Some(name))
        .unwrap_or_else(|| panic!("no channel {name}"));
    ch.values()
        .unwrap()
        .into_iter()
        .map(Option::unwrap)
        .collect()
}

#[test]
fn converts_a_log_keeping_every_frame_its_id_data_and_microseconds() {
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("in.log");
    let out = dir.path().join("out.mf4");
    let f = frames();
    std::fs::write(&log, candump(&f)).unwrap();
    let (code, stdout, stderr) = canproto(&["mdf4", log.to_str().unwrap(), out.to_str().unwrap()]);
    assert_eq!(code, 0, "{stderr}");
    let remote = f.iter().filter(|x| x.4.is_err()).count();
    assert_eq!(remote, 2);
    assert!(
        stdout.contains(&format!(
            "120 frames ({} data, {remote} remote), channels vcan0=1 vcan1=2",
            120 - remote
        )),
        "{stdout}"
    );

    let bytes = std::fs::read(&out).unwrap();
    assert!(bytes.len() > 64);
    assert_eq!(&bytes[..12], b"MDF     4.10");
    // HD block right after the 64-byte ID block; its start time (ns) at byte 72 of it
    assert_eq!(&bytes[64..68], b"##HD");
    let start_ns = u64::from_le_bytes(bytes[136..144].try_into().unwrap());
    assert_eq!(start_ns, f[0].0 * 1000);

    let mdf = MDF::from_file(out.to_str().unwrap()).unwrap();
    let groups = mdf.channel_groups();
    assert_eq!(groups.len(), 2);
    for (cg, name, want) in [
        (
            &groups[0],
            "CAN_DataFrame",
            f.iter().filter(|x| x.4.is_ok()).collect::<Vec<_>>(),
        ),
        (
            &groups[1],
            "CAN_RemoteFrame",
            f.iter().filter(|x| x.4.is_err()).collect(),
        ),
    ] {
        assert_eq!(cg.name().unwrap().as_deref(), Some(name));
        let ts = column(cg, "Timestamp");
        let rec = column(cg, name);
        assert_eq!(ts.len(), want.len(), "{name}: frame count");
        assert_eq!(rec.len(), want.len(), "{name}: frame count");
        for ((t, r), (t_us, ch, id, ext, d)) in ts.iter().zip(&rec).zip(&want) {
            let DecodedValue::Float(t) = t else {
                panic!("{t:?}")
            };
            let abs_us = (start_ns as f64 / 1e3 + t * 1e6).round() as u64;
            assert_eq!(abs_us, *t_us, "{name}: timestamp");
            let DecodedValue::ByteArray(r) = r else {
                panic!("{r:?}")
            };
            assert_eq!(usize::from(r[0]), if *ch == "vcan0" { 1 } else { 2 }, "bus");
            let raw = u32::from_le_bytes(r[1..5].try_into().unwrap());
            assert_eq!(raw & 0x1FFF_FFFF, *id);
            assert_eq!(raw >> 31 == 1, *ext);
            match d {
                Ok(d) => {
                    assert_eq!((r[5], r[6]), (d.len() as u8, d.len() as u8), "DLC");
                    assert_eq!(&r[7..7 + d.len()], &d[..]);
                    assert!(r[7 + d.len()..].iter().all(|&b| b == 0), "padding");
                }
                Err(dlc) => assert_eq!(usize::from(r[5]), *dlc, "remote DLC"),
            }
        }
    }
}

#[test]
fn bad_input_is_an_error_naming_file_and_line_and_leaves_no_file() {
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("bad.log");
    let out = dir.path().join("out.mf4");
    std::fs::write(
        &log,
        "(1.000000) vcan0 110#00\n\n(1.001000) vcan0 11#00\n(1.002000) vcan0 110#00\n",
    )
    .unwrap();
    let (code, _, stderr) = canproto(&["mdf4", log.to_str().unwrap(), out.to_str().unwrap()]);
    assert_eq!(code, 1, "{stderr}");
    assert!(
        stderr.contains(&format!("{}: line 3: ", log.display())),
        "{stderr}"
    );
    assert!(!stderr.contains("panicked"), "{stderr}");
    assert!(!out.exists());

    let missing = dir.path().join("missing.log");
    let (code, _, stderr) = canproto(&["mdf4", missing.to_str().unwrap(), out.to_str().unwrap()]);
    assert_eq!(code, 1);
    assert!(stderr.contains("missing.log"), "{stderr}");
    assert!(!out.exists());

    // an empty log is a valid, empty file
    std::fs::write(&log, "").unwrap();
    let (code, stdout, stderr) = canproto(&["mdf4", log.to_str().unwrap(), out.to_str().unwrap()]);
    assert_eq!(code, 0, "{stderr}");
    assert!(
        stdout.contains(": 0 frames (0 data, 0 remote), channels none"),
        "{stdout}"
    );
    assert_eq!(&std::fs::read(&out).unwrap()[..12], b"MDF     4.10");
}
