//! Debug aid (`cargo run --release -p tools --example glimpse_dump [INDEX]`): writes the 15
//! glimpses (relative depth) and U maps of one training sample at its placed mean pose and at
//! the ground truth, as one PNG grid (`/tmp/glimpses.png`).
use candle_core::Device;
use candle_nn::VarMap;
use edge::model::config::{Config, JOINTS};
use edge::model::input::glimpse_inputs;
use edge::model::ref_net::RefNet;
use edge::model::refine::place_mean_pose;
use tools::train::init::seeded_var_builder;
use tools::train::sample::{mean_pose, WorldStream};
use tools::world::camera::View;
use tools::world::scene::SceneConfig;
use tools::world::sensor::{Sensor, SensorParams};

fn main() -> anyhow::Result<()> {
    let idx: usize = std::env::args()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(0);
    let mut s = WorldStream::new(
        SceneConfig::new(View::Top),
        Sensor::new(SensorParams::default()),
        1000,
        0,
    );
    let batch = s.next_batch(64)?;
    let mean = mean_pose(&batch);
    let t = &batch[idx];
    let cfg = Config::edge();
    let g = cfg.glimpse.size;
    let frame = t.frame().map_err(anyhow::Error::msg)?;
    let init = place_mean_pose(&mean, t.centroid);
    let vars = VarMap::new();
    let net = RefNet::new(&cfg, seeded_var_builder(&vars, 1, &Device::Cpu))?;
    let scale = 4;
    let mut img = image::GrayImage::new((JOINTS * g * scale) as u32, (4 * g * scale) as u32);
    for (row, pose) in [init, t.joints].iter().enumerate() {
        let (gl, vol) = glimpse_inputs(&cfg, &[&frame], &[*pose], &Device::Cpu)?;
        let u = net.embed(&gl, &vol)?;
        let glv: Vec<f32> = gl.flatten_all()?.to_vec1()?;
        let uv: Vec<f32> = u.flatten_all()?.to_vec1()?;
        for j in 0..JOINTS {
            for y in 0..g {
                for x in 0..g {
                    let d = glv[j * 2 * g * g + y * g + x];
                    let valid = glv[j * 2 * g * g + g * g + y * g + x];
                    let a = if valid > 0.0 {
                        ((d + 1.0) * 127.0).clamp(0.0, 255.0) as u8
                    } else {
                        0
                    };
                    let b = (uv[j * g * g + y * g + x] * 255.0).clamp(0.0, 255.0) as u8;
                    for dy in 0..scale {
                        for dx in 0..scale {
                            let px = ((j * g + x) * scale + dx) as u32;
                            img.put_pixel(
                                px,
                                ((2 * row * g + y) * scale + dy) as u32,
                                image::Luma([a]),
                            );
                            img.put_pixel(
                                px,
                                (((2 * row + 1) * g + y) * scale + dy) as u32,
                                image::Luma([b]),
                            );
                        }
                    }
                }
            }
        }
    }
    img.save("/tmp/glimpses.png")?;
    println!(
        "centroid {:?}\ninit head {:?} truth head {:?}\nvisible {:?}",
        t.centroid, init[0], t.joints[0], t.visible
    );
    Ok(())
}
