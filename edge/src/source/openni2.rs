//! The OpenNI2 source (feature `openni2`, `[sensor] kind = "openni2"`): depth frames from any
//! device OpenNI2 has a driver for (PrimeSense's PS1080 driver for the Xtion, and others), or
//! from an OpenNI2 recording (`.oni`), through libOpenNI2.
//!
//! This module owns a thin binding of the part of OpenNI2's C API (`OniCAPI.h`) it uses, and
//! the source built on it. Why not the `openni2` crate (0.4.0): it builds against Debian's
//! libopenni2-dev only when `OPENNI2_REDIST` (or `OPENNI2_REDIST64`) names the library's
//! folder, because the build script of its `openni2-sys` 1.1 panics otherwise, and neither CI
//! nor `./run test` sets it; its safe wrapper also blocks in `oniStreamReadFrame` with no
//! timeout, asserts (panics) on a frame whose pixel size differs from the one asked for, and
//! ties a stream to a borrow of its device, which a source that owns both and re-opens them
//! cannot hold. The binding here links `libOpenNI2.so` by name (`-lOpenNI2`, found on the
//! default library path where libopenni2-dev puts it), declares only the calls, structs and
//! constants below with the layouts of `OniCTypes.h`, and checks every pointer and size
//! OpenNI2 hands back before reading through it.
//!
//! Frames: DEPTH_1_MM (or DEPTH_100_UM, converted to mm) at the configured resolution and
//! rate; `device_time_us` is OpenNI2's timestamp (µs, counted from the stream's first frame by
//! PrimeSense's driver, see `docs/vendor-driver.md`), `frame_number` its frame index.
//! Camera come from the stream's fields of view: fx = (w / 2) / tan(hfov / 2), fy likewise
//! with the vertical one, principal point at the image centre.
//!
//! Errors: no frame within the configured wait is [`SourceError::Timeout`]; a device that
//! OpenNI2 reports disconnected (its device-disconnected or error-state callback), or a wait
//! or read that fails with the device gone, is [`SourceError::Disconnected`] until
//! [`DepthSource::reopen`] succeeds. A `.oni` recording plays once, then
//! [`SourceError::Ended`]: OpenNI2's player is left to loop it (switching repeat off makes
//! closing crash now and then, see `Session::start`), and the source ends when the frame index
//! stops growing or the recording's frame count has been delivered.

use std::ffi::{c_int, c_void, CStr, CString};
use std::path::Path;
use std::ptr;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use super::{DepthFrame, DepthSource, SourceError};
use crate::image::Camera;

/// How long closing a recording waits after stopping its stream: one frame period (33 ms)
/// and the player's 10 ms idle sleep, with margin.
const PLAYER_SETTLE: Duration = Duration::from_millis(60);

/// The C API, as declared in `OniCAPI.h` / `OniCTypes.h` (OpenNI 2.2).
#[allow(non_snake_case, missing_docs, dead_code)]
mod ffi {
    use std::ffi::{c_char, c_int, c_void};

    pub type OniStatus = c_int;
    pub const ONI_STATUS_OK: OniStatus = 0;
    pub const ONI_STATUS_NO_DEVICE: OniStatus = 6;
    pub const ONI_STATUS_TIME_OUT: OniStatus = 102;
    pub const ONI_SENSOR_DEPTH: c_int = 3;
    pub const ONI_PIXEL_FORMAT_DEPTH_1_MM: c_int = 100;
    pub const ONI_PIXEL_FORMAT_DEPTH_100_UM: c_int = 101;
    pub const ONI_DEVICE_STATE_ERROR: c_int = 1;
    pub const ONI_DEVICE_STATE_EOF: c_int = 3;
    pub const ONI_DEVICE_PROPERTY_PLAYBACK_REPEAT_ENABLED: c_int = 101;
    pub const ONI_STREAM_PROPERTY_HORIZONTAL_FOV: c_int = 1;
    pub const ONI_STREAM_PROPERTY_VERTICAL_FOV: c_int = 2;
    pub const ONI_STREAM_PROPERTY_VIDEO_MODE: c_int = 3;
    pub const ONI_STREAM_PROPERTY_NUMBER_OF_FRAMES: c_int = 8;
    /// `ONI_CREATE_API_VERSION(2, 2)`.
    pub const ONI_API_VERSION: c_int = 2 * 1000 + 2;
    pub const ONI_MAX_STR: usize = 256;

