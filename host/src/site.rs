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
    /// Site-wide event thresholds (`[events]`); zones may override some.
    pub events: EventSettings,
    /// Where to publish tracks, events and unit health (`[mqtt]`), if anywhere.
    pub mqtt: Option<MqttSettings>,
    /// Where to POST events (`[[webhook]]`), in file order.
    pub webhooks: Vec<WebhookSettings>,
}

/// One webhook receiver (`[[webhook]]`) of [`crate::output::webhook`]: the events of some
/// kinds POSTed to one URL, signed with a shared secret. `name`, `url` and `secret_file`
/// are required.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WebhookSettings {
    /// The receiver's name, unique in the site file: its outbox folder, its label in the
    /// logs and metrics (letters, digits, `-`, `_`).
    pub name: String,
    /// `http://...` or `https://...`.
    pub url: String,
    /// The event kinds it gets (`fall`, `bed_exit`, ...); empty or absent: every kind.
    #[serde(default)]
    pub kinds: Vec<String>,
    /// A file whose first line is the HMAC-SHA256 key (at least 16 bytes). Never the key
    /// itself: the site file is recorded into every MCAP file. Relative to the site file.
    pub secret_file: PathBuf,
    /// A PEM file of CA certificates trusted for `https` besides the system's. Relative to
    /// the site file.
    #[serde(default)]
    pub ca_file: Option<PathBuf>,
    /// How long one attempt may take, seconds.
    #[serde(default = "webhook_defaults::timeout_s")]
    pub timeout_s: f64,
    /// Longest wait between attempts, seconds (waits double from 1 s).
    #[serde(default = "webhook_defaults::retry_max_s")]
    pub retry_max_s: f64,
    /// An event still undelivered this long after it was raised is moved to the outbox's
    /// `failed/` folder (kept, logged and counted, no longer tried), hours.
    #[serde(default = "webhook_defaults::give_up_after_h")]
    pub give_up_after_h: f64,
}

mod webhook_defaults {
    pub fn timeout_s() -> f64 {
        10.0
    }
    pub fn retry_max_s() -> f64 {
        300.0
    }
    pub fn give_up_after_h() -> f64 {
        72.0
    }
}

/// The MQTT output (`[mqtt]`): the broker and the topic layout of
/// [`crate::output::mqtt`]. Only `host` is required.
///
/// Topics are `<topic_prefix>/<site name>/<room>/...`; the site name, `room` and every level
/// of the prefix must be valid topic levels (no `+`, `#` or `/` in a level, not empty).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MqttSettings {
    /// Broker host name or address.
    pub host: String,
    /// Broker TCP port.
    #[serde(default = "mqtt_defaults::port")]
    pub port: u16,
    /// MQTT client id; every host on a broker needs its own. Default
    /// `ceiling-pose-<site>-<room>`.
    #[serde(default)]
    pub client_id: Option<String>,
    /// First topic levels, e.g. `ceiling-pose` or `hospital-a/ceiling-pose`.
    #[serde(default = "mqtt_defaults::topic_prefix")]
    pub topic_prefix: String,
    /// The room's topic level (one host serves one room of the site).
    #[serde(default = "mqtt_defaults::room")]
    pub room: String,
    /// QoS of the periodic tracks messages (0: the next one replaces a lost one anyway).
    #[serde(default)]
    pub qos_tracks: u8,
    /// QoS of events (1: at least once; receivers drop duplicates by event id).
    #[serde(default = "mqtt_defaults::one")]
    pub qos_events: u8,
    /// QoS of the retained unit health and host status messages.
    #[serde(default = "mqtt_defaults::one")]
    pub qos_health: u8,
    /// Tracks messages per second.
    #[serde(default = "mqtt_defaults::tracks_rate_hz")]
    pub tracks_rate_hz: f64,
    /// Unit health is published (retained) this often, seconds.
    #[serde(default = "mqtt_defaults::health_every_s")]
    pub health_every_s: f64,
    /// MQTT keep-alive, seconds: the broker declares the host gone (and publishes its last
    /// will) after 1.5 times this without a packet.
    #[serde(default = "mqtt_defaults::keep_alive_s")]
    pub keep_alive_s: u16,
    /// Longest wait between reconnection attempts, seconds (waits double from 0.5 s).
    #[serde(default = "mqtt_defaults::reconnect_max_s")]
    pub reconnect_max_s: f64,
    /// User name, if the broker wants one.
    #[serde(default)]
    pub username: Option<String>,
    /// A file holding the password (first line). Never the password itself: the site file
    /// is recorded into every MCAP file. A relative path is relative to the site file.
    #[serde(default)]
    pub password_file: Option<PathBuf>,
    /// Publish Home Assistant MQTT discovery configs and the states they read
    /// ([`crate::output::ha`]).
    #[serde(default = "mqtt_defaults::yes")]
    pub discovery: bool,
    /// The discovery topic prefix (Home Assistant's default).
    #[serde(default = "mqtt_defaults::discovery_prefix")]
    pub discovery_prefix: String,
    /// TLS to the broker (rustls; the broker's TLS port is usually 8883).
    #[serde(default)]
    pub tls: bool,
    /// PEM file of the CAs that may sign the broker's certificate; none: the system's CA
    /// store. Relative to the site file.
    #[serde(default)]
    pub ca_file: Option<PathBuf>,
    /// PEM file of the host's client certificate (chain), for brokers that require one;
    /// with `client_key_file`. Relative to the site file.
    #[serde(default)]
    pub client_cert_file: Option<PathBuf>,
    /// PEM file of the client certificate's private key. Relative to the site file.
    #[serde(default)]
    pub client_key_file: Option<PathBuf>,
}

