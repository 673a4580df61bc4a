//! The network's forward pass as the unit runs it: the refinement loop of [`super::refine`]
//! on plain f32 buffers, without tensors.
//!
//! Training and evaluation run the candle network ([`super::ref_net`]), whose autograd needs
//! a tensor per operation; at one person and batch one, candle's per-operation cost (an
//! allocation, a zeroed buffer and a thread hand-off for each of the ~40 operations of an
//! iteration) was most of the unit's time. The engine holds the same weights, exported once
//! from a loaded network, and reuses one set of buffers ([`Scratch`]) across frames: the
//! glimpses are cut into them, the localisation network and the sampler run per joint, the
//! trunk, dense layers, LSTM and heads per person, all on the calling thread.
//!
//! The arithmetic is the network's own (the same glimpse, sampler and pooling code, products
//! through the same `gemm` kernels candle uses); the order of some sums differs, so results
//! agree to rounding, which the tests bound against the candle network.

mod layers;

use candle_core::Result;

pub(crate) use layers::{Conv, Linear, Lstm};

use super::config::{Config, InputKind, JOINTS};
use super::input::{glimpse_item, Pose};
use super::sampler::project_item;
use crate::image::IntegralImage;

/// The localisation network's parameters.
pub(crate) struct LocParams {
    pub(crate) convs: Vec<Conv>,
    pub(crate) fc: Linear,
}

/// Every parameter of a network, as the engine runs it.
pub(crate) struct Params {
    pub(crate) loc: Option<LocParams>,
    pub(crate) stages: Vec<Vec<Conv>>,
    pub(crate) dense: Vec<Linear>,
    pub(crate) lstm: Option<Lstm>,
    pub(crate) vis: Linear,
    pub(crate) delta: Linear,
}

/// A network ready to run on the calling thread.
pub struct Engine {
    cfg: Config,
    p: Params,
}

/// The buffers one refinement works in; kept between frames so that a frame allocates
/// nothing once the largest batch has been seen.
#[derive(Default)]
pub struct Scratch {
    depth: Vec<f32>,
    valid: Vec<f32>,
    /// Glimpse input (2, items, G*G), items joint-major (`j * people + p`).
    glimpses: Vec<f32>,
    /// Occupancy volumes (items, D, G*G).
    volume: Vec<f32>,
    /// Feature maps, ping-pong.
    a: Vec<f32>,
    b: Vec<f32>,
    cols: Vec<f32>,
    rows: Vec<f32>,
    theta: Vec<f32>,
    padded: Vec<f32>,
    feat: Vec<f32>,
    feat2: Vec<f32>,
    h: Vec<f32>,
    c: Vec<f32>,
    gates: Vec<f32>,
    rec: Vec<f32>,
    vis: Vec<f32>,
    delta: Vec<f32>,
}

/// One person's result: the joints after the last iteration and its visibility.
#[derive(Debug, Clone, PartialEq)]
pub struct Refined {
    /// Joints, camera frame, metres.
    pub joints: Pose,
    /// Sigmoid visibility of the last iteration (1 where no iteration ran).
    pub visibility: [f32; JOINTS],
}

/// The identity transform, as the localisation network's output is read (a deviation from it).
const IDENTITY: [f32; 12] = [1., 0., 0., 0., 0., 1., 0., 0., 0., 0., 1., 0.];

