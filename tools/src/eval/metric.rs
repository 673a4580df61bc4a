//! The ITOP evaluation protocol: per-joint precision at a distance threshold, the paper's
//! left/right-averaged part rows, Upper / Lower / Full Body, PCKh and error per iteration.
//!
//! All 15 joints count, visible or not, on valid frames only (the caller passes valid frames);
//! a joint is correct when its 3D Euclidean error is below the threshold (10 cm in the tables).

use edge::model::config::JOINTS;
use edge::model::input::Pose;

/// The rows of the paper's Table 1: name and the joints averaged into it.
pub const PARTS: [(&str, &[usize]); 9] = [
    ("Head", &[0]),
    ("Neck", &[1]),
    ("Shoulders", &[2, 3]),
    ("Elbows", &[4, 5]),
    ("Hands", &[6, 7]),
    ("Torso", &[8]),
    ("Hips", &[9, 10]),
    ("Knees", &[11, 12]),
    ("Feet", &[13, 14]),
];

/// Upper Body: head, neck, shoulders, elbows, hands.
pub const UPPER: [usize; 8] = [0, 1, 2, 3, 4, 5, 6, 7];
/// Lower Body: torso, hips, knees, feet.
pub const LOWER: [usize; 7] = [8, 9, 10, 11, 12, 13, 14];

/// The published REF figures (Haque et al., Table 1, "Ours"), in [`PARTS`] order followed by
/// Upper, Lower, Full Body: front (side) view.
pub const PAPER_REF_SIDE: [f64; 12] = [
    98.1, 97.5, 96.5, 73.3, 68.7, 85.6, 72.0, 69.0, 60.8, 84.0, 67.3, 77.4,
];
/// As [`PAPER_REF_SIDE`], top view.
pub const PAPER_REF_TOP: [f64; 12] = [
    98.1, 97.6, 96.1, 86.2, 85.5, 72.9, 61.2, 51.6, 51.5, 91.4, 54.7, 75.5,
];

/// Euclidean distance of each joint, metres.
pub fn joint_errors(pred: &Pose, truth: &Pose) -> [f32; JOINTS] {
    let mut e = [0f32; JOINTS];
    for (j, ej) in e.iter_mut().enumerate() {
        *ej = (0..3)
            .map(|a| (pred[j][a] - truth[j][a]).powi(2))
            .sum::<f32>()
            .sqrt();
    }
    e
}

/// Precision (percent) of every joint at `threshold` metres over frames' joint errors.
pub fn joint_precision(errors: &[[f32; JOINTS]], threshold: f32) -> [f64; JOINTS] {
    let mut p = [0f64; JOINTS];
    if errors.is_empty() {
        return p;
    }
    for e in errors {
        for (pj, ej) in p.iter_mut().zip(e) {
            if *ej < threshold {
                *pj += 1.0;
            }
        }
    }
    p.map(|c| 100.0 * c / errors.len() as f64)
}

fn mean_of(p: &[f64; JOINTS], joints: &[usize]) -> f64 {
    joints.iter().map(|&j| p[j]).sum::<f64>() / joints.len() as f64
}

/// The table's rows: the 9 parts, then Upper, Lower, Full Body (percent).
#[derive(Debug, Clone, PartialEq)]
pub struct PartScores {
    /// Rows in [`PARTS`] order followed by Upper, Lower and Full Body.
    pub rows: [f64; 12],
}

impl PartScores {
    /// Row names, in order.
    pub fn names() -> [&'static str; 12] {
        let mut n = ["Upper Body"; 12];
        for (o, (name, _)) in n.iter_mut().zip(PARTS) {
            *o = name;
        }
        n[10] = "Lower Body";
        n[11] = "Full Body";
        n
    }

    /// From per-joint precision.
    pub fn from_joints(p: &[f64; JOINTS]) -> Self {
        let mut rows = [0f64; 12];
        for (r, (_, joints)) in rows.iter_mut().zip(PARTS) {
            *r = mean_of(p, joints);
        }
        rows[9] = mean_of(p, &UPPER);
        rows[10] = mean_of(p, &LOWER);
        rows[11] = p.iter().sum::<f64>() / JOINTS as f64;
        PartScores { rows }
    }

    /// Full Body mAP.
    pub fn full(&self) -> f64 {
        self.rows[11]
    }
}

