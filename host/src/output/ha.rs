//! Home Assistant MQTT discovery for the MQTT output: the retained config messages that
//! make every zone, bed, unit and the fall alarm appear in Home Assistant (and openHAB or
//! Node-RED, which read the same convention) as entities of one device per host, and the
//! retained state topics they read, kept from the events.
//!
//! | entity | component, device class | state topic (retained JSON) | on when |
//! |---|---|---|---|
//! | each zone's occupancy | `binary_sensor`, `occupancy` | `.../zones/<zone>/state` `{occupancy, occupied, time}` | someone is in the zone |
//! | each bed's exit alarm | `binary_sensor`, `safety` | `.../beds/<zone>/state` `{bed_exit, level, time}` | a bed exit was raised and the occupant is not back in bed |
//! | the fall alarm | `binary_sensor`, `safety` | `.../alarms/fall` `{active, falls: [uid], time}` | a fall is raised and not cleared |
//! | each unit online | `binary_sensor`, `connectivity` | `.../units/<id>/health` (the unit's health) | its frames arrive |
//! | each unit's frame rate | `sensor`, Hz | `.../units/<id>/health` | |
//!
//! Config topics are `<discovery_prefix>/<component>/<node>/<object>/config` with `node`
//! `ceiling_pose_<site>_<room>`; every entity is unavailable while the host's `status` says
//! `offline` (its last will included).

use std::collections::BTreeMap;

use serde::Serialize;
use serde_json::{json, Value};

use super::mqtt::Topics;
use crate::events::{Event, EventKind};
use crate::service::HostClock;
use crate::site::{MqttSettings, Site, ZoneKind};

/// A topic id part: letters, digits, `_` and `-` kept, anything else `_`.
fn id_part(s: &str) -> String {
    s.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '-' || c == '_' {
                c
            } else {
                '_'
            }
        })
        .collect()
}

/// One retained message: topic and payload.
pub type Retained = (String, Vec<u8>);

/// The discovery configs of a host, and the states they read.
#[derive(Debug, Clone)]
pub struct Discovery {
    prefix: String,
    node: String,
    topics: Topics,
    site: String,
    room: String,
    zones: Vec<(String, bool)>,
    units: Vec<(u16, String)>,
    occupancy: BTreeMap<String, u32>,
    bed_exit: BTreeMap<String, Option<String>>,
    /// Falls raised and not cleared: event id to uid.
    falls: BTreeMap<u64, String>,
}

#[derive(Serialize)]
struct ZoneState<'a> {
    occupancy: u32,
    occupied: bool,
    time: &'a str,
}

impl Discovery {
    /// For the host of `site` publishing under `settings`.
    pub fn new(site: &Site, settings: &MqttSettings) -> Self {
        let zones: Vec<(String, bool)> = site
            .zones
            .iter()
            .map(|z| (z.name.clone(), z.kind == ZoneKind::Bed))
            .collect();
        Discovery {
            prefix: settings.discovery_prefix.clone(),
            node: format!(
                "ceiling_pose_{}_{}",
                id_part(&site.name),
                id_part(&settings.room)
            ),
            topics: Topics::new(settings, &site.name),
            site: site.name.clone(),
            room: settings.room.clone(),
            occupancy: zones.iter().map(|(z, _)| (z.clone(), 0)).collect(),
            bed_exit: zones
                .iter()
                .filter(|(_, bed)| *bed)
                .map(|(z, _)| (z.clone(), None))
                .collect(),
            zones,
            units: site
                .units
                .iter()
                .map(|u| (u.id.0, u.name.clone()))
                .collect(),
            falls: BTreeMap::new(),
        }
    }

    /// A zone's state topic.
    pub fn zone_topic(&self, zone: &str) -> String {
        format!("{}/zones/{}/state", self.topics.base(), id_part(zone))
    }

    /// A bed's state topic.
    pub fn bed_topic(&self, zone: &str) -> String {
        format!("{}/beds/{}/state", self.topics.base(), id_part(zone))
    }

    /// The fall alarm's state topic.
    pub fn fall_topic(&self) -> String {
        format!("{}/alarms/fall", self.topics.base())
    }

    fn config_topic(&self, component: &str, object: &str) -> String {
        format!(
            "{}/{component}/{}/{}/config",
            self.prefix,
            self.node,
            id_part(object)
        )
    }

