//! The site file: the room, the units with their camera-to-world poses, the zones and their
//! rules, read from TOML and checked.
//!
//! This module owns the file format and its validation. Everything downstream (fusion, and
//! later events and the dashboard) receives a [`Site`] that has been checked: every unit id is
//! unique, every pose is a proper rigid transform, every polygon is a real area inside the
//! room. A bad file is refused with an error that names the key (`unit[1].rpy_deg`), because
//! the person fixing it is an installer with a text editor.
//!
//! # World frame
//! Metres, right-handed: `x` and `y` span the floor (`z = 0`), `z` points up. A unit's pose maps
//! its camera frame (X right, Y up in the image, Z forward along the optical axis, as in
//! [`protocol::Joints`]) into the world. Rotations are given either as `rpy_deg = [roll, pitch,
//! yaw]` (degrees; `R = Rz(yaw) * Ry(pitch) * Rx(roll)`, so a unit looking straight down with
//! the top of its image towards world −y is `[180, 0, 0]`) or as a unit quaternion
//! `quaternion = [w, x, y, z]`.
//!
//! # Example
//! See `host/examples/site.toml`.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Point2, Quaternion, Translation3, UnitQuaternion};
use protocol::UnitId;
use serde::Deserialize;

/// Why a site file was refused.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum SiteError {
    /// The file could not be read.
    #[error("cannot read site file {}: {source}", path.display())]
    Read {
        /// The file.
        path: PathBuf,
        /// The operating system's reason.
        source: std::io::Error,
    },
    /// The TOML does not parse, or a key has the wrong type, is missing or is unknown.
    #[error("{}: {key}: {message}", path.display())]
    Syntax {
        /// The file.
        path: PathBuf,
        /// The key concerned, as `table[index].key` (or `(file)` when no key applies).
        key: String,
        /// The parser's explanation, with line and column.
        message: String,
    },
    /// The TOML parses but a value is not acceptable.
    #[error("{}: {key}: {message}", path.display())]
    Invalid {
        /// The file.
        path: PathBuf,
        /// The key concerned.
        key: String,
        /// What is wrong with it.
        message: String,
    },
}

impl SiteError {
    /// The key the error is about, if any.
    pub fn key(&self) -> Option<&str> {
        match self {
            SiteError::Read { .. } => None,
            SiteError::Syntax { key, .. } | SiteError::Invalid { key, .. } => Some(key),
        }
    }
}

/// A checked site.
#[derive(Debug, Clone, PartialEq)]
pub struct Site {
    /// The site's name, for logs and (later) MQTT topics.
    pub name: String,
    /// The room.
    pub room: Room,
    /// The units, in file order.
    pub units: Vec<UnitPlacement>,
    /// The zones, in file order.
    pub zones: Vec<Zone>,
}

/// The room the units watch.
#[derive(Debug, Clone, PartialEq)]
pub struct Room {
    /// Floor outline, world metres, counter-clockwise or clockwise.
    pub outline: Vec<Point2<f64>>,
    /// Ceiling height above the floor, metres.
    pub ceiling_m: f64,
}

/// One unit's place in the world.
#[derive(Debug, Clone, PartialEq)]
pub struct UnitPlacement {
    /// The unit id of its frames' headers.
    pub id: UnitId,
    /// The installer's name for it.
    pub name: String,
    /// Camera frame (metres) to world frame.
    pub camera_to_world: Isometry3<f64>,
    /// Beyond this distance from the camera its joints are not trusted, metres.
    pub max_range_m: f64,
    /// Multiplies the unit's measurement noise (a unit known to be noisier, e.g. mounted high).
    pub noise_scale: f64,
}

/// What a zone is, which decides the rules that make sense for it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Deserialize)]
#[serde(rename_all = "kebab-case")]
#[allow(missing_docs)]
pub enum ZoneKind {
    Bed,
    Chair,
    Door,
    Bathroom,
    Aisle,
    Shelf,
    Queue,
    Area,
}

/// How early a bed exit is reported (the vendors' per-patient sensitivity levels).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum BedExitLevel {
    /// Any movement of the body past the bed edge.
    AnyMovement,
    /// Sitting up at the edge of the bed.
    Rising,
    /// Standing beside the bed.
    OutOfBed,
}

