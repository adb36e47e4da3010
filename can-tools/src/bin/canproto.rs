//! `canproto`: decode / encode candump logs with the project's DBC, print the bus load, flood
//! a bus, echo frames (a reaction-latency floor), forge a second sender's frames.
//! See the crate docs of `can_protocol` ("canproto") for the exact formats.
use anyhow::{Context, Result};
use can_tools::candump::{format_line, LogEntry, LogReader};
use can_tools::tools::{bus_load, parse_encode_line, signal_json, LogDecoder};
use can_transport::DeadlineWait;
use clap::{Parser, Subcommand};
use std::collections::HashMap;
use std::io::{BufRead, BufReader, BufWriter, Write};
use std::process::ExitCode;

#[derive(Parser)]
#[command(
    name = "canproto",
    about = "Suspension CAN protocol tool (dbc/suspension.dbc)"
)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Decode a candump -L log, one line per frame (malformed lines: error on stderr, exit 2).
    Decode {
        /// Log file, or `-` for stdin.
        file: String,
        /// One JSON object per line.
        #[arg(long)]
        json: bool,
    },
    /// Encode JSON lines {"message", "signals", "timestamp"?, "channel"?} into a candump -L log.
    Encode {
        /// Input file, or `-` for stdin (default).
        #[arg(default_value = "-")]
        file: String,
        /// Fill in the CRC and, where not given, the alive counter (sequential per channel and message).
        #[arg(long)]
        protect: bool,
        /// Channel for lines without one.
        #[arg(long, default_value = "vcan0")]
        channel: String,
    },
    /// Send `--load` of a `--bitrate` bus in frames of one id on a SocketCAN interface for
    /// `--duration-s`, paced against absolute time (see `FloodSchedule`); prints what it sent.
    Flood {
        /// Interface, e.g. vcan0.
        #[arg(long)]
        iface: String,
        /// Standard (11-bit) id, hex.
        #[arg(long, value_parser = parse_std_id)]
        id: u16,
        /// Data bytes per frame (0-8), filled with a running byte.
        #[arg(long, default_value_t = 8)]
        dlc: u8,
        /// Fraction of the bus, e.g. 0.95.
        #[arg(long)]
        load: f64,
        /// Bit rate the load refers to (bit/s).
        #[arg(long, default_value_t = 500_000.0)]
        bitrate: f64,
        /// Duration (s).
        #[arg(long, default_value_t = 1.0)]
        duration_s: f64,
    },
    /// Answer each frame of `--rx-id` at once with its data on `--tx-id` (blocking socket, no
    /// processing): the floor of any user-space reaction, to compare the ECU's with. Stops
    /// after `--count` frames, or `--idle-ms` without one; prints how many it answered.
    Echo {
        /// Interface, e.g. vcan0.
        #[arg(long)]
        iface: String,
        /// Id to answer (standard, hex).
        #[arg(long, value_parser = parse_std_id)]
        rx_id: u16,
        /// Id of the answer (standard, hex).
        #[arg(long, value_parser = parse_std_id)]
        tx_id: u16,
        /// Frames to answer.
        #[arg(long)]
        count: u64,
        /// Give up after this long without a frame (ms).
        #[arg(long, default_value_t = 5000)]
        idle_ms: u64,
        /// How to wait for a frame: what each receive path costs, measured against the bare one.
        #[arg(long, value_enum, default_value_t = EchoWait::Blocking)]
        wait: EchoWait,
    },
    /// A second sender on an E2E-protected message (default SprungSensors): answer each genuine
    /// frame at once with a forged one that passes E2E (counter + 1, CRC per the DBC, `--set`
    /// signals replaced, the others copied), or send an own counter sequence at the message's
    /// cycle time. Stops after `--duration-s`, `--count` forged frames, or `--idle-ms` without
    /// a genuine frame; prints a JSON summary (exit 2 if nothing was forged).
    Forge(ForgeArgs),
    /// Convert a candump -L log to an ASAM MDF 4.1 bus-logging file (the `CAN_DataFrame`
    /// channel group asammdf's `extract_bus_logging` decodes with the DBC).
    ///
    /// Every frame is kept, in log order: data frames in `CAN_DataFrame` (`.ID`, `.IDE`,
    /// `.DLC`, `.DataLength`, `.DataBytes`, `.BusChannel`), remote frames in `CAN_RemoteFrame`.
    /// The file's start time is the first frame's timestamp and `Timestamp` counts seconds
    /// from it, so timestamps keep their microseconds; each interface name of the log gets a
    /// `BusChannel` 1, 2, .. in order of first appearance. Prints
    /// `canproto mdf4: INPUT -> OUTPUT: N frames (D data, R remote), channels vcan0=1`.
    /// A malformed line or an unreadable input is an error naming the file and the line
    /// (exit 1) and no output file is left behind.
    Mdf4 {
        /// candump -L log, or `-` for stdin.
        input: String,
        /// MDF4 file to write (replaced if it exists).
        output: String,
    },
    /// Print the worst-case bus load at the DBC's nominal cycle times.
    Busload {
        /// Bit rate (bit/s).
        #[arg(long, default_value_t = 500_000.0)]
        bitrate: f64,
        /// A DAQ configuration (TOML: `[[list]]` with `event`, `prescaler`, `timestamp`,
        /// `odts` of measurement names): its worst-case load on top, and whether the ECU's
        /// XCP slave would start it (exit 2 if not).
        #[arg(long, value_name = "FILE")]
        daq: Option<std::path::PathBuf>,
        /// Print the control traffic's load and the worst-case frame lengths as JSON (for
        /// tools that budget the rest of the bus, e.g. `diag_flood.py --bus-limited`).
        #[arg(long, conflicts_with = "daq")]
        json: bool,
    },
}

