//! What one unit reports, joint by joint, against the truth: the rows from which the host's
//! model of a view's error (by joint, visibility, confidence, place in the image, range) is
//! measured instead of assumed (`tools ward-eval --view-errors FILE` writes them as CSV).

use std::io::Write;

use host::fusion::view_error::{ViewErrorModel, OFF_AXIS_KNOTS_DEG};

use nalgebra::Point3;
use protocol::{Joint, JOINT_COUNT};
use serde::Serialize;

use crate::sim::score::mpjpe;
use crate::sim::ward::TruthPerson;
use crate::world::camera::Intrinsics;

/// One joint of one person in one unit's frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ViewJoint {
    /// The unit.
    pub unit: u16,
    /// The person (actor index in the scenario).
    pub actor: usize,
    /// What they were doing.
    pub action: &'static str,
    /// Units that see the person (8 of the 15 joints in the image).
    pub views: usize,
    /// ITOP joint index.
    pub joint: usize,
    /// Whether the model judged it visible.
    pub visible: bool,
    /// The model's confidence, 0-255.
    pub confidence: u8,
    /// The unit's score of the person's region (`protocol::Person::score`): lower for a
    /// small region or one its image's border cuts.
    pub score: u8,
    /// Whether the unit placed any joint the host uses (seen, or given a confidence) outside
    /// its image: what the host discounts a view for by itself (`FusionConfig::edge_gain`,
    /// `truncation_gain`).
    pub view_outside: bool,
    /// Where in the image the unit placed it: 0 at the centre, 1 on the border, more outside
    /// (as the host's fusion computes it, `host::fusion::image_edge`).
    pub edge: f64,
    /// Its range from the unit, m.
    pub range_m: f64,
    /// How far the truth is from the camera's optical axis, degrees.
    pub off_axis_deg: f64,
    /// How far the reported torso is from the camera's optical axis, degrees (what the host
    /// can know of where the person is in the view).
    pub person_off_axis_deg: f64,
    /// Height of the reported torso above the floor, m (what the host can know of the
    /// person's posture: lying, sitting, standing).
    pub torso_height_m: f64,
    /// Distance to the true joint, m.
    pub err_m: f64,
    /// Whether the person's skeleton is nearer the truth with left and right exchanged.
    pub sides_swapped: bool,
}

/// The skeleton with left and right exchanged.
pub fn swap_sides(sk: &[[f64; 3]; JOINT_COUNT]) -> [[f64; 3]; JOINT_COUNT] {
    std::array::from_fn(|j| {
        let m = Joint::from_index(j).map_or(j, |jj| jj.mirror().index());
        sk[m]
    })
}

/// The rows of one person `truth` whom unit `unit` reported as `person` (camera frame), at
/// `seen` in the host frame; `host_to_camera` maps the truth into the unit's frame.
pub fn rows(
    unit: u16,
    truth: &TruthPerson,
    seen: &[[f64; 3]; JOINT_COUNT],
    person: &protocol::Person,
    host_to_camera: &nalgebra::Isometry3<f64>,
) -> Vec<ViewJoint> {
    let k = Intrinsics::itop();
    let k = k.pinhole.to_wire(k.width, k.height);
    let sides_swapped = mpjpe(&swap_sides(seen), &truth.joints) < mpjpe(seen, &truth.joints);
    let cam = person.joints.to_metres();
    let action = action_name(truth.action);
    let off_axis: [f64; JOINT_COUNT] = std::array::from_fn(|j| {
        let t = truth.joints[j];
        let c = host_to_camera * Point3::new(t[0], t[1], t[2]);
        (c.x.hypot(c.y)).atan2(c.z).to_degrees()
    });
    let views = truth.seen_by.len();
    let torso = cam[Joint::Torso.index()];
    let person_off_axis_deg = f64::from(torso[0].hypot(torso[1]))
        .atan2(f64::from(torso[2]))
        .to_degrees();
    let torso_height_m = seen[Joint::Torso.index()][2];
    let point = |j: usize| {
        Point3::new(
            f64::from(cam[j][0]),
            f64::from(cam[j][1]),
            f64::from(cam[j][2]),
        )
    };
    let edge: [f64; JOINT_COUNT] = std::array::from_fn(|j| host::fusion::image_edge(&k, &point(j)));
    let view_outside = (0..JOINT_COUNT).any(|j| {
        let used = person.visible.bits() & (1 << j) != 0 || person.confidence[j] > 0;
        used && edge[j] > 1.0
    });
    (0..JOINT_COUNT)
        .map(move |j| {
            let c = point(j);
            let e = (0..3)
                .map(|a| (seen[j][a] - truth.joints[j][a]).powi(2))
                .sum::<f64>()
                .sqrt();
            ViewJoint {
                unit,
                actor: truth.actor,
                action,
                views,
                joint: j,
                visible: person.visible.bits() & (1 << j) != 0,
                confidence: person.confidence[j],
                score: person.score,
                view_outside,
                edge: edge[j],
                range_m: c.coords.norm(),
                off_axis_deg: off_axis[j],
                person_off_axis_deg,
                torso_height_m,
                err_m: e,
                sides_swapped,
            }
        })
        .collect()
}

