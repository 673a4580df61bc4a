//! Per-frame ground truth in ITOP's label layout.
//!
//! This module owns the labels of one person in one frame: 3D joints in the camera frame,
//! their image coordinates (exactly the camera model: `u = cx + fx X/Z`, `v = cy - fy Y/Z`,
//! rounded to the nearest pixel centre for ITOP's integer `image_coordinates`), per-joint
//! visibility and `is_valid`.
//!
//! **Visibility rule.** Joint j of person p is visible when its projection lies inside the
//! image and, at the pixel nearest to it or one of its 8 neighbours, the clean render shows
//! person p's own surface no more than `tolerance[j]` in front of the joint (`Z_pixel >=
//! Z_joint - tolerance[j]`). The tolerance is the body's radius around that joint plus 4 cm
//! (see [`super::surface::visibility_tolerance`]): a joint sits inside its limb, so the limb's
//! own skin in front of it does not hide it, but anything else (another person, furniture, or
//! another part of the same body further forward, such as the torso in front of a hand behind
//! the back) does.
//!
//! **Validity rule.** A frame is valid when all 15 joints project inside the image, at least
//! [`ValidityRule::min_visible`] joints are visible and the person covers at least
//! [`ValidityRule::min_pixel_share`] of the image.

use nalgebra::Point3;

use super::body::NUM_JOINTS;
use super::camera::Camera;
use super::render::Render;
use super::scene::PosedPerson;

/// Thresholds of `is_valid`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ValidityRule {
    /// Fewest visible joints.
    pub min_visible: usize,
    /// Smallest share of the image the person must cover.
    pub min_pixel_share: f32,
}

impl Default for ValidityRule {
    fn default() -> Self {
        Self {
            min_visible: 6,
            min_pixel_share: 0.005,
        }
    }
}

/// Labels of one person in one frame.
#[derive(Debug, Clone, PartialEq)]
pub struct PersonLabels {
    /// Joints in the camera frame, metres (ITOP `real_world_coordinates`).
    pub real_world: [Point3<f32>; NUM_JOINTS],
    /// Continuous image coordinates `(u, v)`; NaN for joints behind the camera.
    pub image: [[f32; 2]; NUM_JOINTS],
    /// Integer image coordinates (ITOP `image_coordinates`): the nearest pixel centre.
    pub image_px: [[i32; 2]; NUM_JOINTS],
    /// Per-joint visibility (ITOP `visible_joints`).
    pub visible: [bool; NUM_JOINTS],
    /// Whether all joints project inside the image.
    pub in_image: bool,
    /// Pixels covered by the person.
    pub pixels: usize,
    /// ITOP `is_valid`.
    pub is_valid: bool,
}

/// Computes the labels of `person` from a clean `render` of the scene through `camera`.
pub fn person_labels(
    person: &PosedPerson,
    camera: &Camera,
    render: &Render,
    rule: &ValidityRule,
) -> PersonLabels {
    let k = camera.intrinsics;
    let to_cam = camera.world_to_camera();
    let real_world = person.joints.map(|j| to_cam * j);
    let mut image = [[f32::NAN; 2]; NUM_JOINTS];
    let mut image_px = [[-1i32; 2]; NUM_JOINTS];
    let mut visible = [false; NUM_JOINTS];
    let mut in_image = true;
    for j in 0..NUM_JOINTS {
        let p = real_world[j];
        let Some((u, v)) = k.project(&p) else {
            in_image = false;
            continue;
        };
        image[j] = [u, v];
        image_px[j] = [u.round() as i32, v.round() as i32];
        let Some((c, r)) = k.pixel_of(u, v) else {
            in_image = false;
            continue;
        };
        let lim = p.z - person.tolerance[j];
        'search: for dr in -1i64..=1 {
            for dc in -1i64..=1 {
                let (rr, cc) = (r as i64 + dr, c as i64 + dc);
                if rr < 0 || cc < 0 || rr >= k.height as i64 || cc >= k.width as i64 {
                    continue;
                }
                let i = rr as usize * k.width + cc as usize;
                if render.instance[i] == person.instance && render.depth[i] >= lim {
                    visible[j] = true;
                    break 'search;
                }
            }
        }
    }
    let pixels = render.pixels_of(person.instance);
    let n_vis = visible.iter().filter(|&&v| v).count();
    let is_valid = in_image
        && n_vis >= rule.min_visible
        && pixels as f32 >= rule.min_pixel_share * k.pixels() as f32;
    PersonLabels {
        real_world,
        image,
        image_px,
        visible,
        in_image,
        pixels,
        is_valid,
    }
}
