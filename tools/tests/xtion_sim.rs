//! The unit's PS1080 driver against the loopback Xtion: the open sequence, depth round trips in
//! every encoding, the synthetic world, control-protocol faults, link faults, and disconnect /
//! re-plug.

use std::time::{Duration, Instant};

use edge::ps1080::control::ControlError;
use edge::ps1080::params::{FirmwareVersion, Param};
use edge::ps1080::{
    DepthConstants, DepthFormat, NackCode, Opcode, Resolution, ShiftTable, Xtion, XtionConfig,
    XtionError,
};
use edge::source::{DepthFrame, DepthSource, SourceError};
use tools::world::camera::View;
use tools::world::sensor::SensorParams;
use tools::xtion_sim::{ControlFault, FaultConfig, SimConfig, WorldScene, XtionSim};

/// Frame `index` of the test scene: a ramp from 0.6 m to 4.5 m that moves with the index, with
/// holes, one pixel too near and one too far for the sensor.
fn ramp(index: u64, w: usize, h: usize) -> Vec<f32> {
    let n = w * h;
    (0..n)
        .map(|i| match i {
            1 => 0.2,
            2 => 12.0,
            i if i % 17 == 0 => 0.0,
            i => 0.6 + 3.9 * (((i as u64 * 7919 + index * 104_729) % n as u64) as f32 / n as f32),
        })
        .collect()
}

fn open(sim: &XtionSim, cfg: XtionConfig) -> Xtion<tools::xtion_sim::SimConnector> {
    Xtion::open(sim.connector(), cfg).expect("the driver opens the simulator")
}

fn table(sim: &XtionSim, psf: u8) -> ShiftTable {
    let c = sim.config();
    ShiftTable::new(
        DepthConstants::from_device(&c.fixed, c.const_shift).with_pixel_size_factor(psf),
    )
}

/// The frame index the simulator rendered, from the device timestamp (first tick 0).
fn index_of(f: &DepthFrame, fps: u16) -> u64 {
    (f.device_time_us as f64 * f64::from(fps) / 1e6).round() as u64
}

/// Checks a driver frame against the scene: every pixel within one quantisation step of the
/// rendered depth, no reading where the scene has none or the sensor cannot measure, and the
/// padding empty.
fn check_ramp(f: &DepthFrame, t: &ShiftTable, fps: u16, pad: (usize, usize)) {
    let want = ramp(index_of(f, fps), f.width, f.height);
    let (lo, hi) = t.valid_codes().expect("a valid table");
    let (min_mm, max_mm) = (f64::from(t.mm(lo)), f64::from(t.mm(hi)));
    let n = want.len();
    assert_eq!(f.depth_mm.len(), n);
    for (i, (&z, &mm)) in want.iter().zip(&f.depth_mm).enumerate() {
        let z_mm = f64::from(z) * 1000.0;
        if i < pad.0 || i >= n - pad.1 || z_mm < min_mm || z_mm > max_mm {
            assert_eq!(mm, 0, "pixel {i}: scene {z} m");
            continue;
        }
        let step = t.step_at_mm(z_mm);
        assert!(
            (f64::from(mm) - z_mm).abs() <= step + 1.0,
            "pixel {i}: {mm} mm for {z_mm:.1} mm (step {step})"
        );
    }
}

#[test]
fn open_reads_the_device_and_sends_the_stream_sequence() {
    let sim = XtionSim::new(SimConfig::fast(), ramp);
    let mut x = open(&sim, XtionConfig::fast());
    let info = x.info().expect("open").clone();
    assert_eq!(info.version.firmware, FirmwareVersion::new(5, 8, 22));
    assert_eq!(info.const_shift, 200);
    assert_eq!(info.serial, "1409130018");
    assert_eq!(info.fixed.reference_distance(), 120.0);
    assert_eq!(info.fixed.reference_pixel_size(), 0.1052);
    assert_eq!(info.fixed.dcmos_emitter_distance(), 7.5);
    assert_eq!((info.alt_setting, info.depth_endpoint), (0, 0x81));
    assert_eq!(info.ticks_per_us, 60.0);
    let k = x.camera().expect("open");
    assert!((k.fx - 285.171).abs() < 1e-3);
    // The soft reset went out (and was not answered), and the stream settings in order.
    assert!(sim.request_log().contains(&Opcode::SET_MODE));
    assert_eq!(
        sim.set_param_log(),
        [(6, 0), (18, 3), (19, 0), (20, 30), (24, 1), (22, 1), (6, 2)]
    );
    assert!(sim.is_streaming());
    let f = x.next_frame().expect("a frame");
    assert_eq!((f.width, f.height, f.frame_number), (320, 240, 0));
    x.close();
    assert!(!sim.is_streaming());
    assert_eq!(sim.set_param_log().last(), Some(&(6, 0)));
    assert_eq!(sim.register(Param::Stream1Mode.id()), Some(0));
}