/// People within this angle of the optical axis give each joint's base deviation, degrees.
const CENTRAL_DEG: f64 = 10.0;
/// Fewest rows behind a fitted figure (fewer: the pooled or previous figure stands).
const MIN_ROWS: usize = 50;

/// Fits the host's error model of a view ([`ViewErrorModel`]) to `rows`: each joint's
/// deviation per axis (root mean square of the 3-D error over the square root of 3) from the
/// visible joints of people within [`CENTRAL_DEG`] of the axis, the occluded joints' factor
/// against it, and the factor by which the deviation grows at each off-axis knot (people
/// within 2.5 degrees of it; non-decreasing). `None` without enough central rows.
pub fn fit(rows: &[ViewJoint]) -> Option<ViewErrorModel> {
    let central: Vec<&ViewJoint> = rows
        .iter()
        .filter(|r| r.person_off_axis_deg < CENTRAL_DEG && r.err_m.is_finite())
        .collect();
    let rms = |it: &mut dyn Iterator<Item = f64>| {
        let (mut s, mut n) = (0.0, 0usize);
        for e in it {
            s += e * e;
            n += 1;
        }
        (n >= MIN_ROWS).then(|| (s / n as f64 / 3.0).sqrt())
    };
    let pooled = rms(&mut central.iter().filter(|r| r.visible).map(|r| r.err_m))?;
    let sigma_m: [f64; JOINT_COUNT] = std::array::from_fn(|j| {
        rms(&mut central
            .iter()
            .filter(|r| r.visible && r.joint == j)
            .map(|r| r.err_m))
        .unwrap_or(pooled)
    });
    // Mean squared error against what the per-joint deviations predict.
    let ratio = |it: &mut dyn Iterator<Item = &ViewJoint>, occ: f64| {
        let (mut got, mut want, mut n) = (0.0, 0.0, 0usize);
        for r in it {
            let s = sigma_m[r.joint] * if r.visible { 1.0 } else { occ };
            got += r.err_m * r.err_m;
            want += 3.0 * s * s;
            n += 1;
        }
        (n >= MIN_ROWS && want > 0.0).then(|| (got / want).sqrt())
    };
    let occluded_factor = ratio(&mut central.iter().copied().filter(|r| !r.visible), 1.0)
        .unwrap_or(1.0)
        .max(1.0);
    let mut off_axis_factor = [1.0; OFF_AXIS_KNOTS_DEG.len()];
    let last = OFF_AXIS_KNOTS_DEG.len() - 1;
    let mut previous: f64 = 1.0;
    for (k, knot) in OFF_AXIS_KNOTS_DEG.iter().enumerate() {
        let near = |r: &&ViewJoint| {
            let d = r.person_off_axis_deg - knot;
            r.err_m.is_finite() && d >= -2.5 && (d < 2.5 || k == last)
        };
        let f = ratio(&mut rows.iter().filter(near), occluded_factor).unwrap_or(previous);
        previous = previous.max(f);
        off_axis_factor[k] = previous;
    }
    Some(ViewErrorModel {
        sigma_m,
        occluded_factor,
        off_axis_factor,
    })
}

fn action_name(a: crate::world::pose::Action) -> &'static str {
    use crate::world::pose::Action as A;
    match a {
        A::Standing => "standing",
        A::Walking => "walking",
        A::Turning => "turning",
        A::SitChair => "sit-chair",
        A::SitBedEdge => "sit-bed-edge",
        A::LieBed => "lie-bed",
        A::LieFloor => "lie-floor",
        A::Falling => "falling",
        A::Bending => "bending",
        A::Crouching => "crouching",
        A::ReachForward => "reach-forward",
        A::ReachUp => "reach-up",
        A::ReachSide => "reach-side",
        A::Waving => "waving",
        A::ArmsCrossed => "arms-crossed",
        A::HandsOnHips => "hands-on-hips",
        A::PhoneAtEar => "phone-at-ear",
        A::PushingCart => "pushing-cart",
        A::FallingBackward => "falling-backward",
        A::FallingSideways => "falling-sideways",
        A::Kneeling => "kneeling",
        A::SitFloor => "sit-floor",
    }
}

