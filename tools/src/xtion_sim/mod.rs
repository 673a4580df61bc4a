//! The loopback Xtion: a simulated ASUS Xtion PRO (PS1080, firmware 5.8.22 by default) behind
//! [`edge::ps1080::UsbTransport`], so the unit's real driver runs unchanged against it.
//!
//! The module owns the device side of the USB link:
//! - [`firmware`](self) answers the control protocol as the firmware does (version, fixed
//!   parameters with typical Xtion constants, constant shift 200, serial, registers, the
//!   ALGORITHM_PARAMS tables, SET_PARAM validation, stream on and off, soft reset);
//! - the depth stream turns frames in metres into shift codes with the inverse of the device's
//!   own table, packs them (11-bit by default, 12- or 16-bit as configured), and sends real
//!   PS1080 packets with ids, start / end padding and 60 MHz device timestamps, paced in real
//!   time or as fast as the host reads;
//! - [`FaultConfig`] injects lost and corrupted packets, garbage between packets, bulk stalls,
//!   NACKs, silent or stale control replies, and a disconnect; [`XtionSim::unplug`] /
//!   [`XtionSim::replug`] do it by hand. After a re-plug the device has rebooted and old
//!   handles stay dead, as on a real bus.
//!
//! Depth comes from any [`DepthScene`]; [`WorldScene`] renders the synthetic world through the
//! PS1080 sensor model.
//!
//! ```no_run
//! use edge::ps1080::{Xtion, XtionConfig};
//! use edge::source::DepthSource;
//! use tools::xtion_sim::{SimConfig, XtionSim};
//!
//! let sim = XtionSim::new(SimConfig::default(), |_i: u64, w: usize, h: usize| vec![1.5f32; w * h]);
//! let mut xtion = Xtion::open(sim.connector(), XtionConfig::fast()).expect("open");
//! let frame = xtion.next_frame().expect("frame");
//! // 1.5 m comes back within the shift table's step there (about 7 mm).
//! assert!((i32::from(frame.depth_mm[0]) - 1500).abs() < 8);
//! ```

mod faults;
mod firmware;
pub(crate) mod stream;
mod world;

use std::collections::VecDeque;
use std::sync::{Arc, Mutex, MutexGuard, PoisonError};
use std::time::{Duration, Instant};

