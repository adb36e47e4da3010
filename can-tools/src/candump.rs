//! `candump -L` log format: `(1699999999.123456) vcan0 123#DEADBEEF`.
//!
//! Standard ids are written with 3 hex digits, extended ids with 8; remote frames as `123#R`
//! (`123#R5` with a length). CAN FD lines (`123##...`) are rejected with an error. The format is
//! what can-utils' `candump -L` / `canplayer` and python-can's `CanutilsLogReader/Writer` use.

use can_protocol::frame::{id_parts, make_id, CanFrame};
use embedded_can::Frame as _;
use std::io::{BufRead, Write};
use thiserror::Error;

/// One log line.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LogEntry {
    /// Timestamp (us since the Unix epoch, or whatever base the log uses).
    pub timestamp_us: u64,
    /// Interface name.
    pub channel: String,
    /// The frame.
    pub frame: CanFrame,
}

impl LogEntry {
    /// Timestamp in seconds.
    pub fn timestamp_s(&self) -> f64 {
        self.timestamp_us as f64 / 1e6
    }
}

/// A malformed log line.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
#[error("line {line}: {msg}")]
pub struct LogError {
    /// 1-based line number.
    pub line: usize,
    /// What is wrong.
    pub msg: String,
}

fn hex_val(c: u8) -> Option<u8> {
    (c as char).to_digit(16).map(|d| d as u8)
}

/// Parse one line (without newline). `line_no` is used in errors.
pub fn parse_line(text: &str, line_no: usize) -> Result<LogEntry, LogError> {
    let err = |msg: String| LogError { line: line_no, msg };
    let mut parts = text.split_whitespace();
    let ts = parts.next().ok_or_else(|| err("empty line".into()))?;
    let ts = ts
        .strip_prefix('(')
        .and_then(|t| t.strip_suffix(')'))
        .ok_or_else(|| {
            err(format!(
                "timestamp {ts:?} is not of the form (seconds.micros)"
            ))
        })?;
    let (secs, frac) = ts.split_once('.').unwrap_or((ts, ""));
    let secs: u64 = secs
        .parse()
        .map_err(|_| err(format!("bad timestamp seconds {secs:?}")))?;
    if !frac.bytes().all(|b| b.is_ascii_digit()) {
        return Err(err(format!("bad timestamp fraction {frac:?}")));
    }
    let mut micros = 0u64;
    for i in 0..6 {
        micros = micros * 10 + frac.as_bytes().get(i).map_or(0, |b| u64::from(b - b'0'));
    }
    let timestamp_us = secs
        .checked_mul(1_000_000)
        .and_then(|s| s.checked_add(micros))
        .ok_or_else(|| err("timestamp overflows".into()))?;
    let channel = parts
        .next()
        .ok_or_else(|| err("missing interface name".into()))?
        .to_string();
    let body = parts
        .next()
        .ok_or_else(|| err("missing frame (ID#DATA)".into()))?;
    if let Some(extra) = parts.next() {
        // candump -L -x appends a direction flag; accept only that.
        if !(extra == "R" || extra == "T") || parts.next().is_some() {
            return Err(err(format!("unexpected text after the frame: {extra:?}")));
        }
    }
    let (id_s, data_s) = body
        .split_once('#')
        .ok_or_else(|| err(format!("frame {body:?} has no '#'")))?;
    if data_s.starts_with('#') {
        return Err(err("CAN FD frames (##) are not supported".into()));
    }
    let extended = match id_s.len() {
        3 => false,
        8 => true,
        _ => {
            return Err(err(format!(
                "id {id_s:?} must have 3 (standard) or 8 (extended) hex digits"
            )))
        }
    };
    let raw = u32::from_str_radix(id_s, 16).map_err(|_| err(format!("id {id_s:?} is not hex")))?;
    let id = make_id(raw, extended).ok_or_else(|| err(format!("id {id_s} out of range")))?;
    let frame = if let Some(r) = data_s
        .strip_prefix('R')
        .or_else(|| data_s.strip_prefix('r'))
    {
        let dlc = if r.is_empty() {
            0
        } else {
            r.parse::<usize>()
                .map_err(|_| err(format!("bad remote length {r:?}")))?
        };
        <CanFrame as embedded_can::Frame>::new_remote(id, dlc)
            .ok_or_else(|| err(format!("remote length {dlc} > 8")))?
    } else {
        let b = data_s.as_bytes();
        if b.len() % 2 != 0 {
            return Err(err(format!(
                "data {data_s:?} has an odd number of hex digits"
            )));
        }
        if b.len() > 16 {
            return Err(err(format!("data {data_s:?} is longer than 8 bytes")));
        }
        let mut data = [0u8; 8];
        for (i, pair) in b.chunks(2).enumerate() {
            match (hex_val(pair[0]), hex_val(pair[1])) {
                (Some(h), Some(l)) => data[i] = h << 4 | l,
                _ => return Err(err(format!("data {data_s:?} is not hex"))),
            }
        }
        CanFrame::new_data(id, &data[..b.len() / 2]).ok_or_else(|| err("bad frame".into()))?
    };
    Ok(LogEntry {
        timestamp_us,
        channel,
        frame,
    })
}

