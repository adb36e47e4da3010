//! Writes the seed corpora of the fuzz targets into `fuzz/corpus/<target>/` from what the
//! repository keeps: the candump captures in `fuzz/seeds/captures/` (as text for the readers,
//! as records for the frame-sequence targets), the shipped configuration, calibration and
//! scenario files, and `fuzz/seeds/<target>/` where a target has hand-written seeds.
//!
//!     cargo run --manifest-path fuzz/Cargo.toml --example write_seeds
use std::fs;
use std::path::{Path, PathBuf};

/// Capture lines per seed (the frame-sequence seeds hold this capture's vcan0 frames of them).
const LINES_PER_SEED: usize = 60;

fn files(dir: &Path, ext: &str) -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = fs::read_dir(dir)
        .map(|d| d.flatten().map(|e| e.path()).collect())
        .unwrap_or_default();
    v.retain(|p| p.extension().is_some_and(|e| e == ext));
    v.sort();
    v
}

fn write(target: &str, name: &str, bytes: &[u8]) {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("corpus")
        .join(target);
    fs::create_dir_all(&dir).expect("corpus folder");
    fs::write(dir.join(format!("seed-{name}")), bytes).expect("seed file");
}

fn main() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("repo root")
        .to_path_buf();
    let seeds = root.join("fuzz/seeds");
    let mut n = 0;
    for cap in files(&seeds.join("captures"), "log") {
        let name = cap.file_stem().unwrap().to_string_lossy().to_string();
        let text = fs::read_to_string(&cap).expect("capture");
        // Short seeds keep the executions fast; each chunk is a real slice of the capture.
        let lines: Vec<&str> = text.lines().collect();
        for (k, chunk) in lines.chunks(LINES_PER_SEED).enumerate() {
            let slice = chunk.join("\n") + "\n";
            for t in ["candump_reader", "canproto_decode"] {
                write(t, &format!("{name}-{k}"), slice.as_bytes());
                n += 1;
            }
            let records = suspension_fuzz::targets::seed_from_capture(&slice, "vcan0");
            for t in ["frame_decode", "ecu_node", "plant_node"] {
                write(t, &format!("{name}-{k}"), &records);
                n += 1;
            }
        }
    }
    // Bus-off in the middle of a closed loop, then the controller's restart (error classes
    // CAN_ERR_BUSOFF 0x40 and CAN_ERR_RESTARTED 0x100): a capture cannot hold error frames.
    let text = fs::read_to_string(seeds.join("captures/closed_loop.log")).expect("capture");
    let head: Vec<&str> = text.lines().take(2 * LINES_PER_SEED).collect();
    let records = suspension_fuzz::targets::seed_from_capture(&(head.join("\n") + "\n"), "vcan0");
    let (a, b) = records.split_at(records.len() / 2);
    let mut bus_off = a.to_vec();
    bus_off.extend(suspension_fuzz::targets::bus_error_record(
        100, 0x40, [0; 8],
    ));
    bus_off.extend(suspension_fuzz::targets::bus_error_record(
        20_000, 0x100, [0; 8],
    ));
    bus_off.extend_from_slice(b);
    for t in ["ecu_node", "plant_node"] {
        write(t, "bus-off-and-restart", &bus_off);
        n += 1;
    }
    // A few sends, transmissions and receptions on the in-process bus.
    let ops: [[u8; 4]; 8] = [
        [0, 0, 0x10, 0x01],
        [0, 1, 0x20, 0x01],
        [0, 2, 0x05, 0x00],
        [1, 0, 100, 0],
        [3, 0, 0, 0],
        [0, 4, 0x10, 0x01],
        [2, 0, 0, 0],
        [3, 0, 0, 0],
    ];
    write("inproc_bus", "sends", ops.as_flattened());
    n += 1;
    // A tester's session: extended session, several DIDs, tester present, a functional
    // request, an unknown service ([len, flags, dt_ms, request...] records).
    let uds: &[&[u8]] = &[
        &[2, 0, 0, 0x10, 0x03],
        &[7, 0, 10, 0x22, 0xF1, 0x95, 0x01, 0x00, 0x01, 0x10],
        &[2, 1, 100, 0x3E, 0x80],
        &[1, 0, 250, 0x99],
        &[3, 0, 255, 0x22, 0x01, 0x02],
        // a sensor timeout sampled (reason 1), then the DTC services and a clear
        &[3, 0x22, 10, 0x19, 0x02, 0xFF],
        &[6, 0, 10, 0x19, 0x04, 0x50, 0x01, 0x00, 0xFF],
        &[6, 0, 10, 0x19, 0x06, 0x50, 0x01, 0x00, 0xFF],
        &[2, 4, 10, 0x19, 0x0A],
        &[2, 0, 10, 0x85, 0x02],
        &[4, 0, 10, 0x14, 0xFF, 0xFF, 0xFF],
    ];
    write("uds_server", "tester-session", &uds.concat());
    n += 1;
    // A calibration tool's session ([len, command..., flags] records; flags bit 0/1 fire the
    // control/status event): identification, a calibration write, a page switch, a DAQ list
    // configured, started and run, then stopped.
    let xcp: &[&[u8]] = &[
        &[2, 0xFA, 0x01, 0],
        &[1, 0xF5, 0],
        &[8, 0xF6, 0, 0, 0, 0x00, 0x00, 0x02, 0x00, 0],
        &[6, 0xF0, 4, 0x00, 0x00, 0x80, 0x40, 0],
        &[4, 0xEB, 0x03, 0, 1, 0],
        &[4, 0xEB, 0x03, 0, 0, 0],
        &[1, 0xD6, 0],
        &[4, 0xD5, 0, 1, 0, 0],
        &[5, 0xD4, 0, 0, 0, 1, 0],
        &[6, 0xD3, 0, 0, 0, 0, 1, 0],
        &[6, 0xE2, 0, 0, 0, 0, 0, 0],
        &[8, 0xE1, 0xFF, 4, 0, 0x24, 0x00, 0x01, 0x00, 0],
        &[8, 0xE0, 0x10, 0, 0, 0, 0, 1, 0, 0],
        &[4, 0xDE, 1, 0, 0, 3],
        &[1, 0xDC, 3],
        &[2, 0xDD, 0, 0],
    ];
    write("xcp_slave", "tool-session", &xcp.concat());
    n += 1;
    for (target, dir) in [
        ("ecu_config", "ecu/config"),
        ("rig_calibration", "rig-bridge/config"),
        ("plant_scenario", "scenarios"),
        ("diag_description", "dbc"),
        ("calibration_description", "dbc"),
    ] {
        for f in files(&root.join(dir), "toml") {
            write(
                target,
                &f.file_name().unwrap().to_string_lossy(),
                &fs::read(&f).unwrap(),
            );
            n += 1;
        }
    }
    for (target, _) in suspension_fuzz::TARGETS {
        for f in files(&seeds.join(target), "seed") {
            write(
                target,
                &f.file_name().unwrap().to_string_lossy(),
                &fs::read(&f).unwrap(),
            );
            n += 1;
        }
    }
    println!("write_seeds: {n} seeds into fuzz/corpus/");
}