    pub type Handle = *mut c_void;

    #[repr(C)]
    #[derive(Debug, Clone, Copy, Default)]
    pub struct OniVideoMode {
        pub pixelFormat: c_int,
        pub resolutionX: c_int,
        pub resolutionY: c_int,
        pub fps: c_int,
    }

    #[repr(C)]
    #[derive(Debug, Clone, Copy)]
    pub struct OniFrame {
        pub dataSize: c_int,
        pub data: *mut c_void,
        pub sensorType: c_int,
        pub timestamp: u64,
        pub frameIndex: c_int,
        pub width: c_int,
        pub height: c_int,
        pub videoMode: OniVideoMode,
        pub croppingEnabled: c_int,
        pub cropOriginX: c_int,
        pub cropOriginY: c_int,
        pub stride: c_int,
    }

    #[repr(C)]
    pub struct OniDeviceInfo {
        pub uri: [c_char; ONI_MAX_STR],
        pub vendor: [c_char; ONI_MAX_STR],
        pub name: [c_char; ONI_MAX_STR],
        pub usbVendorId: u16,
        pub usbProductId: u16,
    }

    pub type DeviceInfoCallback = extern "C" fn(*const OniDeviceInfo, *mut c_void);
    pub type DeviceStateCallback = extern "C" fn(*const OniDeviceInfo, c_int, *mut c_void);

    #[repr(C)]
    pub struct OniDeviceCallbacks {
        pub deviceConnected: Option<DeviceInfoCallback>,
        pub deviceDisconnected: Option<DeviceInfoCallback>,
        pub deviceStateChanged: Option<DeviceStateCallback>,
    }

    #[link(name = "OpenNI2")]
    extern "C" {
        pub fn oniInitialize(apiVersion: c_int) -> OniStatus;
        pub fn oniShutdown();
        pub fn oniGetExtendedError() -> *const c_char;
        pub fn oniRegisterDeviceCallbacks(
            pCallbacks: *mut OniDeviceCallbacks,
            pCookie: *mut c_void,
            pHandle: *mut Handle,
        ) -> OniStatus;
        pub fn oniUnregisterDeviceCallbacks(handle: Handle);
        pub fn oniWaitForAnyStream(
            pStreams: *mut Handle,
            numStreams: c_int,
            pStreamIndex: *mut c_int,
            timeout: c_int,
        ) -> OniStatus;
        pub fn oniDeviceOpen(uri: *const c_char, pDevice: *mut Handle) -> OniStatus;
        pub fn oniDeviceClose(device: Handle) -> OniStatus;
        pub fn oniDeviceGetInfo(device: Handle, pInfo: *mut OniDeviceInfo) -> OniStatus;
        pub fn oniDeviceSetProperty(
            device: Handle,
            propertyId: c_int,
            data: *const c_void,
            dataSize: c_int,
        ) -> OniStatus;
        pub fn oniDeviceCreateStream(
            device: Handle,
            sensorType: c_int,
            pStream: *mut Handle,
        ) -> OniStatus;
        pub fn oniStreamDestroy(stream: Handle);
        pub fn oniStreamStart(stream: Handle) -> OniStatus;
        pub fn oniStreamStop(stream: Handle);
        pub fn oniStreamReadFrame(stream: Handle, pFrame: *mut *mut OniFrame) -> OniStatus;
        pub fn oniStreamSetProperty(
            stream: Handle,
            propertyId: c_int,
            data: *const c_void,
            dataSize: c_int,
        ) -> OniStatus;
        pub fn oniStreamGetProperty(
            stream: Handle,
            propertyId: c_int,
            data: *mut c_void,
            pDataSize: *mut c_int,
        ) -> OniStatus;
        pub fn oniFrameRelease(pFrame: *mut OniFrame);
        pub fn oniCreateRecorder(fileName: *const c_char, pRecorder: *mut Handle) -> OniStatus;
        pub fn oniRecorderAttachStream(
            recorder: Handle,
            stream: Handle,
            allowLossyCompression: c_int,
        ) -> OniStatus;
        pub fn oniRecorderStart(recorder: Handle) -> OniStatus;
        pub fn oniRecorderStop(recorder: Handle);
        pub fn oniRecorderDestroy(pRecorder: *mut Handle) -> OniStatus;
    }
}

