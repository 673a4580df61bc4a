//! Reading the units to calibrate from a site file, and writing the estimated poses back
//! into it.
//!
//! Calibration is what gives units their poses, so the input may leave them out: a unit
//! needs only its `id` here, and `position_m` with `rpy_deg` or `quaternion` are read as an
//! initial pose when present. The output is the same file edited in place (with
//! `toml_edit`, so comments, zones and layout survive), each unit's `position_m` and rotation
//! replaced, and checked by loading it as the host does ([`crate::site::Site::parse`]).

use std::path::Path;

use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion};
use protocol::UnitId;
use toml_edit::{Array, DocumentMut, Item, Table};

use super::CalibrateError;

/// How a unit's rotation is written.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RotationKey {
    /// `rpy_deg = [roll, pitch, yaw]`.
    RpyDeg,
    /// `quaternion = [w, x, y, z]`.
    Quaternion,
}

/// One `[[unit]]` of the site file.
#[derive(Debug, Clone, PartialEq)]
pub struct SiteUnit {
    /// Its id.
    pub id: UnitId,
    /// Its name (`unit-<id>` when the file gives none).
    pub name: String,
    /// The pose the file gives, if it gives one.
    pub initial: Option<Isometry3<f64>>,
    /// How the file writes its rotation (`rpy_deg` when it gives none).
    pub rotation_key: RotationKey,
    /// The angles as the file writes them, if it uses `rpy_deg`: the output writes the new
    /// angles in the same turn (a roll of 182 degrees stays 182, not -178).
    pub rpy_deg: Option<[f64; 3]>,
}

fn bad(path: &Path, key: String, message: impl Into<String>) -> CalibrateError {
    CalibrateError::SiteFile {
        path: path.to_path_buf(),
        key,
        message: message.into(),
    }
}

fn numbers<const N: usize>(
    item: &Item,
    path: &Path,
    key: &str,
) -> Result<[f64; N], CalibrateError> {
    let arr = item.as_array().ok_or_else(|| {
        bad(
            path,
            key.to_string(),
            format!("must be an array of {N} numbers"),
        )
    })?;
    let v: Vec<f64> = arr
        .iter()
        .map(|x| x.as_float().or_else(|| x.as_integer().map(|i| i as f64)))
        .collect::<Option<Vec<f64>>>()
        .filter(|v| v.len() == N && v.iter().all(|x| x.is_finite()))
        .ok_or_else(|| {
            bad(
                path,
                key.to_string(),
                format!("must be an array of {N} finite numbers"),
            )
        })?;
    let mut out = [0.0; N];
    out.copy_from_slice(&v);
    Ok(out)
}

fn units_of<'a>(
    doc: &'a DocumentMut,
    path: &Path,
) -> Result<&'a toml_edit::ArrayOfTables, CalibrateError> {
    doc.get("unit")
        .and_then(Item::as_array_of_tables)
        .filter(|u| !u.is_empty())
        .ok_or_else(|| {
            bad(
                path,
                "unit".into(),
                "the site file has no [[unit]] tables to calibrate",
            )
        })
}