use edge::ps1080::control::MAX_PACKET_LEN;
use edge::ps1080::control::{encode_reply, Request};
use edge::ps1080::params::CHIP_PS1080A6;
use edge::ps1080::usb::{DEPTH_ENDPOINT, DEPTH_ENDPOINT_FW50};
use edge::ps1080::{
    ControlSetup, FirmwareVersion, FixedParams, NackCode, Opcode, UsbConnector, UsbError,
    UsbTransport,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::world::camera::View;
use crate::world::sensor::SensorParams;

pub use faults::{ControlFault, FaultConfig};
pub use world::{device_intrinsics, device_sensor, WorldScene};

use firmware::{Effect, Firmware};
use stream::DepthStream;

/// Produces the simulated depth: frame `index` (counted from the start of the stream, as the
/// device clock is) at
/// `width` x `height`, row-major metres along the optical axis, 0 = no reading.
pub trait DepthScene: Send {
    /// Renders one frame. A result of the wrong length is cut or filled with 0.
    fn depth(&mut self, index: u64, width: usize, height: usize) -> Vec<f32>;
}

impl<F> DepthScene for F
where
    F: FnMut(u64, usize, usize) -> Vec<f32> + Send,
{
    fn depth(&mut self, index: u64, width: usize, height: usize) -> Vec<f32> {
        self(index, width, height)
    }
}

/// What the simulated device is and how it behaves.
#[derive(Debug, Clone, PartialEq)]
pub struct SimConfig {
    /// Firmware version reported (5.8.22, a tested Xtion version).
    pub firmware: FirmwareVersion,
    /// Chip id reported.
    pub chip: u32,
    /// The fixed-parameter block (ZPD, ZPPS, LDDIS, ...).
    pub fixed: FixedParams,
    /// Constant shift (ALGORITHM_PARAMS DEPTH_INFO).
    pub const_shift: u16,
    /// Serial number string (GET_SERIAL_NUMBER).
    pub serial: String,
    /// Device clock, ticks per microsecond.
    pub ticks_per_us: f32,
    /// USB core type reported (0 Jango).
    pub usb_core: u16,
    /// Answer SET_MODE after all (real firmware does not).
    pub ack_set_mode: bool,
    /// Most fixed-parameter bytes per reply (the host must loop over offsets below 168).
    pub fixed_params_chunk: usize,
    /// No-reading pixels before and after the packed pixels of every frame, announced in the
    /// start packet's timestamp field.
    pub padding: (u16, u16),
    /// Payload bytes per streaming packet. The Xtion's bulk packet size is not documented;
    /// 1748 is the Kinect's isochronous payload.
    pub packet_payload: usize,
    /// Packet id of a stream's first packet.
    pub first_packet_id: u16,
    /// Device ticks at the end of a stream's first frame (set near `u32::MAX` to test wrap).
    pub first_tick: u32,
    /// Pace frames at the configured rate; otherwise a frame is made whenever the host reads.
    pub realtime: bool,
    /// Faults to inject.
    pub faults: FaultConfig,
}

impl Default for SimConfig {
    fn default() -> Self {
        Self {
            firmware: FirmwareVersion::new(5, 8, 22),
            chip: CHIP_PS1080A6,
            fixed: FixedParams::typical(1_409_130_018),
            const_shift: 200,
            serial: "1409130018".into(),
            ticks_per_us: 60.0,
            usb_core: 0,
            ack_set_mode: false,
            fixed_params_chunk: 168,
            padding: (0, 0),
            packet_payload: 1748,
            first_packet_id: 1,
            first_tick: 0,
            realtime: true,
            faults: FaultConfig::default(),
        }
    }
}

impl SimConfig {
    /// The default device, paced as fast as the host reads (for tests).
    pub fn fast() -> Self {
        Self {
            realtime: false,
            ..Self::default()
        }
    }

    /// The bulk alternate setting of the firmware.
    pub fn bulk_alt_setting(&self) -> u8 {
        u8::from(!self.firmware.at_least(5, 5, 0))
    }

    /// The depth endpoint of the firmware.
    pub fn depth_endpoint(&self) -> u8 {
        if self.firmware.at_least(5, 2, 0) {
            DEPTH_ENDPOINT
        } else {
            DEPTH_ENDPOINT_FW50
        }
    }
}

/// Counters of the simulator.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SimStats {
    /// Control requests received.
    pub requests: u64,
    /// Frames sent.
    pub frames: u64,
    /// Depth packets sent (lost ones included).
    pub packets: u64,
    /// Packets dropped on the link.
    pub lost_packets: u64,
    /// Packets with a flipped byte.
    pub corrupted_packets: u64,
    /// Garbage bytes inserted.
    pub garbage_bytes: u64,
    /// Bulk reads answered with a stall timeout.
    pub stalls: u64,
    /// Unplug events.
    pub disconnects: u64,
    /// Successful connects.
    pub connects: u64,
    /// Scene frames that had the wrong number of pixels.
    pub bad_scene_frames: u64,
    /// Frames the device captured but lost because the host (or the renderer behind the
    /// simulator) fell more than a frame behind the device's clock (realtime mode only).
    pub overrun_frames: u64,
}

struct State {
    cfg: SimConfig,
    firmware: Firmware,
    faults: FaultConfig,
    rng: ChaCha8Rng,
    plugged: bool,
    /// Bumped by every re-plug: handles of an older generation are dead.
    generation: u64,
    next_handle: u64,
    claimed_by: Option<u64>,
    alt: u8,
    replies: VecDeque<Vec<u8>>,
    stream: Option<DepthStream>,
    /// Bumped whenever the stream starts or stops, so a frame rendered meanwhile is discarded.
    stream_epoch: u64,
    stats: SimStats,
    disconnect_done: bool,
    /// Frames the device may still make (`None`: no limit); see [`XtionSim::allow_frames`].
    frame_credits: Option<u64>,
}

impl State {
    fn boot(&mut self) {
        self.firmware = Firmware::new(self.cfg.clone());
        self.claimed_by = None;
        self.alt = 0;
        self.replies.clear();
        self.stop_stream();
    }

    fn stop_stream(&mut self) {
        if self.stream.take().is_some() {
            self.stream_epoch += 1;
        }
    }

    fn live(&self, generation: u64) -> Result<(), UsbError> {
        if self.plugged && self.generation == generation {
            Ok(())
        } else {
            Err(UsbError::NoDevice)
        }
    }

    fn unplug(&mut self) {
        if self.plugged {
            self.plugged = false;
            self.stats.disconnects += 1;
            self.stop_stream();
            self.replies.clear();
        }
    }

