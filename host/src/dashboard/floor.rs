//! The floor plan the dashboard draws: the room, the zones and the floor each unit sees,
//! computed from its camera-to-world pose and the intrinsics of its depth image.
//!
//! This module owns only geometry; the message type is [`crate::output::json::SiteMessage`].
//! A unit's field of view on the floor is its image outline cast onto `z = 0`, cut to the
//! disc it can reach within `max_range_m` (past that its joints are not trusted). Until a
//! unit's `Hello` says what its intrinsics are, a nominal Xtion QVGA image is assumed.

use std::collections::BTreeMap;

use nalgebra::{Point3, Vector2, Vector3};
use protocol::{Intrinsics, UnitId, BONES};

use crate::output::json::{SiteMessage, UnitJson, ZoneJson};
use crate::site::{Site, UnitPlacement};

/// An Xtion PRO's depth image at QVGA (58 degrees across): what a unit that has not said
/// hello yet is assumed to have.
pub const NOMINAL_XTION: Intrinsics = Intrinsics {
    fx: 285.714_3,
    fy: 285.714_3,
    cx: 160.0,
    cy: 120.0,
    width: 320,
    height: 240,
};

/// Points sampled along each edge of the image outline, so a range cut gives a round edge.
const PER_EDGE: usize = 8;

fn mm(x: f64) -> f64 {
    (x * 1000.0).round() / 1000.0
}

/// The floor a unit sees, as a polygon of world floor points (m); empty if it sees none
/// (mounted higher than its range, or bad intrinsics).
pub fn fov_footprint(unit: &UnitPlacement, k: &Intrinsics) -> Vec<[f64; 2]> {
    let (fx, fy) = (f64::from(k.fx), f64::from(k.fy));
    let (w, h) = (f64::from(k.width), f64::from(k.height));
    let (cx, cy) = (f64::from(k.cx), f64::from(k.cy));
    if !(fx.is_finite() && fy.is_finite() && fx > 0.0 && fy > 0.0 && w > 0.0 && h > 0.0) {
        return Vec::new();
    }
    let origin: Point3<f64> = unit.camera_to_world.translation.vector.into();
    let height = origin.z;
    let range = unit.max_range_m;
    if !(height > 0.0 && range > height) {
        return Vec::new();
    }
    // Floor points further from the point below the unit than this are out of range.
    let reach = (range * range - height * height).sqrt();
    let foot = Vector2::new(origin.x, origin.y);
    let corners = [(0.0, 0.0), (w, 0.0), (w, h), (0.0, h)];
    let mut out = Vec::with_capacity(4 * PER_EDGE);
    for i in 0..4 {
        let (a, b) = (corners[i], corners[(i + 1) % 4]);
        for s in 0..PER_EDGE {
            let t = s as f64 / PER_EDGE as f64;
            let (u, v) = (a.0 + (b.0 - a.0) * t, a.1 + (b.1 - a.1) * t);
            // Camera frame: X right, Y up (image rows run down), Z forward.
            let ray =
                unit.camera_to_world.rotation * Vector3::new((u - cx) / fx, -(v - cy) / fy, 1.0);
            let horizontal = Vector2::new(ray.x, ray.y);
            let offset = if ray.z < -1e-9 {
                let hit = origin + ray * (-height / ray.z);
                Vector2::new(hit.x, hit.y) - foot
            } else if horizontal.norm() > 1e-12 {
                // Above the horizon: the floor it could see lies at the edge of its reach.
                horizontal.normalize() * reach
            } else {
                continue;
            };
            let offset = if offset.norm() > reach {
                offset * (reach / offset.norm())
            } else {
                offset
            };
            let p = foot + offset;
            out.push([mm(p.x), mm(p.y)]);
        }
    }
    out
}

