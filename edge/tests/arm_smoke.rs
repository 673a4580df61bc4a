//! Inference smoke test that CI also runs on ARM under `qemu-aarch64` (Cortex-A72 = ARMv8.0,
//! where candle 0.11.1's quantised kernels died on `sdot`, and Cortex-A76): a deterministic
//! model (weights from a formula, no RNG) refines a fixed synthetic frame in f32, Q8_0 and Q4K,
//! and the joints must match the golden values computed on x86 (`tests/golden/arm_smoke.txt`,
//! rewritten with `UPDATE_GOLDEN=1`) within 0.5 mm for f32 and 2 mm for the quantised models
//! (the NEON and AVX kernels add in different orders). The unit's engine runs the same models
//! against the same values, and the sampler's lanes (NEON on ARM) against the generic f64 code.

use std::collections::HashMap;
use std::path::Path;

use candle_core::{DType, Device, Tensor};
use candle_nn::{VarBuilder, VarMap};
use edge::image::Camera;
use edge::image::IntegralImage;
use edge::model::config::{Config, JOINTS};
use edge::model::engine::Scratch;
use edge::model::input::Pose;
use edge::model::ref_net::RefNet;
use edge::model::refine::refine;
use edge::model::weights::{self, ModelMeta};
use edge::model::{gguf, gguf::Quant};

const GOLDEN: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/golden/arm_smoke.txt");

/// Every parameter from a formula of its name and index, scaled like a He initialisation.
fn deterministic_model(dir: &Path) -> std::path::PathBuf {
    let cfg = Config::edge();
    let vars = VarMap::new();
    RefNet::new(
        &cfg,
        VarBuilder::from_varmap(&vars, DType::F32, &Device::Cpu),
    )
    .unwrap();
    let mut tensors: HashMap<String, Tensor> = HashMap::new();
    for (name, var) in vars.data().lock().unwrap().iter() {
        let shape = var.shape().clone();
        let n = shape.elem_count();
        let fan_in = if shape.rank() > 1 {
            n / shape.dims()[0]
        } else {
            n
        };
        let seed = name
            .bytes()
            .fold(7u32, |h, b| h.wrapping_mul(31).wrapping_add(u32::from(b)));
        let scale = (2.0 / fan_in.max(1) as f32).sqrt();
        let v: Vec<f32> = (0..n)
            .map(|i| {
                let x = (i as f32 * 0.618_034 + seed as f32 * 1e-4).sin();
                x * scale * if name.starts_with("delta") { 0.5 } else { 1.0 }
            })
            .collect();
        tensors.insert(
            name.clone(),
            Tensor::from_vec(v, shape, &Device::Cpu).unwrap(),
        );
    }
    let base = dir.join("smoke");
    candle_core::safetensors::save(&tensors, base.with_extension("safetensors")).unwrap();
    let meta = ModelMeta {
        config: cfg,
        mean_pose: standing(),
        view: "top".into(),
        command: "edge/tests/arm_smoke.rs".into(),
    };
    std::fs::write(
        base.with_extension("json"),
        serde_json::to_string(&meta).unwrap(),
    )
    .unwrap();
    base
}

fn standing() -> Pose {
    let mut p = [[0f32; 3]; JOINTS];
    for (j, q) in p.iter_mut().enumerate() {
        *q = [
            0.03 * (j % 3) as f32 - 0.03,
            0.1 * (j as f32 / 3.0).sin(),
            -0.2 + 0.07 * j as f32,
        ];
    }
    p
}

/// A person-like blob 1.5 m below a ceiling sensor over a floor at 3 m.
fn frame() -> IntegralImage {
    let (w, h) = (320, 240);
    let mut d = vec![3.0f32; w * h];
    for v in 0..h {
        for u in 0..w {
            let (x, y) = (u as f32 - 165.0, v as f32 - 118.0);
            let r2 = x * x / 900.0 + y * y / 2500.0;
            if r2 < 1.0 {
                d[v * w + u] = 1.45 + 0.3 * r2;
            }
            if (u * 7 + v * 13) % 97 == 0 {
                d[v * w + u] = 0.0; // no-reading pixels
            }
        }
    }
    IntegralImage::new(&d, w, h, Camera::ITOP).unwrap()
}

fn run(path: &Path) -> Pose {
    let (meta, net) = weights::load_any(path, &Device::Cpu).unwrap();
    let f = frame();
    let mut init = meta.mean_pose;
    for j in &mut init {
        j[2] += 1.6;
    }
    let r = refine(&net, &[&f], &[init], &Device::Cpu).unwrap();
    let v: Vec<Vec<Vec<f32>>> = r.poses[r.poses.len() - 1].to_vec3().unwrap();
    let mut p = [[0f32; 3]; JOINTS];
    for (o, j) in p.iter_mut().zip(&v[0]) {
        o.copy_from_slice(j);
    }
    p
}

#[test]
fn inference_matches_the_x86_golden_values() {
    let dir = tempfile::tempdir().unwrap();
    let base = deterministic_model(dir.path());
    let mut results = vec![("f32", run(&base), 5e-4f32)];
    for (name, q) in [("q8_0", Quant::Q8_0), ("q4k", Quant::Q4K)] {
        let out = dir.path().join(format!("smoke-{name}.gguf"));
        gguf::quantize(&base, &out, q).unwrap();
        results.push((name, run(&out), 2e-3));
    }
    let text: String = results
        .iter()
        .map(|(name, p, _)| {
            let vals: Vec<String> = p.iter().flatten().map(|v| format!("{v:.6}")).collect();
            format!("{name} {}\n", vals.join(" "))
        })
        .collect();
    if std::env::var_os("UPDATE_GOLDEN").is_some() {
        std::fs::write(GOLDEN, &text).unwrap();
        return;
    }
    let golden = std::fs::read_to_string(GOLDEN).expect("golden file (UPDATE_GOLDEN=1 writes it)");
    let moved: f32 = (0..JOINTS)
        .map(|j| (results[0].1[j][2] - standing()[j][2] - 1.6).abs())
        .sum();
    assert!(
        moved > 1e-3,
        "the refinement must move the joints for the test to mean anything"
    );
    for ((name, pose, tol), line) in results.iter().zip(golden.lines()) {
        let mut it = line.split_whitespace();
        assert_eq!(it.next(), Some(*name));
        let want: Vec<f32> = it.map(|v| v.parse().unwrap()).collect();
        for (got, want) in pose.iter().flatten().zip(&want) {
            assert!((got - want).abs() <= *tol, "{name}: {got} vs golden {want}");
        }
    }
}