    /// Applies the first matching control fault; `true` if the request must not reach the
    /// firmware.
    fn control_fault(&mut self, req: &Request<'_>) -> bool {
        let Some(f) = self
            .faults
            .control
            .iter_mut()
            .find(|f| f.opcode() == req.opcode && f.times() > 0)
        else {
            return false;
        };
        let t = f.times_mut();
        *t = t.saturating_sub(1);
        match *f {
            ControlFault::Nack { code, .. } => {
                self.replies
                    .push_back(encode_reply(req.opcode, req.id, code, &[]));
                true
            }
            ControlFault::Silent { .. } => true,
            ControlFault::StaleReply { then_answer, .. } => {
                self.replies.push_back(encode_reply(
                    req.opcode,
                    req.id.wrapping_sub(1),
                    NackCode::ACK,
                    &[],
                ));
                !then_answer
            }
            ControlFault::WrongOpcode { .. } => {
                self.replies.push_back(encode_reply(
                    Opcode(req.opcode.0.wrapping_add(1)),
                    req.id,
                    NackCode::ACK,
                    &[],
                ));
                true
            }
        }
    }
}

struct Inner {
    state: Mutex<State>,
    scene: Mutex<Box<dyn DepthScene>>,
}

impl Inner {
    fn state(&self) -> MutexGuard<'_, State> {
        // A panic in a test thread must not hide the device from the others.
        self.state.lock().unwrap_or_else(PoisonError::into_inner)
    }
}

/// A simulated Xtion on a simulated USB bus. Cloning gives another handle to the same device.
#[derive(Clone)]
pub struct XtionSim {
    inner: Arc<Inner>,
}

impl XtionSim {
    /// A plugged-in device whose depth comes from `scene`.
    pub fn new(cfg: SimConfig, scene: impl DepthScene + 'static) -> Self {
        let faults = cfg.faults.clone();
        let state = State {
            firmware: Firmware::new(cfg.clone()),
            rng: ChaCha8Rng::seed_from_u64(faults.seed),
            faults,
            cfg,
            plugged: true,
            generation: 0,
            next_handle: 0,
            claimed_by: None,
            alt: 0,
            replies: VecDeque::new(),
            stream: None,
            stream_epoch: 0,
            stats: SimStats::default(),
            disconnect_done: false,
            frame_credits: None,
        };
        Self {
            inner: Arc::new(Inner {
                state: Mutex::new(state),
                scene: Mutex::new(Box::new(scene)),
            }),
        }
    }

    /// A device that renders the synthetic world: a `view` scene drawn from `seed`, animated
    /// at 30 fps and seen through the sensor model `params` with this device's constants.
    pub fn with_world(cfg: SimConfig, view: View, params: SensorParams, seed: u64) -> Self {
        let scene = WorldScene::new(view, params, seed, 30.0, &cfg.fixed, cfg.const_shift);
        Self::new(cfg, scene)
    }

    /// A connector for the driver: opens this device while it is plugged in.
    pub fn connector(&self) -> SimConnector {
        SimConnector {
            inner: self.inner.clone(),
        }
    }

    /// The configuration.
    pub fn config(&self) -> SimConfig {
        self.inner.state().cfg.clone()
    }

    /// Pulls the cable: every handle fails with [`UsbError::NoDevice`] from now on.
    pub fn unplug(&self) {
        self.inner.state().unplug();
    }

    /// Plugs the device back in. It boots afresh; handles from before stay dead.
    pub fn replug(&self) {
        let mut s = self.inner.state();
        if !s.plugged {
            s.plugged = true;
            s.generation += 1;
            s.boot();
        }
    }

    /// Whether the device is plugged in.
    pub fn is_plugged(&self) -> bool {
        self.inner.state().plugged
    }

    /// Whether the depth stream is on.
    pub fn is_streaming(&self) -> bool {
        self.inner.state().stream.is_some()
    }

    /// Steps the device by hand: from now on it makes a frame only against a credit, and this
    /// adds `n` credits (each frame made spends one, whether or not it reaches the host).
    /// Simulations in simulated time use it to get exactly one frame of the scene they set
    /// up, instead of a stream racing ahead; [`XtionSim::free_run`] lifts the limit.
    pub fn allow_frames(&self, n: u64) {
        let mut s = self.inner.state();
        s.frame_credits = Some(s.frame_credits.unwrap_or(0).saturating_add(n));
    }

    /// Lets the device make frames at its own pace again (the default).
    pub fn free_run(&self) {
        self.inner.state().frame_credits = None;
    }

    /// Replaces the faults (the random stream continues).
    pub fn set_faults(&self, faults: FaultConfig) {
        self.inner.state().faults = faults;
    }