#[derive(Copy, Clone, Debug, PartialEq, Eq, clap::ValueEnum)]
enum ForgeMode {
    Answer,
    OwnSequence,
}

fn parse_std_id(s: &str) -> std::result::Result<u16, String> {
    let v = u16::from_str_radix(s.trim_start_matches("0x"), 16)
        .map_err(|e| format!("{s}: not a hex id ({e})"))?;
    if v > 0x7FF {
        return Err(format!("{s}: beyond the 11-bit range 0x7FF"));
    }
    Ok(v)
}

/// The shell of `canproto flood`: a blocking socket and `std::thread::sleep` to each frame's
/// due time; the schedule itself is `FloodSchedule` (pure). A full transmit queue drops that
/// frame (counted, never retried).
fn flood(iface: &str, id: u16, dlc: u8, load: f64, bitrate: f64, duration_s: f64) -> Result<bool> {
    use socketcan::{CanSocket, EmbeddedFrame, Socket, StandardId};
    let sched = can_tools::tools::FloodSchedule::for_load(load, bitrate, dlc, duration_s)
        .context("--load, --bitrate and --duration-s must be positive, --dlc at most 8")?;
    let sock = CanSocket::open(iface).with_context(|| format!("cannot open {iface}"))?;
    let sid = StandardId::new(id).context("id beyond 11 bits")?;
    let t0 = std::time::Instant::now();
    let (mut sent, mut dropped, mut attempted) = (0u64, 0u64, 0u64);
    let mut data = [0u8; 8];
    while attempted < sched.total {
        let n = sched.due(t0.elapsed().as_secs_f64(), attempted);
        for _ in 0..n {
            data.iter_mut().for_each(|b| *b = attempted as u8);
            let f = socketcan::CanFrame::new(sid, &data[..usize::from(dlc)])
                .context("frame not representable")?;
            match sock.write_frame(&f) {
                Ok(()) => sent += 1,
                Err(e) if e.raw_os_error() == Some(libc::ENOBUFS) => dropped += 1,
                Err(e) => return Err(e).context("write"),
            }
            attempted += 1;
        }
        let next = std::time::Duration::from_secs_f64(sched.due_at_s(attempted + 1));
        if let Some(wait) = next.checked_sub(t0.elapsed()) {
            std::thread::sleep(wait);
        }
    }
    let dt = t0.elapsed().as_secs_f64();
    println!(
        "flood: {sent} frames sent ({dropped} dropped on a full queue) in {dt:.3} s = {:.0} frames/s, {:.1} % of {bitrate:.0} bit/s",
        sent as f64 / dt,
        100.0 * sent as f64 / dt * f64::from(can_tools::tools::worst_case_frame_bits(u32::from(dlc))) / bitrate
    );
    Ok(true)
}