/// An OpenNI2 call that failed: which, its status and OpenNI2's own words.
#[derive(Debug, thiserror::Error)]
#[error("OpenNI2 {call} ({target}) failed with status {status}: {detail}")]
pub struct OniError {
    /// The C function.
    pub call: &'static str,
    /// The device URI or file it was about.
    pub target: String,
    /// `OniStatus`.
    pub status: i32,
    /// `oniGetExtendedError()`.
    pub detail: String,
}

fn extended_error() -> String {
    // SAFETY: oniGetExtendedError returns a NUL-terminated string owned by OpenNI2 (valid
    // until the next call on this thread), or NULL.
    unsafe {
        let p = ffi::oniGetExtendedError();
        if p.is_null() {
            String::new()
        } else {
            CStr::from_ptr(p).to_string_lossy().trim().to_string()
        }
    }
}

fn check(status: ffi::OniStatus, call: &'static str, target: &str) -> Result<(), OniError> {
    if status == ffi::ONI_STATUS_OK {
        Ok(())
    } else {
        Err(OniError {
            call,
            target: target.to_string(),
            status,
            detail: extended_error(),
        })
    }
}

impl From<OniError> for SourceError {
    fn from(e: OniError) -> Self {
        if e.status == ffi::ONI_STATUS_NO_DEVICE {
            SourceError::Disconnected
        } else {
            SourceError::Device(Box::new(e))
        }
    }
}

/// What to open.
#[derive(Debug, Clone, PartialEq)]
pub struct OpenNi2Config {
    /// A device URI (`1d27/0601@1/5`) or a `.oni` file; `None` = the first device.
    pub uri: Option<String>,
    /// Depth width asked of a live device.
    pub width: usize,
    /// Depth height asked of a live device.
    pub height: usize,
    /// Frame rate asked of a live device.
    pub fps: u32,
    /// How long [`DepthSource::next_frame`] waits before [`SourceError::Timeout`].
    pub frame_timeout: Duration,
}

/// Set by OpenNI2's device callbacks (on its own thread), read by the source.
#[derive(Debug, Default)]
struct Flags {
    /// The device's URI, NUL-terminated, as OpenNI2 reported it at opening.
    uri: Vec<u8>,
    disconnected: AtomicBool,
    eof: AtomicBool,
}

impl Flags {
    /// Whether `info` is this source's device.
    ///
    /// # Safety
    /// `info` is NULL or points to a valid `OniDeviceInfo`.
    unsafe fn is_ours(&self, info: *const ffi::OniDeviceInfo) -> bool {
        if info.is_null() {
            return false;
        }
        // SAFETY: non-null and valid per the caller; `uri` is a fixed array, and the bound
        // below keeps the read inside it even if OpenNI2 left it unterminated.
        let uri = unsafe { &(*info).uri };
        let bytes: Vec<u8> = uri
            .iter()
            .take_while(|&&c| c != 0)
            .map(|&c| c as u8)
            .collect();
        self.uri.strip_suffix(&[0]).unwrap_or(&self.uri) == bytes.as_slice()
    }
}

extern "C" fn on_disconnected(info: *const ffi::OniDeviceInfo, cookie: *mut c_void) {
    if cookie.is_null() {
        return;
    }
    // SAFETY: the cookie is the `Flags` the source registered, alive until it unregisters
    // (Drop / reopen unregister before freeing); `info` comes from OpenNI2.
    let flags = unsafe { &*(cookie as *const Flags) };
    if unsafe { flags.is_ours(info) } {
        flags.disconnected.store(true, Ordering::SeqCst);
    }
}

extern "C" fn on_state(info: *const ffi::OniDeviceInfo, state: c_int, cookie: *mut c_void) {
    if cookie.is_null() {
        return;
    }
    // SAFETY: as in `on_disconnected`.
    let flags = unsafe { &*(cookie as *const Flags) };
    if unsafe { flags.is_ours(info) } {
        match state {
            ffi::ONI_DEVICE_STATE_ERROR => flags.disconnected.store(true, Ordering::SeqCst),
            ffi::ONI_DEVICE_STATE_EOF => flags.eof.store(true, Ordering::SeqCst),
            _ => {}
        }
    }
}

