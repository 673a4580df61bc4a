//! The Xtion / PS1080 depth driver: the open sequence (version, soft reset, fixed parameters,
//! constant shift, alternate setting), stream start and stop, and the [`DepthSource`]
//! implementation with disconnect and re-open.
//!
//! Open sequence, a subset of what PrimeSense's own host sends that is known to work on
//! firmware 5.x:
//!
//! 1. connect, claim interface 0;
//! 2. GET_VERSION (again after a timeout), refusing firmware other than 5.x; GET_USB_CORE_TYPE
//!    (a failure means the Jango core), which with the version picks the delays;
//! 3. optionally KEEP_ALIVE, SET_MODE(soft reset) without waiting for a reply, a pause, then
//!    KEEP_ALIVE until the firmware answers again;
//! 4. GET_FIXED_PARAMS until 168 bytes, ALGORITHM_PARAMS DEPTH_INFO (VGA, 30 fps) for the
//!    constant shift, GET_SERIAL_NUMBER (5.4 and later), ALGORITHM_PARAMS FREQUENCY;
//! 5. the bulk alternate setting (0 from 5.5 on, 1 on 5.0 to 5.4);
//! 6. start the reader thread, then SET_PARAM 6 = 0, 18 = format, 19 = resolution, 20 = fps,
//!    24 = decimation, 22 = hole filter, and 6 = 2 (depth on).
//!
//! Closing sends 6 = 0 and stops the reader.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{sync_channel, Receiver, RecvTimeoutError};
use std::sync::{Arc, Mutex, PoisonError};
use std::thread::JoinHandle;
use std::time::Duration;

use super::control::{
    ControlChannel, ControlError, ControlStats, ControlTimings, NackCode, Opcode,
};
use super::frame::FrameLayout;
use super::params::{
    depth_decimation, depth_mode_supported, AlgorithmParam, DepthFormat, FirmwareVersion,
    FixedParams, Param, Resolution, StreamMode, VersionInfo,
};
use super::reader::{self, ReaderMsg, ReaderSetup, ReaderStats};
use super::shift::{DepthConstants, ShiftTable};
use super::usb::{
    UsbConnector, UsbError, UsbTransport, DEPTH_ENDPOINT, DEPTH_ENDPOINT_FW50, INTERFACE,
};
use crate::image::Camera;
use crate::source::{DepthFrame, DepthSource, SourceError};

/// Device ticks per microsecond assumed when the firmware does not report its clock: the
/// PS1080 runs at 60 MHz.
pub const DEFAULT_TICKS_PER_US: f32 = 60.0;

/// How to open and stream the device.
#[derive(Debug, Clone, PartialEq)]
pub struct XtionConfig {
    /// Depth resolution (QVGA by default).
    pub resolution: Resolution,
    /// Frames per second (30 by default; 60 at QVGA).
    pub fps: u16,
    /// Pixel format on the wire (packed 11-bit by default).
    pub format: DepthFormat,
    /// The firmware's hole filter.
    pub hole_filter: bool,
    /// Soft-reset the firmware on open, as PrimeSense's host does by default.
    pub soft_reset: bool,
    /// Control timings; `None` picks them from the firmware version and USB core.
    pub timings: Option<ControlTimings>,
    /// GET_VERSION attempts in all (a fresh device may miss the first).
    pub version_attempts: u32,
    /// Pause before repeating GET_VERSION after a timeout.
    pub version_retry_delay: Duration,
    /// Pause after the soft reset before the firmware is polled again; `None` uses the
    /// firmware's (800 ms, 1 ms from 5.3.16 on).
    pub reset_delay: Option<Duration>,
    /// How long [`DepthSource::next_frame`] waits.
    pub frame_timeout: Duration,
    /// Timeout of one bulk transfer; bounds how long stopping the reader takes.
    pub bulk_timeout: Duration,
    /// Bytes per bulk transfer. libusb splits a large transfer into URBs submitted together,
    /// so a longer one keeps more in flight; a shorter one delivers frames sooner.
    pub bulk_transfer_len: usize,
    /// Frames the reader may queue before it drops new ones.
    pub queue_len: usize,
}

impl Default for XtionConfig {
    fn default() -> Self {
        Self {
            resolution: Resolution::Qvga,
            fps: 30,
            format: DepthFormat::Packed11,
            hole_filter: true,
            soft_reset: true,
            timings: None,
            version_attempts: 2,
            version_retry_delay: Duration::from_secs(2),
            reset_delay: None,
            frame_timeout: Duration::from_secs(2),
            bulk_timeout: Duration::from_millis(250),
            bulk_transfer_len: 4 * 20_480,
            queue_len: 4,
        }
    }
}

