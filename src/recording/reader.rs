use super::{MetadataRecord, RUN_METADATA};
use crate::config::{clip, clip_quoted, QUOTE_CHARS};
use crate::messages::topics::AnyMessage;
use crate::messages::{v1, Message, CONTRACT_VERSION};
use mcap::records::Record;
use std::collections::{BTreeMap, HashMap};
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
    #[error(
        "log {path} follows message contract version {found}; this fsvd reads versions {:?}",
        crate::messages::READABLE_CONTRACT_VERSIONS
    )]
    Contract { path: PathBuf, found: String },
}

/// One decoded message of a log.
#[derive(Debug, Clone, PartialEq)]
pub struct LoggedMessage {
    pub topic: String,
    pub log_time_ns: u64,
    pub publish_time_ns: u64,
    pub message: AnyMessage,
}

/// Messages of one topic the reader could not decode and left out.
#[derive(Debug, Clone, PartialEq)]
pub struct Skipped {
    pub count: u64,
    /// Why the first of them was left out.
    pub reason: String,
    pub first_log_time_ns: u64,
}

/// A message of a schema outside the contract, undecoded (what `fsvd import rosbag2` reads).
#[derive(Debug, Clone, PartialEq)]
pub struct ForeignMessage {
    pub topic: String,
    /// The channel's schema name (`sensor_msgs/msg/Imu`) and message encoding (`cdr`).
    pub schema: String,
    pub encoding: String,
    pub log_time_ns: u64,
    pub data: Vec<u8>,
}

/// A chunk whose records could not be read (bad compression or checksum): none of its
/// messages is trusted, and the reading goes on with the next chunk.
#[derive(Debug, Clone, PartialEq)]
pub struct LostChunk {
    pub start_log_time_ns: u64,
    pub end_log_time_ns: u64,
    pub reason: String,
}

/// A topic whose `t_valid` ran backwards in file order.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TimeReversal {
    pub count: u64,
    pub first_t_valid_ns: u64,
}

/// What reading a log gave.
#[derive(Debug, Default)]
pub struct LogContents {
    pub messages: Vec<LoggedMessage>,
    /// What stopped the reading before the file's end (a cut, a broken record), if anything.
    pub damage: Option<ReadError>,
    /// Chunks skipped over because they could not be read.
    pub lost_chunks: Vec<LostChunk>,
    /// Topic → (schema, messages) of schemas outside the contract.
    pub foreign: BTreeMap<String, (String, u64)>,
    /// Those messages themselves, in file order, when asked for (`McapLog::read_foreign`).
    pub foreign_messages: Vec<ForeignMessage>,
    /// Topic → messages of the contract's schemas that could not be decoded.
    pub skipped: BTreeMap<String, Skipped>,
    /// Every metadata record of the data section, by name (the first of a name).
    pub metadata: BTreeMap<String, MetadataRecord>,
}

impl LogContents {
    /// The run's metadata record, when the file has one.
    pub fn run_metadata(&self) -> Option<&MetadataRecord> {
        self.metadata.get(RUN_METADATA)
    }

    /// Nothing at all came out of the file: no message of any kind and no metadata.
    pub fn nothing_readable(&self) -> bool {
        self.messages.is_empty() && self.foreign.is_empty() && self.skipped.is_empty() && self.metadata.is_empty()
    }

    /// The whole file was read: no damage stopped it and no chunk was skipped.
    pub fn complete(&self) -> bool {
        self.damage.is_none() && self.lost_chunks.is_empty()
    }

    /// One line per topic with messages left out, and one for the chunks skipped, saying what
    /// and where (the damage that ended the reading is the caller's to word).
    pub fn warnings(&self) -> Vec<String> {
        let mut lines: Vec<String> = self
            .skipped
            .iter()
            .map(|(topic, s)| {
                format!(
                    "topic {}: {} cannot be decoded and {} left out (the first at log time {:.3} s: {})",
                    clip(topic, QUOTE_CHARS),
                    plural(s.count, "message"),
                    if s.count == 1 { "is" } else { "are" },
                    s.first_log_time_ns as f64 * 1e-9,
                    clip_quoted(&s.reason, QUOTE_CHARS)
                )
            })
            .collect();
        if let (Some(first), Some(last)) = (self.lost_chunks.first(), self.lost_chunks.last()) {
            lines.push(format!(
                "{} between log times {:.3} s and {:.3} s cannot be read and {} left out (the first: {})",
                plural(self.lost_chunks.len() as u64, "chunk"),
                first.start_log_time_ns as f64 * 1e-9,
                last.end_log_time_ns as f64 * 1e-9,
                if self.lost_chunks.len() == 1 { "is" } else { "are" },
                first.reason
            ));
        }
        lines
    }