/// Writes `rows` of scenario `scenario` as CSV lines (with the header first when `header`).
///
/// # Errors
/// What the writer returns.
pub fn write_csv(
    out: &mut impl Write,
    scenario: &str,
    rows: &[ViewJoint],
    header: bool,
) -> std::io::Result<()> {
    if header {
        writeln!(
            out,
            "scenario,unit,actor,action,views,joint,visible,confidence,score,view_outside,edge,range_m,off_axis_deg,person_off_axis_deg,torso_height_m,err_m,sides_swapped"
        )?;
    }
    for r in rows {
        writeln!(
            out,
            "{scenario},{},{},{},{},{},{},{},{},{},{:.4},{:.4},{:.2},{:.2},{:.3},{:.4},{}",
            r.unit,
            r.actor,
            r.action,
            r.views,
            r.joint,
            u8::from(r.visible),
            r.confidence,
            r.score,
            u8::from(r.view_outside),
            r.edge,
            r.range_m,
            r.off_axis_deg,
            r.person_off_axis_deg,
            r.torso_height_m,
            r.err_m,
            u8::from(r.sides_swapped)
        )?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_distr::{Distribution, Normal};

    #[test]
    fn the_fit_recovers_a_known_error_model() {
        let truth = ViewErrorModel {
            sigma_m: std::array::from_fn(|j| 0.05 + 0.01 * j as f64),
            occluded_factor: 1.5,
            off_axis_factor: [1.0, 1.0, 1.2, 1.5, 2.0, 3.0, 4.0, 5.0],
        };
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let unit = Normal::new(0.0, 1.0).unwrap();
        let mut rows = Vec::new();
        for k in 0..120_000 {
            let deg = (k % 76) as f64 * 0.5;
            let j = k % JOINT_COUNT;
            let visible = (k / JOINT_COUNT) % 4 != 0;
            // The knots' bins are 5 degrees wide: draw at the knots, so each bin's deviation
            // is the knot's.
            let at = (deg / 5.0).round() * 5.0;
            let s = truth.sigma(j, visible, at);
            let e: f64 = (0..3)
                .map(|_| (s * unit.sample(&mut rng)).powi(2))
                .sum::<f64>();
            rows.push(ViewJoint {
                unit: 1,
                actor: 0,
                action: "standing",
                views: 1,
                joint: j,
                visible,
                confidence: 200,
                score: 255,
                view_outside: false,
                edge: 0.3,
                range_m: 2.0,
                off_axis_deg: at,
                person_off_axis_deg: at,
                torso_height_m: 1.0,
                err_m: e.sqrt(),
                sides_swapped: false,
            });
        }
        let m = fit(&rows).unwrap();
        // About 1,600 central rows a joint: within a few per cent.
        for j in 0..JOINT_COUNT {
            let r = m.sigma_m[j] / truth.sigma_m[j];
            assert!((0.96..1.04).contains(&r), "joint {j}: {r}");
        }
        assert!(
            (m.occluded_factor - 1.5).abs() < 0.08,
            "{}",
            m.occluded_factor
        );
        for (k, (got, want)) in m
            .off_axis_factor
            .iter()
            .zip(truth.off_axis_factor)
            .enumerate()
        {
            let r = got * m.sigma_m[0] / (want * truth.sigma_m[0]);
            assert!((0.92..1.08).contains(&r), "knot {k}: {got} against {want}");
        }
    }

    #[test]
    fn swapping_sides_twice_is_the_identity_and_moves_only_paired_joints() {
        let sk: [[f64; 3]; JOINT_COUNT] = std::array::from_fn(|j| [j as f64, 0.0, 0.0]);
        let s = swap_sides(&sk);
        assert_eq!(swap_sides(&s), sk);
        assert_eq!(s[Joint::Head.index()], sk[Joint::Head.index()]);
        assert_eq!(s[Joint::Torso.index()], sk[Joint::Torso.index()]);
        assert_eq!(s[Joint::RHand.index()], sk[Joint::LHand.index()]);
        assert_eq!(s[Joint::LFoot.index()], sk[Joint::RFoot.index()]);
    }
}
