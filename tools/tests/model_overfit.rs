//! The REF model (edge preset) can fit a handful of samples: the training loop, the loss and
//! the refinement are wired together correctly.
//!
//! Stick-figure depth frames are drawn here (capsules between the ITOP joints in front of a
//! wall), so this test depends only on the model, not on the synthetic world.

use candle_core::{DType, Device, Tensor};
use candle_nn::{VarBuilder, VarMap};
use edge::image::Camera;
use edge::image::IntegralImage;
use edge::model::config::{Config, JOINTS};
use edge::model::input::Pose;
use edge::model::loss::{loss, LossConfig};
use edge::model::ref_net::RefNet;
use edge::model::refine::refine;
use tools::train::adam::{Adam, AdamParams};

fn pose(shift: [f32; 3], arm: f32) -> Pose {
    let base: Pose = [
        [0.0, 0.75, 3.0],
        [0.0, 0.5, 3.0],
        [-0.2, 0.48, 3.0],
        [0.2, 0.48, 3.0],
        [-0.28, 0.2, 3.0],
        [0.28, 0.2, 3.0],
        [-0.3, -0.05, 2.95],
        [0.3, -0.05, 2.95],
        [0.0, 0.2, 3.0],
        [-0.11, -0.1, 3.0],
        [0.11, -0.1, 3.0],
        [-0.12, -0.5, 3.0],
        [0.12, -0.5, 3.0],
        [-0.13, -0.9, 3.02],
        [0.13, -0.9, 3.02],
    ];
    let mut p = base;
    // Raise the right arm by `arm` metres.
    p[4][1] += arm * 0.5;
    p[6][1] += arm;
    for j in &mut p {
        for (a, s) in j.iter_mut().zip(shift) {
            *a += s;
        }
    }
    p
}

fn draw(p: &Pose) -> Vec<f32> {
    let (w, h) = (320usize, 240usize);
    let cam = Camera::ITOP;
    let mut d = vec![4.5f32; w * h];
    for (a, b) in protocol::BONES {
        let (pa, pb) = (p[a.index()], p[b.index()]);
        let (ua, va) = cam.project(pa);
        let (ub, vb) = cam.project(pb);
        let r = 0.06 * cam.fx / pa[2];
        for v in 0..h {
            for u in 0..w {
                let (x, y) = (u as f32 + 0.5, v as f32 + 0.5);
                let (dx, dy) = (ub - ua, vb - va);
                let len2 = (dx * dx + dy * dy).max(1e-6);
                let t = (((x - ua) * dx + (y - va) * dy) / len2).clamp(0.0, 1.0);
                let (cx, cy) = (ua + t * dx, va + t * dy);
                let dist = ((x - cx).powi(2) + (y - cy).powi(2)).sqrt();
                if dist < r {
                    let z = pa[2] + t * (pb[2] - pa[2]) - 0.06 * (1.0 - (dist / r).powi(2)).sqrt();
                    let px = &mut d[v * w + u];
                    *px = px.min(z);
                }
            }
        }
    }
    d
}

#[test]
fn the_edge_model_overfits_a_handful_of_samples() {
    let dev = Device::Cpu;
    let truths: Vec<Pose> = vec![
        pose([0.0, 0.0, 0.0], 0.0),
        pose([0.3, 0.05, 0.2], 0.5),
        pose([-0.25, -0.05, -0.3], 0.2),
        pose([0.1, 0.0, 0.5], 0.7),
    ];
    let frames: Vec<IntegralImage> = truths
        .iter()
        .map(|p| IntegralImage::new(&draw(p), 320, 240, Camera::ITOP).unwrap())
        .collect();
    let frame_refs: Vec<&IntegralImage> = frames.iter().collect();
    // Start from the mean pose moved to each person's torso, 10 cm off in depth.
    let mut mean = [[0f32; 3]; JOINTS];
    for p in &truths {
        for (m, j) in mean.iter_mut().zip(p) {
            for a in 0..3 {
                m[a] += (j[a] - p[8][a]) / truths.len() as f32;
            }
        }
    }
    let init: Vec<Pose> = truths
        .iter()
        .map(|p| {
            let mut q = mean;
            for j in &mut q {
                j[0] += p[8][0];
                j[1] += p[8][1];
                j[2] += p[8][2] + 0.1;
            }
            q
        })
        .collect();
    let gt = Tensor::from_vec(
        truths
            .iter()
            .flatten()
            .flatten()
            .copied()
            .collect::<Vec<f32>>(),
        (truths.len(), JOINTS, 3),
        &dev,
    )
    .unwrap();
    let visible = Tensor::ones((truths.len(), JOINTS), DType::F32, &dev).unwrap();

    // The edge preset with 5 iterations keeps the test short; the wiring is the same.
    let cfg = Config {
        iterations: 5,
        ..Config::edge()
    };
    let vars = VarMap::new();
    let net = RefNet::new(&cfg, VarBuilder::from_varmap(&vars, DType::F32, &dev)).unwrap();
    let mut opt = Adam::new(
        &vars,
        AdamParams {
            lr: 1e-3,
            ..Default::default()
        },
    )
    .unwrap();
    let lc = LossConfig {
        max_step: Some(0.3),
        ..Default::default()
    };
    let mean_error = |r: &edge::model::refine::Refinement| -> f32 {
        let last = r.poses.last().unwrap();
        let e = (last - &gt)
            .unwrap()
            .sqr()
            .unwrap()
            .sum(2)
            .unwrap()
            .sqrt()
            .unwrap();
        e.mean_all().unwrap().to_scalar::<f32>().unwrap()
    };
    let start = mean_error(&refine(&net, &frame_refs, &init, &dev).unwrap());
    let mut err = start;
    let mut steps = 0;
    let t0 = std::time::Instant::now();
    // "A few centimetres": 5 cm mean joint error, within 300 Adam steps.
    while steps < 300 && err > 0.05 {
        if steps == 150 {
            opt.set_learning_rate(1e-3);
        }
        let r = refine(&net, &frame_refs, &init, &dev).unwrap();
        let l = loss(&r, &gt, &visible, &lc).unwrap();
        opt.step(&l.total.backward().unwrap(), Some(10.0)).unwrap();
        steps += 1;
        if steps % 10 == 0 {
            err = mean_error(&refine(&net, &frame_refs, &init, &dev).unwrap());
            println!(
                "step {steps}: loss {:.4}, mean joint error {:.1} cm",
                l.total.to_scalar::<f32>().unwrap(),
                err * 100.0
            );
        }
    }
    println!(
        "mean joint error: {:.1} cm at the start, {:.1} cm after {steps} steps ({:.0} ms per step)",
        start * 100.0,
        err * 100.0,
        t0.elapsed().as_secs_f64() * 1000.0 / f64::from(steps.max(1))
    );
    assert!(
        start > 0.08,
        "the start should be far from the truth: {start}"
    );
    assert!(
        err < 0.05,
        "did not fit: {:.1} cm after {steps} steps",
        err * 100.0
    );
}