/// Per-zone rules, read for the events stage (which is not built yet): parsed and checked now
/// so that a site file written today stays valid.
#[derive(Debug, Clone, PartialEq, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ZoneRules {
    /// Report when more people than this are in the zone.
    pub max_occupancy: Option<u32>,
    /// Report when one person stays longer than this, seconds.
    pub dwell_alert_s: Option<f64>,
    /// Bed exit reporting level (bed zones only).
    pub bed_exit: Option<BedExitLevel>,
    /// Fall detection: the head below this height counts as down, metres.
    pub fall_head_below_m: Option<f64>,
    /// Fall detection: lying still for this long after the drop raises the event, seconds.
    pub fall_still_s: Option<f64>,
    /// A count line across the zone, two floor points (door zones); crossings left to right
    /// of the line's direction count as entries.
    pub count_line: Option<[[f64; 2]; 2]>,
}

/// A named floor area.
#[derive(Debug, Clone, PartialEq)]
pub struct Zone {
    /// Unique name.
    pub name: String,
    /// What it is.
    pub kind: ZoneKind,
    /// Floor polygon, world metres.
    pub polygon: Vec<Point2<f64>>,
    /// Its rules.
    pub rules: ZoneRules,
}

impl Zone {
    /// Whether a floor point lies inside the zone (even-odd rule).
    pub fn contains(&self, p: Point2<f64>) -> bool {
        point_in_polygon(&self.polygon, p)
    }
}

impl Site {
    /// The placement of unit `id`, if the site has it.
    pub fn unit(&self, id: UnitId) -> Option<&UnitPlacement> {
        self.units.iter().find(|u| u.id == id)
    }

    /// Reads and checks a site file.
    ///
    /// # Errors
    /// [`SiteError`], naming the file and the key.
    pub fn load(path: &Path) -> Result<Site, SiteError> {
        let text = std::fs::read_to_string(path).map_err(|source| SiteError::Read {
            path: path.to_path_buf(),
            source,
        })?;
        Site::parse(&text, path)
    }