    /// Per topic, how often `t_valid` ran backwards in file order. Innovations are left out:
    /// a sample rejected as late is reported after samples valid later than it.
    pub fn time_reversals(&self) -> BTreeMap<&str, TimeReversal> {
        let mut last: HashMap<&str, u64> = HashMap::new();
        let mut reversals: BTreeMap<&str, TimeReversal> = BTreeMap::new();
        for m in self.messages.iter().filter(|m| !m.topic.starts_with("/innovation/")) {
            let t = m.message.t_valid_ns();
            match last.insert(&m.topic, t) {
                Some(previous) if t < previous => {
                    reversals
                        .entry(&m.topic)
                        .or_insert(TimeReversal {
                            count: 0,
                            first_t_valid_ns: t,
                        })
                        .count += 1;
                    // The later time stays the one to compare with.
                    last.insert(&m.topic, previous);
                }
                _ => {}
            }
        }
        reversals
    }

    /// One warning line per topic whose time runs backwards.
    pub fn time_reversal_warnings(&self) -> Vec<String> {
        self.time_reversals()
            .into_iter()
            .map(|(topic, r)| {
                format!(
                    "topic {}: time runs backwards {} (first at t_valid = {:.3} s)",
                    clip(topic, QUOTE_CHARS),
                    plural(r.count, "time"),
                    r.first_t_valid_ns as f64 * 1e-9
                )
            })
            .collect()
    }
}

fn plural(n: u64, word: &str) -> String {
    if n == 1 {
        format!("1 {word}")
    } else {
        format!("{n} {word}s")
    }
}

/// How the reader treats a channel's messages, decided once from its channel record.
#[derive(Debug, Clone)]
enum ChannelKind {
    /// A contract schema with the contract's definition: decoded.
    Contract { schema: String },
    /// Contract v1's `Health`, read by its own layout into this version's.
    HealthV1,
    /// Another program's schema, or a contract name with another definition: counted.
    Foreign {
        label: String,
        schema: String,
        encoding: String,
    },
    /// A channel of the contract that cannot be decoded (another encoding, a schema that was
    /// never defined): its messages are skipped and counted.
    Undecodable { reason: String },
}

struct Schema {
    name: String,
    data: Vec<u8>,
}

/// Largest uncompressed chunk the reader accepts (writers close theirs near 1 MiB).
const MAX_CHUNK_BYTES: u64 = 1 << 30;

/// A chunk's records, decompressed and checked here rather than by the mcap chunk reader,
/// which trusts the sizes it reads: a damaged chunk's garbage record length made it allocate
/// exabytes and abort.
fn chunk_records(header: &mcap::records::ChunkHeader, data: &[u8]) -> Result<Vec<Record<'static>>, String> {
    use std::io::Read;
    let size = header.uncompressed_size;
    if size > MAX_CHUNK_BYTES {
        return Err(format!(
            "its header claims {size} bytes uncompressed, more than any chunk holds ({MAX_CHUNK_BYTES})"
        ));
    }
    let decompressed = |reader: &mut dyn Read| -> Result<Vec<u8>, String> {
        let mut out = Vec::with_capacity(size as usize);
        reader
            .take(size + 1)
            .read_to_end(&mut out)
            .map_err(|e| format!("{} decompression failed: {e}", header.compression))?;
        Ok(out)
    };
    let bytes: std::borrow::Cow<[u8]> = match header.compression.as_str() {
        "" => data.into(),
        "zstd" => {
            let mut decoder = zstd::stream::read::Decoder::new(data).map_err(|e| format!("zstd: {e}"))?;
            decompressed(&mut decoder)?.into()
        }
        "lz4" => {
            let mut decoder = lz4::Decoder::new(data).map_err(|e| format!("lz4: {e}"))?;
            decompressed(&mut decoder)?.into()
        }
        other => return Err(format!("compression `{other}` is not one this reader knows")),
    };
    if bytes.len() as u64 != size {
        return Err(format!("it holds {} bytes where its header says {size}", bytes.len()));
    }
    // A CRC of 0 means the writer did not compute one.
    if header.uncompressed_crc != 0 && crc32fast::hash(&bytes) != header.uncompressed_crc {
        return Err("its checksum does not match its content".to_string());
    }
    mcap::read::LinearReader::sans_magic(&bytes)
        .map(|r| r.map(Record::into_owned).map_err(|e| e.to_string()))
        .collect()
}

