//! The host's side of the demo ward: its site file (room, units, zones in the host's z-up
//! frame) and the units' key files, written where the host process reads them.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use edge::epoch::EpochFile;
use host::state::HostState;
use nalgebra::{Isometry3, Point3};
use protocol::{UnitId, UnitKey};
use rand::{RngCore, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::world::ward::Ward;

/// A world floor point (x, z) in the host's floor coordinates.
fn host_floor(x: f32, z: f32) -> [f32; 2] {
    let p = Ward::host_from_world() * Point3::new(x, 0.0, z);
    [p.x, p.y]
}

fn polygon(points: &[[f32; 2]]) -> String {
    let inner: Vec<String> = points
        .iter()
        .map(|p| format!("[{:.3}, {:.3}]", p[0], p[1]))
        .collect();
    format!("[{}]", inner.join(", "))
}

/// The unit's camera-to-world pose in the host's frame.
pub fn host_pose(ward: &Ward, camera: usize) -> Option<Isometry3<f32>> {
    Some(Ward::host_from_world() * ward.units.get(camera)?)
}

/// The head speed a fall on an exercise mat must reach, as the host measures it (over 0.2 s
/// steps of a fused track, which adds its noise to the true speed), m/s: the suite's falls
/// measure 2.4-3.9 m/s, its people lying down on purpose up to 1.6 m/s (their true speed is
/// about 1.1 m/s; an inertial sensor on the trunk separates falls from lying down at about
/// 1.3 m/s, Bourke et al., Med. Eng. Phys. 2008).
pub const MAT_FALL_MIN_SPEED_M_S: f64 = 2.0;

/// The name of the site's zone of bed `i` of the ward (`bed`, then `bed-2`, `bed-3`, ...).
pub fn bed_zone_name(i: usize) -> String {
    if i == 0 {
        "bed".to_string()
    } else {
        format!("bed-{}", i + 1)
    }
}

/// The site file of the ward with units `1..=units` on the ward's first cameras.
pub fn site_toml(ward: &Ward, units: usize, bed_exit: &str) -> String {
    let r = &ward.room;
    let mut s = String::new();
    let _ = writeln!(
        s,
        "# Written by `tools demo`: the simulated ward (tools/src/world/ward.rs) in the host's\n\
         # frame (x, y on the floor, z up).\nname = \"demo-ward\"\n\n[room]\noutline = {}\n\
         ceiling_m = {:.2}\n",
        polygon(&[
            host_floor(r.min.x, r.min.z),
            host_floor(r.max.x, r.min.z),
            host_floor(r.max.x, r.max.z),
            host_floor(r.min.x, r.max.z),
        ]),
        r.max.y
    );
    for i in 0..units.min(ward.units.len()) {
        let Some(pose) = host_pose(ward, i) else {
            continue;
        };
        let t = pose.translation.vector;
        let q = pose.rotation.quaternion();
        let _ = writeln!(
            s,
            "[[unit]]\nid = {}\nname = \"ceiling-{}\"\nposition_m = [{:.4}, {:.4}, {:.4}]\n\
             quaternion = [{:.6}, {:.6}, {:.6}, {:.6}]\n",
            i + 1,
            i + 1,
            t.x,
            t.y,
            t.z,
            q.w,
            q.i,
            q.j,
            q.k
        );
    }
    for (i, outline) in ward.beds.iter().enumerate() {
        let bed: Vec<[f32; 2]> = outline.iter().map(|p| host_floor(p[0], p[1])).collect();
        let _ = writeln!(
            s,
            "[[zone]]\nname = \"{}\"\nkind = \"bed\"\npolygon = {}\n[zone.rules]\n\
             bed_exit = \"{bed_exit}\"\n# Lying in bed is no fall; a head below the mattress is.\n\
             fall_head_below_m = 0.35\nfall_still_s = 2.0\n",
            bed_zone_name(i),
            polygon(&bed)
        );
    }
    for (i, mat) in ward.mats.iter().enumerate() {
        let outline: Vec<[f32; 2]> = mat.iter().map(|p| host_floor(p[0], p[1])).collect();
        let _ = writeln!(
            s,
            "[[zone]]\nname = \"mat-{}\"\nkind = \"mat\"\npolygon = {}\n[zone.rules]\n\
             # Lying down on purpose keeps the head slower than a fall's drop.\n\
             fall_min_speed_m_s = {MAT_FALL_MIN_SPEED_M_S}\n",
            i + 1,
            polygon(&outline)
        );
    }
    for (i, door) in ward.bathroom_doors.iter().enumerate() {
        let outline: Vec<[f32; 2]> = door.iter().map(|p| host_floor(p[0], p[1])).collect();
        let _ = writeln!(
            s,
            "[[zone]]\nname = \"bathroom-door-{}\"\nkind = \"bathroom\"\npolygon = {}\n\
             # A door into a room no unit sees: whoever comes out is who went in.\n",
            i + 1,
            polygon(&outline)
        );
    }
    let door = [
        host_floor(0.0, 0.0),
        host_floor(1.2, 0.0),
        host_floor(1.2, 1.2),
        host_floor(0.0, 1.2),
    ];
    let _ = writeln!(
        s,
        "[[zone]]\nname = \"door\"\nkind = \"door\"\npolygon = {}\n[zone.rules]\n\
         count_line = {}\n",
        polygon(&door),
        polygon(&[host_floor(1.0, 0.0), host_floor(1.0, 1.2)])
    );
    s
}

/// A deterministic key per unit, for runs in simulated time whose datagrams never leave the
/// process (the live demo makes random ones, as a site does).
pub fn demo_key(seed: u64, unit: UnitId) -> UnitKey {
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ (u64::from(unit.0) << 32) ^ 0x6b65_7973);
    let mut bytes = [0u8; 32];
    rng.fill_bytes(&mut bytes);
    UnitKey::from_bytes(bytes)
}

