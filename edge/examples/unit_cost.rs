//! The unit's path on a recording, stage by stage, each stage between two marker system calls
//! so that a QEMU plugin (`tools/qemu-insn`) counts its ARM instructions: `tools/arm-cost` runs
//! it under `qemu-aarch64 -cpu cortex-a72` and `-cpu cortex-a76`. It runs natively too (the
//! markers then get ENOSYS and do nothing).
//!
//! ```text
//! unit_cost RECORDING EMPTY_FRAMES REPS [MODEL...]
//! ```
//!
//! The first `EMPTY_FRAMES` frames of the recording are the empty room (the background is
//! learned from them, as a unit does at start-up); the rest are frames with people. Each stage
//! runs over `REPS` of those frames. Prints one line per stage, `stage <id> <reps> <name>`,
//! whose instructions lie between marks `<id>` and `1000 + <id>`.

use std::path::Path;
use std::process::ExitCode;

use edge::image::DepthImage;
use edge::model::estimator::Estimator;
use edge::people::background::BackgroundLearner;
use edge::people::{FinderConfig, PeopleFinder};
use edge::ps1080::params::FixedParams;
use edge::ps1080::unpack::{pack, Unpacker};
use edge::ps1080::{DepthConstants, DepthFormat, ShiftTable};
use edge::source::recording::RecordingReader;
use protocol::{Joints, Person, Sealer, Skeletons, UnitId, UnitKey, Uplink, VisibilityMask};

/// The marker system call of `tools/qemu-insn` (an unallocated number).
const MARKER: libc::c_long = 0xce11;

fn mark(id: u64) {
    // SAFETY: a system call with no pointer arguments; the kernel answers ENOSYS.
    unsafe {
        libc::syscall(MARKER, id as libc::c_long);
    }
}

/// Runs `f` as stage `id` (printed as `name`, `reps` repetitions).
fn stage(id: u64, name: &str, reps: usize, f: impl FnOnce()) {
    mark(id);
    f();
    mark(1000 + id);
    println!("stage {id} {reps} {name}");
}

fn main() -> ExitCode {
    match run() {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("unit_cost: {e}");
            ExitCode::FAILURE
        }
    }
}

fn run() -> Result<(), String> {
    let args: Vec<String> = std::env::args().collect();
    if args.len() < 4 {
        return Err("usage: unit_cost RECORDING EMPTY_FRAMES REPS [MODEL...]".into());
    }
    let empty: usize = args[2].parse().map_err(|e| format!("EMPTY_FRAMES: {e}"))?;
    let reps: usize = args[3].parse().map_err(|e| format!("REPS: {e}"))?;
    let mut reader = RecordingReader::open(Path::new(&args[1])).map_err(|e| e.to_string())?;
    let h = reader.header();
    let mut frames = Vec::new();
    while let Some(f) = reader.read_frame().map_err(|e| e.to_string())? {
        let metres: Vec<f32> = f.depth_mm.iter().map(|&d| f32::from(d) * 1e-3).collect();
        frames
            .push(DepthImage::new(metres, h.width, h.height, h.camera).map_err(|e| e.to_string())?);
    }
    if frames.len() <= empty {
        return Err(format!(
            "{} frames: none after the {empty} empty ones",
            frames.len()
        ));
    }
    let (background, people) = frames.split_at(empty);
    let people: Vec<&DepthImage> = people.iter().cycle().take(reps).collect();

    // Decode: one VGA 11-bit frame of shift codes in 1,920-byte packets, then to millimetres.
    let table = ShiftTable::new(DepthConstants::from_device(&FixedParams::typical(1), 1000));
    let codes: Vec<u16> = (0..640 * 480u32)
        .map(|i| (600 + i % 640 / 2 + i / 640) as u16)
        .collect();
    let bytes = pack(DepthFormat::Packed11, &codes);
    let mut shifts = Vec::with_capacity(codes.len());
    let mut mm = Vec::with_capacity(codes.len());
    let mut unpacker = Unpacker::new(DepthFormat::Packed11);
    stage(1, "unpack VGA 11-bit (1920-byte packets)", reps, || {
        for _ in 0..reps {
            shifts.clear();
            for chunk in bytes.chunks(1920) {
                unpacker.push(chunk, &mut shifts, codes.len());
            }
            unpacker.finish(codes.len() - shifts.len(), &mut shifts, codes.len());
        }
    });
    stage(2, "shift codes to millimetres (VGA)", reps, || {
        for _ in 0..reps {
            table.convert(&shifts, &mut mm);
        }
    });

    let mut learner = BackgroundLearner::new(h.width, h.height);
    for f in background {
        learner
            .add(f.metres(), h.width, h.height)
            .map_err(|e| e.to_string())?;
    }
    let finder = PeopleFinder::new(
        FinderConfig::ceiling(),
        learner.finish().map_err(|e| e.to_string())?,
    );
    // The first frame fits the floor plane once (start-up, not per frame): outside the count.
    finder.find(people[0]).map_err(|e| e.to_string())?;
    let mut centroids = Vec::new();
    let mut found = Ok(());
    stage(3, "people finding (QVGA)", reps, || {
        for f in &people {
            match finder.find(f) {
                Ok(r) => centroids.push(r.first().map_or([0.0, 0.0, 2.5], |r| r.centroid)),
                Err(e) => found = Err(e.to_string()),
            }
        }
    });
    found?;

    let mut id = 10;
    for path in &args[4..] {
        let mut est = Estimator::load(Path::new(path)).map_err(|e| format!("{path}: {e}"))?;
        // T = 10 as the paper runs it and 3 as the shipped units do; a model trained for fewer
        // iterations runs at most those (the estimator clamps), so each T is run once.
        let trained = est.meta().config.effective_iterations();
        let mut ts: Vec<usize> = [10, 3].iter().map(|&t| t.min(trained)).collect();
        ts.dedup();
        for t in ts {
            est.set_iterations(t);
            // Warm: first-call allocations outside the count.
            est.estimate(people[0], &centroids[..1])
                .map_err(|e| format!("{path}: {e}"))?;
            let name = format!(
                "pose model T = {t}, one person, {}",
                Path::new(path)
                    .file_name()
                    .map_or(path.as_str(), |n| n.to_str().unwrap_or(path))
            );
            let mut failed = Ok(());
            stage(id, &name, reps, || {
                for (f, c) in people.iter().zip(&centroids) {
                    if let Err(e) = est.estimate(f, &[*c]) {
                        failed = Err(e.to_string());
                    }
                }
            });
            failed?;
            id += 1;
        }
    }

    let key = UnitKey::from_hex(&"11".repeat(32)).ok_or("key")?;
    let mut sealer = Sealer::<Uplink>::new(key, UnitId(1), 1);
    stage(90, "encode + seal Skeletons", reps, || {
        for i in 0..reps {
            let mut people = heapless::Vec::new();
            let _ = people.push(Person {
                index: 0,
                joints: Joints::from_metres(&[[0.1, 0.2, 2.5]; 15]),
                visible: VisibilityMask::ALL,
                confidence: [200; 15],
                score: 255,
            });
            let msg = Uplink::Skeletons(Skeletons {
                capture_us: i as u64,
                latency_us: 0,
                people,
            });
            let _ = sealer.seal_to_vec(&msg);
        }
    });
    Ok(())
}