    /// The counters.
    pub fn stats(&self) -> SimStats {
        self.inner.state().stats
    }

    /// Every SET_PARAM the firmware accepted since it last booted, in order.
    pub fn set_param_log(&self) -> Vec<(u16, u16)> {
        self.inner.state().firmware.set_log.clone()
    }

    /// Every request's opcode since the firmware last booted, in order.
    pub fn request_log(&self) -> Vec<Opcode> {
        self.inner.state().firmware.request_log.clone()
    }

    /// A firmware register's value.
    pub fn register(&self, id: u16) -> Option<u16> {
        self.inner.state().firmware.register(id)
    }
}

/// Opens the simulated device, as `rusb` opens a real one.
pub struct SimConnector {
    inner: Arc<Inner>,
}

impl UsbConnector for SimConnector {
    type Transport = SimTransport;

    fn connect(&mut self) -> Result<SimTransport, UsbError> {
        let mut s = self.inner.state();
        if !s.plugged {
            return Err(UsbError::NoDevice);
        }
        s.next_handle += 1;
        s.stats.connects += 1;
        Ok(SimTransport {
            inner: self.inner.clone(),
            generation: s.generation,
            handle: s.next_handle,
        })
    }
}

/// One opened handle of the simulated device.
pub struct SimTransport {
    inner: Arc<Inner>,
    generation: u64,
    handle: u64,
}

impl Drop for SimTransport {
    fn drop(&mut self) {
        let mut s = self.inner.state();
        if s.claimed_by == Some(self.handle) {
            s.claimed_by = None;
        }
    }
}

/// Waits as a timed-out USB transfer does, then reports the timeout.
fn timed_out<T>(timeout: Duration) -> Result<T, UsbError> {
    std::thread::sleep(timeout);
    Err(UsbError::Timeout)
}

impl UsbTransport for SimTransport {
    fn control_out(
        &self,
        setup: ControlSetup,
        data: &[u8],
        _timeout: Duration,
    ) -> Result<usize, UsbError> {
        let mut s = self.inner.state();
        s.live(self.generation)?;
        // The firmware only knows the vendor request 0; anything else stalls EP0.
        if setup != ControlSetup::PS1080_OUT || data.len() > MAX_PACKET_LEN {
            return Err(UsbError::Pipe);
        }
        s.stats.requests += 1;
        if let Some(req) = Request::decode(data) {
            s.firmware.request_log.push(req.opcode);
            if s.control_fault(&req) {
                return Ok(data.len());
            }
        }
        let answer = s.firmware.handle(data);
        if let Some(r) = answer.reply {
            s.replies.push_back(r);
        }
        match answer.effect {
            Some(Effect::StreamOn {
                format,
                resolution,
                fps,
            }) => {
                s.stop_stream();
                let stream = DepthStream::new(&s.cfg, format, resolution, fps, Instant::now());
                s.stream = Some(stream);
                s.stream_epoch += 1;
            }
            Some(Effect::StreamOff | Effect::Reset) => s.stop_stream(),
            None => {}
        }
        Ok(data.len())
    }

    fn control_in(
        &self,
        setup: ControlSetup,
        buf: &mut [u8],
        timeout: Duration,
    ) -> Result<usize, UsbError> {
        let mut s = self.inner.state();
        s.live(self.generation)?;
        if setup != ControlSetup::PS1080_IN {
            return Err(UsbError::Pipe);
        }
        let Some(mut reply) = s.replies.pop_front() else {
            drop(s);
            return timed_out(timeout);
        };
        if reply.len() > buf.len() {
            // The rest comes with the next read, as a long reply does.
            let rest = reply.split_off(buf.len());
            s.replies.push_front(rest);
        }
        buf[..reply.len()].copy_from_slice(&reply);
        Ok(reply.len())
    }