impl XtionConfig {
    /// Short timeouts and no sleeps, for a loopback simulator that answers at once.
    pub fn fast() -> Self {
        Self {
            timings: Some(ControlTimings::fast()),
            version_retry_delay: Duration::from_millis(1),
            reset_delay: Some(Duration::from_millis(1)),
            frame_timeout: Duration::from_secs(2),
            bulk_timeout: Duration::from_millis(20),
            ..Self::default()
        }
    }
}

/// What the driver learnt about the device while opening it.
#[derive(Debug, Clone, PartialEq)]
pub struct DeviceInfo {
    /// GET_VERSION's answer.
    pub version: VersionInfo,
    /// USB core type (0 Jango, 1 GadgetFS).
    pub usb_core: u16,
    /// The fixed-parameter block.
    pub fixed: FixedParams,
    /// The constant shift.
    pub const_shift: u16,
    /// Serial number.
    pub serial: String,
    /// Device ticks per microsecond.
    pub ticks_per_us: f32,
    /// Bulk alternate setting selected.
    pub alt_setting: u8,
    /// Depth endpoint read.
    pub depth_endpoint: u8,
    /// Conversion constants at PSF 1.
    pub constants: DepthConstants,
}

/// Why the driver failed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum XtionError {
    /// A USB call outside the control protocol failed.
    #[error("USB failure while {step}: {source}")]
    Usb {
        /// What the driver was doing.
        step: &'static str,
        /// The transport's error.
        source: UsbError,
    },
    /// A command failed.
    #[error("{step}: {source}")]
    Control {
        /// What the driver was doing.
        step: &'static str,
        /// The command's error.
        source: ControlError,
    },
    /// The firmware version is one this driver does not know how to stream from.
    #[error("unsupported firmware {version} (chip {chip:#010x}); this driver speaks 5.x")]
    UnsupportedFirmware {
        /// The version the device reported.
        version: FirmwareVersion,
        /// Its chip id.
        chip: u32,
    },
    /// The firmware cannot stream this depth mode.
    #[error("firmware {firmware} has no depth mode {resolution:?} at {fps} fps")]
    UnsupportedMode {
        /// Requested resolution.
        resolution: Resolution,
        /// Requested rate.
        fps: u16,
        /// The firmware.
        firmware: FirmwareVersion,
    },
    /// The fixed parameters cannot form a depth table.
    #[error("implausible depth constants from the device: {0:?}")]
    BadConstants(DepthConstants),
    /// The device is gone.
    #[error("device disconnected")]
    Disconnected,
    /// The reader thread could not be started.
    #[error("cannot start the bulk reader: {0}")]
    Thread(String),
}

impl XtionError {
    fn control(step: &'static str) -> impl FnOnce(ControlError) -> Self {
        move |source| match source {
            ControlError::Disconnected { .. } => Self::Disconnected,
            source => Self::Control { step, source },
        }
    }

    fn usb(step: &'static str) -> impl FnOnce(UsbError) -> Self {
        move |source| match source {
            UsbError::NoDevice => Self::Disconnected,
            source => Self::Usb { step, source },
        }
    }

    /// Whether the device is gone (reconnect), rather than refusing something.
    pub fn is_disconnect(&self) -> bool {
        matches!(self, Self::Disconnected)
    }
}

impl From<XtionError> for SourceError {
    fn from(e: XtionError) -> Self {
        match e {
            XtionError::Disconnected => SourceError::Disconnected,
            e => SourceError::Device(Box::new(e)),
        }
    }
}

/// Counters of the driver.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct XtionStats {
    /// The current session's reader counters.
    pub reader: ReaderStats,
    /// The current session's control counters.
    pub control: ControlStats,
    /// Successful opens so far (1 + re-opens).
    pub sessions: u64,
    /// Disconnects seen.
    pub disconnects: u64,
}

/// One open device with its stream running.
struct Session<T: UsbTransport> {
    control: ControlChannel<T>,
    info: DeviceInfo,
    layout: FrameLayout,
    camera: Camera,
    rx: Receiver<ReaderMsg>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
    stats: Arc<Mutex<ReaderStats>>,
}

