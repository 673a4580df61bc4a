//! Reading recordings back: the messages of one or more MCAP files, in file order, decoded.
//!
//! A file cut short by a crash has no summary or footer; it is read up to the last complete
//! record and the cut is reported in [`Reader::notes`], not as an error. Anything else that is
//! wrong (not MCAP, another recording format, a message that does not decode) is an error
//! naming the file, the topic and the message's sequence number.

use std::fs::File;
use std::io::BufReader;
use std::path::{Path, PathBuf};

use mcap::sans_io::LinearReaderOptions;

use super::{topic, FrameMessage, SessionMessage, TickMessage, FORMAT};
use crate::events::Event;
use crate::output::json::UpdateMessage;
use crate::pipeline::Input;
use crate::site::Site;

/// One recorded message.
#[derive(Debug, Clone, PartialEq)]
#[allow(clippy::large_enum_variant)]
pub enum Record {
    /// The start of a file.
    Session(SessionMessage),
    /// A fusion input (frame or tick).
    Input(Input),
    /// A recorded fused update.
    Update(UpdateMessage),
    /// A recorded event.
    Event(Event),
}

/// Why a recording could not be read.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ReadError {
    /// The file could not be opened.
    #[error("cannot read recording {}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The operating system's reason.
        source: std::io::Error,
    },
    /// Not an MCAP file, or damaged before its first message.
    #[error("{} is not a readable MCAP recording: {source}", path.display())]
    NotMcap {
        /// The file.
        path: PathBuf,
        /// The MCAP reader's reason.
        source: mcap::McapError,
    },
    /// A message that does not decode, or a recording of another format.
    #[error("{}: {topic} message {sequence}: {message}", path.display())]
    Bad {
        /// The file.
        path: PathBuf,
        /// Its topic.
        topic: String,
        /// Its sequence number in the file.
        sequence: u32,
        /// What is wrong.
        message: String,
    },
}

/// Reads the records of a series of files, in the order given.
pub struct Reader {
    files: std::collections::VecDeque<PathBuf>,
    current: Option<(PathBuf, mcap::io::MessageReader<BufReader<File>>, u64)>,
    notes: Vec<String>,
}

impl std::fmt::Debug for Reader {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Reader")
            .field("notes", &self.notes)
            .finish_non_exhaustive()
    }
}

/// Reads `files` in order.
pub fn read(files: &[PathBuf]) -> Reader {
    Reader {
        files: files.iter().cloned().collect(),
        current: None,
        notes: Vec::new(),
    }
}

impl Reader {
    /// What was noticed but is not an error: files cut short, and where.
    pub fn notes(&self) -> &[String] {
        &self.notes
    }

    fn open(path: &Path) -> Result<mcap::io::MessageReader<BufReader<File>>, ReadError> {
        let f = File::open(path).map_err(|source| ReadError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        // No end magic required: a crashed host leaves none.
        Ok(mcap::io::MessageReader::new_with_options(
            BufReader::new(f),
            LinearReaderOptions::default().with_skip_end_magic(true),
        ))
    }
}

fn decode<T: serde::de::DeserializeOwned>(
    path: &Path,
    m: &mcap::Message<'_>,
) -> Result<T, ReadError> {
    serde_json::from_slice(&m.data).map_err(|e| ReadError::Bad {
        path: path.to_path_buf(),
        topic: m.channel.topic.clone(),
        sequence: m.sequence,
        message: e.to_string(),
    })
}

impl Iterator for Reader {
    type Item = Result<Record, ReadError>;

    fn next(&mut self) -> Option<Self::Item> {
        loop {
            if self.current.is_none() {
                let path = self.files.pop_front()?;
                match Reader::open(&path) {
                    Ok(r) => self.current = Some((path, r, 0)),
                    Err(e) => return Some(Err(e)),
                }
            }
            let (path, reader, n) = self.current.as_mut()?;
            let m = match reader.next() {
                None => {
                    self.current = None;
                    continue;
                }
                Some(Err(e)) if *n == 0 => {
                    let path = path.clone();
                    self.current = None;
                    return Some(Err(ReadError::NotMcap { path, source: e }));
                }
                Some(Err(e)) => {
                    self.notes.push(format!(
                        "{} ends early after {n} messages (cut short, e.g. by a crash: {e})",
                        path.display()
                    ));
                    self.current = None;
                    continue;
                }
                Some(Ok(m)) => m,
            };
            *n += 1;
            let first = *n == 1;
            let bad = |message: String| ReadError::Bad {
                path: path.clone(),
                topic: m.channel.topic.clone(),
                sequence: m.sequence,
                message,
            };
            let rec = match m.channel.topic.as_str() {
                topic::SESSION => decode::<SessionMessage>(path, &m).and_then(|s| {
                    if s.format != FORMAT {
                        Err(bad(format!(
                            "recording format {:?}, this host reads {FORMAT:?}",
                            s.format
                        )))
                    } else {
                        Ok(Record::Session(s))
                    }
                }),
                topic::FRAMES => decode::<FrameMessage>(path, &m)
                    .and_then(|f| f.to_view().map_err(bad))
                    .map(|v| Record::Input(Input::Frame(v))),
                topic::TICKS => {
                    decode::<TickMessage>(path, &m).map(|t| Record::Input(Input::Tick(t.time_us)))
                }
                topic::UNITS => decode::<crate::liveness::UnitSignal>(path, &m)
                    .map(|u| Record::Input(Input::Unit(u))),
                topic::RESTORE => decode::<crate::pipeline::PipelineState>(path, &m)
                    .map(|s| Record::Input(Input::Restore(std::sync::Arc::new(s)))),
                topic::SITE => decode::<super::SiteMessage>(path, &m).and_then(|s| {
                    let site = Site::parse(&s.site_toml, Path::new("(recorded site reload)"))
                        .map_err(|e| bad(e.to_string()))?;
                    Ok(Record::Input(Input::Site(crate::pipeline::SiteReload {
                        time_us: s.time_us,
                        site: std::sync::Arc::new(site),
                        text: s.site_toml.into(),
                    })))
                }),
                topic::TRACKS => decode::<UpdateMessage>(path, &m).map(Record::Update),
                topic::EVENTS => decode::<Event>(path, &m).map(Record::Event),
                // Channels added by later versions are skipped.
                _ => continue,
            };
            if first && !matches!(rec, Ok(Record::Session(_))) {
                let path = path.clone();
                let topic = m.channel.topic.clone();
                self.current = None;
                return Some(Err(ReadError::Bad {
                    path,
                    topic,
                    sequence: m.sequence,
                    message: format!(
                        "the first message must be on {} (is this a ceiling-pose recording?)",
                        topic::SESSION
                    ),
                }));
            }
            return Some(rec);
        }
    }
}
