//! A recorded log with the view's derived channels written beside its own: every contract
//! message as it was (CDR, `ros2msg` schema, its log and publish times), every metadata record,
//! and after each message what it derives (`Deriver`), with the same times. Foxglove opens the
//! result with a map, a 3D frame and error plots (docs/foxglove-layout.json).

use super::{is_derived, Derived, Deriver, ViewError};
use crate::config::RunConfig;
use crate::recording::LogContents;
use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use thiserror::Error;

#[derive(Debug, Error)]
pub enum ExportError {
    #[error("the log already holds the view's channels (`{0}`): export the log it was made from")]
    AlreadyExported(String),
    #[error("cannot create {}", path.display())]
    Create {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("writing {}", path.display())]
    Write {
        path: PathBuf,
        #[source]
        source: mcap::McapError,
    },
    #[error("{}: topic `{topic}`", path.display())]
    View {
        path: PathBuf,
        topic: String,
        #[source]
        source: ViewError,
    },
}

/// What an export wrote.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ExportReport {
    /// Contract messages copied.
    pub copied: u64,
    /// Messages per derived channel.
    pub derived: BTreeMap<String, u64>,
    /// Topics of schemas outside the contract, not copied, with their message counts.
    pub not_copied: BTreeMap<String, u64>,
}

/// Writes `contents` (a log read whole) and its derived channels to `out`, for a run whose
/// configuration (origin) is `cfg`.
pub fn export(contents: &LogContents, cfg: &RunConfig, out: &Path) -> Result<ExportReport, ExportError> {
    if let Some(topic) = contents.foreign.keys().find(|t| is_derived(t)) {
        return Err(ExportError::AlreadyExported(topic.clone()));
    }
    let mut w = ViewWriter::create(out)?;
    for (name, record) in &contents.metadata {
        w.writer
            .write_metadata(&mcap::records::Metadata {
                name: name.clone(),
                metadata: record.clone(),
            })
            .map_err(|e| w.err(e))?;
    }
    let mut report = ExportReport {
        not_copied: contents.foreign.iter().map(|(t, (_, n))| (t.clone(), *n)).collect(),
        ..Default::default()
    };
    let mut deriver = Deriver::new(cfg);
    let mut derived: Vec<Derived> = Vec::new();
    let mut buf = Vec::with_capacity(1024);
    for m in &contents.messages {
        buf.clear();
        m.message.encode_cdr(&mut buf);
        let channel = match w.channels.get(&m.topic) {
            Some(&id) => id,
            None => {
                let schema = w.schema(m.message.schema_name(), "ros2msg", m.message.schema_text().as_bytes())?;
                w.channel(&m.topic, schema, "cdr")?
            }
        };
        w.write(channel, m.log_time_ns, m.publish_time_ns, &buf)?;
        report.copied += 1;
        deriver.derive(&m.topic, &m.message, &mut derived);
        for d in derived.drain(..) {
            buf.clear();
            d.message.encode(&mut buf).map_err(|source| ExportError::View {
                path: out.to_path_buf(),
                topic: d.topic.clone(),
                source,
            })?;
            let channel = match w.channels.get(&d.topic) {
                Some(&id) => id,
                None => {
                    let schema = match d.message.schema() {
                        Some(s) => w.schema(&s.name, &s.encoding, &s.data)?,
                        None => 0,
                    };
                    w.channel(&d.topic, schema, d.message.message_encoding())?
                }
            };
            w.write(channel, m.log_time_ns, m.publish_time_ns, &buf)?;
            *report.derived.entry(d.topic).or_insert(0) += 1;
        }
    }
    w.writer.finish().map_err(|e| w.err(e))?;
    Ok(report)
}

/// The output file: an MCAP writer with its schemas and channels by name.
struct ViewWriter {
    path: PathBuf,
    writer: mcap::Writer<BufWriter<File>>,
    schemas: HashMap<String, u16>,
    channels: HashMap<String, u16>,
    sequence: HashMap<u16, u32>,
}

impl ViewWriter {
    fn create(path: &Path) -> Result<Self, ExportError> {
        let file = File::create(path).map_err(|source| ExportError::Create {
            path: path.to_path_buf(),
            source,
        })?;
        let writer = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            // One thread, as the recorder: an export may run beside a live run.
            .compression_threads(1)
            .chunk_size(Some(1 << 20))
            .library(concat!("fsvd ", env!("CARGO_PKG_VERSION"), " export foxglove"))
            .create(BufWriter::new(file))
            .map_err(|source| ExportError::Write {
                path: path.to_path_buf(),
                source,
            })?;
        Ok(Self {
            path: path.to_path_buf(),
            writer,
            schemas: HashMap::new(),
            channels: HashMap::new(),
            sequence: HashMap::new(),
        })
    }

    fn err(&self, source: mcap::McapError) -> ExportError {
        ExportError::Write {
            path: self.path.clone(),
            source,
        }
    }

    fn schema(&mut self, name: &str, encoding: &str, data: &[u8]) -> Result<u16, ExportError> {
        if let Some(&id) = self.schemas.get(name) {
            return Ok(id);
        }
        let id = self.writer.add_schema(name, encoding, data).map_err(|e| self.err(e))?;
        self.schemas.insert(name.to_string(), id);
        Ok(id)
    }

    fn channel(&mut self, topic: &str, schema: u16, encoding: &str) -> Result<u16, ExportError> {
        let id = self
            .writer
            .add_channel(schema, topic, encoding, &Default::default())
            .map_err(|e| self.err(e))?;
        self.channels.insert(topic.to_string(), id);
        Ok(id)
    }

    fn write(&mut self, channel_id: u16, log_time: u64, publish_time: u64, data: &[u8]) -> Result<(), ExportError> {
        let sequence = self.sequence.entry(channel_id).or_insert(0);
        let header = mcap::records::MessageHeader {
            channel_id,
            sequence: *sequence,
            log_time,
            publish_time,
        };
        *sequence = sequence.wrapping_add(1);
        self.writer
            .write_to_known_channel(&header, data)
            .map_err(|e| self.err(e))
    }
}