impl<T: UsbTransport> Session<T> {
    /// Stops the stream (best effort: the device may be gone) and the reader.
    fn close(mut self, stream_off: bool) -> ReaderStats {
        if stream_off {
            // One short attempt: a device that does not answer must not hold up closing (the
            // full SET_PARAM retry rule could take 25 s).
            let mut t = self.control.timings();
            t.set_param_attempts = 1;
            t.not_ready_attempts = 1;
            t.command_timeout = t.command_timeout.min(Duration::from_secs(1));
            self.control.set_timings(t);
            // A failure here changes nothing: the reader is stopped next either way.
            let _ = self
                .control
                .set_param(Param::Stream1Mode.id(), StreamMode::Off as u16);
        }
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            // A panicking reader has already lost its frames; nothing to add here.
            let _ = t.join();
        }
        *self.stats.lock().unwrap_or_else(PoisonError::into_inner)
    }
}

impl<T: UsbTransport> Drop for Session<T> {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// The ASUS Xtion / PrimeSense PS1080 depth camera, over any [`UsbConnector`].
pub struct Xtion<C: UsbConnector> {
    connector: C,
    config: XtionConfig,
    session: Option<Session<C::Transport>>,
    last_reader: ReaderStats,
    sessions: u64,
    disconnects: u64,
}

impl<C: UsbConnector> Xtion<C> {
    /// Opens the device and starts the depth stream.
    ///
    /// # Errors
    /// [`XtionError`] naming the step that failed.
    pub fn open(connector: C, config: XtionConfig) -> Result<Self, XtionError> {
        let mut x = Self {
            connector,
            config,
            session: None,
            last_reader: ReaderStats::default(),
            sessions: 0,
            disconnects: 0,
        };
        x.start()?;
        Ok(x)
    }

    /// The configuration.
    pub fn config(&self) -> &XtionConfig {
        &self.config
    }

    /// What the device reported, while it is open.
    pub fn info(&self) -> Option<&DeviceInfo> {
        self.session.as_ref().map(|s| &s.info)
    }

    /// The intrinsics frames carry, while the device is open.
    pub fn camera(&self) -> Option<Camera> {
        self.session.as_ref().map(|s| s.camera)
    }

    /// The frame layout of the running stream.
    pub fn layout(&self) -> Option<FrameLayout> {
        self.session.as_ref().map(|s| s.layout)
    }

    /// Whether a session is open.
    pub fn is_open(&self) -> bool {
        self.session.is_some()
    }

    /// The counters (the reader's of the last session once it is closed).
    pub fn stats(&self) -> XtionStats {
        let (reader, control) = match &self.session {
            Some(s) => (
                *s.stats.lock().unwrap_or_else(PoisonError::into_inner),
                s.control.stats(),
            ),
            None => (self.last_reader, ControlStats::default()),
        };
        XtionStats {
            reader,
            control,
            sessions: self.sessions,
            disconnects: self.disconnects,
        }
    }

    /// Runs a raw command on the open device (diagnostics: GET_PARAM sweeps and the like).
    ///
    /// # Errors
    /// [`XtionError::Disconnected`] without a session, else the command's error.
    pub fn command(&mut self, opcode: Opcode, payload: &[u8]) -> Result<Vec<u8>, XtionError> {
        let s = self.session.as_mut().ok_or(XtionError::Disconnected)?;
        s.control
            .execute(opcode, payload)
            .map_err(XtionError::control("raw command"))
    }

    /// Stops the stream and releases the device.
    pub fn close(&mut self) {
        if let Some(s) = self.session.take() {
            self.last_reader = s.close(true);
        }
    }