/// What [`write`] set up in the demo's directory.
#[derive(Debug)]
pub struct DemoFiles {
    /// Each unit's key, as the host's key directory holds it.
    pub keys: Vec<(UnitId, UnitKey)>,
    /// Each unit's boot epoch file (`state/unit-NNNN/epoch`).
    pub epoch_files: Vec<PathBuf>,
    /// The host's state directory (`state/host`).
    pub host_state: PathBuf,
}

/// Writes `site.toml` into `dir` and enrols the units: `keys/unit-NNNN.key` (a new random key
/// where there is none; an existing key is kept), each unit's boot epoch file and the host's
/// state file, created with a new key and kept otherwise (a kept key must keep its epochs).
///
/// # Errors
/// I/O errors, naming the file.
pub fn write(dir: &Path, ward: &Ward, units: usize) -> Result<DemoFiles> {
    let keys_dir = dir.join("keys");
    std::fs::create_dir_all(&keys_dir)
        .with_context(|| format!("creating {}", keys_dir.display()))?;
    let site = dir.join("site.toml");
    std::fs::write(&site, site_toml(ward, units, "rising"))
        .with_context(|| format!("writing {}", site.display()))?;
    let host_state = dir.join("state").join("host");
    std::fs::create_dir_all(&host_state)
        .with_context(|| format!("creating {}", host_state.display()))?;
    let mut all_new = true;
    let mut files = DemoFiles {
        keys: Vec::new(),
        epoch_files: Vec::new(),
        host_state,
    };
    for i in 0..units {
        let id = UnitId(u16::try_from(i + 1).unwrap_or(u16::MAX));
        let path = keys_dir.join(host::keys::file_name_for(id));
        let state = dir.join("state").join(format!("unit-{:04}", id.0));
        std::fs::create_dir_all(&state).with_context(|| format!("creating {}", state.display()))?;
        let epoch_file = EpochFile::path_in(&state);
        let key = match std::fs::read_to_string(&path) {
            Ok(text) => {
                all_new = false;
                host::keys::parse_key(&path, &text)?
            }
            Err(_) => {
                let mut bytes = [0u8; 32];
                rand::rng().fill_bytes(&mut bytes);
                let key = UnitKey::from_bytes(bytes);
                std::fs::write(&path, format!("{}\n", hex::encode(key.as_bytes())))
                    .with_context(|| format!("writing {}", path.display()))?;
                // Only a new key gets a new epoch file; a kept key without one is the unit's
                // error to report at start.
                if let Err(e) = EpochFile::create(&epoch_file) {
                    if !matches!(e, edge::epoch::EpochError::Exists { .. }) {
                        return Err(e.into());
                    }
                }
                key
            }
        };
        files.keys.push((id, key));
        files.epoch_files.push(epoch_file);
    }
    if all_new && !HostState::path_in(&files.host_state).exists() {
        HostState::create(&files.host_state)?;
    }
    Ok(files)
}
