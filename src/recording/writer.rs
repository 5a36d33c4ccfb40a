use super::{RunMetadata, RUN_METADATA};
use crate::messages::topics::AnyMessage;
use std::collections::HashMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use thiserror::Error;

#[derive(Debug, Error)]
pub enum RecordError {
    #[error("cannot create log {path}: {source}")]
    Create { path: PathBuf, source: std::io::Error },
    #[error("writing log {path}: {source}")]
    Write { path: PathBuf, source: mcap::McapError },
}

/// Chunks end at least once per second of log time, so a crash loses at most the last second.
const FLUSH_INTERVAL_NS: u64 = 1_000_000_000;

/// An MCAP file being written.
pub struct McapLogWriter {
    path: PathBuf,
    writer: mcap::Writer<BufWriter<File>>,
    schemas: HashMap<&'static str, u16>,
    channels: HashMap<String, u16>,
    channel_seq: HashMap<u16, u32>,
    buffer: Vec<u8>,
    last_flush_ns: u64,
    messages: u64,
}

impl McapLogWriter {
    pub fn create(path: &Path, metadata: &RunMetadata) -> Result<Self, RecordError> {
        let file = File::create(path).map_err(|source| RecordError::Create {
            path: path.to_path_buf(),
            source,
        })?;
        let options = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            // One compression thread: the recorder must not take cores from the simulator
            // and the filters (docs/design.md, "Pitfalls").
            .compression_threads(1)
            .chunk_size(Some(1 << 20))
            .profile("ros2")
            .library(concat!("fsvd ", env!("CARGO_PKG_VERSION")));
        let wrap = |source| RecordError::Write {
            path: path.to_path_buf(),
            source,
        };
        let mut writer = options.create(BufWriter::new(file)).map_err(wrap)?;
        writer
            .write_metadata(&mcap::records::Metadata {
                name: RUN_METADATA.to_string(),
                metadata: metadata.to_map(),
            })
            .map_err(wrap)?;
        Ok(Self {
            path: path.to_path_buf(),
            writer,
            schemas: HashMap::new(),
            channels: HashMap::new(),
            channel_seq: HashMap::new(),
            buffer: Vec::with_capacity(1024),
            last_flush_ns: 0,
            messages: 0,
        })
    }

    fn err(&self, source: mcap::McapError) -> RecordError {
        RecordError::Write {
            path: self.path.clone(),
            source,
        }
    }

    fn channel(&mut self, topic: &str, msg: &AnyMessage) -> Result<u16, RecordError> {
        if let Some(&id) = self.channels.get(topic) {
            return Ok(id);
        }
        let schema_name = msg.schema_name();
        let schema_id = match self.schemas.get(schema_name) {
            Some(&id) => id,
            None => {
                let id = self
                    .writer
                    .add_schema(schema_name, "ros2msg", msg.schema_text().as_bytes())
                    .map_err(|e| self.err(e))?;
                self.schemas.insert(schema_name, id);
                id
            }
        };
        let id = self
            .writer
            .add_channel(schema_id, topic, "cdr", &Default::default())
            .map_err(|e| self.err(e))?;
        self.channels.insert(topic.to_string(), id);
        Ok(id)
    }

    /// Records `msg` on `topic`. `log_time_ns` is when the recorder received it; the MCAP
    /// publish time is the message's own `t_pub_ns` (docs/design.md, "Recording").
    pub fn write(&mut self, topic: &str, msg: &AnyMessage, log_time_ns: u64) -> Result<(), RecordError> {
        let channel_id = self.channel(topic, msg)?;
        let sequence = self.channel_seq.entry(channel_id).or_insert(0);
        let header = mcap::records::MessageHeader {
            channel_id,
            sequence: *sequence,
            log_time: log_time_ns,
            publish_time: msg.t_pub_ns(),
        };
        *sequence = sequence.wrapping_add(1);
        self.buffer.clear();
        msg.encode_cdr(&mut self.buffer);
        self.writer
            .write_to_known_channel(&header, &self.buffer)
            .map_err(|e| self.err(e))?;
        self.messages += 1;
        if log_time_ns >= self.last_flush_ns + FLUSH_INTERVAL_NS {
            self.writer.flush().map_err(|e| self.err(e))?;
            self.last_flush_ns = log_time_ns;
        }
        Ok(())
    }

    pub fn messages_written(&self) -> u64 {
        self.messages
    }

    /// Writes the summary section and closes the file.
    pub fn finish(mut self) -> Result<PathBuf, RecordError> {
        self.writer.finish().map_err(|e| RecordError::Write {
            path: self.path.clone(),
            source: e,
        })?;
        Ok(self.path)
    }
}