    fn start(&mut self) -> Result<(), XtionError> {
        let usb = Arc::new(
            self.connector
                .connect()
                .map_err(XtionError::usb("connecting"))?,
        );
        usb.claim_interface(INTERFACE)
            .map_err(XtionError::usb("claiming interface 0"))?;
        let cfg = &self.config;
        let mut control = ControlChannel::new(
            usb.clone(),
            // Until the version is known, the slow firmware's delays are the safe ones.
            cfg.timings.unwrap_or_else(ControlTimings::legacy),
        );
        let version = get_version(&mut control, cfg)?;
        let fw = version.firmware;
        if fw.major != 5 {
            return Err(XtionError::UnsupportedFirmware {
                version: fw,
                chip: version.chip,
            });
        }
        if !depth_mode_supported(fw, cfg.resolution, cfg.fps) {
            return Err(XtionError::UnsupportedMode {
                resolution: cfg.resolution,
                fps: cfg.fps,
                firmware: fw,
            });
        }
        // Any failure of GET_USB_CORE_TYPE means the Jango core, as on PrimeSense's host.
        let usb_core = control
            .execute(Opcode::GET_USB_CORE_TYPE, &[])
            .ok()
            .and_then(|d| d.get(..2).map(|b| u16::from_le_bytes([b[0], b[1]])))
            .unwrap_or(0);
        let modern = fw.at_least(5, 3, 16) && usb_core == 0;
        if cfg.timings.is_none() {
            control.set_timings(if modern {
                ControlTimings::default()
            } else {
                ControlTimings::legacy()
            });
        }
        if cfg.soft_reset {
            let delay = cfg.reset_delay.unwrap_or(if modern {
                Duration::from_millis(1)
            } else {
                Duration::from_millis(800)
            });
            soft_reset(&mut control, delay)?;
        }
        let fixed = read_fixed_params(&mut control)?;
        let const_shift = read_const_shift(&mut control)?;
        let serial = if fw.at_least(5, 4, 0) {
            match control.execute(Opcode::GET_SERIAL_NUMBER, &[]) {
                Ok(d) => ascii(&d),
                Err(ControlError::Nack { .. }) => fixed.serial_number().to_string(),
                Err(e) => return Err(XtionError::control("reading the serial number")(e)),
            }
        } else {
            fixed.serial_number().to_string()
        };
        let ticks_per_us = read_frequency(&mut control)?;
        let constants = DepthConstants::from_device(&fixed, const_shift);
        if !constants.is_plausible() {
            return Err(XtionError::BadConstants(constants));
        }
        let alt_setting = u8::from(!fw.at_least(5, 5, 0));
        usb.set_alternate_setting(INTERFACE, alt_setting)
            .map_err(XtionError::usb("selecting the bulk alternate setting"))?;
        let depth_endpoint = if fw.at_least(5, 2, 0) {
            DEPTH_ENDPOINT
        } else {
            DEPTH_ENDPOINT_FW50
        };
        let info = DeviceInfo {
            version,
            usb_core,
            fixed,
            const_shift,
            serial,
            ticks_per_us,
            alt_setting,
            depth_endpoint,
            constants,
        };
        let (width, height) = cfg.resolution.size();
        let layout = FrameLayout {
            width,
            height,
            format: cfg.format,
            sof_padding: fw.at_least(5, 1, 0),
        };
        // Depth at 60 fps is referenced to VGA rather than SXGA pixels.
        let psf = if cfg.fps == 60 { 2 } else { 1 };
        let table = ShiftTable::new(constants.with_pixel_size_factor(psf));
        let camera = camera_of(&constants, width);
        let (tx, rx) = sync_channel(cfg.queue_len.max(1));
        let stop = Arc::new(AtomicBool::new(false));
        let stats = Arc::new(Mutex::new(ReaderStats::default()));
        let thread = reader::spawn(ReaderSetup {
            usb: usb.clone(),
            endpoint: depth_endpoint,
            layout,
            table,
            camera,
            ticks_per_us: f64::from(ticks_per_us),
            transfer_len: cfg.bulk_transfer_len,
            timeout: cfg.bulk_timeout,
            tx,
            stop: stop.clone(),
            stats: stats.clone(),
        })
        .map_err(|e| XtionError::Thread(e.to_string()))?;
        let mut session = Session {
            control,
            info,
            layout,
            camera,
            rx,
            stop,
            thread: Some(thread),
            stats,
        };
        // The reader runs before the stream is switched on, so the first packets are not
        // missed. On failure the session's drop stops it.
        let res = cfg.resolution;
        let settings = [
            (Param::Stream1Mode, StreamMode::Off as u16),
            (Param::DepthFormat, cfg.format.wire()),
            (Param::DepthResolution, res.wire()),
            (Param::DepthFps, cfg.fps),
            (Param::DepthDecimation, depth_decimation(res, cfg.fps)),
            (Param::HoleFilter, u16::from(cfg.hole_filter)),
            (Param::Stream1Mode, StreamMode::Depth as u16),
        ];
        for (param, value) in settings {
            session
                .control
                .set_param(param.id(), value)
                .map_err(XtionError::control(step_name(param)))?;
        }
        self.session = Some(session);
        self.sessions += 1;
        Ok(())
    }
}

impl<C: UsbConnector> Drop for Xtion<C> {
    fn drop(&mut self) {
        self.close();
    }
}

impl<C: UsbConnector> DepthSource for Xtion<C> {
    fn next_frame(&mut self) -> Result<DepthFrame, SourceError> {
        let timeout = self.config.frame_timeout;
        let s = self.session.as_mut().ok_or(SourceError::Disconnected)?;
        let msg = s.rx.recv_timeout(timeout);
        let lost = match msg {
            Ok(ReaderMsg::Frame(f)) => return Ok(f),
            Err(RecvTimeoutError::Timeout) => return Err(SourceError::Timeout { waited: timeout }),
            Ok(ReaderMsg::Disconnected) | Err(RecvTimeoutError::Disconnected) => None,
            Ok(ReaderMsg::Failed(e)) => Some(e),
        };
        if let Some(s) = self.session.take() {
            self.last_reader = s.close(false);
        }
        match lost {
            None => {
                self.disconnects += 1;
                Err(SourceError::Disconnected)
            }
            Some(e) => Err(XtionError::Usb {
                step: "reading depth",
                source: e,
            }
            .into()),
        }
    }