/// Reads the units of a site file's text; `path` is only used in errors.
///
/// # Errors
/// [`CalibrateError::SiteFile`] naming the key: TOML that does not parse, no units, a unit
/// without a valid id, a duplicate id, or half a pose (a position without a rotation).
pub fn read_units(text: &str, path: &Path) -> Result<Vec<SiteUnit>, CalibrateError> {
    let doc: DocumentMut = text
        .parse()
        .map_err(|e: toml_edit::TomlError| bad(path, "(file)".into(), e.to_string()))?;
    let mut out: Vec<SiteUnit> = Vec::new();
    for (i, t) in units_of(&doc, path)?.iter().enumerate() {
        let k = |f: &str| format!("unit[{i}].{f}");
        let id = t
            .get("id")
            .and_then(Item::as_integer)
            .and_then(|v| u16::try_from(v).ok())
            .ok_or_else(|| bad(path, k("id"), "must be a unit id, 0..=65535"))?;
        if out.iter().any(|u| u.id.0 == id) {
            return Err(bad(path, k("id"), format!("unit id {id} is used twice")));
        }
        let name = t
            .get("name")
            .and_then(Item::as_str)
            .map_or_else(|| format!("unit-{id}"), str::to_string);
        let position = t
            .get("position_m")
            .map(|p| numbers::<3>(p, path, &k("position_m")))
            .transpose()?;
        let rpy = t
            .get("rpy_deg")
            .map(|p| numbers::<3>(p, path, &k("rpy_deg")))
            .transpose()?;
        let quat = t
            .get("quaternion")
            .map(|p| numbers::<4>(p, path, &k("quaternion")))
            .transpose()?;
        let rotation = match (rpy, quat) {
            (Some(_), Some(_)) => {
                return Err(bad(
                    path,
                    format!("unit[{i}]"),
                    "give either rpy_deg or quaternion, not both",
                ))
            }
            (Some(r), None) => Some(UnitQuaternion::from_euler_angles(
                r[0].to_radians(),
                r[1].to_radians(),
                r[2].to_radians(),
            )),
            (None, Some(q)) => {
                let q = Quaternion::new(q[0], q[1], q[2], q[3]);
                if q.norm() < 1e-6 {
                    return Err(bad(path, k("quaternion"), "must not be zero"));
                }
                Some(UnitQuaternion::from_quaternion(q))
            }
            (None, None) => None,
        };
        let initial = match (position, rotation) {
            (Some([x, y, z]), Some(r)) => {
                Some(Isometry3::from_parts(Translation3::new(x, y, z), r))
            }
            (None, None) => None,
            _ => {
                return Err(bad(
                    path,
                    format!("unit[{i}]"),
                    "give both position_m and a rotation (rpy_deg or quaternion) as the initial pose, or neither",
                ))
            }
        };
        out.push(SiteUnit {
            id: UnitId(id),
            name,
            initial,
            rotation_key: if quat.is_some() {
                RotationKey::Quaternion
            } else {
                RotationKey::RpyDeg
            },
            rpy_deg: rpy,
        });
    }
    Ok(out)
}

/// `x` rounded to `decimals` places (0.1 mm and 0.0001 degrees are far below what the
/// calibration resolves, and keep the file readable).
fn round(x: f64, decimals: i32) -> f64 {
    let f = 10f64.powi(decimals);
    let r = (x * f).round() / f;
    // No "-0.0" in the file.
    if r == 0.0 {
        0.0
    } else {
        r
    }
}

fn array(v: &[f64], decimals: i32) -> Item {
    let mut a = Array::new();
    for x in v {
        a.push(round(*x, decimals));
    }
    toml_edit::value(a)
}

fn set_pose(t: &mut Table, pose: &Isometry3<f64>, key: RotationKey, near: Option<[f64; 3]>) {
    let p = pose.translation.vector;
    t["position_m"] = array(&[p.x, p.y, p.z], 4);
    match key {
        RotationKey::RpyDeg => {
            let (r, pi, y) = pose.rotation.euler_angles();
            let mut deg = [r.to_degrees(), pi.to_degrees(), y.to_degrees()];
            if let Some(old) = near {
                for (d, o) in deg.iter_mut().zip(old) {
                    *d += 360.0 * ((o - *d) / 360.0).round();
                }
            }
            t.remove("quaternion");
            t["rpy_deg"] = array(&deg, 4);
        }
        RotationKey::Quaternion => {
            // The same rotation either sign; w >= 0 reads more easily.
            let q = pose.rotation.quaternion();
            let s = if q.w < 0.0 { -1.0 } else { 1.0 };
            t.remove("rpy_deg");
            t["quaternion"] = array(&[s * q.w, s * q.i, s * q.j, s * q.k], 8);
        }
    }
}