impl Engine {
    /// An engine for `cfg` with parameters `p` (exported by the candle network, which checked
    /// their shapes against `cfg` when it was built).
    ///
    /// # Errors
    /// A configuration the engine does not run: the heatmap input (an ablation, evaluated
    /// through the candle network only).
    pub(crate) fn new(cfg: &Config, p: Params) -> Result<Engine> {
        if cfg.input != InputKind::Glimpse {
            candle_core::bail!("engine: only the glimpse input runs on the unit's engine");
        }
        Ok(Engine {
            cfg: cfg.clone(),
            p,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &Config {
        &self.cfg
    }

    /// Runs `iterations` refinement iterations (clamped to 1..=the trained number) from
    /// `init`, one pose per person, all in `frame`.
    ///
    /// # Errors
    /// A glimpse that cannot be cut (an invalid glimpse specification, named).
    pub fn refine(
        &self,
        frame: &IntegralImage,
        init: &[Pose],
        iterations: usize,
        s: &mut Scratch,
    ) -> Result<Vec<Refined>> {
        let cfg = &self.cfg;
        let people = init.len();
        let iterations = iterations.clamp(1, cfg.effective_iterations());
        let mut poses = init.to_vec();
        let mut vis = vec![[1f32; JOINTS]; people];
        if people == 0 {
            return Ok(Vec::new());
        }
        let hidden = self.p.lstm.as_ref().map_or(0, |l| l.hidden);
        s.h.clear();
        s.h.resize(people * hidden, 0.0);
        s.c.clear();
        s.c.resize(people * hidden, 0.0);
        for t in 0..iterations {
            self.embed(frame, &poses, s)?;
            self.trunk(people, s);
            let head_in = match &self.p.lstm {
                Some(l) => {
                    l.step(
                        &s.feat,
                        people,
                        t == 0,
                        (&mut s.h, &mut s.c),
                        (&mut s.gates, &mut s.rec),
                    );
                    &s.h
                }
                None => &s.feat,
            };
            s.vis.resize(people * JOINTS, 0.0);
            s.delta.resize(people * 3 * JOINTS, 0.0);
            self.p.vis.forward(head_in, people, &mut s.vis);
            self.p.delta.forward(head_in, people, &mut s.delta);
            let floor = cfg.gate_floor;
            for (p, pose) in poses.iter_mut().enumerate() {
                for (j, joint) in pose.iter_mut().enumerate() {
                    let alpha = 1.0 / (1.0 + (-s.vis[p * JOINTS + j]).exp());
                    vis[p][j] = alpha;
                    let gate = if floor == 0.0 {
                        alpha
                    } else {
                        alpha * (1.0 - floor) + floor
                    };
                    for (a, q) in joint.iter_mut().enumerate() {
                        *q += s.delta[p * 3 * JOINTS + 3 * j + a] * gate;
                    }
                }
            }
        }
        Ok(poses
            .into_iter()
            .zip(vis)
            .map(|(joints, visibility)| Refined { joints, visibility })
            .collect())
    }

    /// The trunk's input for every person into `s.a`: U of each joint's glimpse,
    /// (J, people, G, G).
    fn embed(&self, frame: &IntegralImage, poses: &[Pose], s: &mut Scratch) -> Result<()> {
        let cfg = &self.cfg;
        let (g, d) = (cfg.glimpse.size, cfg.depth_bins);
        let gg = g * g;
        let people = poses.len();
        let items = people * JOINTS;
        let range = cfg.glimpse.depth_range;
        s.depth.resize(gg, 0.0);
        s.valid.resize(gg, 0.0);
        s.glimpses.resize(2 * items * gg, 0.0);
        s.volume.resize(items * d * gg, 0.0);
        for (p, pose) in poses.iter().enumerate() {
            for (j, joint) in pose.iter().enumerate() {
                let item = j * people + p;
                frame
                    .glimpse(&cfg.glimpse, *joint, &mut s.depth, &mut s.valid)
                    .map_err(candle_core::Error::Msg)?;
                let (rel, frac) = s.glimpses.split_at_mut(items * gg);
                glimpse_item(
                    range,
                    &s.depth,
                    &s.valid,
                    (&mut rel[item * gg..][..gg], &mut frac[item * gg..][..gg]),
                    &mut s.volume[item * d * gg..][..d * gg],
                );
            }
        }
        let scale = (1.0 / d as f64) as f32;
        s.theta.clear();
        match &self.p.loc {
            Some(loc) => {
                let side = self.loc_features(loc, items, s);
                item_theta(loc, items, side, s);
            }
            None => {
                for _ in 0..items {
                    s.theta.extend_from_slice(&IDENTITY);
                }
            }
        }
        s.a.resize(items * gg, 0.0);
        for item in 0..items {
            let u = &mut s.a[item * gg..][..gg];
            let v = &s.volume[item * d * gg..][..d * gg];
            if self.p.loc.is_some() {
                project_item(v, &s.theta[item * 12..][..12], (d, g, g), u, &mut s.padded);
            } else {
                u.fill(0.0);
                for plane in v.chunks(gg) {
                    for (o, x) in u.iter_mut().zip(plane) {
                        *o += x;
                    }
                }
            }
            for x in u.iter_mut() {
                *x *= scale;
            }
        }
        Ok(())
    }

    /// The localisation network's conv blocks over every glimpse; leaves (C, items, S*S) in
    /// `s.b` and returns S.
    fn loc_features(&self, loc: &LocParams, items: usize, s: &mut Scratch) -> usize {
        let mut side = self.cfg.glimpse.size;
        std::mem::swap(&mut s.b, &mut s.glimpses);
        for conv in &loc.convs {
            conv.forward_relu(&s.b, (items, side, side), &mut s.cols, &mut s.a);
            layers::max_pool2(&s.a, conv.cout * items, (side, side), &mut s.b);
            side /= 2;
        }
        side
    }

    /// The trunk's convolutions and dense layers over `s.a` (J, people, G, G); leaves the
    /// features (people, dense[-1]) in `s.feat`.
    fn trunk(&self, people: usize, s: &mut Scratch) {
        let mut side = self.cfg.glimpse.size;
        let mut ch = JOINTS;
        for stage in &self.p.stages {
            for conv in stage {
                conv.forward_relu(&s.a, (people, side, side), &mut s.cols, &mut s.b);
                std::mem::swap(&mut s.a, &mut s.b);
                ch = conv.cout;
            }
            layers::max_pool2(&s.a, ch * people, (side, side), &mut s.b);
            std::mem::swap(&mut s.a, &mut s.b);
            side /= 2;
        }
        layers::item_rows(&s.a, (ch, people, side * side), &mut s.feat);
        for d in &self.p.dense {
            s.feat2.resize(people * d.outs, 0.0);
            d.forward(&s.feat, people, &mut s.feat2);
            for x in &mut s.feat2 {
                *x = x.max(0.0);
            }
            std::mem::swap(&mut s.feat, &mut s.feat2);
        }
        s.feat
            .truncate(people * self.p.dense.last().map_or(0, |d| d.outs));
    }
}

/// theta of every item into `s.theta` from the localisation features in `s.b`
/// (C, items, side^2): the dense layer's output read as a deviation from the identity.
fn item_theta(loc: &LocParams, items: usize, side: usize, s: &mut Scratch) {
    let c = loc.convs.last().map_or(2, |c| c.cout);
    layers::item_rows(&s.b, (c, items, side * side), &mut s.rows);
    s.theta.resize(items * 12, 0.0);
    loc.fc.forward(&s.rows, items, &mut s.theta);
    for th in s.theta.chunks_mut(12) {
        for (t, i) in th.iter_mut().zip(IDENTITY) {
            *t += i;
        }
    }
}
