//! The bulk reader thread: reads the depth endpoint in a loop, runs the pure
//! [`DepthStreamParser`], converts shift codes to millimetres and hands finished frames to the
//! consumer over a bounded channel.
//!
//! The thread never blocks on the consumer: when the channel is full the new frame is dropped
//! and counted, because a pose pipeline wants the freshest frames, and stalling here would make
//! the device overrun its own buffers. It stops when asked (checked after every transfer, so
//! within one bulk timeout), when the consumer hangs up, and after reporting a disconnect.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{SyncSender, TrySendError};
use std::sync::{Arc, Mutex, PoisonError};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use super::frame::{DepthStreamParser, FrameLayout, ShiftFrame, StreamStats};
use super::shift::ShiftTable;
use super::usb::{UsbError, UsbTransport};
use crate::image::Camera;
use crate::source::DepthFrame;

/// Consecutive failed transfers (other than timeouts) after which the reader gives up.
const MAX_CONSECUTIVE_ERRORS: u32 = 50;
/// Pause after a failed transfer, so a wedged endpoint does not spin a core.
const ERROR_BACKOFF: Duration = Duration::from_millis(5);

/// What the reader sends the consumer.
#[derive(Debug)]
pub(crate) enum ReaderMsg {
    /// A finished frame.
    Frame(DepthFrame),
    /// The device is gone; the reader has stopped.
    Disconnected,
    /// The endpoint kept failing; the reader has stopped.
    Failed(UsbError),
}

/// Counters of the reader, shared with the consumer.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ReaderStats {
    /// Packet and frame counters of the parser.
    pub stream: StreamStats,
    /// Bulk transfers that returned data.
    pub transfers: u64,
    /// Bulk transfers that timed out (the device sent nothing in time).
    pub bulk_timeouts: u64,
    /// Bulk transfers that failed otherwise (stall, overflow, I/O).
    pub bulk_errors: u64,
    /// Frames dropped because the consumer's queue was full.
    pub queue_overflows: u64,
}

/// Everything the reader thread needs.
pub(crate) struct ReaderSetup<T> {
    pub usb: Arc<T>,
    pub endpoint: u8,
    pub layout: FrameLayout,
    pub table: ShiftTable,
    pub camera: Camera,
    /// Device ticks per microsecond.
    pub ticks_per_us: f64,
    pub transfer_len: usize,
    pub timeout: Duration,
    pub tx: SyncSender<ReaderMsg>,
    pub stop: Arc<AtomicBool>,
    pub stats: Arc<Mutex<ReaderStats>>,
}

/// Unwraps the device's 32-bit tick counter to 64 bits.
#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct TickClock {
    last: Option<u32>,
    high: u64,
}

impl TickClock {
    /// The 64-bit tick count of a 32-bit timestamp that follows the previous one.
    pub fn unwrap(&mut self, ticks: u32) -> u64 {
        if let Some(last) = self.last {
            if ticks < last {
                self.high += 1 << 32;
            }
        }
        self.last = Some(ticks);
        self.high | u64::from(ticks)
    }
}

/// Starts the reader thread.
///
/// # Errors
/// The OS error if the thread cannot be spawned.
pub(crate) fn spawn<T: UsbTransport + 'static>(
    setup: ReaderSetup<T>,
) -> std::io::Result<JoinHandle<()>> {
    std::thread::Builder::new()
        .name("ps1080-bulk".into())
        .spawn(move || run(setup))
}

/// Sends the reader's last message. A full queue is waited out (the consumer must learn why
/// frames stopped), but only until the reader is told to stop: a consumer that is closing does
/// not read any more, and blocking here would deadlock its join.
fn send_last<T>(s: &ReaderSetup<T>, mut msg: ReaderMsg) {
    loop {
        match s.tx.try_send(msg) {
            Ok(()) | Err(TrySendError::Disconnected(_)) => return,
            Err(TrySendError::Full(m)) => {
                if s.stop.load(Ordering::Relaxed) {
                    return;
                }
                msg = m;
                std::thread::sleep(Duration::from_millis(1));
            }
        }
    }
}

fn run<T: UsbTransport>(s: ReaderSetup<T>) {
    let mut parser = DepthStreamParser::new(s.layout);
    let mut buf = vec![0u8; s.transfer_len.max(512)];
    let mut frames: Vec<ShiftFrame> = Vec::new();
    let mut clock = TickClock::default();
    let mut local = ReaderStats::default();
    let mut errors = 0u32;
    let publish = |local: &ReaderStats| {
        *s.stats.lock().unwrap_or_else(PoisonError::into_inner) = *local;
    };
    while !s.stop.load(Ordering::Relaxed) {
        match s.usb.bulk_in(s.endpoint, &mut buf, s.timeout) {
            Ok(n) => {
                errors = 0;
                local.transfers += 1;
                parser.push(&buf[..n.min(buf.len())], &mut frames);
            }
            Err(UsbError::Timeout) => {
                local.bulk_timeouts += 1;
            }
            Err(UsbError::NoDevice) => {
                local.stream = parser.stats();
                publish(&local);
                send_last(&s, ReaderMsg::Disconnected);
                return;
            }
            Err(e) => {
                local.bulk_errors += 1;
                errors += 1;
                if errors >= MAX_CONSECUTIVE_ERRORS {
                    local.stream = parser.stats();
                    publish(&local);
                    send_last(&s, ReaderMsg::Failed(e));
                    return;
                }
                std::thread::sleep(ERROR_BACKOFF);
            }
        }
        let received = Instant::now();
        for f in frames.drain(..) {
            let ticks = clock.unwrap(f.timestamp);
            let mut depth_mm = Vec::with_capacity(f.shifts.len());
            s.table.convert(&f.shifts, &mut depth_mm);
            let frame = DepthFrame {
                width: f.width,
                height: f.height,
                depth_mm,
                camera: s.camera,
                device_time_us: (ticks as f64 / s.ticks_per_us) as u64,
                received,
                frame_number: f.index,
            };
            match s.tx.try_send(ReaderMsg::Frame(frame)) {
                Ok(()) => {}
                Err(TrySendError::Full(_)) => local.queue_overflows += 1,
                Err(TrySendError::Disconnected(_)) => return,
            }
        }
        local.stream = parser.stats();
        publish(&local);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tick_clock_unwraps() {
        let mut c = TickClock::default();
        assert_eq!(c.unwrap(u32::MAX - 5), u64::from(u32::MAX - 5));
        assert_eq!(c.unwrap(10), (1u64 << 32) + 10);
        assert_eq!(c.unwrap(2_000_000), (1u64 << 32) + 2_000_000);
    }
}