/// The unit's engine on the same models: the golden joints of the candle network, f32 within
/// 0.5 mm; quantised within 5 mm of candle's quantised products, which also round the
/// activations to 8 bits where the engine keeps them f32 (on this model, whose joints move
/// by metres, the engine's f32 is 0.0007 mm from the golden values, Q8_0 3.2 mm, Q4K 1.4 mm).
#[test]
fn the_engine_matches_the_x86_golden_values() {
    let dir = tempfile::tempdir().unwrap();
    let base = deterministic_model(dir.path());
    let mut paths = vec![("f32", base.clone())];
    for (name, q) in [("q8_0", Quant::Q8_0), ("q4k", Quant::Q4K)] {
        let out = dir.path().join(format!("smoke-{name}.gguf"));
        gguf::quantize(&base, &out, q).unwrap();
        paths.push((name, out));
    }
    let golden = std::fs::read_to_string(GOLDEN).expect("golden file (UPDATE_GOLDEN=1 writes it)");
    let f = frame();
    let mut scratch = Scratch::default();
    for ((name, path), line) in paths.iter().zip(golden.lines()) {
        let (meta, net) = weights::load_any(path, &Device::Cpu).unwrap();
        let engine = net.engine().unwrap();
        let mut init = meta.mean_pose;
        for j in &mut init {
            j[2] += 1.6;
        }
        // Twice in the same buffers (nothing may leak between frames), then as two people
        // (to rounding: the products' blocking depends on the batch).
        let r = engine.refine(&f, &[init], 10, &mut scratch).unwrap();
        let again = engine.refine(&f, &[init], 10, &mut scratch).unwrap();
        assert_eq!(
            r, again,
            "{name}: a second refinement in reused buffers differs"
        );
        let two = engine.refine(&f, &[init, init], 10, &mut scratch).unwrap();
        for person in &two {
            for (a, b) in person
                .joints
                .iter()
                .flatten()
                .zip(r[0].joints.iter().flatten())
            {
                assert!(
                    (a - b).abs() < 1e-5,
                    "{name}: a batch of two differs: {a} vs {b}"
                );
            }
        }
        let mut it = line.split_whitespace();
        assert_eq!(it.next(), Some(*name));
        let want: Vec<f32> = it.map(|v| v.parse().unwrap()).collect();
        let tol = if *name == "f32" { 5e-4 } else { 5e-3 };
        let worst = r[0]
            .joints
            .iter()
            .flatten()
            .zip(&want)
            .map(|(g, w)| (g - w).abs())
            .fold(0f32, f32::max);
        eprintln!("{name}: engine vs golden, worst {worst:.2e} m");
        assert!(
            worst <= tol,
            "{name}: engine {worst} m from the golden joints"
        );
        assert!(r[0].visibility.iter().all(|v| (0.0..=1.0).contains(v)));
    }
}

/// The sampler's lanes as this target runs them (NEON on aarch64, AVX2 or portable on x86-64)
/// against the generic f64 code, for transforms that keep the rays inside, take them partly
/// out of the volume and rotate them, on a volume of the glimpses' shape (8 x 24 x 24).
#[test]
fn the_sampler_lanes_agree_with_the_generic_sampler() {
    let (d, h, w) = (8usize, 24usize, 24usize);
    let vol: Vec<f32> = (0..d * h * w)
        .map(|i| ((i * 7919) % 1000) as f32 / 1000.0)
        .collect();
    let thetas: [[f32; 12]; 3] = [
        [1.0, 0., 0., 0., 0., 1., 0., 0., 0., 0., 1., 0.],
        [
            0.9, 0.2, -0.1, 0.05, -0.15, 1.1, 0.1, -0.2, 0.1, 0.05, 0.8, 0.1,
        ],
        [
            1.3, -0.4, 0.3, 0.6, 0.2, 0.7, -0.3, 0.4, -0.2, 0.3, 1.2, -0.5,
        ],
    ];
    let dev = Device::Cpu;
    for th in thetas {
        let v32 = Tensor::from_vec(vol.clone(), (1, d, h, w), &dev).unwrap();
        let t32 = Tensor::from_vec(th.to_vec(), (1, 3, 4), &dev).unwrap();
        let fast: Vec<f32> = edge::model::sampler::project(&v32, &t32)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap();
        let generic: Vec<f64> = edge::model::sampler::project(
            &v32.to_dtype(DType::F64).unwrap(),
            &t32.to_dtype(DType::F64).unwrap(),
        )
        .unwrap()
        .flatten_all()
        .unwrap()
        .to_vec1()
        .unwrap();
        let worst = fast
            .iter()
            .zip(&generic)
            .map(|(a, b)| (f64::from(*a) - b).abs())
            .fold(0f64, f64::max);
        assert!(
            worst < 1e-4,
            "theta {th:?}: {worst} from the generic sampler"
        );
        assert!(
            generic.iter().any(|&u| u > 0.5),
            "the rays must see the volume"
        );
    }
}
