//! The in-process bus and the E2E layer together: a lockstep driver with injected faults, and
//! a tokio shell that is generic over the transport.
use can_protocol::*;
use can_transport::*;
use embedded_can::Frame as _;

#[test]
fn lockstep_with_faults_every_fault_is_classified() {
    // One fault kind at a time so each count can be matched exactly, then all together.
    let base = FaultConfig {
        seed: 42,
        ..FaultConfig::none()
    };
    let (crc, _, _, st) = run(FaultConfig {
        corrupt: 0.05,
        ..base.clone()
    });
    assert!(st.fault_corrupted > 50);
    assert_eq!(
        crc, st.fault_corrupted,
        "every one-bit corruption is caught by the CRC"
    );
    let (_, rep, _, st) = run(FaultConfig {
        duplicate: 0.05,
        ..base.clone()
    });
    assert!(st.fault_duplicated > 50);
    assert_eq!(rep, st.fault_duplicated, "every duplicate is a repeat");
    let (_, _, jump, st) = run(FaultConfig {
        drop: 0.05,
        ..base.clone()
    });
    assert!(st.fault_dropped > 50);
    assert_eq!(
        jump, 0,
        "isolated losses are in sequence (E2EMaxDeltaCounter 5: up to 4 lost in a row)"
    );
    run(FaultConfig {
        drop: 0.05,
        corrupt: 0.05,
        duplicate: 0.05,
        delay: 0.05,
        delay_us: 2500,
        ..base
    });
}

/// 2000 sensor frames at 1 ms; returns (crc errors, repeats, jumps, receiver stats).
fn run(faults: FaultConfig) -> (u64, u64, u64, EndpointStats) {
    let bus = InprocBus::new(BusConfig::lockstep());
    let mut plant = bus.endpoint("plant");
    let mut ecu = bus.endpoint("ecu");
    ecu.set_faults(faults);
    let mut tx = Sender::<SensorSample>::new();
    let mut rx = Receiver::<SensorSample>::new();
    let (mut ok, mut crc, mut rep, mut jump) = (0u64, 0u64, 0u64, 0u64);
    let mut sent = Vec::new();
    for k in 0..2000u64 {
        let t = k * 1000;
        let s = SensorSample {
            position_m: (k as f64 * 1e-3).sin() * 0.1,
            accel_mps2: 1.0,
        };
        plant.try_send(&tx.encode(&s).unwrap()).unwrap();
        sent.push(s);
        bus.advance_to(t);
        while let Some(f) = ecu.try_recv() {
            let r = rx.receive_frame(&f.frame, f.t_us);
            match r.check.verdict {
                Verdict::Ok if r.value.is_some() => {
                    ok += 1;
                    let v = r.value.unwrap();
                    // Accepted data is data that was sent (a delayed frame that is still in sequence is
                    // authentic and accepted: profile 1 has no timestamps; deadlines catch staleness).
                    let recent = &sent[sent.len().saturating_sub(4)..];
                    assert!(
                        recent
                            .iter()
                            .any(|x| (v.position_m - x.position_m).abs() <= 1e-6 + 1e-12),
                        "k {k}: {v:?} not among {recent:?}"
                    );
                }
                Verdict::Ok => {}
                Verdict::CrcError => crc += 1,
                Verdict::Repeated => rep += 1,
                Verdict::CounterJump { .. } => jump += 1,
                v => panic!("unexpected {v:?}"),
            }
            assert_eq!(r.value.is_some(), r.check.accepted);
        }
    }
    assert!(ok > 1000, "ok {ok}");
    assert_eq!(rx.checker().stats().accepted, ok);
    (crc, rep, jump, ecu.stats())
}

/// A shell generic over any transport, as the ECU and plant shells are.
async fn echo_once<T: CanTx + CanRx>(
    t: &mut T,
    deadline: std::time::Instant,
) -> Result<bool, RxError> {
    match t.recv_until(deadline).await? {
        Some(rx) => {
            let mut f = rx.frame;
            f.data_mut().iter_mut().for_each(|b| *b = b.wrapping_add(1));
            Ok(t.try_send(&f).is_ok())
        }
        None => Ok(false),
    }
}

#[tokio::test(start_paused = true)]
async fn generic_shell_on_the_realtime_bus() {
    let bus = InprocBus::new(BusConfig::realtime());
    let mut a = bus.endpoint("a");
    let mut b = bus.endpoint("b");
    let h = tokio::spawn(async move {
        let d = std::time::Instant::now() + std::time::Duration::from_millis(10);
        echo_once(&mut b, d).await.unwrap()
    });
    tokio::time::sleep(std::time::Duration::from_millis(1)).await;
    a.try_send(&CanFrame::new_standard(0x42, &[1, 2]).unwrap())
        .unwrap();
    assert!(h.await.unwrap());
    let d = std::time::Instant::now() + std::time::Duration::from_millis(10);
    let r = a.recv_until(d).await.unwrap().unwrap();
    assert_eq!(r.frame.data(), &[2, 3]);
    assert!(r.t_us >= 1000);
    // The same shell type-checks on SocketCAN.
    fn _compiles(
        t: &mut SocketCanTransport,
    ) -> impl std::future::Future<Output = Result<bool, RxError>> + Send + '_ {
        echo_once(t, std::time::Instant::now())
    }
}
