//! Model configuration: the `paper` and `edge` presets and the ablation switches.

use serde::{Deserialize, Serialize};

use super::glimpse::GlimpseSpec;

/// How the pose is refined over iterations (the paper's Table 4 ablation).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Feedback {
    /// One pass from the mean pose, no feedback.
    Direct,
    /// Iterative error feedback (IEF): the heads read the dense layer, no recurrence.
    Iterative,
    /// Recurrent error feedback (REF): an LSTM between the dense layer and the heads.
    Recurrent,
}

/// What the network sees of the depth image (the paper's glimpse vs heatmap comparison).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum InputKind {
    /// One retina-like glimpse per joint, embedded through the spatial transformer.
    Glimpse,
    /// IEF-style: the whole depth image downsampled to G x G plus one indicator heatmap per
    /// joint at its current image position.
    Heatmap,
}

/// Everything that fixes the network's shape and behaviour; saved next to the weights.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Config {
    /// Preset name this configuration came from.
    pub preset: String,
    /// Glimpse geometry.
    pub glimpse: GlimpseSpec,
    /// D: depth bins of the occupancy volume.
    pub depth_bins: usize,
    /// Whether the learned 3D spatial transformer runs (off: U is the plain depth sum).
    pub spatial_transformer: bool,
    /// Output channels of the localisation network's conv + ReLU + 2x2-pool blocks.
    pub loc_channels: Vec<usize>,
    /// The trunk CNN: (channels, 3x3 convs) per stage; each stage ends in a 2x2 max-pool.
    pub cnn_stages: Vec<(usize, usize)>,
    /// Widths of the dense layers after the CNN.
    pub dense: Vec<usize>,
    /// LSTM hidden size (recurrent feedback only).
    pub hidden: usize,
    /// T: refinement iterations.
    pub iterations: usize,
    /// Feedback mechanism.
    pub feedback: Feedback,
    /// Input representation.
    pub input: InputKind,
    /// Lower bound of the visibility gate, beta in
    /// `y_t = y_{t-1} + (beta + (1 - beta) alpha_t) (.) delta_t`. 0 (the default, and what
    /// files written before it load as) is the paper's gate: a joint the network calls
    /// occluded does not move. Above 0 such joints still take part of their step; train it
    /// with `LossConfig::occluded_weight` so their offsets are learnt.
    #[serde(default)]
    pub gate_floor: f32,
}

/// Number of joints the model predicts.
pub const JOINTS: usize = protocol::JOINT_COUNT;

impl Config {
    /// The paper's sizes: G = 160, a VGG-16 trunk with a J-channel first layer, dense layers of
    /// 2048, an LSTM of 2048, four 32-channel localisation blocks, T = 10.
    pub fn paper() -> Config {
        Config {
            preset: "paper".into(),
            glimpse: GlimpseSpec {
                size: 160,
                rings: 4,
                inner_pitch: 0.0025,
                depth_range: 0.6,
            },
            depth_bins: 32,
            spatial_transformer: true,
            loc_channels: vec![32, 32, 32, 32],
            cnn_stages: vec![(64, 2), (128, 2), (256, 3), (512, 3), (512, 3)],
            dense: vec![2048, 2048],
            hidden: 2048,
            iterations: 10,
            feedback: Feedback::Recurrent,
            input: InputKind::Glimpse,
            gate_floor: 0.0,
        }
    }

    /// The default: sized for 30 frames per second on one ARM core and for training on two
    /// CPU cores (see `tools bench model` for the measured cost).
    pub fn edge() -> Config {
        Config {
            preset: "edge".into(),
            glimpse: GlimpseSpec {
                size: 24,
                rings: 4,
                inner_pitch: 0.012,
                depth_range: 0.5,
            },
            depth_bins: 8,
            spatial_transformer: true,
            loc_channels: vec![8, 8],
            cnn_stages: vec![(32, 1), (32, 1), (64, 1)],
            dense: vec![256],
            hidden: 256,
            iterations: 10,
            feedback: Feedback::Recurrent,
            input: InputKind::Glimpse,
            gate_floor: 0.0,
        }
    }

    /// A preset by name (`paper` or `edge`).
    pub fn preset(name: &str) -> Option<Config> {
        match name {
            "paper" => Some(Config::paper()),
            "edge" => Some(Config::edge()),
            _ => None,
        }
    }

    /// Input channels of the trunk CNN.
    pub fn trunk_channels(&self) -> usize {
        match self.input {
            InputKind::Glimpse => JOINTS,
            InputKind::Heatmap => JOINTS + 1,
        }
    }

    /// Iterations actually run (direct prediction is a single pass).
    pub fn effective_iterations(&self) -> usize {
        match self.feedback {
            Feedback::Direct => 1,
            _ => self.iterations,
        }
    }

    /// Checks the configuration's invariants.
    ///
    /// # Errors
    /// A message naming the offending field.
    pub fn validate(&self) -> Result<(), String> {
        self.glimpse.validate()?;
        let g = self.glimpse.size;
        let pools = self.cnn_stages.len() as u32;
        if self.cnn_stages.is_empty() || g % 2usize.pow(pools) != 0 {
            return Err(format!(
                "cnn_stages: {pools} pooling stages need a glimpse size divisible by {}, got {g}",
                2usize.pow(pools)
            ));
        }
        let loc_pools = self.loc_channels.len() as u32;
        if self.spatial_transformer
            && (self.loc_channels.is_empty() || g % 2usize.pow(loc_pools) != 0)
        {
            return Err(format!(
                "loc_channels: {loc_pools} pooling blocks need a glimpse size divisible by {}, got {g}",
                2usize.pow(loc_pools)
            ));
        }
        if self.depth_bins < 2 {
            return Err(format!(
                "depth_bins must be at least 2, got {}",
                self.depth_bins
            ));
        }
        if self.dense.is_empty() || self.dense.contains(&0) {
            return Err("dense: at least one non-zero layer width is needed".into());
        }
        if self.iterations == 0 {
            return Err("iterations must be at least 1".into());
        }
        if !(0.0..=1.0).contains(&self.gate_floor) {
            return Err(format!(
                "gate_floor must be in [0, 1], got {}",
                self.gate_floor
            ));
        }
        if self.feedback == Feedback::Recurrent && self.hidden == 0 {
            return Err("hidden must be non-zero for recurrent feedback".into());
        }
        Ok(())
    }
}