/// An open device and its started depth stream.
struct Session {
    device: ffi::Handle,
    stream: ffi::Handle,
    callbacks: ffi::Handle,
    flags: Box<Flags>,
    camera: Camera,
    mode: (usize, usize),
    /// Frames in a `.oni` recording (`None` for a live device).
    file_frames: Option<u64>,
    delivered: u64,
    /// Index of the last frame delivered from a recording: the player loops (see `start`),
    /// so an index that does not grow means the recording has been played through.
    last_index: Option<u64>,
    ended: bool,
}

impl Session {
    fn open(cfg: &OpenNi2Config) -> Result<Self, SourceError> {
        let target = cfg.uri.clone().unwrap_or_else(|| "first device".into());
        let uri = cfg
            .uri
            .as_deref()
            .map(CString::new)
            .transpose()
            .map_err(|_| SourceError::Device(format!("uri {target:?} contains a NUL").into()))?;
        let is_file = cfg
            .uri
            .as_deref()
            .is_some_and(|u| u.to_ascii_lowercase().ends_with(".oni") || Path::new(u).is_file());
        // SAFETY: plain calls into OpenNI2; every out-pointer is a local of the right type,
        // every handle passed in was returned by OpenNI2 and is closed exactly once (here on
        // error, in Drop otherwise).
        unsafe {
            check(
                ffi::oniInitialize(ffi::ONI_API_VERSION),
                "oniInitialize",
                &target,
            )?;
            let mut device: ffi::Handle = ptr::null_mut();
            let uri_ptr = uri.as_ref().map_or(ptr::null(), |u| u.as_ptr());
            if let Err(e) = check(
                ffi::oniDeviceOpen(uri_ptr, &mut device),
                "oniDeviceOpen",
                &target,
            ) {
                ffi::oniShutdown();
                return Err(if is_file {
                    SourceError::Device(Box::new(e))
                } else {
                    // No such device (yet): the pipeline's re-open loop waits for it.
                    tracing::debug!("{e}");
                    SourceError::Disconnected
                });
            }
            let mut session = Session {
                device,
                stream: ptr::null_mut(),
                callbacks: ptr::null_mut(),
                flags: Box::default(),
                camera: Camera {
                    fx: 1.0,
                    fy: 1.0,
                    cx: 0.0,
                    cy: 0.0,
                },
                mode: (0, 0),
                file_frames: None,
                delivered: 0,
                last_index: None,
                ended: false,
            };
            // From here on, Drop closes what is open.
            session.start(cfg, &target, is_file)?;
            Ok(session)
        }
    }

