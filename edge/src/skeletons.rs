//! One depth frame to the people in it, ready for `Skeletons` messages: the background is learned from the first
//! frames, then every frame goes through people finding and the pose model, and each person
//! keeps a wire index while the unit keeps seeing them.
//!
//! ```text
//! DepthFrame -> model resolution -> (background learning | PeopleFinder -> Estimator) -> Skeletons
//! ```
//!
//! This owns no clock, socket or thread: the pipeline ([`crate::pipeline`]) feeds it live
//! frames, and simulations feed it frames in simulated time through the very same code.

use protocol::{Intrinsics as WireIntrinsics, Joints, Person, VisibilityMask, JOINT_COUNT};

use crate::image::{Camera, DepthImage, ShapeError};
use crate::people::background::{AdaptConfig, Background, BackgroundAdapter, BackgroundLearner};
use crate::people::{FinderConfig, PeopleFinder, Region};
use crate::pose_model::PoseModel;
use crate::source::DepthFrame;

/// How frames become skeletons.
#[derive(Debug, Clone)]
pub struct FrameConfig {
    /// People finding.
    pub finder: FinderConfig,
    /// A saved background; `None` learns one from the first `learn_frames` frames.
    pub background: Option<Background>,
    /// Frames to learn the background from.
    pub learn_frames: usize,
    /// Most people per frame (largest first); beyond the 4 one `Skeletons` message holds,
    /// the session sends further messages with the same capture time.
    pub max_people: usize,
    /// How the background adapts to the room changing; `None`: never.
    pub adapt: Option<AdaptConfig>,
}

/// An adapted background is handed out for saving at most this often, unit us (a save
/// writes the whole file: spare the board's flash).
const SAVE_ADAPTED_EVERY_US: u64 = 600_000_000;

/// What became of one frame.
#[derive(Debug, Clone, PartialEq)]
#[allow(clippy::large_enum_variant)] // one per frame, moved once, never stored
pub enum Processed {
    /// It went into the background being learned.
    Learning,
    /// People finding or the model failed on it (logged); nothing to send.
    Skipped,
    /// The people of the frame (possibly none), for the session to send.
    People {
        /// Unit time of the capture, us.
        capture_us: u64,
        /// Everyone found, largest first, with their wire index.
        people: Vec<Person>,
    },
}

/// The per-frame state of a unit: background, people finder, wire indices.
#[derive(Debug)]
pub struct FrameProcessor {
    cfg: FrameConfig,
    finder: Option<PeopleFinder>,
    learner: Option<BackgroundLearner>,
    indexer: Indexer,
    intrinsics: WireIntrinsics,
    /// A background learned since the last [`FrameProcessor::take_learned`], to save.
    learned: Option<Background>,
    adapter: Option<BackgroundAdapter>,
    /// Pixels adapted since the background was last handed out for saving, and when that was.
    adapted: usize,
    handed_out_us: Option<u64>,
}

impl FrameProcessor {
    /// A processor that starts with `cfg.background` or learns one.
    pub fn new(cfg: FrameConfig) -> Self {
        let adapt = cfg.adapt;
        FrameProcessor {
            finder: cfg
                .background
                .clone()
                .map(|bg| PeopleFinder::new(cfg.finder, bg)),
            cfg,
            learner: None,
            indexer: Indexer::default(),
            intrinsics: WireIntrinsics::UNKNOWN,
            learned: None,
            adapter: adapt.map(BackgroundAdapter::new),
            adapted: 0,
            handed_out_us: None,
        }
    }

    /// The intrinsics of the model-resolution images of the last frame (zero before the
    /// first), as `Hello` announces them.
    pub fn intrinsics(&self) -> WireIntrinsics {
        self.intrinsics
    }

    /// The background learned since the last call, once (for the unit to save it); also
    /// the adapted background, at most every ten minutes while it keeps adapting.
    pub fn take_learned(&mut self) -> Option<Background> {
        self.learned.take()
    }

    /// Whether a background is in place (people are being looked for).
    pub fn has_background(&self) -> bool {
        self.finder.is_some()
    }