/// The site file `text` with the units' poses replaced by `poses` (units not listed keep
/// theirs) and `header` comment lines put first, checked by loading it as the host does.
///
/// # Errors
/// [`CalibrateError::SiteFile`] when the text does not parse, or
/// [`CalibrateError::Output`] when the result does not load as a site.
pub fn write_poses(
    text: &str,
    path: &Path,
    poses: &[(UnitId, Isometry3<f64>)],
    header: &[String],
) -> Result<String, CalibrateError> {
    let mut doc: DocumentMut = text
        .parse()
        .map_err(|e: toml_edit::TomlError| bad(path, "(file)".into(), e.to_string()))?;
    let units = read_units(text, path)?;
    let tables = doc
        .get_mut("unit")
        .and_then(Item::as_array_of_tables_mut)
        .ok_or_else(|| bad(path, "unit".into(), "the site file has no [[unit]] tables"))?;
    for (t, u) in tables.iter_mut().zip(&units) {
        if let Some((_, pose)) = poses.iter().find(|(id, _)| *id == u.id) {
            set_pose(t, pose, u.rotation_key, u.rpy_deg);
        }
    }
    let mut out = String::new();
    for h in header {
        out.push_str("# ");
        out.push_str(h);
        out.push('\n');
    }
    out.push_str(&doc.to_string());
    crate::site::Site::parse(&out, path).map_err(|e| CalibrateError::Output {
        message: e.to_string(),
    })?;
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    const EXAMPLE: &str = include_str!("../../examples/site.toml");

    #[test]
    fn reads_the_example_and_writes_it_back_loadable() {
        let p = Path::new("site.toml");
        let units = read_units(EXAMPLE, p).unwrap();
        assert_eq!(units.len(), 3);
        assert_eq!(units[2].rotation_key, RotationKey::Quaternion);
        let site = crate::site::Site::parse(EXAMPLE, p).unwrap();
        for (u, s) in units.iter().zip(&site.units) {
            let i = u.initial.unwrap();
            assert!(i.rotation.angle_to(&s.camera_to_world.rotation) < 1e-9);
        }
        let moved = Isometry3::from_parts(
            Translation3::new(1.23456, 2.0, 2.75),
            UnitQuaternion::from_euler_angles(-3.1, 0.02, 0.5),
        );
        let out = write_poses(
            EXAMPLE,
            p,
            &[(UnitId(1), moved), (UnitId(3), moved)],
            &["calibrated".into()],
        )
        .unwrap();
        assert!(out.starts_with("# calibrated\n"));
        // Zones and comments survive.
        assert!(out.contains("[[zone]]") && out.contains("# Event thresholds"));
        let s = crate::site::Site::parse(&out, p).unwrap();
        for id in [0, 2] {
            let c = s.units[id].camera_to_world;
            assert!((c.translation.x - 1.2346).abs() < 1e-9);
            assert!(c.rotation.angle_to(&moved.rotation).to_degrees() < 1e-3);
        }
        assert_eq!(s.units[1], site.units[1]);
        // Angles keep the file's turn: roll 180 in, about 182.4 out (not -177.6).
        assert!(out.contains("rpy_deg = [182.38"), "{out}");
    }

    #[test]
    fn poses_are_optional_but_not_half_given() {
        let p = Path::new("s.toml");
        let text = "name = \"x\"\n[room]\noutline = [[0.0, 0.0], [4.0, 0.0], [4.0, 4.0]]\nceiling_m = 3.0\n[[unit]]\nid = 4\n";
        let u = read_units(text, p).unwrap();
        assert_eq!(u[0].initial, None);
        assert_eq!(u[0].name, "unit-4");
        let half = format!("{text}position_m = [1.0, 1.0, 2.0]\n");
        let e = read_units(&half, p).unwrap_err().to_string();
        assert!(e.contains("unit[0]") && e.contains("both"), "{e}");
        let e = read_units("name = \"x\"\n", p).unwrap_err().to_string();
        assert!(e.contains("[[unit]]"), "{e}");
        let e = read_units("name = \n", p).unwrap_err().to_string();
        assert!(e.contains("s.toml"), "{e}");
        let dup = format!("{text}[[unit]]\nid = 4\n");
        assert!(read_units(&dup, p)
            .unwrap_err()
            .to_string()
            .contains("twice"));
    }
}