#[test]
fn depth_round_trips_in_every_encoding() {
    for (format, resolution, fps, pad) in [
        (DepthFormat::Packed11, Resolution::Qvga, 30, (0, 0)),
        (DepthFormat::Packed12, Resolution::Qvga, 30, (0, 0)),
        (DepthFormat::Uncompressed16, Resolution::Qvga, 30, (0, 0)),
        (DepthFormat::Packed11, Resolution::Qvga, 30, (1001, 333)),
        (DepthFormat::Packed11, Resolution::Qvga, 60, (0, 0)),
        (DepthFormat::Packed11, Resolution::Vga, 30, (640, 5)),
        (DepthFormat::Packed12, Resolution::Qqvga, 30, (0, 0)),
    ] {
        let sim = XtionSim::new(
            SimConfig {
                padding: (pad.0 as u16, pad.1 as u16),
                packet_payload: 1000,
                ..SimConfig::fast()
            },
            ramp,
        );
        let mut x = open(
            &sim,
            XtionConfig {
                format,
                resolution,
                fps,
                ..XtionConfig::fast()
            },
        );
        let t = table(&sim, if fps == 60 { 2 } else { 1 });
        for want in 0..3u64 {
            let f = x.next_frame().expect("a frame");
            assert_eq!((f.width, f.height), resolution.size());
            assert_eq!(f.frame_number, want);
            assert_eq!(index_of(&f, fps), want);
            check_ramp(&f, &t, fps, pad);
        }
        let s = x.stats().reader.stream;
        assert_eq!((s.dropped(), s.lost_packets), (0, 0), "{format:?}");
        assert_eq!(
            sim.set_param_log()[1..6],
            [
                (18, format.wire()),
                (19, resolution.wire()),
                (20, fps),
                (24, u16::from(resolution == Resolution::Qvga && fps != 60)),
                (22, 1)
            ]
        );
    }
}

#[test]
fn the_synthetic_world_arrives_unchanged() {
    let cfg = SimConfig::fast();
    let world = |seed| {
        WorldScene::new(
            View::Top,
            SensorParams::default(),
            seed,
            30.0,
            &cfg.fixed,
            cfg.const_shift,
        )
    };
    let sim = XtionSim::new(cfg.clone(), world(7));
    let mut x = open(&sim, XtionConfig::fast());
    let mut reference = world(7);
    for _ in 0..2 {
        let f = x.next_frame().expect("a frame");
        let want = tools::xtion_sim::DepthScene::depth(&mut reference, index_of(&f, 30), 320, 240);
        // The sensor model quantises through the same table, so its depths are table entries
        // and come back to the millimetre.
        let mut readings = 0;
        for (i, (&z, &mm)) in want.iter().zip(&f.depth_mm).enumerate() {
            assert_eq!(i32::from(mm), (z * 1000.0).round() as i32, "pixel {i}");
            readings += usize::from(mm > 0);
        }
        assert!(
            readings > 320 * 240 / 2,
            "a ceiling view is mostly floor: {readings}"
        );
    }
}

#[test]
fn timestamps_unwrap_across_the_32_bit_counter() {
    // 60 ticks per microsecond: the counter wraps about every 71.6 s; start 3 frames before.
    let sim = XtionSim::new(
        SimConfig {
            first_tick: u32::MAX - 5_000_000,
            ..SimConfig::fast()
        },
        ramp,
    );
    let mut x = open(&sim, XtionConfig::fast());
    let t: Vec<u64> = (0..6)
        .map(|_| x.next_frame().expect("frame").device_time_us)
        .collect();
    for w in t.windows(2) {
        assert!((w[1] - w[0]).abs_diff(33_333) <= 1, "{t:?}");
    }
}