    fn reopen(&mut self) -> Result<(), SourceError> {
        self.close();
        self.start().map_err(SourceError::from)
    }
}

fn step_name(p: Param) -> &'static str {
    match p {
        Param::Stream1Mode => "setting the depth stream mode",
        Param::DepthFormat => "setting the depth format",
        Param::DepthResolution => "setting the depth resolution",
        Param::DepthFps => "setting the depth frame rate",
        Param::DepthDecimation => "setting depth decimation",
        Param::HoleFilter => "setting the hole filter",
        _ => "setting a parameter",
    }
}

/// The depth camera's intrinsics: `f = ZPD / (2 ZPPS)` at VGA scaled to the width, and the
/// principal point an uncalibrated OpenNI device is given (image centre, shifted by the depth
/// image's offset of (5, 4) VGA pixels from the IR image).
/// The image is 4:3, so the row of the centre is `3/8` of the width.
pub fn camera_of(k: &DepthConstants, width: usize) -> Camera {
    let f = k.focal_length_px(width) as f32;
    let scale = width as f32 / 640.0;
    Camera {
        fx: f,
        fy: f,
        cx: width as f32 / 2.0 - 0.5 - 5.0 * scale,
        cy: width as f32 * 3.0 / 8.0 - 0.5 - 4.0 * scale,
    }
}

fn ascii(d: &[u8]) -> String {
    let end = d.iter().position(|&b| b == 0).unwrap_or(d.len());
    d[..end]
        .iter()
        .filter(|b| b.is_ascii_graphic() || **b == b' ')
        .map(|&b| char::from(b))
        .collect::<String>()
        .trim()
        .to_string()
}

fn get_version<T: UsbTransport>(
    control: &mut ControlChannel<T>,
    cfg: &XtionConfig,
) -> Result<VersionInfo, XtionError> {
    let attempts = cfg.version_attempts.max(1);
    let mut attempt = 1;
    let data = loop {
        match control.execute(Opcode::GET_VERSION, &[]) {
            Ok(d) => break d,
            Err(ControlError::Timeout { .. }) if attempt < attempts => {
                attempt += 1;
                std::thread::sleep(cfg.version_retry_delay);
            }
            Err(e) => return Err(XtionError::control("reading the firmware version")(e)),
        }
    };
    VersionInfo::decode(&data).ok_or_else(|| XtionError::Control {
        step: "reading the firmware version",
        source: ControlError::BadReply {
            opcode: Opcode::GET_VERSION,
            reason: format!("expected 12 data bytes, got {}", data.len()),
        },
    })
}