/// Format one entry as a `candump -L` line (no newline).
pub fn format_line(e: &LogEntry) -> String {
    let (raw, ext) = id_parts(e.frame.id());
    let mut s = format!(
        "({}.{:06}) {} ",
        e.timestamp_us / 1_000_000,
        e.timestamp_us % 1_000_000,
        e.channel
    );
    if ext {
        s.push_str(&format!("{raw:08X}#"));
    } else {
        s.push_str(&format!("{raw:03X}#"));
    }
    if e.frame.is_remote_frame() {
        s.push('R');
        if e.frame.dlc() > 0 {
            s.push_str(&e.frame.dlc().to_string());
        }
    } else {
        for b in e.frame.data() {
            s.push_str(&format!("{b:02X}"));
        }
    }
    s
}

/// Reads entries from a log; blank lines are skipped. Yields `Err` for a malformed line and
/// continues with the next one; an I/O error ends the iteration after being yielded.
pub struct LogReader<R: BufRead> {
    lines: std::io::Lines<R>,
    line_no: usize,
    done: bool,
}

impl<R: BufRead> LogReader<R> {
    /// A reader over `r`.
    pub fn new(r: R) -> Self {
        Self {
            lines: r.lines(),
            line_no: 0,
            done: false,
        }
    }
}

impl<R: BufRead> Iterator for LogReader<R> {
    type Item = Result<LogEntry, LogError>;
    fn next(&mut self) -> Option<Self::Item> {
        while !self.done {
            self.line_no += 1;
            match self.lines.next()? {
                Err(e) => {
                    self.done = true;
                    return Some(Err(LogError {
                        line: self.line_no,
                        msg: format!("read error: {e}"),
                    }));
                }
                Ok(l) if l.trim().is_empty() => continue,
                Ok(l) => return Some(parse_line(l.trim_end_matches('\r'), self.line_no)),
            }
        }
        None
    }
}

/// Writes `candump -L` lines.
pub struct LogWriter<W: Write> {
    w: W,
}

impl<W: Write> LogWriter<W> {
    /// A writer over `w`.
    pub fn new(w: W) -> Self {
        Self { w }
    }
    /// Write one entry.
    pub fn write(&mut self, e: &LogEntry) -> std::io::Result<()> {
        writeln!(self.w, "{}", format_line(e))
    }
    /// Flush and return the inner writer.
    pub fn into_inner(mut self) -> std::io::Result<W> {
        self.w.flush()?;
        Ok(self.w)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_lines() {
        for l in [
            "(1699999999.123456) vcan0 123#DEADBEEF",
            "(0.000001) can1 1ABCDEF0#",
            "(12.500000) vcan0 7FF#R",
            "(12.500000) vcan0 010#R3",
            "(5.000000) vcan0 110#0102030405060708",
        ] {
            let e = parse_line(l, 1).unwrap();
            assert_eq!(format_line(&e), l);
        }
        let e = parse_line("(1699999999.123456) vcan0 123#DEADBEEF", 1).unwrap();
        assert_eq!(e.timestamp_us, 1_699_999_999_123_456);
        assert_eq!(e.frame.data(), &[0xDE, 0xAD, 0xBE, 0xEF]);
        assert_eq!(
            parse_line("(1.5) vcan0 123#00", 1).unwrap().timestamp_us,
            1_500_000
        );
        assert_eq!(
            parse_line("(1.1234567) vcan0 123#00 R", 1)
                .unwrap()
                .timestamp_us,
            1_123_456
        );
    }

    #[test]
    fn errors_name_the_line() {
        let bad = [
            "garbage",
            "(1.0) vcan0",
            "(1.0) vcan0 123DEAD",
            "(1.0) vcan0 12#00",
            "(1.0) vcan0 123#0",
            "(1.0) vcan0 123#GG",
            "(1.0) vcan0 800#00",
            "(1.0) vcan0 123##1",
            "(1.0) vcan0 123#000000000000000000",
            "(x) vcan0 123#00",
        ];
        for b in bad {
            let e = parse_line(b, 42).unwrap_err();
            assert_eq!(e.line, 42);
            assert!(e.to_string().starts_with("line 42: "), "{e}");
        }
    }

    #[test]
    fn reader_continues_after_bad_lines() {
        let text = "(1.000000) vcan0 110#00\n\nnot a frame\n(2.000000) vcan0 120#01\n";
        let r: Vec<_> = LogReader::new(text.as_bytes()).collect();
        assert_eq!(r.len(), 3);
        assert!(r[0].is_ok());
        assert_eq!(r[1].as_ref().unwrap_err().line, 3);
        assert_eq!(r[2].as_ref().unwrap().frame.raw_id(), 0x120);
        let mut w = LogWriter::new(Vec::new());
        w.write(r[2].as_ref().unwrap()).unwrap();
        assert_eq!(
            String::from_utf8(w.into_inner().unwrap()).unwrap(),
            "(2.000000) vcan0 120#01\n"
        );
    }
}