/// The shell of `canproto echo`: one blocking socket filtered to `rx_id`, a read deadline of
/// `idle_ms`, every answer sent once (a full queue counted, never retried).
/// The receive paths `canproto echo` can answer through.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum EchoWait {
    /// A blocking `read(2)` (the socket's receive timeout as the idle limit): the floor.
    Blocking,
    /// `ppoll(2)` with a timeout, then a non-blocking `read(2)`: the deadline wait alone.
    Ppoll,
    /// As `ppoll`, reading with `recvmsg(2)` and the `SO_TIMESTAMPNS` stamp: the stamp alone.
    PpollStamp,
    /// `epoll_pwait2(2)` (the socket registered once) with a timeout, then a non-blocking read.
    Epoll,
    /// can-transport's `BlockingSocketCan` waiting with `ppoll` (its deadline wait, the kernel
    /// stamp and the stage clock reads) and `CanTx::try_send`.
    Transport,
    /// The same waiting with the signalled blocking read (the ECU's default).
    TransportSignal,
}

/// Waits for `fd` to be readable for at most `idle_ms`; false on the timeout.
fn ppoll_readable(fd: std::os::fd::RawFd, idle_ms: u64) -> std::io::Result<bool> {
    let ts = libc::timespec {
        tv_sec: (idle_ms / 1000) as libc::time_t,
        tv_nsec: ((idle_ms % 1000) * 1_000_000) as libc::c_long,
    };
    let mut pfd = libc::pollfd {
        fd,
        events: libc::POLLIN,
        revents: 0,
    };
    // SAFETY: one valid pollfd, a valid timespec, no signal mask change.
    match unsafe { libc::ppoll(&mut pfd, 1, &ts, std::ptr::null()) } {
        0 => Ok(false),
        n if n > 0 => Ok(true),
        _ => Err(std::io::Error::last_os_error()),
    }
}

/// An epoll instance with one descriptor registered for reading.
struct EpollWait(std::os::fd::OwnedFd);

impl EpollWait {
    fn new(fd: std::os::fd::RawFd) -> std::io::Result<Self> {
        use std::os::fd::FromRawFd;
        // SAFETY: plain syscalls; the new descriptor is owned at once.
        let ep = unsafe { libc::epoll_create1(libc::EPOLL_CLOEXEC) };
        if ep < 0 {
            return Err(std::io::Error::last_os_error());
        }
        let ep = unsafe { std::os::fd::OwnedFd::from_raw_fd(ep) };
        let mut ev = libc::epoll_event {
            events: libc::EPOLLIN as u32,
            u64: 0,
        };
        use std::os::fd::AsRawFd;
        // SAFETY: valid descriptors and event.
        if unsafe { libc::epoll_ctl(ep.as_raw_fd(), libc::EPOLL_CTL_ADD, fd, &mut ev) } < 0 {
            return Err(std::io::Error::last_os_error());
        }
        Ok(Self(ep))
    }

    fn readable(&self, idle_ms: u64) -> std::io::Result<bool> {
        use std::os::fd::AsRawFd;
        let ts = libc::timespec {
            tv_sec: (idle_ms / 1000) as libc::time_t,
            tv_nsec: ((idle_ms % 1000) * 1_000_000) as libc::c_long,
        };
        let mut ev = libc::epoll_event { events: 0, u64: 0 };
        // SAFETY: epoll_pwait2(epfd, events, 1, timeout, no mask, 0).
        let rc = unsafe {
            libc::syscall(
                libc::SYS_epoll_pwait2,
                self.0.as_raw_fd(),
                &mut ev as *mut libc::epoll_event,
                1,
                &ts as *const libc::timespec,
                std::ptr::null::<libc::sigset_t>(),
                0usize,
            )
        };
        match rc {
            0 => Ok(false),
            n if n > 0 => Ok(true),
            _ => Err(std::io::Error::last_os_error()),
        }
    }
}