    /// # Safety
    /// `self.device` is an open device.
    unsafe fn start(
        &mut self,
        cfg: &OpenNi2Config,
        target: &str,
        is_file: bool,
    ) -> Result<(), SourceError> {
        // SAFETY: as in `open`; `info` is written by OpenNI2 before it is read.
        unsafe {
            let mut info: ffi::OniDeviceInfo = std::mem::zeroed();
            check(
                ffi::oniDeviceGetInfo(self.device, &mut info),
                "oniDeviceGetInfo",
                target,
            )?;
            let mut uri: Vec<u8> = info
                .uri
                .iter()
                .take_while(|&&c| c != 0)
                .map(|&c| c as u8)
                .collect();
            uri.push(0);
            self.flags.uri = uri;
            let mut callbacks = ffi::OniDeviceCallbacks {
                deviceConnected: None,
                deviceDisconnected: Some(on_disconnected),
                deviceStateChanged: Some(on_state),
            };
            let cookie = &*self.flags as *const Flags as *mut c_void;
            check(
                ffi::oniRegisterDeviceCallbacks(&mut callbacks, cookie, &mut self.callbacks),
                "oniRegisterDeviceCallbacks",
                target,
            )?;
            if is_file {
                // Repeat on, and the end found by the frame index (`next_frame`): without
                // repeat, OpenNI2's player thread spins at the end of the file walking its
                // stream list without the lock that destroying the stream takes, and closing
                // the source then crashes in libOniFile now and then (1 in 20 here).
                let on: c_int = 1;
                check(
                    ffi::oniDeviceSetProperty(
                        self.device,
                        ffi::ONI_DEVICE_PROPERTY_PLAYBACK_REPEAT_ENABLED,
                        &on as *const c_int as *const c_void,
                        size_of::<c_int>() as c_int,
                    ),
                    "oniDeviceSetProperty(PLAYBACK_REPEAT_ENABLED)",
                    target,
                )?;
            }
            check(
                ffi::oniDeviceCreateStream(self.device, ffi::ONI_SENSOR_DEPTH, &mut self.stream),
                "oniDeviceCreateStream(DEPTH)",
                target,
            )?;
            if !is_file {
                let mode = ffi::OniVideoMode {
                    pixelFormat: ffi::ONI_PIXEL_FORMAT_DEPTH_1_MM,
                    resolutionX: cfg.width as c_int,
                    resolutionY: cfg.height as c_int,
                    fps: cfg.fps as c_int,
                };
                check(
                    ffi::oniStreamSetProperty(
                        self.stream,
                        ffi::ONI_STREAM_PROPERTY_VIDEO_MODE,
                        &mode as *const ffi::OniVideoMode as *const c_void,
                        size_of::<ffi::OniVideoMode>() as c_int,
                    ),
                    "set video mode DEPTH_1_MM",
                    target,
                )?;
            }
            let mode: ffi::OniVideoMode =
                self.stream_property(ffi::ONI_STREAM_PROPERTY_VIDEO_MODE, "video mode", target)?;
            if !matches!(
                mode.pixelFormat,
                ffi::ONI_PIXEL_FORMAT_DEPTH_1_MM | ffi::ONI_PIXEL_FORMAT_DEPTH_100_UM
            ) {
                return Err(SourceError::Device(
                    format!(
                        "{target}: depth pixel format {}; expected DEPTH_1_MM (100) or \
                         DEPTH_100_UM (101)",
                        mode.pixelFormat
                    )
                    .into(),
                ));
            }
            let (w, h) = (
                mode.resolutionX.max(0) as usize,
                mode.resolutionY.max(0) as usize,
            );
            let hfov: f32 =
                self.stream_property(ffi::ONI_STREAM_PROPERTY_HORIZONTAL_FOV, "hfov", target)?;
            let vfov: f32 =
                self.stream_property(ffi::ONI_STREAM_PROPERTY_VERTICAL_FOV, "vfov", target)?;
            self.mode = (w, h);
            self.camera = camera_from_fov(w, h, hfov, vfov).ok_or_else(|| {
                SourceError::Device(
                    format!(
                        "{target}: fields of view {hfov} x {vfov} rad at {w}x{h}; expected \
                         angles in (0, pi) and a non-empty image"
                    )
                    .into(),
                )
            })?;
            if is_file {
                let n: c_int = self.stream_property(
                    ffi::ONI_STREAM_PROPERTY_NUMBER_OF_FRAMES,
                    "number of frames",
                    target,
                )?;
                self.file_frames = Some(u64::try_from(n).unwrap_or(0));
            }
            check(ffi::oniStreamStart(self.stream), "oniStreamStart", target)?;
        }
        Ok(())
    }

    /// # Safety
    /// `T` is the property's C type.
    unsafe fn stream_property<T: Default>(
        &self,
        id: c_int,
        what: &'static str,
        target: &str,
    ) -> Result<T, OniError> {
        let mut v = T::default();
        let mut size = size_of::<T>() as c_int;
        // SAFETY: `v` is a `T` of `size` bytes; OpenNI2 writes at most `size` bytes.
        let status = unsafe {
            ffi::oniStreamGetProperty(self.stream, id, &mut v as *mut T as *mut c_void, &mut size)
        };
        check(status, what, target)?;
        Ok(v)
    }

