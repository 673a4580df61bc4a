//! What one unit reports, joint by joint, against the truth: the rows from which the host's
//! model of a view's error (by joint, visibility, confidence, place in the image, range) is
//! measured instead of assumed (`tools ward-eval --view-errors FILE` writes them as CSV).

use std::io::Write;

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
    let k = protocol::Intrinsics {
        fx: k.fx,
        fy: k.fy,
        cx: k.cx,
        cy: k.cy,
        width: k.width as u16,
        height: k.height as u16,
    };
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
    (0..JOINT_COUNT)
        .map(move |j| {
            let c = Point3::new(
                f64::from(cam[j][0]),
                f64::from(cam[j][1]),
                f64::from(cam[j][2]),
            );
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
                edge: host::fusion::image_edge(&k, &c),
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
            "scenario,unit,actor,action,views,joint,visible,confidence,edge,range_m,off_axis_deg,person_off_axis_deg,torso_height_m,err_m,sides_swapped"
        )?;
    }
    for r in rows {
        writeln!(
            out,
            "{scenario},{},{},{},{},{},{},{},{:.4},{:.4},{:.2},{:.2},{:.3},{:.4},{}",
            r.unit,
            r.actor,
            r.action,
            r.views,
            r.joint,
            u8::from(r.visible),
            r.confidence,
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