    /// Every config message (retained), for after each connection.
    pub fn configs(&self) -> Vec<Retained> {
        let device = json!({
            "identifiers": [self.node],
            "name": format!("ceiling-pose {} {}", self.site, self.room),
            "manufacturer": "ceiling-pose",
            "model": "site host",
            "sw_version": env!("CARGO_PKG_VERSION"),
        });
        let entity = |object: &str, name: String, state_topic: String, extra: Value| {
            let mut v = json!({
                "name": name,
                "unique_id": format!("{}_{}", self.node, id_part(object)),
                "object_id": format!("{}_{}", self.node, id_part(object)),
                "state_topic": state_topic,
                "availability_topic": self.topics.status(),
                "availability_template": "{{ value_json.state }}",
                "payload_available": "online",
                "payload_not_available": "offline",
                "device": device,
            });
            if let (Some(v), Some(extra)) = (v.as_object_mut(), extra.as_object()) {
                v.extend(extra.clone());
            }
            serde_json::to_vec(&v).unwrap_or_default()
        };
        let mut out = Vec::new();
        for (zone, bed) in &self.zones {
            let object = format!("zone_{zone}_occupancy");
            out.push((
                self.config_topic("binary_sensor", &object),
                entity(
                    &object,
                    format!("{zone} occupied"),
                    self.zone_topic(zone),
                    json!({
                        "device_class": "occupancy",
                        "value_template": "{{ 'ON' if value_json.occupied else 'OFF' }}",
                        "json_attributes_topic": self.zone_topic(zone),
                    }),
                ),
            ));
            if *bed {
                let object = format!("bed_{zone}_exit");
                out.push((
                    self.config_topic("binary_sensor", &object),
                    entity(
                        &object,
                        format!("{zone} bed exit"),
                        self.bed_topic(zone),
                        json!({
                            "device_class": "safety",
                            "value_template": "{{ 'ON' if value_json.bed_exit else 'OFF' }}",
                            "json_attributes_topic": self.bed_topic(zone),
                        }),
                    ),
                ));
            }
        }
        out.push((
            self.config_topic("binary_sensor", "fall_alarm"),
            entity(
                "fall_alarm",
                "Fall".to_string(),
                self.fall_topic(),
                json!({
                    "device_class": "safety",
                    "value_template": "{{ 'ON' if value_json.active else 'OFF' }}",
                    "json_attributes_topic": self.fall_topic(),
                }),
            ),
        ));
        for (id, name) in &self.units {
            let label = if name.is_empty() {
                format!("unit {id}")
            } else {
                name.clone()
            };
            let health = self.topics.unit_health(*id);
            let object = format!("unit_{id}_online");
            out.push((
                self.config_topic("binary_sensor", &object),
                entity(
                    &object,
                    format!("{label} online"),
                    health.clone(),
                    json!({
                        "device_class": "connectivity",
                        "value_template": "{{ 'ON' if value_json.online else 'OFF' }}",
                        "entity_category": "diagnostic",
                    }),
                ),
            ));
            let object = format!("unit_{id}_fps");
            out.push((
                self.config_topic("sensor", &object),
                entity(
                    &object,
                    format!("{label} frame rate"),
                    health,
                    json!({
                        "unit_of_measurement": "Hz",
                        "state_class": "measurement",
                        "value_template": "{{ value_json.frame_rate_hz }}",
                        "entity_category": "diagnostic",
                    }),
                ),
            ));
        }
        out
    }

    /// Every state message (retained), for after each connection.
    pub fn states(&self, clock: &HostClock) -> Vec<Retained> {
        let mut out = Vec::new();
        for (zone, _) in &self.zones {
            out.push(self.zone_state(zone, clock));
        }
        for zone in self.bed_exit.keys() {
            out.push(self.bed_state(zone, clock));
        }
        out.push(self.fall_state(clock));
        out
    }

    fn now(clock: &HostClock) -> String {
        clock.rfc3339(i64::try_from(clock.now_us()).unwrap_or(i64::MAX))
    }

    fn zone_state(&self, zone: &str, clock: &HostClock) -> Retained {
        let n = self.occupancy.get(zone).copied().unwrap_or(0);
        let s = ZoneState {
            occupancy: n,
            occupied: n > 0,
            time: &Self::now(clock),
        };
        (
            self.zone_topic(zone),
            serde_json::to_vec(&s).unwrap_or_default(),
        )
    }

