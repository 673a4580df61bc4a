//! What the shim and its tests must agree on: the simulated device's configuration (read from
//! the environment, because the shim is loaded into a foreign process by `LD_PRELOAD` and has no
//! other input) and the deterministic test scene, so a test can recompute every frame the
//! simulator rendered from its index alone.
//!
//! The tests include this file with `#[path]` instead of linking the shim: the shim is a
//! `cdylib` whose `libusb_*` exports would take the place of the libusb `rusb` calls.

use tools::xtion_sim::{FaultConfig, SimConfig};

/// Environment variable: a comma-separated fault list, e.g. `seed=7,lost=0.002,corrupt=0.001`,
/// and `disconnect=N` to unplug the device after N frames.
pub const ENV_FAULTS: &str = "XTION_SHIM_FAULTS";
/// Environment variable: `0` renders frames as fast as the host reads (default: paced at the
/// stream's frame rate, as the device does).
pub const ENV_REALTIME: &str = "XTION_SHIM_REALTIME";
/// Environment variable: payload bytes per streaming packet (default: the simulator's).
pub const ENV_PACKET: &str = "XTION_SHIM_PACKET";
/// Environment variable: a file the shim appends its call and control-traffic log to.
pub const ENV_LOG: &str = "XTION_SHIM_LOG";

/// Device ticks at the end of the first frame: five seconds of uptime at 60 MHz. A real
/// device's clock runs from power-on, so its first frame is never stamped 0; the simulator's
/// default of 0 makes PrimeSense's driver add a whole 32-bit wrap (71.6 s) to every timestamp,
/// because it takes a device time of 0 for "no reference yet" and a first tick that is not
/// above its initial "last tick" of 0 for a wrap (`docs/vendor-driver.md`).
pub const FIRST_TICK: u32 = 300_000_000;

/// The simulated device for a set of environment values (`get` looks one up by name).
///
/// Unknown or malformed entries are ignored rather than reported: the shim runs inside a
/// process it does not own and has nowhere to report to but its log.
pub fn sim_config(get: impl Fn(&str) -> Option<String>) -> SimConfig {
    let mut cfg = SimConfig {
        realtime: get(ENV_REALTIME).is_none_or(|v| v.trim() != "0"),
        first_tick: FIRST_TICK,
        ..SimConfig::default()
    };
    if let Some(n) = get(ENV_PACKET).and_then(|v| v.trim().parse().ok()) {
        cfg.packet_payload = n;
    }
    if let Some(spec) = get(ENV_FAULTS) {
        cfg.faults = faults(&spec);
    }
    cfg
}

/// Parses `seed=7,lost=0.002,corrupt=0.001,garbage=0.01,disconnect=40`.
pub fn faults(spec: &str) -> FaultConfig {
    let mut f = FaultConfig::default();
    for item in spec.split(',') {
        let Some((k, v)) = item.split_once('=') else {
            continue;
        };
        let v = v.trim();
        match k.trim() {
            "seed" => f.seed = v.parse().unwrap_or(0),
            "lost" => f.lost_packets = v.parse().unwrap_or(0.0),
            "corrupt" => f.corrupt_packets = v.parse().unwrap_or(0.0),
            "garbage" => f.garbage = v.parse().unwrap_or(0.0),
            "disconnect" => f.disconnect_after_frames = v.parse().ok(),
            _ => {}
        }
    }
    f
}

/// Frame `index` of the test scene at `w` x `h`, metres (0 = no reading): a ramp from 0.6 m to
/// 4.5 m that moves with the index, a hole every 17th pixel, pixel 1 nearer and pixel 2 farther
/// than the sensor measures.
pub fn ramp(index: u64, w: usize, h: usize) -> Vec<f32> {
    let n = (w * h).max(1);
    (0..w * h)
        .map(|i| match i {
            1 => 0.2,
            2 => 12.0,
            i if i % 17 == 0 => 0.0,
            i => 0.6 + 3.9 * (((i as u64 * 7919 + index * 104_729) % n as u64) as f32 / n as f32),
        })
        .collect()
}