    fn bulk_in(&self, endpoint: u8, buf: &mut [u8], timeout: Duration) -> Result<usize, UsbError> {
        let mut s = self.inner.state();
        s.live(self.generation)?;
        if s.claimed_by != Some(self.handle) {
            return Err(UsbError::Other("interface 0 is not claimed".into()));
        }
        if s.alt != s.cfg.bulk_alt_setting() {
            return Err(UsbError::Other(format!(
                "endpoint {endpoint:#04x} is isochronous in alternate setting {}",
                s.alt
            )));
        }
        if endpoint != s.cfg.depth_endpoint() || buf.is_empty() {
            // Image and misc endpoints exist but carry nothing here.
            drop(s);
            return timed_out(timeout);
        }
        if s.faults.stalls > 0.0 {
            let p = s.faults.stalls.min(1.0);
            if s.rng.random_bool(p) {
                s.stats.stalls += 1;
                drop(s);
                return timed_out(timeout);
            }
        }
        let started = Instant::now();
        loop {
            s.live(self.generation)?;
            if started.elapsed() > timeout {
                // Every packet of the frames made so far was lost on the link.
                return Err(UsbError::Timeout);
            }
            let Some((queued, due, (w, h), index)) = s
                .stream
                .as_ref()
                .map(|st| (st.out.len(), st.due(), st.resolution.size(), st.next_frame))
            else {
                drop(s);
                return timed_out(timeout);
            };
            if queued > 0 {
                let mut n = buf.len().min(queued);
                if s.faults.split_transfers && n > 1 {
                    n = s.rng.random_range(1..=n);
                }
                if let Some(st) = s.stream.as_mut() {
                    for (b, v) in buf.iter_mut().zip(st.out.drain(..n)) {
                        *b = v;
                    }
                }
                return Ok(n);
            }
            if let Some(after) = s.faults.disconnect_after_frames {
                if !s.disconnect_done && s.stats.frames >= after {
                    s.disconnect_done = true;
                    s.unplug();
                    return Err(UsbError::NoDevice);
                }
            }
            if s.frame_credits == Some(0) {
                // Stepped by hand and out of credits: wait for the next, as for a due time.
                let left = timeout.saturating_sub(started.elapsed());
                drop(s);
                if left.is_zero() {
                    return Err(UsbError::Timeout);
                }
                std::thread::sleep(left.min(Duration::from_millis(1)));
                s = self.inner.state();
                continue;
            }
            let now = Instant::now();
            if s.cfg.realtime && due > now {
                let left = timeout.saturating_sub(started.elapsed());
                let wait = due - now;
                drop(s);
                if wait > left {
                    std::thread::sleep(left);
                    return Err(UsbError::Timeout);
                }
                std::thread::sleep(wait);
                s = self.inner.state();
                continue;
            }
            if s.cfg.realtime {
                // The device's clock does not wait for the host: frames whose time has passed
                // are lost, so the scene time of what is rendered stays the capture time.
                let State { stream, stats, .. } = &mut *s;
                if let Some(st) = stream.as_mut() {
                    stats.overrun_frames += st.skip_overrun(now);
                }
            }
            let index = s.stream.as_ref().map_or(index, |st| st.next_frame);
            let epoch = s.stream_epoch;
            drop(s);
            // Render without holding the device, so control transfers go on meanwhile.
            let mut depth = self
                .inner
                .scene
                .lock()
                .unwrap_or_else(PoisonError::into_inner)
                .depth(index, w, h);
            s = self.inner.state();
            if depth.len() != w * h {
                s.stats.bad_scene_frames += 1;
                depth.resize(w * h, 0.0);
            }
            if s.stream_epoch != epoch {
                continue;
            }
            let State {
                cfg,
                faults,
                rng,
                stats,
                stream,
                frame_credits,
                ..
            } = &mut *s;
            if let Some(stream) = stream.as_mut() {
                stream.send_frame(cfg, &depth, faults, rng, stats);
                if let Some(c) = frame_credits.as_mut() {
                    *c = c.saturating_sub(1);
                }
            }
        }
    }

    fn claim_interface(&self, interface: u8) -> Result<(), UsbError> {
        let mut s = self.inner.state();
        s.live(self.generation)?;
        if interface != 0 {
            return Err(UsbError::Other(format!("no interface {interface}")));
        }
        match s.claimed_by {
            Some(h) if h != self.handle => Err(UsbError::Other("interface 0 is busy".into())),
            _ => {
                s.claimed_by = Some(self.handle);
                Ok(())
            }
        }
    }

    fn set_alternate_setting(&self, interface: u8, alt: u8) -> Result<(), UsbError> {
        let mut s = self.inner.state();
        s.live(self.generation)?;
        // Alt 2 (low-bandwidth isochronous depth) exists from 5.8.16 on.
        let max_alt = if s.cfg.firmware.at_least(5, 8, 16) {
            2
        } else {
            1
        };
        if interface != 0 || s.claimed_by != Some(self.handle) || alt > max_alt {
            return Err(UsbError::Other(format!(
                "cannot select alternate setting {alt} of interface {interface}"
            )));
        }
        s.alt = alt;
        Ok(())
    }
}