    /// Processes one frame captured at unit time `capture_us`.
    pub fn process(
        &mut self,
        model: &dyn PoseModel,
        frame: &DepthFrame,
        capture_us: u64,
    ) -> Processed {
        let image = match to_model_resolution(frame) {
            Ok(i) => i,
            Err(e) => {
                tracing::warn!("frame {}: {e}", frame.frame_number);
                return Processed::Skipped;
            }
        };
        let (w, h) = (image.width(), image.height());
        let depth = image.metres();
        self.intrinsics = image.camera().to_wire(w, h);
        if self
            .finder
            .as_ref()
            .is_some_and(|f| f.background.width != w)
        {
            tracing::warn!("frame size changed to {w}x{h}: re-learning the background");
            self.finder = None;
        }
        let Some(finder) = self.finder.as_mut() else {
            let l = self
                .learner
                .get_or_insert_with(|| BackgroundLearner::new(w, h));
            if l.add(depth, w, h).is_err() {
                self.learner = None;
                return Processed::Skipped;
            }
            if l.frames() >= self.cfg.learn_frames.max(1) {
                if let Ok(bg) = l.finish() {
                    tracing::info!("background learned from {} frames", l.frames());
                    self.learned = Some(bg.clone());
                    self.handed_out_us = Some(capture_us);
                    self.finder = Some(PeopleFinder::new(self.cfg.finder, bg));
                }
                self.learner = None;
            }
            return Processed::Learning;
        };
        let people = match finder.find(&image) {
            Ok(p) => p,
            Err(e) => {
                tracing::warn!("people finding: {e}");
                return Processed::Skipped;
            }
        };
        if let Some(a) = self.adapter.as_mut() {
            let boxes: Vec<_> = people.iter().map(|p| p.bbox).collect();
            let n = a.observe(&mut finder.background, depth, &boxes, capture_us);
            if n > 0 {
                tracing::debug!(pixels = n, "background adapted to a lasting change");
                self.adapted += n;
            }
            let due = self
                .handed_out_us
                .is_none_or(|t| capture_us.saturating_sub(t) >= SAVE_ADAPTED_EVERY_US);
            if self.adapted > 0 && due {
                tracing::info!(
                    pixels = self.adapted,
                    "background adapted to the room's lasting changes"
                );
                self.learned = Some(finder.background.clone());
                self.handed_out_us = Some(capture_us);
                self.adapted = 0;
            }
        }
        let people: Vec<_> = people.into_iter().take(self.cfg.max_people).collect();
        let centroids: Vec<[f32; 3]> = people.iter().map(|p| p.centroid).collect();
        let estimates = match model.estimate_people(&image, &people) {
            Ok(e) => e,
            Err(e) => {
                tracing::error!("pose model: {e}");
                return Processed::Skipped;
            }
        };
        let ids = self.indexer.assign(&centroids);
        let mut out = Vec::with_capacity(people.len());
        for ((e, id), p) in estimates.iter().zip(ids).zip(&people) {
            let visible: [bool; JOINT_COUNT] = e.visibility.map(|a| a > 0.5);
            let person = Person {
                index: id,
                joints: Joints::from_metres(&e.joints),
                visible: VisibilityMask::from_flags(&visible),
                confidence: e
                    .visibility
                    .map(|a| (a.clamp(0.0, 1.0) * 255.0).round() as u8),
                score: person_score(p, w, h),
            };
            out.push(person);
        }
        Processed::People {
            capture_us,
            people: out,
        }
    }
}

/// A region this close to the image's border, pixels, is cut by it.
const CUT_MARGIN_PX: usize = 2;
/// The score of a region the image's border cuts, as a share of a whole one's: the model
/// made a whole skeleton of the part in view (a sitting patient's knees at the image's
/// corner read as a small person lying down), so the host weighs it accordingly.
const CUT_SCORE_SHARE: f32 = 0.4;

/// How certainly region `p` of a `w` x `h` frame is one whole person ([`Person::score`]): a
/// head and shoulders from above is about 0.1 m^2, so smaller regions are less certainly a
/// person, and a region the border cuts is only part of one.
fn person_score(p: &Region, w: usize, h: usize) -> u8 {
    let (u0, v0, u1, v1) = p.bbox;
    let m = CUT_MARGIN_PX;
    let cut = u0 < m || v0 < m || u1 + m >= w || v1 + m >= h;
    let share = if cut { CUT_SCORE_SHARE } else { 1.0 };
    ((p.area / 0.1).min(1.0) * share * 255.0).round() as u8
}

