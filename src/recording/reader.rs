use super::RUN_METADATA;
use crate::messages::topics::{AnyMessage, DecodeError};
use crate::messages::CONTRACT_VERSION;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use thiserror::Error;

#[derive(Debug, Error)]
pub enum ReadError {
    #[error("cannot read log {path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error("log {path} is damaged after message {index}: {source}")]
    Damaged {
        path: PathBuf,
        index: usize,
        source: mcap::McapError,
    },
    #[error("log {path}: message {index} on {topic}: {source}")]
    Decode {
        path: PathBuf,
        index: usize,
        topic: String,
        source: DecodeError,
    },
    #[error(
        "log {path} follows message contract version {found}; this fsvd reads version {}",
        crate::messages::CONTRACT_VERSION
    )]
    Contract { path: PathBuf, found: String },
    #[error("log {path}: channel {topic} has message encoding `{encoding}`, expected `cdr`")]
    Encoding {
        path: PathBuf,
        topic: String,
        encoding: String,
    },
}

/// One decoded message of a log.
#[derive(Debug, Clone, PartialEq)]
pub struct LoggedMessage {
    pub topic: String,
    pub log_time_ns: u64,
    pub publish_time_ns: u64,
    pub message: AnyMessage,
}

/// What reading a log gave.
#[derive(Debug, Default)]
pub struct LogContents {
    pub messages: Vec<LoggedMessage>,
    /// What stopped the reading before the end, if anything.
    pub damage: Option<ReadError>,
    /// Topic → (schema, messages) of schemas outside the contract.
    pub foreign: BTreeMap<String, (String, u64)>,
}

/// A whole log file in memory.
pub struct McapLog {
    path: PathBuf,
    data: Vec<u8>,
}

impl McapLog {
    pub fn open(path: &Path) -> Result<Self, ReadError> {
        let data = std::fs::read(path).map_err(|source| ReadError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Ok(Self {
            path: path.to_path_buf(),
            data,
        })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Size of the file, bytes.
    pub fn len_bytes(&self) -> usize {
        self.data.len()
    }

    /// Every message in file order, decoded through the contract.
    pub fn messages(&self) -> Result<Vec<LoggedMessage>, ReadError> {
        let (messages, damage) = self.messages_until_damage();
        match damage {
            Some(e) => Err(e),
            None => Ok(messages),
        }
    }

    /// Every message up to the first that cannot be read, and what stopped the reading: a
    /// recorder killed mid-run leaves a file whose last chunk is cut, and what came before it
    /// is still worth replaying and inspecting.
    pub fn messages_until_damage(&self) -> (Vec<LoggedMessage>, Option<ReadError>) {
        let contents = self.read();
        (contents.messages, contents.damage)
    }

    /// The whole readable content: the contract's messages up to any damage, and the topics
    /// of schemas outside the contract (another program's, in a shared log), which are
    /// counted and skipped rather than taken for damage.
    pub fn read(&self) -> LogContents {
        let mut contents = LogContents::default();
        contents.damage = self.read_into(&mut contents.messages, &mut contents.foreign).err();
        contents
    }

    /// The message count of the file's summary section, when it has one (a file whose writer
    /// did not finish has none).
    pub fn summary_message_count(&self) -> Option<u64> {
        let summary = mcap::Summary::read(&self.data).ok()??;
        summary.stats.map(|s| s.message_count)
    }

    fn read_into(
        &self,
        out: &mut Vec<LoggedMessage>,
        foreign: &mut BTreeMap<String, (String, u64)>,
    ) -> Result<(), ReadError> {
        let stream = mcap::MessageStream::new(&self.data).map_err(|source| ReadError::Damaged {
            path: self.path.clone(),
            index: 0,
            source,
        })?;
        let mut matches: std::collections::HashMap<u16, bool> = std::collections::HashMap::new();
        for (index, item) in stream.enumerate() {
            let m = item.map_err(|source| ReadError::Damaged {
                path: self.path.clone(),
                index,
                source,
            })?;
            if m.channel.message_encoding != "cdr" {
                return Err(ReadError::Encoding {
                    path: self.path.clone(),
                    topic: m.channel.topic.clone(),
                    encoding: m.channel.message_encoding.clone(),
                });
            }
            let schema_name = m.channel.schema.as_ref().map(|s| s.name.as_str()).unwrap_or("");
            // A schema of the contract's name but another definition (a field this version
            // does not know) cannot be decoded by the contract's layout: foreign too.
            let contract = *matches.entry(m.channel.id).or_insert_with(|| {
                let data = m.channel.schema.as_ref().map(|s| s.data.as_ref()).unwrap_or(&[][..]);
                AnyMessage::contract_schema_text(schema_name).is_some_and(|text| text.as_bytes() == data)
            });
            if !contract {
                let label = if AnyMessage::knows_schema(schema_name) {
                    format!("{schema_name} (a definition other than contract v{CONTRACT_VERSION}'s)")
                } else {
                    schema_name.to_string()
                };
                foreign.entry(m.channel.topic.clone()).or_insert((label, 0)).1 += 1;
                continue;
            }
            let message = AnyMessage::decode(schema_name, &m.data).map_err(|source| ReadError::Decode {
                path: self.path.clone(),
                index,
                topic: m.channel.topic.clone(),
                source,
            })?;
            out.push(LoggedMessage {
                topic: m.channel.topic.clone(),
                log_time_ns: m.log_time,
                publish_time_ns: m.publish_time,
                message,
            });
        }
        Ok(())
    }

    /// The run's metadata record, if the file has one.
    pub fn run_metadata(&self) -> Result<Option<BTreeMap<String, String>>, ReadError> {
        let damaged = |source| ReadError::Damaged {
            path: self.path.clone(),
            index: 0,
            source,
        };
        let Some(summary) = mcap::Summary::read(&self.data).map_err(damaged)? else {
            return Ok(None);
        };
        for index in &summary.metadata_indexes {
            if index.name == RUN_METADATA {
                let record = mcap::read::metadata(&self.data, index).map_err(damaged)?;
                return Ok(Some(record.metadata));
            }
        }
        Ok(None)
    }
}

/// The filters a log holds estimates of, in order of first appearance.
pub fn logged_filters(messages: &[LoggedMessage]) -> Vec<String> {
    let mut filters: Vec<String> = Vec::new();
    for m in messages {
        if let Some(f) = m.topic.strip_prefix("/estimate/") {
            if !filters.iter().any(|x| x == f) {
                filters.push(f.to_string());
            }
        }
    }
    filters
}
