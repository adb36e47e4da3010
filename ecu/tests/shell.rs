//! The tokio shell on the in-process bus in real time against the plant node: the ECU goes
//! ACTIVE, answers every sensor frame, and on shutdown sends a SAFE command (v = 0) and a
//! final EcuStatus. (SocketCAN runs are in the VM tier: the host kernel has no CAN.)
use can_protocol::{AppMessage, CanFrame, Command, EcuMode, EcuStatus};
use can_transport::{BusConfig, InprocBus};
use ecu::config::EcuConfig;
use ecu::node::EcuNode;
use embedded_can::Frame as _;
use plant_emulator::node::{PlantNode, PlantNodeConfig};
use plant_emulator::prelude::*;
use std::time::Duration;

#[tokio::test(flavor = "current_thread")]
async fn realtime_shell_runs_and_goes_safe_on_shutdown() {
    let bus = InprocBus::new(BusConfig::realtime());
    let mut ecu_ep = bus.endpoint("ecu");
    let mut plant_ep = bus.endpoint("plant");
    let mut monitor = bus.endpoint("monitor");
    let sim = QuarterCarSim::new(
        QuarterCarParams::car(),
        ActuatorConfig::paper_dead_zone().build().unwrap(),
        RoadSpec::from_name("bump-dip", 0)
            .unwrap()
            .build(None)
            .unwrap(),
        SensorConfig::default(),
        2.5e-4,
    )
    .unwrap();
    let mut plant = PlantNode::new(sim, PlantNodeConfig::default());
    let pbus = bus.clone();
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let pstop = stop.clone();
    let plant_task = tokio::spawn(async move {
        use can_transport::CanTx;
        let mut iv = tokio::time::interval(Duration::from_millis(1));
        while !pstop.load(std::sync::atomic::Ordering::Relaxed) {
            iv.tick().await;
            while let Some(rx) = plant_ep.try_recv() {
                plant.on_frame(&rx);
            }
            let now = pbus.now_us();
            for f in plant.cycle(now).iter() {
                let _ = plant_ep.try_send(f);
            }
        }
        plant
    });
    let mut node = EcuNode::new(&EcuConfig::car());
    let ebus = bus.clone();
    let rep = ecu::shell::run_realtime(
        &mut node,
        &mut ecu_ep,
        move || ebus.now_us(),
        1000,
        tokio::time::sleep(Duration::from_millis(300)),
    )
    .await
    .unwrap();
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    let _plant = plant_task.await.unwrap();
    println!("{rep:?}");
    assert!(node.counters().good_frames > 100, "{:?}", node.counters());
    assert!(rep.frames_out > 100);
    let mut frames: Vec<CanFrame> = Vec::new();
    while let Some(rx) = monitor.try_recv() {
        frames.push(rx.frame);
    }
    let cmds: Vec<Command> = frames
        .iter()
        .filter(|f| f.raw_id() == Command::SPEC.id)
        .filter_map(|f| Command::decode_unchecked(f.data()))
        .collect();
    assert!(
        cmds.iter().any(|c| c.mode == EcuMode::Active),
        "went ACTIVE"
    );
    let last = cmds.last().unwrap();
    assert_eq!((last.mode, last.v), (EcuMode::Safe, 0.0));
    let st = frames
        .iter()
        .rev()
        .filter(|f| f.raw_id() == EcuStatus::SPEC.id)
        .filter_map(|f| EcuStatus::decode_unchecked(f.data()))
        .next()
        .unwrap();
    assert_eq!(st.state, EcuMode::Safe);
}

/// Lockstep shell: the node's clock is one period per sensor frame, so a sensor stream that
/// arrives with 8 ms wall-clock gaps (longer than T_safe) keeps the ECU ACTIVE and every
/// frame answered, as against a lockstep plant on a slow host; the real-time shell would go
/// SAFE on the same stream (checked below on a second node).
#[tokio::test(flavor = "current_thread")]
async fn lockstep_shell_runs_on_the_frames_clock_not_the_wall_clock() {
    use can_protocol::{Sender, SensorSample};
    use can_transport::CanTx;
    let bus = InprocBus::new(BusConfig::realtime());
    let mut ecu_ep = bus.endpoint("ecu");
    let mut plant_ep = bus.endpoint("plant");
    let (done_tx, done_rx) = tokio::sync::oneshot::channel::<()>();
    const N: u32 = 40;
    let plant = tokio::spawn(async move {
        let mut tx = Sender::<SensorSample>::new();
        let mut cmds = Vec::new();
        for k in 0..N {
            let f = tx
                .encode(&SensorSample {
                    position_m: 1e-3 * f64::from(k % 5),
                    accel_mps2: 0.0,
                })
                .unwrap();
            plant_ep.try_send(&f).unwrap();
            tokio::time::sleep(Duration::from_millis(8)).await;
            while let Some(rx) = plant_ep.try_recv() {
                if let Some(c) = Command::decode_unchecked(rx.frame.data())
                    .filter(|_| rx.frame.raw_id() == Command::SPEC.id)
                {
                    cmds.push(c);
                }
            }
        }
        let _ = done_tx.send(());
        cmds
    });
    // A stream that ignores the command (the plausibility monitor's business: tests/safety.rs).
    let mut quiet = EcuConfig::car();
    quiet.monitor.plausibility = false;
    let mut node = EcuNode::new(&quiet);
    let rep = ecu::shell::run_lockstep(&mut node, &mut ecu_ep, 1000, async {
        let _ = done_rx.await;
    })
    .await
    .unwrap();
    let cmds = plant.await.unwrap();
    assert_eq!(rep.frames_in, u64::from(N));
    assert_eq!(node.counters().good_frames, u64::from(N));
    let init = EcuConfig::car().supervisor.init_good_frames as usize;
    assert_eq!(
        cmds.len(),
        N as usize,
        "one command per sensor frame, no held ones"
    );
    assert!(
        cmds[init..].iter().all(|c| c.mode == EcuMode::Active),
        "{cmds:?}"
    );
    for (k, c) in cmds.iter().enumerate() {
        assert_eq!(usize::from(c.sensor_counter_echo), k % 16);
    }
    // The same stream judged on the wall clock: 8 ms between frames is past T_safe.
    let mut wall = EcuNode::new(&EcuConfig::car());
    let mut tx = Sender::<SensorSample>::new();
    for k in 0..N {
        let f = tx
            .encode(&SensorSample {
                position_m: 0.0,
                accel_mps2: 0.0,
            })
            .unwrap();
        let t = u64::from(k) * 8000;
        wall.on_frame(&can_protocol::RxFrame { frame: f, t_us: t });
        wall.on_tick(t + 7000);
    }
    assert_ne!(wall.mode(), EcuMode::Active);
}