/// Builds the contents record by record, in file order.
struct Accumulator<'a> {
    path: &'a Path,
    contents: LogContents,
    schemas: HashMap<u16, Schema>,
    channels: HashMap<u16, (String, ChannelKind)>,
    /// Message records seen, decoded or not.
    seen: usize,
    /// Whether messages of foreign schemas are kept (`foreign_messages`).
    keep_foreign: bool,
}

impl Accumulator<'_> {
    fn schema(&mut self, id: u16, name: String, data: Vec<u8>) {
        self.schemas.entry(id).or_insert(Schema { name, data });
    }

    fn channel(&mut self, c: mcap::records::Channel) {
        if self.channels.contains_key(&c.id) {
            return;
        }
        let schema = self.schemas.get(&c.schema_id);
        let name = schema.map(|s| s.name.as_str()).unwrap_or("");
        let contract = AnyMessage::knows_schema(name);
        let kind = if c.schema_id != 0 && schema.is_none() {
            ChannelKind::Undecodable {
                reason: format!(
                    "its channel names schema id {}, which the file never defines",
                    c.schema_id
                ),
            }
        } else if !contract {
            ChannelKind::Foreign {
                label: name.to_string(),
                schema: name.to_string(),
                encoding: c.message_encoding.clone(),
            }
        } else if c.message_encoding != "cdr" {
            ChannelKind::Undecodable {
                reason: format!("its channel's message encoding is `{}`, not `cdr`", c.message_encoding),
            }
        } else if AnyMessage::contract_schema_text(name)
            .is_some_and(|text| schema.is_some_and(|s| text.as_bytes() == s.data.as_slice()))
        {
            ChannelKind::Contract {
                schema: name.to_string(),
            }
        } else if name == v1::Health::SCHEMA_NAME
            && schema.is_some_and(|s| v1::Health::schema_text().as_bytes() == s.data.as_slice())
        {
            ChannelKind::HealthV1
        } else {
            // The contract's name with another definition (a field this version does not
            // know) cannot be decoded by the contract's layout: another program's type.
            ChannelKind::Foreign {
                label: format!("{name} (a definition other than contract v{CONTRACT_VERSION}'s)"),
                schema: name.to_string(),
                encoding: c.message_encoding.clone(),
            }
        };
        self.channels.insert(c.id, (c.topic, kind));
    }

    fn skip(&mut self, topic: &str, reason: String, log_time_ns: u64) {
        self.contents
            .skipped
            .entry(topic.to_string())
            .or_insert(Skipped {
                count: 0,
                reason,
                first_log_time_ns: log_time_ns,
            })
            .count += 1;
    }

    fn message(&mut self, header: mcap::records::MessageHeader, data: &[u8]) {
        self.seen += 1;
        let Some((topic, kind)) = self.channels.get(&header.channel_id) else {
            let topic = format!("(channel id {})", header.channel_id);
            self.skip(&topic, "no channel record defines it".to_string(), header.log_time);
            return;
        };
        match kind {
            ChannelKind::Foreign {
                label,
                schema,
                encoding,
            } => {
                self.contents
                    .foreign
                    .entry(topic.clone())
                    .or_insert((label.clone(), 0))
                    .1 += 1;
                if self.keep_foreign {
                    self.contents.foreign_messages.push(ForeignMessage {
                        topic: topic.clone(),
                        schema: schema.clone(),
                        encoding: encoding.clone(),
                        log_time_ns: header.log_time,
                        data: data.to_vec(),
                    });
                }
            }
            ChannelKind::Undecodable { reason } => {
                let (topic, reason) = (topic.clone(), reason.clone());
                self.skip(&topic, reason, header.log_time);
            }
            ChannelKind::Contract { schema } => {
                let decoded = AnyMessage::decode(schema, data).map_err(|e| e.to_string());
                self.decoded(header, decoded);
            }
            ChannelKind::HealthV1 => {
                let decoded = v1::Health::decode_cdr(data)
                    .map(|h| AnyMessage::Health(h.into()))
                    .map_err(|e| e.to_string());
                self.decoded(header, decoded);
            }
        }
    }

    /// A message of a contract channel, decoded or left out with the reason.
    fn decoded(&mut self, header: mcap::records::MessageHeader, decoded: Result<AnyMessage, String>) {
        let Some((topic, _)) = self.channels.get(&header.channel_id) else {
            return;
        };
        let topic = topic.clone();
        match decoded {
            Ok(message) => self.contents.messages.push(LoggedMessage {
                topic,
                log_time_ns: header.log_time,
                publish_time_ns: header.publish_time,
                message,
            }),
            Err(reason) => self.skip(&topic, reason, header.log_time),
        }
    }

    /// A record of the data section or of a chunk.
    fn record(&mut self, record: Record<'_>) {
        match record {
            Record::Schema { header, data } => self.schema(header.id, header.name, data.into_owned()),
            Record::Channel(c) => self.channel(c),
            Record::Message { header, data } => self.message(header, &data),
            Record::Metadata(m) => {
                self.contents.metadata.entry(m.name).or_insert(m.metadata);
            }
            _ => {}
        }
    }

    /// A chunk's records, taken only when the whole chunk reads: a chunk that fails its
    /// decompression or checksum half-way may have handed out garbage before.
    fn chunk(&mut self, header: mcap::records::ChunkHeader, data: &[u8]) {
        match chunk_records(&header, data) {
            Ok(records) => records.into_iter().for_each(|r| self.record(r)),
            Err(reason) => self.contents.lost_chunks.push(LostChunk {
                start_log_time_ns: header.message_start_time,
                end_log_time_ns: header.message_end_time,
                reason,
            }),
        }
    }

    fn damaged(&self, source: mcap::McapError) -> ReadError {
        ReadError::Damaged {
            path: self.path.to_path_buf(),
            index: self.seen,
            source,
        }
    }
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

    /// Every message in file order, decoded through the contract; an error if anything
    /// stopped the reading before the end.
    pub fn messages(&self) -> Result<Vec<LoggedMessage>, ReadError> {
        let contents = self.read();
        match contents.damage {
            Some(e) => Err(e),
            None => Ok(contents.messages),
        }
    }

    /// The whole readable content, record by record from the start, without the summary
    /// section (a recorder killed mid-run leaves none): the contract's messages, every
    /// metadata record, what could not be decoded (counted per topic, the reading goes on),
    /// chunks that could not be read (skipped), the topics of schemas outside the contract,
    /// and the damage that ended the reading before the file's end.
    pub fn read(&self) -> LogContents {
        self.read_with(false)
    }

    /// As `read`, with the messages of schemas outside the contract kept undecoded: a foreign
    /// log (a ROS 2 bag) read with the same tolerance of damage as the project's own.
    pub fn read_foreign(&self) -> LogContents {
        self.read_with(true)
    }

    fn read_with(&self, keep_foreign: bool) -> LogContents {
        let mut acc = Accumulator {
            path: &self.path,
            contents: LogContents::default(),
            schemas: HashMap::new(),
            channels: HashMap::new(),
            seen: 0,
            keep_foreign,
        };
        let mut past_data_end = false;
        // Chunks whole: each is decompressed on its own, so one that fails is skipped.
        let records = match mcap::read::LinearReader::new(&self.data) {
            Ok(r) => r,
            Err(e) => {
                acc.contents.damage = Some(acc.damaged(e));
                return acc.contents;
            }
        };
        for record in records {
            let record = match record {
                Ok(r) => r,
                Err(e) => {
                    acc.contents.damage = Some(acc.damaged(e));
                    break;
                }
            };
            // The summary section repeats schemas and channels; it is read only for damage.
            if past_data_end {
                continue;
            }
            match record {
                Record::Chunk { header, data } => acc.chunk(header, &data),
                Record::DataEnd(_) => past_data_end = true,
                other => acc.record(other),
            }
        }
        acc.contents
    }

    /// The message count of the file's summary section, when it has one (a file whose writer
    /// did not finish has none).
    pub fn summary_message_count(&self) -> Option<u64> {
        let summary = mcap::Summary::read(&self.data).ok()??;
        summary.stats.map(|s| s.message_count)
    }

    /// The run's metadata record, found in the data section (where the writer puts it before
    /// any message, so a file without its summary section has it too). Chunks are passed
    /// over undecompressed; an error only when damage ends the scan before the record.
    pub fn run_metadata(&self) -> Result<Option<MetadataRecord>, ReadError> {
        let damaged = |source| ReadError::Damaged {
            path: self.path.clone(),
            index: 0,
            source,
        };
        for record in mcap::read::LinearReader::new(&self.data).map_err(damaged)? {
            match record.map_err(damaged)? {
                Record::Metadata(m) if m.name == RUN_METADATA => return Ok(Some(m.metadata)),
                Record::DataEnd(_) => break,
                _ => {}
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
