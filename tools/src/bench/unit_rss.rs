//! The unit's resident set while it runs: the real unit binary (`edge run`) replaying the
//! bench's frames in a loop at the sensor's pace, with a model, sending to a UDP socket of the
//! bench's own; its `VmRSS` sampled from `/proc` while it runs and its peak (`VmHWM`) read at
//! the end. Linux only (that is where `/proc/PID/status` is).

use std::net::UdpSocket;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};

/// What one run measured.
#[derive(Debug, Clone)]
pub struct Resident {
    /// The model file the unit ran.
    pub model: PathBuf,
    /// Refinement iterations per frame.
    pub iterations: usize,
    /// Largest `VmRSS` sampled after start-up, KiB.
    pub steady_kib: u64,
    /// `VmHWM` (the peak resident set) at the end, KiB.
    pub peak_kib: u64,
    /// Datagrams the unit sent in that time (it ran its pipeline, not just started).
    pub datagrams: usize,
}

/// The unit binary beside the running `tools` (`target/release/edge` next to
/// `target/release/tools`), if it is there.
pub fn sibling_unit() -> Option<PathBuf> {
    let exe = std::env::current_exe().ok()?;
    let unit = exe.with_file_name("edge");
    unit.is_file().then_some(unit)
}

/// A field of `/proc/PID/status` in KiB.
fn status_kib(pid: u32, field: &str) -> Result<u64> {
    let path = format!("/proc/{pid}/status");
    let text = std::fs::read_to_string(&path).with_context(|| format!("reading {path}"))?;
    text.lines()
        .find_map(|l| l.strip_prefix(field)?.strip_prefix(':'))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
        .with_context(|| format!("{path} has no {field}"))
}

/// Kills the child when dropped, so an error on the way out leaves no unit running.
struct Running(Child);

impl Drop for Running {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// Runs `unit` on `recording` with `model` for `seconds` and measures its resident set.
///
/// # Errors
/// The unit failing to start or exiting early (its output is in the message), `/proc`
/// unreadable.
pub fn measure(
    unit: &Path,
    recording: &Path,
    model: &Path,
    iterations: usize,
    seconds: f64,
) -> Result<Resident> {
    let dir = tempfile::tempdir()?;
    let sink = UdpSocket::bind("127.0.0.1:0")?;
    sink.set_read_timeout(Some(Duration::from_millis(20)))?;
    let port = sink.local_addr()?.port();
    let key = dir.path().join("unit.key");
    std::fs::write(&key, "5a".repeat(32))?;
    let state = dir.path().join("state");
    std::fs::create_dir_all(&state)?;
    // A model is a file (`.gguf`) or a base name (`X` for `X.safetensors` + `X.json`).
    let parent = model.parent().filter(|p| !p.as_os_str().is_empty());
    let model = std::fs::canonicalize(parent.unwrap_or(Path::new(".")))
        .with_context(|| format!("{}", model.display()))?
        .join(
            model
                .file_name()
                .context("a model path without a file name")?,
        );
    let config = dir.path().join("unit.toml");
    std::fs::write(
        &config,
        format!(
            "unit_id = 1\nkey_file = {key:?}\nhost = \"127.0.0.1:{port}\"\nstate_dir = {state:?}\n\
             [sensor]\nkind = \"replay\"\npath = {recording:?}\npace = \"sensor\"\nloop = true\nview = \"top\"\n\
             [model]\npath = {model:?}\nthreads = 1\niterations = {iterations}\n\
             [people]\nbackground = {bg:?}\nlearn_frames = {learn}\nadapt_after_s = 120\n",
            bg = state.join("background.bin"),
            learn = super::edge::EMPTY_FRAMES,
        ),
    )?;
    let init = Command::new(unit)
        .args(["--config"])
        .arg(&config)
        .arg("init-state")
        .output()
        .with_context(|| format!("starting {}", unit.display()))?;
    if !init.status.success() {
        bail!(
            "{} init-state: {}",
            unit.display(),
            String::from_utf8_lossy(&init.stderr)
        );
    }
    let child = Command::new(unit)
        .args(["--config"])
        .arg(&config)
        .arg("run")
        .env("RAYON_NUM_THREADS", "1")
        .env("CANDLE_NUM_THREADS", "1")
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .with_context(|| format!("starting {}", unit.display()))?;
    let mut running = Running(child);
    let pid = running.0.id();
    let start = Instant::now();
    let (mut steady, mut datagrams) = (0u64, 0usize);
    let mut buf = [0u8; 2048];
    while start.elapsed().as_secs_f64() < seconds {
        if let Some(status) = running.0.try_wait()? {
            let mut err = String::new();
            if let Some(mut e) = running.0.stderr.take() {
                use std::io::Read;
                let _ = e.read_to_string(&mut err);
            }
            bail!("the unit exited early ({status}): {err}");
        }
        while sink.recv(&mut buf).is_ok() {
            datagrams += 1;
        }
        // Past start-up (model loaded, background learned): the running set.
        if start.elapsed().as_secs_f64() > seconds / 3.0 {
            steady = steady.max(status_kib(pid, "VmRSS")?);
        }
    }
    let peak = status_kib(pid, "VmHWM")?;
    Ok(Resident {
        model,
        iterations,
        steady_kib: steady,
        peak_kib: peak,
        datagrams,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// This test process's own status: a resident set of at least a megabyte, a peak at least
    /// as large, and a field that does not exist named in the error.
    #[test]
    fn the_status_fields_of_a_running_process_are_read() {
        let pid = std::process::id();
        let rss = status_kib(pid, "VmRSS").unwrap();
        let peak = status_kib(pid, "VmHWM").unwrap();
        assert!(
            rss >= 1024 && peak >= rss,
            "VmRSS {rss} KiB, VmHWM {peak} KiB"
        );
        let e = status_kib(pid, "VmNothing").unwrap_err().to_string();
        assert!(e.contains("VmNothing"), "{e}");
    }
}