    fn next_frame(&mut self, timeout: Duration) -> Result<DepthFrame, SourceError> {
        if self.ended
            || self.file_frames.is_some_and(|n| self.delivered >= n)
            || self.flags.eof.load(Ordering::SeqCst)
        {
            return Err(SourceError::Ended);
        }
        if self.flags.disconnected.load(Ordering::SeqCst) {
            return Err(SourceError::Disconnected);
        }
        let ms = timeout.as_millis().min(i32::MAX as u128) as c_int;
        let mut stream = self.stream;
        let mut index: c_int = -1;
        // SAFETY: one valid stream handle in a one-element array, an int out-parameter.
        let status = unsafe { ffi::oniWaitForAnyStream(&mut stream, 1, &mut index, ms) };
        if status == ffi::ONI_STATUS_TIME_OUT {
            if self.flags.disconnected.load(Ordering::SeqCst) {
                return Err(SourceError::Disconnected);
            }
            if self.flags.eof.load(Ordering::SeqCst) {
                return Err(SourceError::Ended);
            }
            return Err(SourceError::Timeout { waited: timeout });
        }
        check(status, "oniWaitForAnyStream", "depth stream")?;
        let mut frame: *mut ffi::OniFrame = ptr::null_mut();
        // SAFETY: a started stream; OpenNI2 writes a frame pointer we release below.
        let status = unsafe { ffi::oniStreamReadFrame(self.stream, &mut frame) };
        check(status, "oniStreamReadFrame", "depth stream")?;
        if frame.is_null() {
            return Err(SourceError::Device(
                "oniStreamReadFrame returned no frame".into(),
            ));
        }
        let received = Instant::now();
        // SAFETY: `frame` is a valid frame until released; `copy_depth` checks its sizes
        // before reading the pixels.
        let result = unsafe { copy_depth(&*frame) };
        // SAFETY: released exactly once.
        unsafe { ffi::oniFrameRelease(frame) };
        let (width, height, depth_mm, time, index) = result?;
        if self.file_frames.is_some() {
            if self.last_index.is_some_and(|last| index <= last) {
                // The player has started the recording again: it has all been delivered.
                self.ended = true;
                return Err(SourceError::Ended);
            }
            self.last_index = Some(index);
        }
        self.delivered += 1;
        let camera = if (width, height) == self.mode {
            self.camera
        } else {
            // A mode change by someone else: scale to the frame (same fields of view).
            let (sx, sy) = (
                width as f32 / self.mode.0.max(1) as f32,
                height as f32 / self.mode.1.max(1) as f32,
            );
            Camera {
                fx: self.camera.fx * sx,
                fy: self.camera.fy * sy,
                cx: width as f32 / 2.0,
                cy: height as f32 / 2.0,
            }
        };
        Ok(DepthFrame {
            width,
            height,
            depth_mm,
            camera,
            device_time_us: time,
            received,
            frame_number: index,
        })
    }
}

type Copied = (usize, usize, Vec<u16>, u64, u64);

/// Copies a DEPTH_1_MM / DEPTH_100_UM frame out of OpenNI2's buffer.
///
/// # Safety
/// `f.data` points to `f.dataSize` readable bytes (as OpenNI2 promises for a frame it
/// returned and that is not yet released).
unsafe fn copy_depth(f: &ffi::OniFrame) -> Result<Copied, SourceError> {
    let bad = |what: String| SourceError::Device(format!("OpenNI2 depth frame: {what}").into());
    let (w, h) = (
        usize::try_from(f.width).map_err(|_| bad(format!("width {}", f.width)))?,
        usize::try_from(f.height).map_err(|_| bad(format!("height {}", f.height)))?,
    );
    let size = usize::try_from(f.dataSize).map_err(|_| bad(format!("size {}", f.dataSize)))?;
    let stride = if f.stride > 0 {
        f.stride as usize
    } else {
        2 * w
    };
    if w == 0 || h == 0 || f.data.is_null() || stride < 2 * w || stride * (h - 1) + 2 * w > size {
        return Err(bad(format!(
            "{w}x{h}, stride {stride}, {size} bytes at {:?}; expected 2 bytes per pixel",
            f.data
        )));
    }
    let scale_100um = match f.videoMode.pixelFormat {
        ffi::ONI_PIXEL_FORMAT_DEPTH_1_MM => false,
        ffi::ONI_PIXEL_FORMAT_DEPTH_100_UM => true,
        other => {
            return Err(bad(format!(
                "pixel format {other}; expected a depth format"
            )))
        }
    };
    // SAFETY: `size` bytes are readable per the caller, and the check above keeps every row
    // read inside them.
    let bytes = unsafe { std::slice::from_raw_parts(f.data as *const u8, size) };
    let mut depth = Vec::with_capacity(w * h);
    for row in 0..h {
        let r = &bytes[row * stride..row * stride + 2 * w];
        depth.extend(r.chunks_exact(2).map(|c| {
            let v = u16::from_ne_bytes([c[0], c[1]]);
            if scale_100um {
                v.saturating_add(5) / 10
            } else {
                v
            }
        }));
    }
    let index = u64::try_from(f.frameIndex).unwrap_or(0);
    Ok((w, h, depth, f.timestamp, index))
}