    /// Parses and checks site TOML; `path` is only used in errors.
    ///
    /// # Errors
    /// [`SiteError::Syntax`] or [`SiteError::Invalid`], naming the key.
    pub fn parse(text: &str, path: &Path) -> Result<Site, SiteError> {
        let raw: RawSite = toml::from_str(text).map_err(|e| {
            let key = e
                .span()
                .map(|s| key_at(text, s.start))
                .unwrap_or_else(|| "(file)".to_string());
            SiteError::Syntax {
                path: path.to_path_buf(),
                key,
                message: e.message().trim().to_string(),
            }
        })?;
        raw.check().map_err(|(key, message)| SiteError::Invalid {
            path: path.to_path_buf(),
            key,
            message,
        })
    }
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawSite {
    name: String,
    room: RawRoom,
    #[serde(default)]
    unit: Vec<RawUnit>,
    #[serde(default)]
    zone: Vec<RawZone>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawRoom {
    outline: Vec<[f64; 2]>,
    ceiling_m: f64,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawUnit {
    id: u16,
    #[serde(default)]
    name: Option<String>,
    position_m: [f64; 3],
    #[serde(default)]
    rpy_deg: Option<[f64; 3]>,
    #[serde(default)]
    quaternion: Option<[f64; 4]>,
    #[serde(default)]
    max_range_m: Option<f64>,
    #[serde(default)]
    noise_scale: Option<f64>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawZone {
    name: String,
    kind: ZoneKind,
    polygon: Vec<[f64; 2]>,
    #[serde(default)]
    rules: ZoneRules,
}

type Check<T> = Result<T, (String, String)>;

fn bad<T>(key: impl Into<String>, message: impl Into<String>) -> Check<T> {
    Err((key.into(), message.into()))
}

fn finite(key: &str, v: &[f64]) -> Check<()> {
    match v.iter().find(|x| !x.is_finite()) {
        Some(x) => bad(key, format!("{x} is not a finite number")),
        None => Ok(()),
    }
}

fn positive(key: String, v: Option<f64>) -> Check<()> {
    match v {
        Some(x) if !(x.is_finite() && x > 0.0) => bad(key, format!("must be > 0, got {x}")),
        _ => Ok(()),
    }
}

fn polygon(key: &str, pts: &[[f64; 2]]) -> Check<Vec<Point2<f64>>> {
    if pts.len() < 3 {
        return bad(
            key,
            format!("a polygon needs at least 3 points, got {}", pts.len()),
        );
    }
    for (i, p) in pts.iter().enumerate() {
        finite(&format!("{key}[{i}]"), p)?;
    }
    let poly: Vec<Point2<f64>> = pts.iter().map(|p| Point2::new(p[0], p[1])).collect();
    let area = signed_area(&poly).abs();
    if area < 1e-4 {
        return bad(key, format!("polygon encloses no area ({area:.6} m^2)"));
    }
    if let Some((i, j)) = self_intersection(&poly) {
        return bad(key, format!("polygon edges {i} and {j} cross each other"));
    }
    Ok(poly)
}

impl RawSite {
    fn check(self) -> Check<Site> {
        if self.name.trim().is_empty() {
            return bad("name", "must not be empty");
        }
        let outline = polygon("room.outline", &self.room.outline)?;
        if !(self.room.ceiling_m.is_finite() && self.room.ceiling_m > 0.0) {
            return bad(
                "room.ceiling_m",
                format!("must be > 0, got {}", self.room.ceiling_m),
            );
        }
        let mut ids = BTreeSet::new();
        let mut units = Vec::with_capacity(self.unit.len());
        for (i, u) in self.unit.into_iter().enumerate() {
            let k = |f: &str| format!("unit[{i}].{f}");
            if !ids.insert(u.id) {
                return bad(k("id"), format!("unit id {} is used twice", u.id));
            }
            finite(&k("position_m"), &u.position_m)?;
            let rotation = match (u.rpy_deg, u.quaternion) {
                (Some(_), Some(_)) => {
                    return bad(
                        format!("unit[{i}]"),
                        "give either rpy_deg or quaternion, not both",
                    )
                }
                (None, None) => {
                    return bad(
                        format!("unit[{i}]"),
                        "missing rotation: give rpy_deg = [roll, pitch, yaw] or quaternion = [w, x, y, z]",
                    )
                }
                (Some(r), None) => {
                    finite(&k("rpy_deg"), &r)?;
                    UnitQuaternion::from_euler_angles(
                        r[0].to_radians(),
                        r[1].to_radians(),
                        r[2].to_radians(),
                    )
                }
                (None, Some(q)) => {
                    finite(&k("quaternion"), &q)?;
                    let q = Quaternion::new(q[0], q[1], q[2], q[3]);
                    let n = q.norm();
                    if (n - 1.0).abs() > 1e-3 {
                        return bad(
                            k("quaternion"),
                            format!("must have unit length (got {n:.4}); normalise it"),
                        );
                    }
                    UnitQuaternion::from_quaternion(q)
                }
            };
            positive(k("max_range_m"), u.max_range_m)?;
            positive(k("noise_scale"), u.noise_scale)?;
            let [x, y, z] = u.position_m;
            units.push(UnitPlacement {
                id: UnitId(u.id),
                name: u.name.unwrap_or_else(|| format!("unit-{}", u.id)),
                camera_to_world: Isometry3::from_parts(Translation3::new(x, y, z), rotation),
                max_range_m: u.max_range_m.unwrap_or(6.0),
                noise_scale: u.noise_scale.unwrap_or(1.0),
            });
        }
        let mut names = BTreeSet::new();
        let mut zones = Vec::with_capacity(self.zone.len());
        for (i, z) in self.zone.into_iter().enumerate() {
            let k = |f: &str| format!("zone[{i}].{f}");
            if z.name.trim().is_empty() {
                return bad(k("name"), "must not be empty");
            }
            if !names.insert(z.name.clone()) {
                return bad(k("name"), format!("zone name {:?} is used twice", z.name));
            }
            let poly = polygon(&k("polygon"), &z.polygon)?;
            if let Some(j) = poly.iter().position(|p| !point_in_polygon(&outline, *p)) {
                return bad(
                    format!("zone[{i}].polygon[{j}]"),
                    format!(
                        "point ({}, {}) lies outside room.outline",
                        poly[j].x, poly[j].y
                    ),
                );
            }
            let r = &z.rules;
            if r.bed_exit.is_some() && z.kind != ZoneKind::Bed {
                return bad(
                    k("rules.bed_exit"),
                    format!(
                        "only bed zones can have a bed exit rule (this one is {:?})",
                        z.kind
                    ),
                );
            }
            positive(k("rules.dwell_alert_s"), r.dwell_alert_s)?;
            positive(k("rules.fall_head_below_m"), r.fall_head_below_m)?;
            positive(k("rules.fall_still_s"), r.fall_still_s)?;
            if let Some(line) = r.count_line {
                finite(&k("rules.count_line"), &line.concat())?;
                if line[0] == line[1] {
                    return bad(k("rules.count_line"), "the two points must differ");
                }
            }
            zones.push(Zone {
                name: z.name,
                kind: z.kind,
                polygon: poly,
                rules: z.rules,
            });
        }
        Ok(Site {
            name: self.name,
            room: Room {
                outline,
                ceiling_m: self.room.ceiling_m,
            },
            units,
            zones,
        })
    }
}

fn signed_area(p: &[Point2<f64>]) -> f64 {
    let n = p.len();
    (0..n)
        .map(|i| {
            let (a, b) = (p[i], p[(i + 1) % n]);
            a.x * b.y - b.x * a.y
        })
        .sum::<f64>()
        / 2.0
}

/// Even-odd test; points on an edge count as inside (a zone may share the room's wall).
pub fn point_in_polygon(poly: &[Point2<f64>], p: Point2<f64>) -> bool {
    let n = poly.len();
    let mut inside = false;
    for i in 0..n {
        let (a, b) = (poly[i], poly[(i + 1) % n]);
        // On the edge (within a millimetre).
        let ab = b - a;
        let ap = p - a;
        let len2 = ab.norm_squared();
        if len2 > 0.0 {
            let t = (ap.dot(&ab) / len2).clamp(0.0, 1.0);
            if (ap - ab * t).norm() < 1e-3 {
                return true;
            }
        }
        if (a.y > p.y) != (b.y > p.y) {
            let x = a.x + (p.y - a.y) / (b.y - a.y) * (b.x - a.x);
            if p.x < x {
                inside = !inside;
            }
        }
    }
    inside
}

/// The first pair of non-adjacent edges that properly cross, if any.
fn self_intersection(p: &[Point2<f64>]) -> Option<(usize, usize)> {
    let n = p.len();
    let cross = |o: Point2<f64>, a: Point2<f64>, b: Point2<f64>| {
        (a.x - o.x) * (b.y - o.y) - (a.y - o.y) * (b.x - o.x)
    };
    for i in 0..n {
        for j in i + 1..n {
            if j == i + 1 || (i == 0 && j == n - 1) {
                continue;
            }
            let (a, b, c, d) = (p[i], p[(i + 1) % n], p[j], p[(j + 1) % n]);
            let (d1, d2) = (cross(a, b, c), cross(a, b, d));
            let (d3, d4) = (cross(c, d, a), cross(c, d, b));
            if d1 * d2 < 0.0 && d3 * d4 < 0.0 {
                return Some((i, j));
            }
        }
    }
    None
}

/// The dotted key of the TOML text at byte `offset`: the enclosing table header (with the
/// index of an array of tables) and the key on that line, e.g. `unit[1].position_m`.
fn key_at(text: &str, offset: usize) -> String {
    let mut table = String::new();
    let mut counts: std::collections::HashMap<String, usize> = std::collections::HashMap::new();
    let mut pos = 0;
    let mut line_key = None;
    for line in text.split_inclusive('\n') {
        pos += line.len();
        let t = line.trim();
        if let Some(name) = t.strip_prefix("[[").and_then(|r| r.split("]]").next()) {
            let name = name.trim().to_string();
            let c = counts.entry(name.clone()).or_insert(0);
            table = format!("{name}[{c}]");
            *c += 1;
        } else if let Some(name) = t.strip_prefix('[').and_then(|r| r.split(']').next()) {
            let name = name.trim();
            // `[zone.rules]` belongs to the latest `[[zone]]`.
            table = match name.split_once('.') {
                Some((parent, child)) if counts.contains_key(parent) => {
                    format!("{parent}[{}].{child}", counts[parent].saturating_sub(1))
                }
                _ => name.to_string(),
            };
        }
        if offset < pos || pos == text.len() {
            line_key = t
                .split_once('=')
                .map(|(k, _)| k.trim().trim_matches('"').to_string())
                .filter(|k| !k.is_empty() && !k.starts_with('['));
            break;
        }
    }
    match (table.is_empty(), line_key) {
        (true, Some(k)) => k,
        (false, Some(k)) => format!("{table}.{k}"),
        (false, None) => table,
        (true, None) => "(file)".to_string(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const EXAMPLE: &str = include_str!("../examples/site.toml");

    fn parse(text: &str) -> Result<Site, SiteError> {
        Site::parse(text, Path::new("site.toml"))
    }

    #[test]
    fn the_example_parses() {
        let s = parse(EXAMPLE).unwrap();
        assert_eq!(s.name, "ward-3-east");
        assert_eq!(s.units.len(), 3);
        assert_eq!(s.units[1].id, UnitId(2));
        // Straight down: the camera's forward axis is world -z, the unit sits at 2.8 m.
        let u = &s.units[0];
        let fwd = u.camera_to_world.rotation * nalgebra::Vector3::z();
        assert!((fwd - nalgebra::Vector3::new(0.0, 0.0, -1.0)).norm() < 1e-9);
        let floor = u.camera_to_world * nalgebra::Point3::new(0.0, 0.0, 2.8);
        assert!(floor.z.abs() < 1e-9, "{floor}");
        let bed = s.zones.iter().find(|z| z.kind == ZoneKind::Bed).unwrap();
        assert_eq!(bed.rules.bed_exit, Some(BedExitLevel::Rising));
        assert!(bed.contains(Point2::new(1.0, 1.0)));
        assert!(!bed.contains(Point2::new(5.0, 3.0)));
    }

    fn err(text: &str) -> (String, String) {
        let e = parse(text).unwrap_err();
        (e.key().unwrap_or("").to_string(), e.to_string())
    }

    #[test]
    fn bad_files_name_the_key() {
        let swap = |from: &str, to: &str| {
            assert!(EXAMPLE.contains(from), "{from}");
            EXAMPLE.replacen(from, to, 1)
        };
        let cases = [
            (
                swap("position_m = [4.5, 2.0, 2.8]", "position_m = [4.5, 2.0]"),
                "unit[1].position_m",
            ),
            (
                swap(
                    "position_m = [4.5, 2.0, 2.8]",
                    "position_m = [4.5, \"x\", 2.8]",
                ),
                "unit[1].position_m",
            ),
            (
                swap(
                    "position_m = [4.5, 2.0, 2.8]",
                    "positon_m = [4.5, 2.0, 2.8]",
                ),
                "unit[1].positon_m",
            ),
            (swap("id = 2", "id = 1"), "unit[1].id"),
            (swap("id = 2", "id = -2"), "unit[1].id"),
            (swap("kind = \"bed\"", "kind = \"sofa\""), "zone[0].kind"),
            (
                swap("bed_exit = \"rising\"", "bed_exit = \"maybe\""),
                "zone[0].rules.bed_exit",
            ),
            (
                swap("dwell_alert_s = 600.0", "dwell_alert_s = -1.0"),
                "zone[1].rules.dwell_alert_s",
            ),
            (swap("ceiling_m = 2.8", "ceiling_m = 0.0"), "room.ceiling_m"),
            (
                swap(
                    "[[0.2, 0.2], [2.2, 0.2], [2.2, 1.2], [0.2, 1.2]]",
                    "[[0.2, 0.2], [20.0, 0.2], [2.2, 1.2]]",
                ),
                "zone[0].polygon[1]",
            ),
            (
                swap(
                    "[[0.2, 0.2], [2.2, 0.2], [2.2, 1.2], [0.2, 1.2]]",
                    "[[0.2, 0.2], [2.2, 1.2], [2.2, 0.2], [0.2, 1.2]]",
                ),
                "zone[0].polygon",
            ),
            (
                swap(
                    "rpy_deg = [180.0, 0.0, 90.0]",
                    "quaternion = [1.0, 1.0, 0.0, 0.0]",
                ),
                "unit[1].quaternion",
            ),
            (swap("rpy_deg = [180.0, 0.0, 90.0]", ""), "unit[1]"),
        ];
        for (text, key) in cases {
            let (k, msg) = err(&text);
            assert_eq!(k, key, "{msg}");
            assert!(msg.starts_with("site.toml: "), "{msg}");
        }
        let (_, msg) = err(&swap("rpy_deg = [180.0, 0.0, 90.0]", ""));
        assert!(
            msg.contains("rpy_deg") && msg.contains("quaternion"),
            "{msg}"
        );
    }

    #[test]
    fn a_bed_exit_rule_needs_a_bed() {
        let text = EXAMPLE.replacen("dwell_alert_s = 600.0", "bed_exit = \"rising\"", 1);
        let (k, msg) = err(&text);
        assert_eq!(k, "zone[1].rules.bed_exit");
        assert!(msg.contains("only bed zones"), "{msg}");
    }

    #[test]
    fn missing_file_names_it() {
        let e = Site::load(Path::new("/nonexistent/site.toml")).unwrap_err();
        assert!(e.to_string().contains("/nonexistent/site.toml"));
    }
}