fn echo(
    iface: &str,
    rx_id: u16,
    tx_id: u16,
    count: u64,
    idle_ms: u64,
    wait: EchoWait,
) -> Result<bool> {
    use socketcan::{CanFilter, CanSocket, EmbeddedFrame, Socket, SocketOptions, StandardId};
    use std::os::fd::AsRawFd;
    let sock = CanSocket::open(iface).with_context(|| format!("cannot open {iface}"))?;
    sock.set_filters(&[CanFilter::new(u32::from(rx_id), 0x7FF)])
        .context("set filter")?;
    sock.set_read_timeout(std::time::Duration::from_millis(idle_ms.max(1)))
        .context("set read timeout")?;
    let polled = matches!(
        wait,
        EchoWait::Ppoll | EchoWait::PpollStamp | EchoWait::Epoll
    );
    let epoll = if wait == EchoWait::Epoll {
        Some(EpollWait::new(sock.as_raw_fd()).context("epoll")?)
    } else {
        None
    };
    if polled {
        sock.set_nonblocking(true).context("set O_NONBLOCK")?;
    }
    if wait == EchoWait::PpollStamp {
        sock.set_recv_timestamp(true)
            .context("set SO_TIMESTAMPNS")?;
    }
    let tx = StandardId::new(tx_id).context("id beyond 11 bits")?;
    println!("echo: ready");
    std::io::stdout().flush()?;
    let (mut answered, mut dropped) = (0u64, 0u64);
    while answered + dropped < count {
        let readable = match &epoll {
            _ if !polled => true,
            Some(e) => e.readable(idle_ms)?,
            None => ppoll_readable(sock.as_raw_fd(), idle_ms)?,
        };
        if !readable {
            break;
        }
        let read = if wait == EchoWait::PpollStamp {
            sock.read_frame_with_timestamp().map(|(f, _)| f)
        } else {
            sock.read_frame()
        };
        let f = match read {
            Ok(f) => f,
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) =>
            {
                break
            }
            Err(e) => return Err(e).context("read"),
        };
        let out = socketcan::CanFrame::new(tx, f.data()).context("frame not representable")?;
        match sock.write_frame(&out) {
            Ok(()) => answered += 1,
            Err(e) if e.raw_os_error() == Some(libc::ENOBUFS) => dropped += 1,
            Err(e) => return Err(e).context("write"),
        }
    }
    println!("echo: {answered} answered, {dropped} dropped on a full queue");
    Ok(answered + dropped == count)
}

/// `canproto echo --wait transport`: the same answer through the ECU's receive and send path.
fn echo_transport(
    iface: &str,
    rx_id: u16,
    tx_id: u16,
    count: u64,
    idle_ms: u64,
    wait: DeadlineWait,
) -> Result<bool> {
    use can_protocol::frame::CanFrame;
    use can_transport::blocking::{BlockingRx, BlockingSocketCan};
    use can_transport::transport::{CanTx, TxError};
    use embedded_can::Frame as _;
    let rx = embedded_can::StandardId::new(rx_id).context("id beyond 11 bits")?;
    let epoch = std::time::Instant::now();
    let mut bus = BlockingSocketCan::open_with_wait(iface, &[rx.into()], epoch, wait)
        .with_context(|| format!("cannot open {iface}"))?;
    println!("echo: ready");
    std::io::stdout().flush()?;
    let (mut answered, mut dropped) = (0u64, 0u64);
    let idle = std::time::Duration::from_millis(idle_ms.max(1));
    while answered + dropped < count {
        let Some(r) = bus.recv_deadline(std::time::Instant::now() + idle)? else {
            break;
        };
        let out =
            CanFrame::new_standard(tx_id, r.rx.frame.data()).context("frame not representable")?;
        match bus.try_send(&out) {
            Ok(()) => answered += 1,
            Err(TxError::QueueFull) => dropped += 1,
            Err(e) => return Err(e).context("write"),
        }
    }
    println!("echo: {answered} answered, {dropped} dropped on a full queue");
    Ok(answered + dropped == count)
}