impl MqttSettings {
    /// The client id: the configured one or `ceiling-pose-<site>-<room>`.
    pub fn client_id_for(&self, site: &str) -> String {
        self.client_id
            .clone()
            .unwrap_or_else(|| format!("ceiling-pose-{site}-{}", self.room))
    }
}

mod mqtt_defaults {
    pub fn yes() -> bool {
        true
    }
    pub fn discovery_prefix() -> String {
        "homeassistant".to_string()
    }
    pub fn port() -> u16 {
        1883
    }
    pub fn topic_prefix() -> String {
        "ceiling-pose".to_string()
    }
    pub fn room() -> String {
        "room".to_string()
    }
    pub fn one() -> u8 {
        1
    }
    pub fn tracks_rate_hz() -> f64 {
        2.0
    }
    pub fn health_every_s() -> f64 {
        5.0
    }
    pub fn keep_alive_s() -> u16 {
        30
    }
    pub fn reconnect_max_s() -> f64 {
        10.0
    }
}

/// Site-wide event thresholds: the `[events]` table and its `[events.fall]` and
/// `[events.bed_exit]` sub-tables. Every key is optional; the defaults are what
/// `host/examples/site.toml` spells out.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EventSettings {
    /// A person must stay inside (or outside) a zone this long before an entry (exit)
    /// counts, seconds: one step over a boundary and back is not an event.
    pub zone_debounce_s: f64,
    /// A count line only counts a person once they are this far past it, metres: someone
    /// standing on the line does not count over and over.
    pub line_hysteresis_m: f64,
    /// Fall detection.
    pub fall: FallSettings,
    /// Bed exit detection.
    pub bed_exit: BedExitSettings,
}

impl Default for EventSettings {
    fn default() -> Self {
        EventSettings {
            zone_debounce_s: 0.5,
            line_hysteresis_m: 0.15,
            fall: FallSettings::default(),
            bed_exit: BedExitSettings::default(),
        }
    }
}