#[test]
fn realtime_pacing_holds_the_frame_rate() {
    let sim = XtionSim::new(SimConfig::default(), ramp);
    let mut x = open(&sim, XtionConfig::fast());
    let first = x.next_frame().expect("frame").received;
    let mut last = first;
    for _ in 0..6 {
        last = x.next_frame().expect("frame").received;
    }
    // 6 frame periods at 30 fps = 200 ms.
    let dt = last - first;
    assert!(dt >= Duration::from_millis(180), "{dt:?}");
    assert!(dt < Duration::from_secs(1), "{dt:?}");
}

#[test]
fn a_stepped_device_makes_one_frame_per_credit() {
    let sim = XtionSim::new(SimConfig::fast(), ramp);
    sim.allow_frames(0);
    let mut cfg = XtionConfig::fast();
    cfg.frame_timeout = Duration::from_millis(150);
    let mut x = open(&sim, cfg);
    // No credit, no frame, however long the reader reads.
    assert!(matches!(
        x.next_frame(),
        Err(edge::source::SourceError::Timeout { .. })
    ));
    assert_eq!(sim.stats().frames, 0);
    sim.allow_frames(2);
    let a = x.next_frame().expect("first frame");
    let b = x.next_frame().expect("second frame");
    assert_eq!(b.frame_number, a.frame_number + 1);
    assert!(x.next_frame().is_err(), "a third frame without credit");
    assert_eq!(sim.stats().frames, 2);
    // Free running again: frames flow.
    sim.free_run();
    assert!(x.next_frame().is_ok());
}

fn fails_to_open(cfg: SimConfig, xcfg: XtionConfig) -> (XtionError, XtionSim) {
    let sim = XtionSim::new(cfg, ramp);
    match Xtion::open(sim.connector(), xcfg) {
        Ok(_) => panic!("opened"),
        Err(e) => (e, sim),
    }
}

fn with_faults(control: Vec<ControlFault>) -> SimConfig {
    SimConfig {
        faults: FaultConfig {
            control,
            ..FaultConfig::default()
        },
        ..SimConfig::fast()
    }
}

#[test]
fn nacks_are_typed_and_retried_as_the_firmware_expects() {
    // NACK 5 to the resolution: one attempt, an error naming the opcode, the code and the step.
    let (e, sim) = fails_to_open(
        with_faults(vec![ControlFault::Nack {
            opcode: Opcode::SET_PARAM,
            code: NackCode::BAD_PARAMS,
            times: 1,
        }]),
        XtionConfig::fast(),
    );
    assert_eq!(
        e,
        XtionError::Control {
            step: "setting the depth stream mode",
            source: ControlError::Nack {
                opcode: Opcode::SET_PARAM,
                code: NackCode::BAD_PARAMS
            }
        }
    );
    assert_eq!(
        e.to_string(),
        "setting the depth stream mode: device answered SET_PARAM (3) with NACK 5 (bad params)"
    );
    let sets = sim
        .request_log()
        .iter()
        .filter(|&&o| o == Opcode::SET_PARAM)
        .count();
    assert_eq!(sets, 1);

    // NACK 13 (not ready) twice is waited out; three times is an error.
    let sim = XtionSim::new(
        with_faults(vec![ControlFault::Nack {
            opcode: Opcode::GET_FIXED_PARAMS,
            code: NackCode::NOT_READY,
            times: 2,
        }]),
        ramp,
    );
    let x = open(&sim, XtionConfig::fast());
    assert!(x.stats().control.command_retries >= 2);
    let (e, _) = fails_to_open(
        with_faults(vec![ControlFault::Nack {
            opcode: Opcode::GET_FIXED_PARAMS,
            code: NackCode::NOT_READY,
            times: 3,
        }]),
        XtionConfig::fast(),
    );
    assert!(
        matches!(&e, XtionError::Control { step: "reading the fixed parameters", source: ControlError::Nack { code, .. } } if *code == NackCode::NOT_READY),
        "{e}"
    );

    // A refused SET_PARAM other than NACK 2 / 5 is repeated: 4 refusals, then it works.
    let sim = XtionSim::new(
        with_faults(vec![ControlFault::Nack {
            opcode: Opcode::SET_PARAM,
            code: NackCode::UNKNOWN,
            times: 4,
        }]),
        ramp,
    );
    let mut x = open(&sim, XtionConfig::fast());
    x.next_frame().expect("streams");

    // The firmware itself refuses a mode it cannot stream.
    let (e, _) = fails_to_open(
        SimConfig::fast(),
        XtionConfig {
            resolution: Resolution::Vga,
            fps: 60,
            ..XtionConfig::fast()
        },
    );
    assert!(
        matches!(e, XtionError::UnsupportedMode { fps: 60, .. }),
        "{e}"
    );
}