/// Arguments of `canproto forge`.
#[derive(Debug, clap::Args)]
struct ForgeArgs {
    /// Interface, e.g. vcan0.
    #[arg(long)]
    iface: String,
    /// DBC message to forge.
    #[arg(long, default_value = "SprungSensors")]
    message: String,
    /// `Signal=value` (physical, or a VAL_ label) carried by every forged frame; repeatable.
    #[arg(long = "set")]
    sets: Vec<String>,
    /// `answer`: react to each genuine frame; `own-sequence`: own counter at the cycle time.
    #[arg(long, value_enum, default_value_t = ForgeMode::Answer)]
    mode: ForgeMode,
    /// Run time (s), from the first genuine frame.
    #[arg(long, default_value_t = 3.0)]
    duration_s: f64,
    /// Stop after this many forged frames.
    #[arg(long)]
    count: Option<u64>,
    /// own-sequence: first counter (default: the latest genuine frame's + 1 when it starts,
    /// one cycle after the first genuine frame).
    #[arg(long)]
    start_counter: Option<u8>,
    /// Give up after this long without a genuine frame (ms).
    #[arg(long, default_value_t = 2000)]
    idle_ms: u64,
}

fn unix_s() -> f64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64())
}

/// The shell of `canproto forge`: one `SocketCanTransport` (kernel filter on the message's
/// id; it does not receive its own frames), the forged frames from [`ForgePlan`] (pure). A full
/// transmit queue is counted, never retried.
fn forge(a: ForgeArgs) -> Result<bool> {
    use can_tools::forge::ForgePlan;
    use can_transport::{CanRx, CanTx, SocketCanTransport, TxError};
    use embedded_can::Frame as _;
    use std::time::{Duration, Instant};
    const DAY: Duration = Duration::from_secs(86_400); // keeps Instant arithmetic in range
    let run = Duration::try_from_secs_f64(a.duration_s)
        .ok()
        .filter(|d| !d.is_zero() && *d <= DAY)
        .context("--duration-s must be positive and at most a day")?;
    let plan = ForgePlan::new(&a.message, &a.sets).context("forge plan")?;
    let spec = plan.spec();
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .context("tokio runtime")?;
    rt.block_on(async {
        let mut io = SocketCanTransport::open(&a.iface, &[spec.can_id()])?;
        eprintln!("forge: ready on {} for {} (0x{:03X})", a.iface, spec.name, spec.id);
        let idle = Duration::from_millis(a.idle_ms.max(1)).min(DAY);
        let cycle = Duration::from_micros(spec.cycle_time_us().max(1));
        let (mut seen, mut sent, mut full) = (0u64, 0u64, 0u64);
        let (mut first_genuine, mut first_forged, mut last_forged) = (None, None, None);
        // the latest genuine payload, and the one before it
        let mut template: Option<Vec<u8>> = None;
        let mut previous: Option<Vec<u8>> = None;
        let mut end: Option<Instant> = None;
        // own-sequence: (first genuine frame's time, next frame's cycle number, next counter)
        let mut own: Option<(Instant, u64, Option<u8>)> = None;
        let t_start = Instant::now();
        let mut last_rx = t_start;
        loop {
            let now = Instant::now();
            if end.is_some_and(|e| now >= e) || a.count.is_some_and(|n| sent + full >= n) {
                break;
            }
            let mut deadline = last_rx + idle;
            if let Some(e) = end {
                deadline = deadline.min(e);
            }
            if let Some((t0, k, _)) = own {
                deadline = deadline.min(t0 + cycle.saturating_mul(u32::try_from(k).unwrap_or(u32::MAX)));
            }
            let got = io.recv_until(deadline).await.context("receive")?;
            let mut out = None;
            match got {
                Some(rx) if rx.frame.data().len() == usize::from(spec.dlc) => {
                    seen += 1;
                    last_rx = Instant::now();
                    if first_genuine.is_none() {
                        first_genuine = Some(unix_s());
                        end = Some(last_rx + run);
                    }
                    previous = template.replace(rx.frame.data().to_vec());
                    match a.mode {
                        ForgeMode::Answer => out = Some(plan.answer(rx.frame.data())?),
                        // one cycle later: the socket's backlog is read by then
                        ForgeMode::OwnSequence if own.is_none() => {
                            own = Some((last_rx, 1, a.start_counter))
                        }
                        ForgeMode::OwnSequence => {}
                    }
                }
                Some(_) => {} // wrong length: not a template
                None if Instant::now() >= last_rx + idle => {
                    eprintln!("forge: no genuine frame for {} ms, stopping", a.idle_ms);
                    break;
                }
                None => {}
            }
            if let (Some((t0, k, next)), Some(t)) = (own.as_mut(), template.as_deref()) {
                let due = *t0 + cycle.saturating_mul(u32::try_from(*k).unwrap_or(u32::MAX));
                if Instant::now() >= due {
                    // the first counter: the latest genuine frame's + 1 (or --start-counter)
                    let c = *next
                        .get_or_insert_with(|| plan.counter_of(t).unwrap_or(0).wrapping_add(1));
                    *next = Some(c.wrapping_add(1));
                    *k += 1;
                    // The sends fall on the genuine frames' own phase (tokio's timer has 1 ms
                    // steps), so as the two swap order, the latest genuine frame can already carry
                    // `c`: its copy would be no second sender at all. The one before it is used.
                    let t = match previous.as_deref() {
                        Some(p) if plan.counter_of(t) == Some(c) => p,
                        _ => t,
                    };
                    out = Some(plan.with_counter(t, c)?);
                }
            }
            if let Some(f) = out {
                match io.try_send(&f) {
                    Ok(()) => {
                        sent += 1;
                        let t = unix_s();
                        first_forged.get_or_insert(t);
                        last_forged = Some(t);
                    }
                    Err(TxError::QueueFull) => full += 1,
                    Err(e) => return Err(e).context("send"),
                }
            }
        }
        let summary = serde_json::json!({
            "mode": match a.mode { ForgeMode::Answer => "answer", ForgeMode::OwnSequence => "own-sequence" },
            "message": spec.name,
            "id": spec.id,
            "iface": a.iface,
            "sets": a.sets,
            "genuine_seen": seen,
            "forged_sent": sent,
            "queue_full": full,
            "first_genuine_unix_s": first_genuine,
            "first_forged_unix_s": first_forged,
            "last_forged_unix_s": last_forged,
            "elapsed_s": t_start.elapsed().as_secs_f64(),
        });
        println!("{summary}");
        Ok(sent > 0)
    })
}