/// Fall detection thresholds (`[events.fall]`): a rapid drop of the head and torso to the
/// floor, then lying still.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FallSettings {
    /// The head below this height counts as down, metres (a zone's `fall_head_below_m`
    /// overrides it there).
    pub head_below_m: f64,
    /// ... and the torso below this one, metres.
    pub torso_below_m: f64,
    /// The head must have dropped at least this far ...
    pub min_drop_m: f64,
    /// ... within this long before it was down, seconds ...
    pub drop_window_s: f64,
    /// ... at a peak downward speed of at least this, m/s (sitting or lying down is slower).
    pub min_speed_m_s: f64,
    /// Lying still this long after the drop raises the event, seconds (a zone's
    /// `fall_still_s` overrides it there).
    pub still_s: f64,
    /// "Still": the head moves less than this up and down over `still_s`, metres ...
    pub still_m: f64,
    /// ... and the body less than this over the floor, metres.
    pub still_floor_m: f64,
    /// The fall is over (a `fall_cleared` event) once the head is back above this, metres.
    pub recover_head_above_m: f64,
    /// A fall within this distance of one raised in the last `same_fall_s` is that fall
    /// again (a second track of the fallen person), not a new alarm, metres ...
    pub same_fall_m: f64,
    /// ... seconds.
    pub same_fall_s: f64,
}

impl Default for FallSettings {
    fn default() -> Self {
        FallSettings {
            head_below_m: 0.6,
            torso_below_m: 0.6,
            min_drop_m: 0.4,
            drop_window_s: 1.5,
            min_speed_m_s: 1.0,
            still_s: 1.0,
            still_m: 0.2,
            still_floor_m: 0.4,
            recover_head_above_m: 1.0,
            same_fall_m: 1.2,
            same_fall_s: 30.0,
        }
    }
}

/// Bed exit thresholds (`[events.bed_exit]`); which stage raises the alert is each bed
/// zone's `bed_exit` level.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BedExitSettings {
    /// Head below this height (inside the bed) is lying, metres.
    pub lying_head_below_m: f64,
    /// Head above this height is standing, metres ...
    pub standing_head_above_m: f64,
    /// ... with the hips this far above the knees (thighs upright: a tall patient sitting
    /// on a high bed can hold the head above `standing_head_above_m`), metres.
    pub standing_thigh_drop_m: f64,
    /// Hips within this distance of the bed's outline are at its edge, metres.
    pub edge_m: f64,
    /// A person counts as in bed once seen lying in it this long, seconds.
    pub in_bed_s: f64,
    /// A stage (movement, sitting at the edge, standing) must hold this long, seconds.
    pub hold_s: f64,
}

impl Default for BedExitSettings {
    fn default() -> Self {
        BedExitSettings {
            lying_head_below_m: 1.0,
            standing_head_above_m: 1.4,
            standing_thigh_drop_m: 0.3,
            edge_m: 0.35,
            in_bed_s: 2.0,
            hold_s: 0.3,
        }
    }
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
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Deserialize, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
#[allow(missing_docs)]
pub enum ZoneKind {
    Bed,
    Chair,
    Door,
    /// The floor before a door into a room no unit sees: a track lost here is away, kept
    /// for whoever comes out of that door next (`fusion::FusionConfig::away_hold_us`).
    Bathroom,
    Aisle,
    Shelf,
    Queue,
    Area,
    /// An exercise mat or therapy area: people lie down on the floor here on purpose. Give it
    /// a `fall_min_speed_m_s` a fall's drop reaches and lying down does not.
    Mat,
}

/// How early a bed exit is reported (the vendors' per-patient sensitivity levels).
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Deserialize, serde::Serialize,
)]
#[serde(rename_all = "kebab-case")]
pub enum BedExitLevel {
    /// Any movement of the body past the bed edge.
    AnyMovement,
    /// Sitting up at the edge of the bed.
    Rising,
    /// Standing beside the bed.
    OutOfBed,
}