#[test]
fn silent_stale_and_wrong_replies() {
    // One lost GET_VERSION reply is retried; two are a timeout.
    let sim = XtionSim::new(
        with_faults(vec![ControlFault::Silent {
            opcode: Opcode::GET_VERSION,
            times: 1,
        }]),
        ramp,
    );
    open(&sim, XtionConfig::fast());
    let t0 = Instant::now();
    let (e, _) = fails_to_open(
        with_faults(vec![ControlFault::Silent {
            opcode: Opcode::GET_VERSION,
            times: 2,
        }]),
        XtionConfig::fast(),
    );
    assert!(
        matches!(&e, XtionError::Control { source: ControlError::Timeout { opcode, .. }, .. } if *opcode == Opcode::GET_VERSION),
        "{e}"
    );
    assert!(t0.elapsed() < Duration::from_secs(3));

    // A stale reply before the real one is skipped.
    let sim = XtionSim::new(
        with_faults(vec![ControlFault::StaleReply {
            opcode: Opcode::ALGORITHM_PARAMS,
            times: 1,
            then_answer: true,
        }]),
        ramp,
    );
    let x = open(&sim, XtionConfig::fast());
    assert_eq!(x.stats().control.stale_replies, 1);
    assert_eq!(x.info().expect("open").const_shift, 200);

    // Only stale replies: the error says which id was expected and which came.
    let (e, _) = fails_to_open(
        with_faults(vec![ControlFault::StaleReply {
            opcode: Opcode::GET_FIXED_PARAMS,
            times: 1,
            then_answer: false,
        }]),
        XtionConfig::fast(),
    );
    match e {
        XtionError::Control {
            source: ControlError::ReplyIdMismatch { expected, got, .. },
            ..
        } => assert_eq!(got, expected.wrapping_sub(1)),
        e => panic!("{e}"),
    }

    let (e, _) = fails_to_open(
        with_faults(vec![ControlFault::WrongOpcode {
            opcode: Opcode::GET_VERSION,
            times: 1,
        }]),
        XtionConfig::fast(),
    );
    assert!(
        matches!(
            &e,
            XtionError::Control {
                source: ControlError::OpcodeMismatch { got: Opcode(1), .. },
                ..
            }
        ),
        "{e}"
    );
}

#[test]
fn firmware_versions() {
    for (major, minor, build) in [(4, 2, 1), (6, 0, 3), (3, 1, 0)] {
        let (e, _) = fails_to_open(
            SimConfig {
                firmware: FirmwareVersion::new(major, minor, build),
                ..SimConfig::fast()
            },
            XtionConfig::fast(),
        );
        assert_eq!(
            e,
            XtionError::UnsupportedFirmware {
                version: FirmwareVersion::new(major, minor, build),
                chip: 0x0021_2020
            }
        );
        assert!(e.to_string().contains(&format!("{major}.{minor}.{build}")));
    }
    // Older 5.x: bulk is alternate setting 1 below 5.5, depth on 0x82 below 5.2, no serial
    // command below 5.4 (the fixed parameters' serial instead), fixed parameters in pieces.
    for (fw, alt, ep, serial) in [
        (FirmwareVersion::new(5, 3, 26), 1, 0x81, "42"),
        (FirmwareVersion::new(5, 1, 6), 1, 0x82, "42"),
        (FirmwareVersion::new(5, 6, 9), 0, 0x81, "1409130018"),
    ] {
        let sim = XtionSim::new(
            SimConfig {
                firmware: fw,
                fixed: edge::ps1080::FixedParams::typical(42),
                fixed_params_chunk: 40,
                ..SimConfig::fast()
            },
            ramp,
        );
        let mut x = open(&sim, XtionConfig::fast());
        let info = x.info().expect("open").clone();
        assert_eq!((info.alt_setting, info.depth_endpoint), (alt, ep), "{fw}");
        assert_eq!(info.serial, serial);
        assert_eq!(info.fixed, edge::ps1080::FixedParams::typical(42));
        check_ramp(&x.next_frame().expect("frame"), &table(&sim, 1), 30, (0, 0));
    }
}