    fn bed_state(&self, zone: &str, clock: &HostClock) -> Retained {
        let level = self.bed_exit.get(zone).cloned().flatten();
        let v = json!({
            "bed_exit": level.is_some(),
            "level": level,
            "time": Self::now(clock),
        });
        (
            self.bed_topic(zone),
            serde_json::to_vec(&v).unwrap_or_default(),
        )
    }

    fn fall_state(&self, clock: &HostClock) -> Retained {
        let uids: Vec<&String> = self.falls.values().collect();
        let v = json!({
            "active": !self.falls.is_empty(),
            "falls": uids,
            "time": Self::now(clock),
        });
        (
            self.fall_topic(),
            serde_json::to_vec(&v).unwrap_or_default(),
        )
    }

    /// Takes in one event; the state messages it changed.
    pub fn on_event(&mut self, e: &Event, clock: &HostClock) -> Vec<Retained> {
        let zone = e.zone.as_deref().unwrap_or("");
        let mut out = Vec::new();
        match &e.kind {
            EventKind::ZoneEntered { occupancy, .. } | EventKind::ZoneExited { occupancy, .. } => {
                if let Some(n) = self.occupancy.get_mut(zone) {
                    *n = *occupancy;
                    out.push(self.zone_state(zone, clock));
                }
                // Back in bed: the bed exit is over.
                if matches!(e.kind, EventKind::ZoneEntered { .. })
                    && self.bed_exit.get_mut(zone).and_then(Option::take).is_some()
                {
                    out.push(self.bed_state(zone, clock));
                }
            }
            EventKind::BedExit { level, .. } => {
                if let Some(l) = self.bed_exit.get_mut(zone) {
                    let name = serde_json::to_value(level)
                        .ok()
                        .and_then(|v| v.as_str().map(str::to_string))
                        .unwrap_or_default();
                    *l = Some(name);
                    out.push(self.bed_state(zone, clock));
                }
            }
            EventKind::Fall { .. } => {
                self.falls.insert(e.id, clock.event_uid(e.id));
                out.push(self.fall_state(clock));
            }
            EventKind::FallCleared { fall_event, .. }
                if self.falls.remove(fall_event).is_some() =>
            {
                out.push(self.fall_state(clock));
            }
            _ => {}
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::events::BedStage;
    use crate::site::BedExitLevel;

    #[test]
    fn a_bed_exit_lasts_until_the_occupant_is_back_in_bed() {
        let text = include_str!("../../examples/site.toml").to_string()
            + "\n[mqtt]\nhost = \"b\"\nroom = \"bay-1\"\n";
        let site = Site::parse(&text, std::path::Path::new("site.toml")).unwrap();
        let bed = site
            .zones
            .iter()
            .find(|z| z.kind == ZoneKind::Bed)
            .unwrap()
            .name
            .clone();
        let mut d = Discovery::new(&site, site.mqtt.as_ref().unwrap());
        let clock = HostClock::start();
        let ev = |id, kind| Event {
            id,
            time_us: 0,
            track: Some(1),
            unit: None,
            zone: Some(bed.clone()),
            kind,
            evidence: Vec::new(),
        };
        let bed_exit = |d: &Discovery| {
            let (_, p) = d.bed_state(&bed, &clock);
            serde_json::from_slice::<Value>(&p).unwrap()["bed_exit"].clone()
        };
        let exit = EventKind::BedExit {
            level: BedExitLevel::OutOfBed,
            stage: BedStage::OutOfBed,
            stages: Vec::new(),
        };
        let out = d.on_event(&ev(1, exit), &clock);
        assert_eq!(out.len(), 1);
        assert_eq!(bed_exit(&d), true);
        // Leaving the bed's zone does not end the alarm; coming back does.
        let left = EventKind::ZoneExited {
            entered_us: 0,
            exited_us: 1,
            dwell_s: 1.0,
            occupancy: 0,
            reason: crate::events::ExitReason::Left,
        };
        d.on_event(&ev(2, left), &clock);
        assert_eq!(bed_exit(&d), true);
        let back = EventKind::ZoneEntered {
            entered_us: 2,
            occupancy: 1,
        };
        assert_eq!(d.on_event(&ev(3, back), &clock).len(), 2);
        assert_eq!(bed_exit(&d), false);
    }
}