/// Per-zone rules for the events stage ([`crate::events`]).
#[derive(Debug, Clone, PartialEq, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ZoneRules {
    /// Report when more people than this are in the zone.
    pub max_occupancy: Option<u32>,
    /// Report when one person stays longer than this, seconds.
    pub dwell_alert_s: Option<f64>,
    /// Bed exit reporting level (bed zones only).
    pub bed_exit: Option<BedExitLevel>,
    /// Fall detection: the head below this height counts as down here, metres (overrides
    /// `events.fall.head_below_m`). A bed zone detects no falls unless it sets this: lying
    /// in bed is not a fall, a head below the mattress is.
    pub fall_head_below_m: Option<f64>,
    /// Fall detection: lying still for this long after the drop raises the event here,
    /// seconds (overrides `events.fall.still_s`).
    pub fall_still_s: Option<f64>,
    /// Fall detection: the head's downward speed must peak at this or more here, m/s
    /// (overrides `events.fall.min_speed_m_s`; an exercise mat asks for a fall's speed, not
    /// a person's lying down).
    pub fall_min_speed_m_s: Option<f64>,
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
        let mut site = raw.check().map_err(|(key, message)| SiteError::Invalid {
            path: path.to_path_buf(),
            key,
            message,
        })?;
        // Secret files sit next to the site file unless their paths say otherwise.
        let beside = |f: &mut PathBuf| {
            if let (true, Some(dir)) = (f.is_relative(), path.parent()) {
                *f = dir.join(&*f);
            }
        };
        if let Some(m) = site.mqtt.as_mut() {
            for f in [
                &mut m.password_file,
                &mut m.ca_file,
                &mut m.client_cert_file,
                &mut m.client_key_file,
            ] {
                f.as_mut().map(beside);
            }
        }
        for w in &mut site.webhooks {
            beside(&mut w.secret_file);
            w.ca_file.as_mut().map(beside);
        }
        Ok(site)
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
    #[serde(default)]
    events: EventSettings,
    #[serde(default)]
    mqtt: Option<MqttSettings>,
    #[serde(default)]
    webhook: Vec<WebhookSettings>,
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
        let events = check_events(self.events, self.room.ceiling_m)?;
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
            if let Some(h) = r.fall_head_below_m {
                let up = events.fall.recover_head_above_m;
                if h >= up {
                    return bad(
                        k("rules.fall_head_below_m"),
                        format!(
                            "must be below events.fall.recover_head_above_m ({up} m), got {h} m"
                        ),
                    );
                }
            }
            positive(k("rules.fall_still_s"), r.fall_still_s)?;
            positive(k("rules.fall_min_speed_m_s"), r.fall_min_speed_m_s)?;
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
        if let Some(m) = &self.mqtt {
            check_mqtt(m, &self.name)?;
        }
        check_webhooks(&self.webhook)?;
        Ok(Site {
            events,
            mqtt: self.mqtt,
            webhooks: self.webhook,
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

/// Checks `[mqtt]`: a broker, QoS levels MQTT has, positive rates, and topic levels that
/// are valid (the site name becomes one too).
fn check_mqtt(m: &MqttSettings, site: &str) -> Check<()> {
    if m.host.trim().is_empty() {
        return bad("mqtt.host", "must not be empty");
    }
    if m.port == 0 {
        return bad("mqtt.port", "must not be 0");
    }
    let level = |key: &str, v: &str| -> Check<()> {
        if v.is_empty() || v.contains(['+', '#', '/', '\0']) {
            return bad(
                key,
                format!("{v:?} is not an MQTT topic level (empty, or has +, # or /)"),
            );
        }
        Ok(())
    };
    level("name", site)?;
    level("mqtt.room", &m.room)?;
    for part in m.topic_prefix.split('/') {
        level("mqtt.topic_prefix", part)?;
    }
    for part in m.discovery_prefix.split('/') {
        level("mqtt.discovery_prefix", part)?;
    }
    if m.client_id.as_deref().is_some_and(|c| c.is_empty()) {
        return bad("mqtt.client_id", "must not be empty");
    }
    for (key, q) in [
        ("mqtt.qos_tracks", m.qos_tracks),
        ("mqtt.qos_events", m.qos_events),
        ("mqtt.qos_health", m.qos_health),
    ] {
        if q > 2 {
            return bad(key, format!("QoS is 0, 1 or 2, got {q}"));
        }
    }
    positive("mqtt.tracks_rate_hz".into(), Some(m.tracks_rate_hz))?;
    positive("mqtt.health_every_s".into(), Some(m.health_every_s))?;
    positive("mqtt.reconnect_max_s".into(), Some(m.reconnect_max_s))?;
    if m.keep_alive_s < 5 {
        return bad("mqtt.keep_alive_s", "must be at least 5 s");
    }
    let files = [
        ("mqtt.ca_file", m.ca_file.is_some()),
        ("mqtt.client_cert_file", m.client_cert_file.is_some()),
        ("mqtt.client_key_file", m.client_key_file.is_some()),
    ];
    if let (false, Some((key, _))) = (m.tls, files.iter().find(|(_, set)| *set)) {
        return bad(*key, "needs tls = true");
    }
    if m.client_cert_file.is_some() != m.client_key_file.is_some() {
        return bad(
            "mqtt.client_key_file",
            "client_cert_file and client_key_file go together",
        );
    }
    Ok(())
}

/// Checks `[[webhook]]`: unique names usable as folder names, an http(s) URL, known event
/// kinds, positive times.
fn check_webhooks(hooks: &[WebhookSettings]) -> Check<()> {
    let mut names = std::collections::BTreeSet::new();
    for (i, w) in hooks.iter().enumerate() {
        let k = |f: &str| format!("webhook[{i}].{f}");
        let ok_name = !w.name.is_empty()
            && w.name.len() <= 64
            && w.name
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_');
        if !ok_name {
            return bad(
                k("name"),
                format!("{:?}: 1-64 letters, digits, - or _", w.name),
            );
        }
        if !names.insert(w.name.as_str()) {
            return bad(k("name"), format!("{:?} is used twice", w.name));
        }
        let scheme_ok = ["http://", "https://"].iter().any(|p| {
            w.url
                .get(..p.len())
                .is_some_and(|s| s.eq_ignore_ascii_case(p))
        });
        if !scheme_ok || w.url.len() < 10 || w.url.contains(char::is_whitespace) {
            return bad(
                k("url"),
                format!("{:?} is no http:// or https:// URL", w.url),
            );
        }
        for kind in &w.kinds {
            if !crate::events::EventKind::NAMES.contains(&kind.as_str()) {
                return bad(
                    k("kinds"),
                    format!(
                        "no event kind {kind:?} (kinds: {})",
                        crate::events::EventKind::NAMES.join(", ")
                    ),
                );
            }
        }
        positive(k("timeout_s"), Some(w.timeout_s))?;
        positive(k("retry_max_s"), Some(w.retry_max_s))?;
        positive(k("give_up_after_h"), Some(w.give_up_after_h))?;
    }
    Ok(())
}

/// Checks `[events]`: every threshold a positive number, and the pairs that bound one
/// posture from another in the right order.
fn check_events(e: EventSettings, ceiling_m: f64) -> Check<EventSettings> {
    let f = &e.fall;
    let b = &e.bed_exit;
    for (key, v) in [
        ("events.zone_debounce_s", e.zone_debounce_s),
        ("events.line_hysteresis_m", e.line_hysteresis_m),
        ("events.fall.head_below_m", f.head_below_m),
        ("events.fall.torso_below_m", f.torso_below_m),
        ("events.fall.min_drop_m", f.min_drop_m),
        ("events.fall.drop_window_s", f.drop_window_s),
        ("events.fall.min_speed_m_s", f.min_speed_m_s),
        ("events.fall.still_s", f.still_s),
        ("events.fall.still_m", f.still_m),
        ("events.fall.still_floor_m", f.still_floor_m),
        ("events.fall.recover_head_above_m", f.recover_head_above_m),
        ("events.fall.same_fall_m", f.same_fall_m),
        ("events.fall.same_fall_s", f.same_fall_s),
        ("events.bed_exit.lying_head_below_m", b.lying_head_below_m),
        (
            "events.bed_exit.standing_head_above_m",
            b.standing_head_above_m,
        ),
        (
            "events.bed_exit.standing_thigh_drop_m",
            b.standing_thigh_drop_m,
        ),
        ("events.bed_exit.edge_m", b.edge_m),
        ("events.bed_exit.in_bed_s", b.in_bed_s),
        ("events.bed_exit.hold_s", b.hold_s),
    ] {
        positive(key.to_string(), Some(v))?;
    }
    for (key, v) in [
        ("events.fall.head_below_m", f.head_below_m),
        ("events.fall.recover_head_above_m", f.recover_head_above_m),
        (
            "events.bed_exit.standing_head_above_m",
            b.standing_head_above_m,
        ),
    ] {
        if v >= ceiling_m {
            return bad(
                key,
                format!("{v} m is not below the ceiling (room.ceiling_m = {ceiling_m})"),
            );
        }
    }
    if f.recover_head_above_m <= f.head_below_m {
        return bad(
            "events.fall.recover_head_above_m",
            format!(
                "must be above events.fall.head_below_m ({} m), got {} m",
                f.head_below_m, f.recover_head_above_m
            ),
        );
    }
    if b.standing_head_above_m <= b.lying_head_below_m {
        return bad(
            "events.bed_exit.standing_head_above_m",
            format!(
                "must be above events.bed_exit.lying_head_below_m ({} m), got {} m",
                b.lying_head_below_m, b.standing_head_above_m
            ),
        );
    }
    Ok(e)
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
    fn event_thresholds_are_read_and_bad_ones_name_their_key() {
        let s = parse(EXAMPLE).unwrap();
        assert_eq!(s.events, EventSettings::default());
        let bed = &s.zones[0];
        assert_eq!(bed.rules.fall_head_below_m, Some(0.35));
        // Without an [events] table: the defaults.
        let start = EXAMPLE.find("[events]").unwrap();
        let end = EXAMPLE.find("[[zone]]").unwrap();
        let bare = format!("{}{}", &EXAMPLE[..start], &EXAMPLE[end..]);
        assert_eq!(parse(&bare).unwrap().events, EventSettings::default());
        let text = EXAMPLE.replacen("still_s = 1.0 ", "still_s = 3.5 ", 1);
        assert_eq!(parse(&text).unwrap().events.fall.still_s, 3.5);

        let swap = |from: &str, to: &str| {
            assert!(EXAMPLE.contains(from), "{from}");
            EXAMPLE.replacen(from, to, 1)
        };
        let cases = [
            (
                swap("head_below_m = 0.6 ", "head_below_m = \"low\" "),
                "events.fall.head_below_m",
                "invalid type",
            ),
            (
                swap("still_s = 1.0 ", "stil_s = 1.0 "),
                "events.fall.stil_s",
                "unknown field",
            ),
            (
                swap("edge_m = 0.35 ", "edge_m = -0.35 "),
                "events.bed_exit.edge_m",
                "must be > 0",
            ),
            (
                swap("zone_debounce_s = 0.5 ", "zone_debounce_s = 0.0 "),
                "events.zone_debounce_s",
                "must be > 0",
            ),
            (
                swap("recover_head_above_m = 1.0 ", "recover_head_above_m = 0.4 "),
                "events.fall.recover_head_above_m",
                "must be above events.fall.head_below_m",
            ),
            (
                swap(
                    "standing_head_above_m = 1.4 ",
                    "standing_head_above_m = 0.9 ",
                ),
                "events.bed_exit.standing_head_above_m",
                "must be above events.bed_exit.lying_head_below_m",
            ),
            (
                swap(
                    "standing_head_above_m = 1.4 ",
                    "standing_head_above_m = 3.0 ",
                ),
                "events.bed_exit.standing_head_above_m",
                "not below the ceiling",
            ),
            (
                swap("fall_head_below_m = 0.35", "fall_head_below_m = 1.2"),
                "zone[0].rules.fall_head_below_m",
                "must be below events.fall.recover_head_above_m",
            ),
            (
                swap("fall_still_s = 2.0", "fall_still_s = 0.0"),
                "zone[0].rules.fall_still_s",
                "must be > 0",
            ),
            (
                swap(
                    "count_line = [[8.0, 3.5], [9.0, 3.5]]",
                    "count_line = [[8.0, 3.5]]",
                ),
                "zone[2].rules.count_line",
                "",
            ),
            (
                swap("[events.fall]", "[events.falls]"),
                "events.falls",
                "unknown field",
            ),
        ];
        for (text, key, what) in cases {
            let (k, msg) = err(&text);
            assert_eq!(k, key, "{msg}");
            assert!(msg.contains(what), "{msg}");
        }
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