/// Pinhole intrinsics of a `w` x `h` image with fields of view `hfov` x `vfov` (radians),
/// principal point at the centre; `None` for angles outside (0, pi) or an empty image.
pub fn camera_from_fov(w: usize, h: usize, hfov: f32, vfov: f32) -> Option<Camera> {
    let ok = |a: f32| a.is_finite() && a > 0.0 && a < std::f32::consts::PI;
    if w == 0 || h == 0 || !ok(hfov) || !ok(vfov) {
        return None;
    }
    Some(Camera {
        fx: (w as f32 / 2.0) / (hfov / 2.0).tan(),
        fy: (h as f32 / 2.0) / (vfov / 2.0).tan(),
        cx: w as f32 / 2.0,
        cy: h as f32 / 2.0,
    })
}

impl Drop for Session {
    fn drop(&mut self) {
        // SAFETY: each handle was returned by OpenNI2 and is released once, callbacks first
        // so none runs with a freed cookie; `oniShutdown` pairs the `oniInitialize` of open.
        unsafe {
            if !self.callbacks.is_null() {
                ffi::oniUnregisterDeviceCallbacks(self.callbacks);
            }
            if !self.stream.is_null() {
                ffi::oniStreamStop(self.stream);
                if self.file_frames.is_some() {
                    // Let the player thread finish the frame it is on and fall back to its
                    // idle loop (10 ms sleeps) before the stream leaves its list: it reads
                    // that list unlocked (see `start`).
                    std::thread::sleep(PLAYER_SETTLE);
                }
                ffi::oniStreamDestroy(self.stream);
            }
            if !self.device.is_null() {
                ffi::oniDeviceClose(self.device);
            }
            ffi::oniShutdown();
        }
    }
}

/// A depth stream through OpenNI2.
pub struct OpenNi2Source {
    cfg: OpenNi2Config,
    open: Option<Session>,
}

// SAFETY: OpenNI2's handles may be used from any thread (its C API is thread-safe per handle
// and the source is used by one thread at a time, `&mut self`); the flags are atomics shared
// with OpenNI2's callback thread only through a pointer that Drop unregisters first.
unsafe impl Send for OpenNi2Source {}

impl std::fmt::Debug for OpenNi2Source {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("OpenNi2Source")
            .field("cfg", &self.cfg)
            .field("open", &self.open.is_some())
            .finish()
    }
}

impl OpenNi2Source {
    /// Opens the device (or file) and starts its depth stream.
    ///
    /// # Errors
    /// [`SourceError::Disconnected`] when no such device is there, [`SourceError::Device`]
    /// (an [`OniError`] naming the call and OpenNI2's message) when one of the calls fails.
    pub fn open(cfg: OpenNi2Config) -> Result<Self, SourceError> {
        let open = Session::open(&cfg)?;
        Ok(Self {
            cfg,
            open: Some(open),
        })
    }

    /// The intrinsics of the stream's video mode.
    pub fn camera(&self) -> Option<Camera> {
        self.open.as_ref().map(|o| o.camera)
    }