fn link_faults(f: FaultConfig) -> XtionSim {
    XtionSim::new(
        SimConfig {
            faults: f,
            packet_payload: 1500,
            ..SimConfig::fast()
        },
        ramp,
    )
}

#[test]
fn lost_packets_drop_and_count_frames() {
    let sim = link_faults(FaultConfig {
        seed: 3,
        lost_packets: 0.01,
        ..FaultConfig::default()
    });
    let mut x = open(&sim, XtionConfig::fast());
    let t = table(&sim, 1);
    let mut last = None;
    let mut gaps = 0;
    for _ in 0..40 {
        let f = x.next_frame().expect("frame");
        check_ramp(&f, &t, 30, (0, 0));
        if let Some(l) = last {
            gaps += f.frame_number - l - 1;
        }
        last = Some(f.frame_number);
    }
    let s = x.stats().reader.stream;
    assert!(s.dropped_gap > 0, "{s:?}");
    // Every frame missing from the numbering was dropped (the reader may have dropped more
    // after the last frame read here).
    assert!(gaps > 0 && gaps <= s.dropped(), "{gaps} {s:?}");
    assert!(s.lost_packets <= sim.stats().lost_packets);
    assert!(s.lost_packets > 0);
}

#[test]
fn garbage_stalls_and_odd_transfers_do_not_lose_frames() {
    let sim = link_faults(FaultConfig {
        seed: 11,
        garbage: 0.3,
        stalls: 0.2,
        split_transfers: true,
        ..FaultConfig::default()
    });
    let mut x = open(&sim, XtionConfig::fast());
    let t = table(&sim, 1);
    for want in 0..8 {
        let f = x.next_frame().expect("frame");
        assert_eq!(f.frame_number, want);
        check_ramp(&f, &t, 30, (0, 0));
    }
    let st = x.stats().reader;
    assert_eq!(st.stream.dropped(), 0, "{st:?}");
    assert!(st.bulk_timeouts > 0);
    assert!(st.stream.splitter.skipped_bytes > 0);
    assert!(sim.stats().stalls > 0 && sim.stats().garbage_bytes > 0);
}

#[test]
fn corrupted_bytes_never_break_the_stream() {
    let sim = link_faults(FaultConfig {
        seed: 5,
        corrupt_packets: 0.05,
        garbage: 0.05,
        ..FaultConfig::default()
    });
    let mut x = open(&sim, XtionConfig::fast());
    let t = table(&sim, 1);
    let mut wrong = 0;
    for _ in 0..30 {
        let f = x.next_frame().expect("frames keep coming");
        let want = ramp(index_of(&f, 30), f.width, f.height);
        let ok = want.iter().zip(&f.depth_mm).all(|(&z, &mm)| {
            let z_mm = f64::from(z) * 1000.0;
            mm == 0 || (f64::from(mm) - z_mm).abs() <= t.step_at_mm(z_mm) + 1.0
        });
        wrong += usize::from(!ok);
    }
    let s = x.stats().reader.stream;
    // A flipped byte in a header costs the frame; one in the pixels may spoil pixels of a
    // frame that still arrives. Never more spoilt frames than corrupted packets.
    assert!(wrong as u64 <= sim.stats().corrupted_packets, "{wrong}");
    assert!(
        s.dropped() + s.splitter.bad_headers + wrong as u64 > 0,
        "{s:?}"
    );
}

#[test]
fn disconnect_then_reopen() {
    let sim = link_faults(FaultConfig {
        disconnect_after_frames: Some(4),
        ..FaultConfig::default()
    });
    let mut x = open(&sim, XtionConfig::fast());
    let mut frames = 0;
    let err = loop {
        match x.next_frame() {
            Ok(_) => frames += 1,
            Err(e) => break e,
        }
    };
    assert!(matches!(err, SourceError::Disconnected), "{err}");
    assert_eq!(frames, 4);
    assert!(!x.is_open());
    assert!(matches!(x.next_frame(), Err(SourceError::Disconnected)));
    // Still unplugged: re-opening fails the same way.
    assert!(matches!(x.reopen(), Err(SourceError::Disconnected)));
    sim.replug();
    x.reopen().expect("re-open after re-plug");
    let f = x.next_frame().expect("frames again");
    assert_eq!(f.frame_number, 0);
    check_ramp(&f, &table(&sim, 1), 30, (0, 0));
    let s = x.stats();
    assert_eq!((s.sessions, s.disconnects), (2, 1));
    // The re-plugged device was configured from scratch.
    assert_eq!(sim.set_param_log().last(), Some(&(6, 2)));

    // Pulling the cable by hand mid-stream.
    sim.unplug();
    let err = loop {
        match x.next_frame() {
            Ok(_) => {}
            Err(e) => break e,
        }
    };
    assert!(matches!(err, SourceError::Disconnected), "{err}");
    sim.replug();
    x.reopen().expect("re-open");
    x.next_frame().expect("frames again");
}