fn open_input(file: &str) -> Result<Box<dyn BufRead>> {
    if file == "-" {
        Ok(Box::new(BufReader::new(std::io::stdin())))
    } else {
        let f = std::fs::File::open(file).with_context(|| format!("cannot open {file}"))?;
        Ok(Box::new(BufReader::new(f)))
    }
}

fn decode(file: &str, json: bool) -> Result<bool> {
    let input = open_input(file)?;
    let mut out = BufWriter::new(std::io::stdout().lock());
    let mut dec = LogDecoder::new();
    let mut ok = true;
    for item in LogReader::new(input) {
        let e = match item {
            Ok(e) => e,
            Err(err) => {
                eprintln!("canproto decode: {file}: {err}");
                ok = false;
                continue;
            }
        };
        if json {
            writeln!(out, "{}", dec.decode_json(&e))?;
        } else {
            let d = dec.decode(&e);
            let mut line = format!("{} ", format_line(&e));
            match d.message {
                Some(m) => line.push_str(m.name),
                None => line.push('?'),
            }
            for v in &d.signals {
                line.push_str(&format!(" {}={}", v.spec.name, signal_json(v)));
                if let Some(l) = v.spec.label(v.raw) {
                    line.push_str(&format!("({l})"));
                }
                if !v.spec.unit.is_empty() && !v.spec.is_integer() {
                    line.push_str(v.spec.unit);
                }
            }
            line.push_str(&format!(" [{}]", d.e2e));
            writeln!(out, "{line}")?;
        }
    }
    out.flush()?;
    Ok(ok)
}

