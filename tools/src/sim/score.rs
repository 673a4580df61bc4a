//! Live accuracy of the host's fused tracks against the ward's ground truth.
//!
//! Each tracks message of the host's JSON stream is compared with the ward at the message's
//! time: people and confirmed tracks are paired greedily by torso distance (closest first,
//! within [`PAIR_M`]); a paired track scores its 15 joints (mean error, share within 10 cm),
//! an unpaired person is a miss and an unpaired track a false track. People whose torso is out
//! of every unit's image take part in the pairing but are not scored: a unit may well see their
//! head or legs at an image's edge, and a track on them is neither right nor false.

use nalgebra::Point3;

use crate::world::body::{joint, NUM_JOINTS};
use crate::world::ward::{GroundTruth, Ward};

/// Farthest a track's torso may be from a person's to count as that person, metres.
pub const PAIR_M: f64 = 0.8;

/// Accumulated accuracy.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Score {
    /// Messages scored.
    pub messages: u64,
    /// Person-track pairs.
    pub pairs: u64,
    /// People in the room with no track.
    pub missed: u64,
    /// Confirmed tracks with no person.
    pub false_tracks: u64,
    /// Sum of joint errors, metres.
    pub error_sum: f64,
    /// Joints scored.
    pub joints: u64,
    /// Joints within 10 cm.
    pub within_10cm: u64,
}

impl Score {
    /// Mean joint error of the paired tracks, metres.
    pub fn mean_error_m(&self) -> Option<f64> {
        (self.joints > 0).then(|| self.error_sum / self.joints as f64)
    }

    /// Share of joints within 10 cm.
    pub fn within_10cm_share(&self) -> Option<f64> {
        (self.joints > 0).then(|| self.within_10cm as f64 / self.joints as f64)
    }

    /// Adds another score.
    pub fn add(&mut self, o: &Score) {
        self.messages += o.messages;
        self.pairs += o.pairs;
        self.missed += o.missed;
        self.false_tracks += o.false_tracks;
        self.error_sum += o.error_sum;
        self.joints += o.joints;
        self.within_10cm += o.within_10cm;
    }
}

/// The ground truth in the host's frame.
pub fn truth_in_host(truth: &[GroundTruth]) -> Vec<[[f64; 3]; NUM_JOINTS]> {
    let h = Ward::host_from_world();
    truth
        .iter()
        .map(|g| {
            g.joints.map(|p: Point3<f32>| {
                let q = h * p;
                [f64::from(q.x), f64::from(q.y), f64::from(q.z)]
            })
        })
        .collect()
}

/// Mean per-joint position error of two skeletons, metres.
pub fn mpjpe(a: &[[f64; 3]; NUM_JOINTS], b: &[[f64; 3]; NUM_JOINTS]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(p, q)| {
            ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2)).sqrt()
        })
        .sum::<f64>()
        / NUM_JOINTS as f64
}

fn dist(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

/// Scores one message: `people` (in some unit's view), `unseen` (in the room, torso out of
/// every view) and `tracks` are joints in the host frame.
pub fn score(
    people: &[[[f64; 3]; NUM_JOINTS]],
    unseen: &[[[f64; 3]; NUM_JOINTS]],
    tracks: &[[[f64; 3]; NUM_JOINTS]],
) -> Score {
    let everyone: Vec<&[[f64; 3]; NUM_JOINTS]> = people.iter().chain(unseen).collect();
    let mut cands: Vec<(f64, usize, usize)> = Vec::new();
    for (i, p) in everyone.iter().enumerate() {
        for (k, t) in tracks.iter().enumerate() {
            let d = dist(&p[joint::TORSO], &t[joint::TORSO]);
            if d <= PAIR_M {
                cands.push((d, i, k));
            }
        }
    }
    cands.sort_by(|a, b| a.0.total_cmp(&b.0));
    let (mut used_p, mut used_t) = (vec![false; everyone.len()], vec![false; tracks.len()]);
    let mut s = Score {
        messages: 1,
        ..Score::default()
    };
    for (_, i, k) in cands {
        if used_p[i] || used_t[k] {
            continue;
        }
        used_p[i] = true;
        used_t[k] = true;
        if i >= people.len() {
            continue;
        }
        s.pairs += 1;
        for (a, b) in people[i].iter().zip(&tracks[k]) {
            let e = dist(a, b);
            s.error_sum += e;
            s.joints += 1;
            if e <= 0.10 {
                s.within_10cm += 1;
            }
        }
    }
    s.missed = used_p[..people.len()].iter().filter(|u| !**u).count() as u64;
    s.false_tracks = used_t.iter().filter(|u| !**u).count() as u64;
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    fn body(x: f64, y: f64) -> [[f64; 3]; NUM_JOINTS] {
        let mut j = [[0.0; 3]; NUM_JOINTS];
        for (i, p) in j.iter_mut().enumerate() {
            *p = [x, y, 1.7 - 0.1 * i as f64];
        }
        j
    }

    #[test]
    fn pairs_closest_first_and_counts_misses_and_false_tracks() {
        let people = [body(0.0, 0.0), body(2.0, 0.0), body(5.0, 5.0)];
        let mut near = body(0.05, 0.0);
        near[0][2] += 0.2; // the head 20 cm off
        let tracks = [body(2.0, 0.03), near, body(9.0, 9.0)];
        let s = score(&people, &[], &tracks);
        assert_eq!((s.pairs, s.missed, s.false_tracks), (2, 1, 1));
        // A person out of view at (9, 9): the track there is neither a pair nor false; one
        // out of view with no track is no miss.
        let s2 = score(&people, &[body(9.0, 9.2), body(20.0, 0.0)], &tracks);
        assert_eq!((s2.pairs, s2.missed, s2.false_tracks), (2, 1, 0));
        assert_eq!(s2.joints, s.joints);
        assert_eq!(s.joints, 30);
        // 29 joints within 10 cm, the head not.
        assert_eq!(s.within_10cm, 29);
        let expect = (14.0 * 0.05 + (0.05f64.powi(2) + 0.2f64.powi(2)).sqrt() + 15.0 * 0.03) / 30.0;
        assert!((s.mean_error_m().unwrap() - expect).abs() < 1e-9);
    }
}
