//! Training from ITOP-format files (with augmentation and an exact resume) and the evaluation
//! driver, end to end on tiny synthetic sets: the dumped predictions rescore to the reported
//! table, and the table's rows follow the protocol.

use std::path::Path;

use edge::model::config::{Config, JOINTS};
use edge::model::loss::LossConfig;
use tools::dataset::generate::{write_set_files, SetSpec};
use tools::dataset::itop::{ItopReader, WriteOptions};
use tools::dataset::Split;
use tools::eval::metric::{joint_errors, joint_precision, PartScores};
use tools::eval::run::{evaluate, EvalArgs};
use tools::train::augment::Augment;
use tools::train::run::{train, TrainSettings};
use tools::world::camera::View;

fn tiny() -> Config {
    let mut c = Config::edge();
    c.glimpse.size = 8;
    c.depth_bins = 4;
    c.loc_channels = vec![4];
    c.cnn_stages = vec![(8, 1)];
    c.dense = vec![16];
    c.hidden = 16;
    c.iterations = 2;
    c
}

fn settings(dir: &Path, steps: u64) -> TrainSettings {
    TrainSettings {
        model: tiny(),
        view: "top".into(),
        batch: 2,
        steps,
        lr: 1e-3,
        lr_decay: 0.9,
        lr_decay_every: 1000,
        seed: 3,
        data_seed: 11,
        loss: LossConfig::default(),
        clip: 10.0,
        checkpoint_every: 2,
        command: "test".into(),
        data: Some(dir.to_path_buf()),
        augment: Augment::default(),
        loc_lr_scale: 1.0,
        init: None,
    }
}

#[test]
fn train_from_files_resume_and_evaluate() {
    let data = tempfile::tempdir().unwrap();
    for (split, frames, seed) in [(Split::Train, 24, 5), (Split::Test, 16, 6)] {
        let spec = SetSpec::new(View::Top, split, frames, seed);
        write_set_files(&spec, data.path(), WriteOptions::default(), &mut |_| {}).unwrap();
    }
    // Four steps at once, and two + two with a resume in between, end in the same weights.
    let a = tempfile::tempdir().unwrap();
    let b = tempfile::tempdir().unwrap();
    train(settings(data.path(), 4), a.path()).unwrap();
    train(settings(data.path(), 2), b.path()).unwrap();
    train(settings(data.path(), 4), b.path()).unwrap();
    let wa = std::fs::read(a.path().join("model.safetensors")).unwrap();
    let wb = std::fs::read(b.path().join("model.safetensors")).unwrap();
    assert_eq!(wa, wb, "a resumed run must continue exactly");
    // A resume with other settings is refused.
    let mut other = settings(data.path(), 6);
    other.augment = Augment::none();
    assert!(train(other, b.path()).is_err());

    let out = tempfile::tempdir().unwrap();
    let args = EvalArgs {
        weights: a.path().join("model"),
        data: data.path().to_path_buf(),
        view: "top".into(),
        split: "test".into(),
        out: out.path().to_path_buf(),
        batch: 5,
        limit: None,
        threshold: 0.1,
    };
    let report = evaluate(&args).unwrap();
    let reader = ItopReader::open_dir(data.path(), View::Top, Split::Test).unwrap();
    let truths: Vec<[[f32; 3]; JOINTS]> = reader
        .labels()
        .iter()
        .filter(|l| l.is_valid)
        .map(|l| l.real_world_coordinates)
        .collect();
    assert_eq!(report.frames, truths.len());
    assert_eq!(report.error_per_iteration.len(), 3);
    // Rescore the dump.
    let preds: ndarray::Array3<f32> =
        ndarray_npy::read_npy(out.path().join("predictions.npy")).unwrap();
    assert_eq!(preds.shape(), &[truths.len(), JOINTS, 3]);
    let errors: Vec<[f32; JOINTS]> = truths
        .iter()
        .enumerate()
        .map(|(i, t)| {
            let mut p = [[0f32; 3]; JOINTS];
            for (j, q) in p.iter_mut().enumerate() {
                for a in 0..3 {
                    q[a] = preds[[i, j, a]];
                }
            }
            joint_errors(&p, t)
        })
        .collect();
    let rescored = PartScores::from_joints(&joint_precision(&errors, 0.1));
    assert_eq!(rescored.rows.to_vec(), report.rows);
    // The visibility split of the per-iteration error recombines to the overall error.
    let detail: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.path().join("iterations.json")).unwrap())
            .unwrap();
    let (nv, no) = (
        detail["visible_joints"].as_f64().unwrap(),
        detail["occluded_joints"].as_f64().unwrap(),
    );
    assert_eq!(nv + no, (truths.len() * JOINTS) as f64);
    for (t, &e) in report.error_per_iteration.iter().enumerate() {
        let part = |k: &str| {
            let v = detail[k][t].as_f64();
            // An empty class is NaN, written as null.
            v.unwrap_or(0.0)
        };
        let mixed = (part("visible_error") * nv + part("occluded_error") * no) / (nv + no);
        assert!((mixed - e).abs() < 1e-5, "iteration {t}: {mixed} vs {e}");
    }
    assert_eq!(detail["visible_step"][0].as_f64(), Some(0.0));
    let ids = std::fs::read_to_string(out.path().join("predictions_ids.txt")).unwrap();
    assert_eq!(ids.lines().count(), truths.len());
    for f in [
        "results.md",
        "pckh.png",
        "error_vs_iteration.png",
        "precision_vs_threshold.png",
    ] {
        assert!(out.path().join(f).metadata().unwrap().len() > 100, "{f}");
    }
    // A missing model is an error naming the file.
    let mut bad = args.clone();
    bad.weights = data.path().join("nope");
    let e = format!("{:#}", evaluate(&bad).unwrap_err());
    assert!(e.contains("nope"), "{e}");
}