/// The floor plan of `site`; `intrinsics` holds what units reported (others get
/// [`NOMINAL_XTION`]).
pub fn site_message(site: &Site, intrinsics: &BTreeMap<UnitId, Intrinsics>) -> SiteMessage {
    let pt = |p: &nalgebra::Point2<f64>| [p.x, p.y];
    SiteMessage {
        site: site.name.clone(),
        outline: site.room.outline.iter().map(pt).collect(),
        ceiling_m: site.room.ceiling_m,
        zones: site
            .zones
            .iter()
            .map(|z| ZoneJson {
                name: z.name.clone(),
                kind: z.kind,
                polygon: z.polygon.iter().map(pt).collect(),
                count_line: z.rules.count_line,
            })
            .collect(),
        units: site
            .units
            .iter()
            .map(|u| {
                let known = intrinsics.get(&u.id);
                let t = u.camera_to_world.translation.vector;
                UnitJson {
                    id: u.id.0,
                    name: u.name.clone(),
                    position: [mm(t.x), mm(t.y), mm(t.z)],
                    fov: fov_footprint(u, known.unwrap_or(&NOMINAL_XTION)),
                    max_range_m: u.max_range_m,
                    intrinsics_known: known.is_some(),
                }
            })
            .collect(),
        bones: BONES.iter().map(|(a, b)| [a.index(), b.index()]).collect(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::Path;

    fn example() -> Site {
        Site::parse(
            include_str!("../../examples/site.toml"),
            Path::new("site.toml"),
        )
        .unwrap()
    }

    fn bounds(poly: &[[f64; 2]]) -> [f64; 4] {
        poly.iter().fold(
            [f64::MAX, f64::MAX, f64::MIN, f64::MIN],
            |[a, b, c, d], p| [a.min(p[0]), b.min(p[1]), c.max(p[0]), d.max(p[1])],
        )
    }

    #[test]
    fn a_downward_unit_sees_a_rectangle_below_it() {
        let site = example();
        // Unit 1: at (1.5, 2.0, 2.8) looking straight down, image top towards -y.
        let fov = fov_footprint(&site.units[0], &NOMINAL_XTION);
        assert_eq!(fov.len(), 4 * PER_EDGE);
        let [x0, y0, x1, y1] = bounds(&fov);
        // Half widths: 160 / 285.7 * 2.8 = 1.568 m across, 120 / 285.7 * 2.8 = 1.176 m along.
        assert!((x0 - (1.5 - 1.568)).abs() < 2e-3 && (x1 - (1.5 + 1.568)).abs() < 2e-3);
        assert!((y0 - (2.0 - 1.176)).abs() < 2e-3 && (y1 - (2.0 + 1.176)).abs() < 2e-3);
        // Image row 0 (the top) lands at world -y: the first point is the top-left corner.
        assert!(fov[0][1] < 2.0 && fov[0][0] < 1.5, "{:?}", fov[0]);
        // Unit 2 is turned 90 degrees about the vertical: the long side runs along y.
        let [x0, y0, x1, y1] = bounds(&fov_footprint(&site.units[1], &NOMINAL_XTION));
        assert!((x1 - x0 - 2.0 * 1.176).abs() < 4e-3 && (y1 - y0 - 2.0 * 1.568).abs() < 4e-3);
    }

    #[test]
    fn range_cuts_the_footprint_and_a_tilted_unit_sees_further_one_way() {
        let mut site = example();
        let mut u = site.units[0].clone();
        u.max_range_m = 3.0;
        let reach = (3.0f64 * 3.0 - 2.8 * 2.8).sqrt();
        let fov = fov_footprint(&u, &NOMINAL_XTION);
        assert!(fov
            .iter()
            .all(|p| (p[0] - 1.5).hypot(p[1] - 2.0) <= reach + 1e-3));
        u.max_range_m = 2.5;
        assert!(
            fov_footprint(&u, &NOMINAL_XTION).is_empty(),
            "cannot reach the floor"
        );
        // Tilted 40 degrees about x: rays above the horizon stop at the reach.
        let tilt = nalgebra::UnitQuaternion::from_euler_angles(
            std::f64::consts::PI - 40f64.to_radians(),
            0.0,
            0.0,
        );
        u.camera_to_world.rotation = tilt;
        u.max_range_m = 6.0;
        let fov = fov_footprint(&u, &NOMINAL_XTION);
        let reach = (36.0f64 - 2.8 * 2.8).sqrt();
        let [_, y0, _, y1] = bounds(&fov);
        let (near, far) = ((y1 - 2.0).min(2.0 - y0), (y1 - 2.0).max(2.0 - y0));
        assert!(far > 2.0 * near, "{y0} {y1}");
        assert!(fov
            .iter()
            .all(|p| (p[0] - 1.5).hypot(p[1] - 2.0) <= reach + 1e-3));
        let bad = Intrinsics {
            fx: 0.0,
            ..NOMINAL_XTION
        };
        assert!(fov_footprint(&u, &bad).is_empty());
        site.units.clear();
        assert!(site_message(&site, &BTreeMap::new()).units.is_empty());
    }

    #[test]
    fn the_site_message_has_the_plan() {
        let site = example();
        let mut known = BTreeMap::new();
        known.insert(UnitId(2), NOMINAL_XTION);
        let m = site_message(&site, &known);
        assert_eq!(m.site, "ward-3-east");
        assert_eq!(m.outline.len(), 4);
        assert_eq!(m.zones.len(), 3);
        assert_eq!(m.zones[2].count_line, Some([[8.0, 3.5], [9.0, 3.5]]));
        let flags: Vec<bool> = m.units.iter().map(|u| u.intrinsics_known).collect();
        assert_eq!(flags, [false, true, false]);
        assert_eq!(m.units[2].position, [7.5, 2.0, 2.8]);
        assert_eq!(m.bones.len(), 14);
        assert_eq!(m.bones[0], [0, 1]);
    }
}