/// `canproto mdf4`: the log read line by line (as `decode` reads it), each frame streamed
/// into [`can_tools::mdf4::Mdf4CanWriter`]; on any error the partial output is removed.
fn mdf4(input: &str, output: &str) -> Result<bool> {
    use can_tools::mdf4::{Mdf4CanWriter, Mdf4Summary};
    if input != "-" {
        if let (Ok(a), Ok(b)) = (std::fs::canonicalize(input), std::fs::canonicalize(output)) {
            anyhow::ensure!(a != b, "mdf4: {output} is the input file");
        }
    }
    let reader = open_input(input).context("mdf4")?;
    let mut w = Mdf4CanWriter::create(output, "CAN").context("mdf4")?;
    let convert = |w: &mut Mdf4CanWriter| -> Result<()> {
        for item in LogReader::new(reader) {
            let e = item.with_context(|| input.to_string())?;
            w.write(e.timestamp_us, &e.channel, &e.frame)
                .with_context(|| format!("{input}: frame {}", format_line(&e)))?;
        }
        Ok(())
    };
    let r: Result<Mdf4Summary> = convert(&mut w).and_then(|()| Ok(w.finish()?));
    let s = match r {
        Ok(s) => s,
        Err(e) => {
            // a half-written file is not an MDF4 file: do not leave it behind
            let _ = std::fs::remove_file(output);
            return Err(e.context("mdf4"));
        }
    };
    let channels: Vec<String> = s
        .channels
        .iter()
        .enumerate()
        .map(|(i, c)| format!("{c}={}", i + 1))
        .collect();
    println!(
        "canproto mdf4: {input} -> {output}: {} frames ({} data, {} remote), channels {}",
        s.frames(),
        s.data_frames,
        s.remote_frames,
        if channels.is_empty() {
            "none".to_string()
        } else {
            channels.join(" ")
        }
    );
    Ok(true)
}