    /// Records the depth stream to an OpenNI2 `.oni` file while `frames` frames are read
    /// from it (returned too). The recording is OpenNI2's own (it holds depth images:
    /// like every recording it stays on the unit).
    ///
    /// # Errors
    /// The recorder cannot be created or attached, or reading fails.
    pub fn record_oni(
        &mut self,
        path: &Path,
        frames: usize,
    ) -> Result<Vec<DepthFrame>, SourceError> {
        let open = self.open.as_mut().ok_or(SourceError::Disconnected)?;
        let target = path.display().to_string();
        let name = CString::new(path.as_os_str().as_encoded_bytes())
            .map_err(|_| SourceError::Device(format!("{target}: path contains a NUL").into()))?;
        let mut rec: ffi::Handle = ptr::null_mut();
        // SAFETY: a NUL-terminated name, an out-handle destroyed below on every path.
        unsafe {
            check(
                ffi::oniCreateRecorder(name.as_ptr(), &mut rec),
                "oniCreateRecorder",
                &target,
            )?;
        }
        let result = (|| {
            // SAFETY: `rec` and the stream are valid handles.
            unsafe {
                check(
                    ffi::oniRecorderAttachStream(rec, open.stream, 0),
                    "oniRecorderAttachStream",
                    &target,
                )?;
                check(ffi::oniRecorderStart(rec), "oniRecorderStart", &target)?;
            }
            let mut out = Vec::with_capacity(frames);
            while out.len() < frames {
                match open.next_frame(self.cfg.frame_timeout) {
                    Ok(f) => out.push(f),
                    Err(SourceError::Timeout { .. }) => continue,
                    Err(e) => return Err(e),
                }
            }
            Ok(out)
        })();
        // SAFETY: stopped and destroyed once.
        unsafe {
            ffi::oniRecorderStop(rec);
            ffi::oniRecorderDestroy(&mut rec);
        }
        result
    }
}

impl DepthSource for OpenNi2Source {
    fn next_frame(&mut self) -> Result<DepthFrame, SourceError> {
        match self.open.as_mut() {
            Some(o) => o.next_frame(self.cfg.frame_timeout),
            None => Err(SourceError::Disconnected),
        }
    }

    fn reopen(&mut self) -> Result<(), SourceError> {
        // Close first: OpenNI2 opens a device only once.
        self.open = None;
        self.open = Some(Session::open(&self.cfg)?);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_fields_of_view_give_the_xtions_focal_length() {
        // PS1080 at QVGA: fx = fy = 285.17 px, i.e. hfov = 2 atan(160 / 285.17).
        let hfov = 2.0 * (160.0f32 / 285.17).atan();
        let vfov = 2.0 * (120.0f32 / 285.17).atan();
        let k = camera_from_fov(320, 240, hfov, vfov).unwrap();
        assert!(
            (k.fx - 285.17).abs() < 1e-2 && (k.fy - 285.17).abs() < 1e-2,
            "{k:?}"
        );
        assert_eq!((k.cx, k.cy), (160.0, 120.0));
        assert!(camera_from_fov(320, 240, 0.0, vfov).is_none());
        assert!(camera_from_fov(320, 240, f32::NAN, vfov).is_none());
        assert!(camera_from_fov(0, 240, hfov, vfov).is_none());
    }

    #[test]
    fn frames_are_copied_only_when_their_sizes_hold() {
        let pixels: Vec<u16> = (0..12).collect();
        let mut f = ffi::OniFrame {
            dataSize: 24,
            data: pixels.as_ptr() as *mut c_void,
            sensorType: ffi::ONI_SENSOR_DEPTH,
            timestamp: 99,
            frameIndex: 7,
            width: 4,
            height: 3,
            videoMode: ffi::OniVideoMode {
                pixelFormat: ffi::ONI_PIXEL_FORMAT_DEPTH_1_MM,
                resolutionX: 4,
                resolutionY: 3,
                fps: 30,
            },
            croppingEnabled: 0,
            cropOriginX: 0,
            cropOriginY: 0,
            stride: 8,
        };
        // SAFETY: `pixels` holds dataSize bytes.
        let (w, h, d, t, i) = unsafe { copy_depth(&f) }.unwrap();
        assert_eq!((w, h, d, t, i), (4, 3, pixels.clone(), 99, 7));
        f.height = 4;
        assert!(unsafe { copy_depth(&f) }.is_err());
        f.height = 3;
        f.videoMode.pixelFormat = ffi::ONI_PIXEL_FORMAT_DEPTH_100_UM;
        let (_, _, d, _, _) = unsafe { copy_depth(&f) }.unwrap();
        assert_eq!(d[11], 1); // 11 x 100 µm = 1.1 mm -> 1 mm
        f.data = ptr::null_mut();
        assert!(unsafe { copy_depth(&f) }.is_err());
    }
}