fn soft_reset<T: UsbTransport>(
    control: &mut ControlChannel<T>,
    delay: Duration,
) -> Result<(), XtionError> {
    let step = "soft-resetting the firmware";
    control
        .execute(Opcode::KEEP_ALIVE, &[])
        .map_err(XtionError::control(step))?;
    control
        .send_only(Opcode::SET_MODE, &3u16.to_le_bytes())
        .map_err(XtionError::control(step))?;
    std::thread::sleep(delay);
    // The firmware is back once it answers a KEEP_ALIVE (up to 10 polls, 10 ms apart).
    let mut last = None;
    for _ in 0..10 {
        match control.execute(Opcode::KEEP_ALIVE, &[]) {
            Ok(_) => return Ok(()),
            Err(ControlError::Disconnected { .. }) => return Err(XtionError::Disconnected),
            Err(e) => last = Some(e),
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    Err(XtionError::Control {
        step,
        source: last.unwrap_or(ControlError::Timeout {
            opcode: Opcode::KEEP_ALIVE,
            waited: Duration::ZERO,
        }),
    })
}

fn read_fixed_params<T: UsbTransport>(
    control: &mut ControlChannel<T>,
) -> Result<FixedParams, XtionError> {
    let step = "reading the fixed parameters";
    let mut data = Vec::with_capacity(2 * FixedParams::LEN);
    // Each round returns at least one byte or ends the loop, so this bounds the rounds.
    for _ in 0..FixedParams::LEN {
        if data.len() >= FixedParams::LEN {
            break;
        }
        let offset_dwords = (data.len() / 4) as u16;
        let d = control
            .execute(Opcode::GET_FIXED_PARAMS, &offset_dwords.to_le_bytes())
            .map_err(XtionError::control(step))?;
        if d.is_empty() {
            break;
        }
        data.truncate(usize::from(offset_dwords) * 4);
        data.extend_from_slice(&d);
    }
    FixedParams::decode(&data).ok_or_else(|| XtionError::Control {
        step,
        source: ControlError::BadReply {
            opcode: Opcode::GET_FIXED_PARAMS,
            reason: format!("{} bytes in all, the block has 168", data.len()),
        },
    })
}

/// ALGORITHM_PARAMS `param` for (resolution, fps): repeated with the offset in words until an
/// empty reply; the total must be the parameter's exact size.
fn algorithm_param<T: UsbTransport>(
    control: &mut ControlChannel<T>,
    param: AlgorithmParam,
    resolution: u16,
    fps: u16,
) -> Result<Vec<u8>, ControlError> {
    let want = param.reply_len();
    let mut data = Vec::with_capacity(want);
    loop {
        let offset_words = (data.len() / 2) as u16;
        let mut req = [0u8; 10];
        for (i, w) in [param.id(), 0, resolution, fps, offset_words]
            .into_iter()
            .enumerate()
        {
            req[2 * i..2 * i + 2].copy_from_slice(&w.to_le_bytes());
        }
        let d = control.execute(Opcode::ALGORITHM_PARAMS, &req)?;
        if d.is_empty() {
            break;
        }
        data.extend_from_slice(&d);
        if data.len() > want {
            break;
        }
    }
    if data.len() != want {
        return Err(ControlError::BadReply {
            opcode: Opcode::ALGORITHM_PARAMS,
            reason: format!(
                "parameter {:#04x} must be {want} bytes, the device sent {}",
                param.id(),
                data.len()
            ),
        });
    }
    Ok(data)
}

fn read_const_shift<T: UsbTransport>(control: &mut ControlChannel<T>) -> Result<u16, XtionError> {
    let d = algorithm_param(
        control,
        AlgorithmParam::DepthInfo,
        Resolution::Vga.wire(),
        30,
    )
    .map_err(XtionError::control("reading the constant shift"))?;
    Ok(u16::from_le_bytes([d[0], d[1]]))
}

fn read_frequency<T: UsbTransport>(control: &mut ControlChannel<T>) -> Result<f32, XtionError> {
    match algorithm_param(control, AlgorithmParam::Frequency, 0, 0) {
        Ok(d) => {
            let f = f32::from_le_bytes([d[0], d[1], d[2], d[3]]);
            if f.is_finite() && f > 0.0 {
                Ok(f)
            } else {
                Err(XtionError::Control {
                    step: "reading the device clock",
                    source: ControlError::BadReply {
                        opcode: Opcode::ALGORITHM_PARAMS,
                        reason: format!("clock of {f} ticks per microsecond"),
                    },
                })
            }
        }
        // Firmware without the parameter: the chip's 60 MHz clock.
        Err(ControlError::Nack { code, .. })
            if code == NackCode::INVALID_COMMAND || code == NackCode::BAD_PARAMS =>
        {
            Ok(DEFAULT_TICKS_PER_US)
        }
        Err(e) => Err(XtionError::control("reading the device clock")(e)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn intrinsics_match_the_ros_defaults() {
        let k = DepthConstants::from_device(&FixedParams::typical(1), 200);
        let q = camera_of(&k, 320);
        assert!((q.fx - 285.171).abs() < 1e-3);
        assert_eq!((q.cx, q.cy), (157.0, 117.5));
        let v = camera_of(&k, 640);
        assert!((v.fx - 570.342).abs() < 1e-3);
        assert_eq!((v.cx, v.cy), (314.5, 235.5));
    }

    #[test]
    fn serial_strings() {
        assert_eq!(ascii(b"1234567890\0\0junk"), "1234567890");
        assert_eq!(ascii(b" AB\x01C "), "ABC");
    }
}