#[test]
fn a_full_queue_drops_new_frames() {
    let sim = XtionSim::new(SimConfig::fast(), ramp);
    let mut x = open(
        &sim,
        XtionConfig {
            queue_len: 1,
            ..XtionConfig::fast()
        },
    );
    std::thread::sleep(Duration::from_millis(200));
    assert!(x.stats().reader.queue_overflows > 0);
    // The queued frame is the oldest; the numbering then shows what was dropped.
    let a = x.next_frame().expect("frame");
    let b = x.next_frame().expect("frame");
    assert_eq!(a.frame_number, 0);
    assert!(b.frame_number > 1);
}

#[test]
fn no_frames_is_a_timeout_not_a_disconnect() {
    let sim = link_faults(FaultConfig {
        stalls: 1.0,
        ..FaultConfig::default()
    });
    let mut x = open(
        &sim,
        XtionConfig {
            frame_timeout: Duration::from_millis(100),
            ..XtionConfig::fast()
        },
    );
    assert!(matches!(
        x.next_frame(),
        Err(SourceError::Timeout { waited }) if waited == Duration::from_millis(100)
    ));
    assert!(x.is_open());
    sim.set_faults(FaultConfig::default());
    x.next_frame().expect("the stream recovers");
}

#[test]
fn closing_never_hangs() {
    // The device disconnects while the queue is full and nobody reads: closing still returns.
    let sim = link_faults(FaultConfig {
        disconnect_after_frames: Some(3),
        ..FaultConfig::default()
    });
    let x = open(
        &sim,
        XtionConfig {
            queue_len: 1,
            ..XtionConfig::fast()
        },
    );
    std::thread::sleep(Duration::from_millis(150));
    assert!(!sim.is_plugged());
    let t0 = Instant::now();
    drop(x);
    assert!(t0.elapsed() < Duration::from_secs(1), "{:?}", t0.elapsed());

    // A device that stops answering: the stream-off command gets one attempt (0.5 s with these
    // timings), not the SET_PARAM retry rule's five.
    let sim = XtionSim::new(SimConfig::fast(), ramp);
    let mut x = open(&sim, XtionConfig::fast());
    x.next_frame().expect("frame");
    sim.set_faults(FaultConfig {
        control: vec![ControlFault::Silent {
            opcode: Opcode::SET_PARAM,
            times: u32::MAX,
        }],
        ..FaultConfig::default()
    });
    let t0 = Instant::now();
    x.close();
    assert!(t0.elapsed() < Duration::from_secs(2), "{:?}", t0.elapsed());
    assert!(!x.is_open());
}

#[test]
fn a_renderer_slower_than_the_frame_rate_loses_frames_as_a_real_device_would() {
    // Real-time pacing: the device captures on its own clock. When making a frame takes 100 ms
    // (three frame periods; the demo's renderer on a loaded machine), the frames due meanwhile
    // are lost and the next one is the frame due now, stamped with its own capture time, so the
    // scene stays at the capture time instead of falling further behind with every frame.
    let slow = |i: u64, w: usize, h: usize| {
        std::thread::sleep(std::time::Duration::from_millis(100));
        ramp(i, w, h)
    };
    let sim = XtionSim::new(SimConfig::default(), slow);
    let mut x = open(&sim, XtionConfig::default());
    let times: Vec<u64> = (0..4)
        .map(|_| x.next_frame().expect("a frame").device_time_us)
        .collect();
    for pair in times.windows(2) {
        let gap = pair[1] - pair[0];
        assert!(
            gap >= 66_000,
            "consecutive frames {gap} us apart: {times:?}"
        );
    }
    assert!(sim.stats().overrun_frames >= 4, "{:?}", sim.stats());
    x.close();
}