fn encode(file: &str, protect: bool, default_channel: &str) -> Result<bool> {
    let input = open_input(file)?;
    let mut out = BufWriter::new(std::io::stdout().lock());
    let mut counters: HashMap<(String, &'static str), u8> = HashMap::new();
    let mut ok = true;
    let mut last_ts_us = 0u64;
    for (i, line) in input.lines().enumerate() {
        let line_no = i + 1;
        let line = line.with_context(|| format!("line {line_no}: read error"))?;
        if line.trim().is_empty() {
            continue;
        }
        let r = parse_encode_line(&line).and_then(|req| {
            let channel = req
                .channel
                .clone()
                .unwrap_or_else(|| default_channel.to_string());
            let next = if protect {
                let c = counters
                    .entry((channel.clone(), req.spec.name))
                    .or_insert(0);
                let n = *c;
                *c = (n + 1) & 0x0F;
                Some(n)
            } else {
                None
            };
            let frame = req.to_frame(next)?;
            Ok((req.timestamp, channel, frame))
        });
        match r {
            Ok((ts, channel, frame)) => {
                // Lines without a timestamp follow the previous one by 1 ms.
                let timestamp_us = match ts {
                    Some(t) => (t * 1e6).round() as u64,
                    None if line_no == 1 => 0,
                    None => last_ts_us + 1000,
                };
                last_ts_us = timestamp_us;
                writeln!(
                    out,
                    "{}",
                    format_line(&LogEntry {
                        timestamp_us,
                        channel,
                        frame
                    })
                )?;
            }
            Err(e) => {
                eprintln!("canproto encode: {file}: line {line_no}: {e}");
                ok = false;
            }
        }
    }
    out.flush()?;
    Ok(ok)
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let r = match cli.cmd {
        Cmd::Decode { file, json } => decode(&file, json),
        Cmd::Encode {
            file,
            protect,
            channel,
        } => encode(&file, protect, &channel),
        Cmd::Flood {
            iface,
            id,
            dlc,
            load,
            bitrate,
            duration_s,
        } => flood(&iface, id, dlc, load, bitrate, duration_s),
        Cmd::Echo {
            iface,
            rx_id,
            tx_id,
            count,
            idle_ms,
            wait,
        } => match wait {
            EchoWait::Transport => {
                echo_transport(&iface, rx_id, tx_id, count, idle_ms, DeadlineWait::Ppoll)
            }
            EchoWait::TransportSignal => echo_transport(
                &iface,
                rx_id,
                tx_id,
                count,
                idle_ms,
                DeadlineWait::SignalledRead,
            ),
            _ => echo(&iface, rx_id, tx_id, count, idle_ms, wait),
        },
        Cmd::Forge(a) => forge(a),
        Cmd::Mdf4 { input, output } => mdf4(&input, &output),
        Cmd::Busload {
            bitrate,
            daq: _,
            json: true,
        } => busload_json(bitrate),
        Cmd::Busload { bitrate, daq, .. } => busload(bitrate, daq.as_deref()),
    };
    match r {
        Ok(true) => ExitCode::SUCCESS,
        Ok(false) => ExitCode::from(2),
        Err(e) => {
            eprintln!("canproto: {e:#}");
            ExitCode::from(1)
        }
    }
}

/// `canproto busload --json`: the control traffic's worst-case load and the worst-case length
/// of a frame of 0-8 data bytes; `Ok(false)` beyond the 50 % budget.
fn busload_json(bitrate: f64) -> Result<bool> {
    let l = bus_load(bitrate);
    let frame_bits: Vec<u32> = (0..=8).map(can_protocol::worst_case_frame_bits).collect();
    let v = serde_json::json!({
        "bitrate": l.bitrate,
        "control_bits_per_s": l.bits_per_s,
        "control_percent": l.percent,
        "frame_bits_worst_case_by_dlc": frame_bits,
    });
    println!("{v}");
    Ok(l.percent <= 50.0)
}

/// `canproto busload`: the control traffic's worst-case load, the XCP DAQ budget, and a DAQ
/// configuration's load (`daq`); `Ok(false)` if a budget is exceeded.
fn busload(bitrate: f64, daq: Option<&std::path::Path>) -> Result<bool> {
    let l = bus_load(bitrate);
    for m in &l.messages {
        println!(
            "{:<16} id 0x{:03X} dlc {} every {:>3} ms: {:>3} bits worst case, {:>9.0} bit/s",
            m.spec.name, m.spec.id, m.spec.dlc, m.spec.cycle_time_ms, m.bits, m.bits_per_s
        );
    }
    println!(
        "worst-case bus load: {:.0} bit/s = {:.2} % of {:.0} bit/s",
        l.bits_per_s, l.percent, l.bitrate
    );
    // XCP measurement on top (dbc/calibration.toml): its budget, and the largest DAQ
    // configuration the slave starts at the fastest event (8-byte DTOs).
    let x = xcp::Description::shipped();
    let budget = x.xcp.daq_bus_share * bitrate;
    let fastest = x
        .events
        .iter()
        .min_by_key(|e| e.period_us)
        .expect("the description has an event");
    let dto_bits = f64::from(can_protocol::worst_case_frame_bits(8));
    let per_event = (budget / (1e6 / fastest.period_us as f64 * dto_bits)).floor();
    let largest = per_event * dto_bits * 1e6 / fastest.period_us as f64;
    println!(
        "XCP DAQ budget (dbc/calibration.toml daq_bus_share {}): {:.0} bit/s = {:.2} %; largest allowed at the {} event ({} us): {} 8-byte DTO(s) per event = {:.0} bit/s = {:.2} %; total worst case with it {:.2} %",
        x.xcp.daq_bus_share, budget, 100.0 * budget / bitrate, fastest.name, fastest.period_us, per_event, largest,
        100.0 * largest / bitrate, l.percent + 100.0 * largest / bitrate
    );
    let mut daq_ok = true;
    if let Some(path) = daq {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("cannot read {}", path.display()))?;
        let plan = xcp::plan::DaqPlan::parse(&text, &path.display().to_string(), &x)?;
        for (i, list) in plan.lists.iter().enumerate() {
            let names: Vec<String> = list
                .odts
                .iter()
                .map(|o| o.iter().map(|e| e.0.as_str()).collect::<Vec<_>>().join("+"))
                .collect();
            println!(
                "DAQ list {i} on {} / {}{}: {} ODT(s) [{}]: {:.0} bit/s = {:.2} %",
                x.events[usize::from(list.event)].name,
                list.prescaler,
                if list.timestamp { ", timestamps" } else { "" },
                list.odts.len(),
                names.join(", "),
                list.bits_per_s,
                100.0 * list.bits_per_s / bitrate
            );
        }
        let total = plan.bits_per_s();
        daq_ok = total <= budget;
        println!(
            "DAQ configuration {}: {:.0} bit/s = {:.2} % ({} the {:.2} % budget); total worst case with the control traffic {:.2} %",
            path.display(), total, 100.0 * total / bitrate,
            if daq_ok { "within" } else { "BEYOND" }, 100.0 * budget / bitrate,
            l.percent + 100.0 * total / bitrate
        );
    }
    Ok(l.percent <= 50.0 && daq_ok)
}