/// Keeps a person's wire index while the unit keeps seeing them: each person goes to the
/// nearest index of the previous frame within 0.5 m (greedy, nearest pairs first), the rest
/// get the lowest free indices.
#[derive(Debug, Default)]
struct Indexer {
    last: Vec<(u8, [f32; 3])>,
}

impl Indexer {
    fn assign(&mut self, centroids: &[[f32; 3]]) -> Vec<u8> {
        let mut pairs = Vec::new();
        for (i, c) in centroids.iter().enumerate() {
            for (k, (_, p)) in self.last.iter().enumerate() {
                let d = (0..3).map(|a| (c[a] - p[a]).powi(2)).sum::<f32>().sqrt();
                if d < 0.5 {
                    pairs.push((d, i, k));
                }
            }
        }
        pairs.sort_by(|a, b| a.0.total_cmp(&b.0));
        let mut out: Vec<Option<u8>> = vec![None; centroids.len()];
        let mut used = vec![false; self.last.len()];
        for (_, i, k) in pairs {
            if out[i].is_none() && !used[k] {
                out[i] = Some(self.last[k].0);
                used[k] = true;
            }
        }
        let mut taken: Vec<u8> = out.iter().flatten().copied().collect();
        let ids: Vec<u8> = out
            .into_iter()
            .map(|o| {
                o.unwrap_or_else(|| {
                    let free = (0..=u8::MAX).find(|v| !taken.contains(v)).unwrap_or(0);
                    taken.push(free);
                    free
                })
            })
            .collect();
        self.last = ids.iter().copied().zip(centroids.iter().copied()).collect();
        ids
    }
}

/// Halves a VGA frame to the QVGA the model was trained on (every other pixel; no depth is
/// blended across edges).
fn to_model_resolution(f: &DepthFrame) -> Result<DepthImage, ShapeError> {
    let k = f.camera;
    let (metres, w, h, camera) = if f.width >= 640 {
        let (w, h) = (f.width / 2, f.height / 2);
        let mut d = vec![0f32; w * h];
        for v in 0..h {
            for u in 0..w {
                d[v * w + u] = f.metres_at(2 * u, 2 * v);
            }
        }
        let cam = Camera {
            fx: k.fx / 2.0,
            fy: k.fy / 2.0,
            cx: k.cx / 2.0,
            cy: k.cy / 2.0,
        };
        (d, w, h, cam)
    } else {
        (f.to_metres(), f.width, f.height, k)
    };
    DepthImage::new(metres, w, h, camera)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_region_the_image_border_cuts_scores_lower() {
        let region = |bbox, area| Region {
            pixels: Vec::new(),
            centroid: [0.0, 0.0, 2.0],
            area,
            bbox,
        };
        let (w, h) = (320, 240);
        assert_eq!(person_score(&region((100, 80, 180, 200), 0.3), w, h), 255);
        // Too small to be surely a person: half the area, half the score.
        assert_eq!(person_score(&region((100, 80, 180, 200), 0.05), w, h), 128);
        // Cut by any of the four borders.
        for bbox in [
            (0, 80, 60, 200),
            (100, 1, 180, 200),
            (250, 80, 318, 200),
            (100, 80, 180, 239),
        ] {
            assert_eq!(person_score(&region(bbox, 0.3), w, h), 102, "{bbox:?}");
        }
        assert_eq!(person_score(&region((2, 2, 317, 237), 0.3), w, h), 255);
    }

    #[test]
    fn indices_follow_people_and_reuse_free_numbers() {
        let mut ix = Indexer::default();
        assert_eq!(ix.assign(&[[0.0, 0.0, 2.0], [1.0, 0.0, 2.0]]), vec![0, 1]);
        // The two swap places in the list and move a little: indices follow the people.
        assert_eq!(ix.assign(&[[1.1, 0.0, 2.0], [0.05, 0.0, 2.0]]), vec![1, 0]);
        // Person 1 leaves, a newcomer far away takes the free index 1.
        assert_eq!(ix.assign(&[[0.1, 0.0, 2.0], [3.0, 0.0, 2.0]]), vec![0, 1]);
    }
}