/// PCKh: the share (percent) of all joints whose error is within `fraction` of the frame's
/// head segment (head-neck distance of the ground truth), for each fraction.
pub fn pckh(preds: &[Pose], truths: &[Pose], fractions: &[f32]) -> Vec<f64> {
    let n = preds.len().min(truths.len());
    fractions
        .iter()
        .map(|&f| {
            if n == 0 {
                return 0.0;
            }
            let mut ok = 0usize;
            for (p, t) in preds.iter().zip(truths) {
                let head = joint_errors(&[t[0]; JOINTS], &[t[1]; JOINTS])[0];
                ok += joint_errors(p, t)
                    .iter()
                    .filter(|&&e| e <= f * head)
                    .count();
            }
            100.0 * ok as f64 / (n * JOINTS) as f64
        })
        .collect()
}

/// Mean joint error (metres) over all joints and frames.
pub fn mean_error(errors: &[[f32; JOINTS]]) -> f64 {
    if errors.is_empty() {
        return f64::NAN;
    }
    let s: f64 = errors.iter().flatten().map(|&e| f64::from(e)).sum();
    s / (errors.len() * JOINTS) as f64
}

/// A Markdown table in the layout of the paper's Table 1: one row per part, one column per
/// named result (values in percent).
pub fn markdown_table(columns: &[(&str, &PartScores)]) -> String {
    let mut s = String::from("| Body Part |");
    for (name, _) in columns {
        s.push_str(&format!(" {name} |"));
    }
    s.push_str("\n|---|");
    for _ in columns {
        s.push_str("---:|");
    }
    s.push('\n');
    for (i, row) in PartScores::names().iter().enumerate() {
        let bold = i >= 9;
        if bold {
            s.push_str(&format!("| **{row}** |"));
        } else {
            s.push_str(&format!("| {row} |"));
        }
        for (_, sc) in columns {
            s.push_str(&format!(" {:.1} |", sc.rows[i]));
        }
        s.push('\n');
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pose(f: impl Fn(usize) -> [f32; 3]) -> Pose {
        let mut p = [[0f32; 3]; JOINTS];
        for (j, q) in p.iter_mut().enumerate() {
            *q = f(j);
        }
        p
    }

    #[test]
    fn hand_made_predictions_give_the_known_rows() {
        let truth = pose(|j| [0.0, -(j as f32) * 0.1, 2.0]);
        // Frame 1: every joint 5 cm off except the right hand (20 cm) and the left foot (15 cm).
        let mut p1 = truth;
        for q in &mut p1 {
            q[0] += 0.05;
        }
        p1[6][0] = 0.2;
        p1[14][2] += 0.15;
        p1[14][0] = 0.0;
        // Frame 2: perfect except both knees.
        let mut p2 = truth;
        p2[11][1] += 0.3;
        p2[12][1] -= 0.3;
        let errors = [joint_errors(&p1, &truth), joint_errors(&p2, &truth)];
        let p = joint_precision(&errors, 0.1);
        assert_eq!(p[6], 50.0);
        assert_eq!(p[7], 100.0);
        assert_eq!(p[14], 50.0);
        assert_eq!(p[11], 50.0);
        let s = PartScores::from_joints(&p);
        // Hands = mean(R 50, L 100); Knees = mean(50, 50); Feet = mean(100, 50).
        assert_eq!(s.rows[4], 75.0);
        assert_eq!(s.rows[7], 50.0);
        assert_eq!(s.rows[8], 75.0);
        assert_eq!(s.rows[0], 100.0);
        // Upper: 7 joints at 100 and one at 50 -> 93.75; Lower: (100*4 + 50*3) / 7.
        assert!((s.rows[9] - 93.75).abs() < 1e-12);
        assert!((s.rows[10] - 550.0 / 7.0).abs() < 1e-12);
        // Full: 11 joints at 100, 4 at 50.
        assert!((s.full() - 1300.0 / 15.0).abs() < 1e-12);
        let md = markdown_table(&[("ours", &s)]);
        assert!(md.contains("| Hands | 75.0 |"), "{md}");
        assert!(md.contains("| **Full Body** | 86.7 |"), "{md}");
    }

    #[test]
    fn pckh_scales_with_the_head_segment() {
        // Head segment 0.2 m: a 0.09 m error is within 0.5 (0.1 m), not within 0.25.
        let truth = pose(|j| [0.0, -(j as f32) * 0.2, 2.0]);
        let mut pred = truth;
        for q in &mut pred {
            q[2] += 0.09;
        }
        let c = pckh(&[pred], &[truth], &[0.25, 0.5, 1.0]);
        assert_eq!(c, vec![0.0, 100.0, 100.0]);
        assert!((mean_error(&[joint_errors(&pred, &truth)]) - 0.09).abs() < 1e-6);
    }

    #[test]
    fn the_paper_rows_are_consistent_with_its_table() {
        assert_eq!(PAPER_REF_TOP[11], 75.5);
        assert_eq!(PAPER_REF_SIDE[11], 77.4);
        assert_eq!(PartScores::names()[4], "Hands");
    }
}
