//! The Redis backend of the actor/learner transport.
//!
//! Keys live under `deeprl:{run}:` (`run` names the training run both sides agree on):
//! - `experience`: a stream; actors `XADD` one entry per unroll (field `m`, the message
//!   bytes), capped with `MAXLEN ~`; the learners' consumer group `learners` reads it with
//!   `XREADGROUP`, acknowledges (`XACK`) and deletes each entry only after the update that used
//!   it, and a starting learner takes over its dead predecessor's unacknowledged entries with
//!   `XAUTOCLAIM`. Actors wait while the stream holds `max_len` entries (backpressure), so
//!   the server's memory stays bounded;
//! - `params`, `params_version`: the newest parameters message and its version, written
//!   together (`MULTI`); an actor's send fetches the parameters in the same round trip when
//!   the version changed (a server-side script compares it with the actor's);
//! - `spec`: what the learner trains (algorithm, env, config), for stateless actors;
//! - `state`: `running` or `done`; actors stop at `done`.
//!
//! Round trips are what a loaded two-core machine pays for (each needs the server and the
//! waiting thread scheduled): the learner reads the stream in a thread of its own, so the
//! read overlaps its update, and publishes and acknowledges without waiting for the replies
//! (read later, when they are long back); an actor's send, backpressure check, version poll
//! and parameter fetch are one request whose reply the actor reads before its next send
//! ([`super::redis_actor`]).
//!
//! Connection losses (a Redis restart) are retried with exponential backoff for
//! `retry_for`, said once per outage; a server error (wrong password, ...) fails at once.
//! The URL's password is never printed: logs and errors show it as `***`.

use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, RecvTimeoutError, sync_channel};
use std::time::{Duration, Instant};

use redis::{Client, Connection, ConnectionAddr, IntoConnectionInfo, RedisResult, Value};
use serde::{Deserialize, Serialize};

use crate::distributed::transport::{Delivery, LearnerTransport};
use crate::harness::{HarnessError, Result};
use std::sync::Arc;

/// Where the broker is and how to use it.
#[derive(Clone)]
pub struct BrokerSettings {
    url: String,
    redacted: String,
    /// Run name: the key prefix `deeprl:{run}:` both sides use.
    pub run: String,
    /// Unconsumed entries the experience stream may hold before actors wait.
    pub max_len: usize,
    /// PEM certificate(s) a `rediss://` server's certificate must chain to (a private CA);
    /// `None`: the public web roots.
    pub ca_file: Option<std::path::PathBuf>,
    /// How long a lost connection is retried before giving up.
    pub retry_for: Duration,
}

impl std::fmt::Debug for BrokerSettings {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "BrokerSettings {{ url: {}, run: {}, max_len: {} }}", self.redacted, self.run, self.max_len)
    }
}

pub(super) fn transport_err(what: impl Into<String>) -> HarnessError {
    HarnessError::Transport(what.into())
}

/// `url` with any password replaced by `***`.
pub fn redact_url(url: &str) -> String {
    let Some((scheme, rest)) = url.split_once("://") else { return "<not a URL>".into() };
    let (authority, tail) = match rest.find(['/', '?', '#']) {
        Some(i) => rest.split_at(i),
        None => (rest, ""),
    };
    match authority.rsplit_once('@') {
        Some((user_info, host)) => {
            let user = user_info.split_once(':').map_or(user_info, |(u, _)| u);
            format!("{scheme}://{user}:***@{host}{tail}")
        }
        None => format!("{scheme}://{authority}{tail}"),
    }
}

fn is_loopback(host: &str) -> bool {
    let host = host.trim_start_matches('[').trim_end_matches(']');
    host.eq_ignore_ascii_case("localhost") || host.parse::<std::net::IpAddr>().is_ok_and(|ip| ip.is_loopback())
}

impl BrokerSettings {
    /// Checks `url` before anything connects: a `redis://`, `rediss://` (TLS) or
    /// `unix://` URL; a password is required unless the server is on this machine (a
    /// loopback address or a unix socket).
    pub fn new(url: &str, run: &str) -> Result<Self> {
        let redacted = redact_url(url);
        if run.is_empty() || !run.chars().all(|c| c.is_ascii_alphanumeric() || "-_.".contains(c)) {
            return Err(transport_err(format!("run name `{run}`: use letters, digits, `-`, `_` and `.` only")));
        }
        if url.starts_with("rediss://") && !cfg!(feature = "redis-tls") {
            return Err(transport_err(format!(
                "{redacted}: TLS (rediss://) needs a build with the `redis-tls` feature \
                 (cargo install deeprl-cli --features redis-tls)"
            )));
        }
        let info = url.into_connection_info().map_err(|e| transport_err(format!("{redacted}: {e}")))?;
        let local = match info.addr() {
            ConnectionAddr::Tcp(host, _) => is_loopback(host),
            ConnectionAddr::TcpTls { host, .. } => is_loopback(host),
            ConnectionAddr::Unix(_) => true,
            _ => false,
        };
        if !local && info.redis_settings().password().is_none_or(str::is_empty) {
            return Err(transport_err(format!(
                "{redacted}: refusing a Redis server on another machine without a password; \
                 give one in the URL (redis://:PASSWORD@host:port) and set `requirepass` on the server"
            )));
        }
        Ok(Self {
            url: url.to_string(),
            redacted,
            run: run.to_string(),
            max_len: 8,
            retry_for: Duration::from_secs(60),
            ca_file: None,
        })
    }

    /// The URL with its password hidden.
    pub fn redacted_url(&self) -> &str {
        &self.redacted
    }

    pub(super) fn key(&self, name: &str) -> String {
        format!("deeprl:{}:{name}", self.run)
    }
}

/// A connection that reconnects with backoff.
pub(super) struct Link {
    pub(super) settings: BrokerSettings,
    client: Client,
    conn: Option<Connection>,
    /// Replies of posted requests not read yet.
    owed: usize,
}

/// Messages a learner's stream reader asks for at once.
const READ_AHEAD: usize = 4;
/// Replies of posted requests left unread before the next post reads them.
const OWED_LIMIT: usize = 32;

fn is_connection_error(e: &redis::RedisError) -> bool {
    // A server certificate the client does not trust will not fix itself: fail at once.
    if e.to_string().to_ascii_lowercase().contains("certificate") {
        return false;
    }
    e.is_io_error() || e.is_connection_refusal() || e.is_connection_dropped() || e.is_timeout()
}

/// A client that trusts the CA certificates in `path` (PEM).
#[cfg(feature = "redis-tls")]
fn tls_client(info: redis::ConnectionInfo, path: &std::path::Path, redacted: &str) -> Result<Client> {
    let pem = std::fs::read(path).map_err(|e| HarnessError::io(path, e))?;
    if !pem.starts_with(b"-----BEGIN") {
        return Err(transport_err(format!("{}: not a PEM certificate file", path.display())));
    }
    let certs = redis::TlsCertificates { client_tls: None, root_cert: Some(pem) };
    Client::build_with_tls(info, certs).map_err(|e| transport_err(format!("{redacted}: CA {}: {e}", path.display())))
}

#[cfg(not(feature = "redis-tls"))]
fn tls_client(_info: redis::ConnectionInfo, _path: &std::path::Path, redacted: &str) -> Result<Client> {
    Err(transport_err(format!("{redacted}: a CA file is for rediss:// (TLS), which needs the `redis-tls` feature")))
}

impl Link {
    pub(super) fn open(settings: &BrokerSettings) -> Result<Self> {
        let bad_url = |e: redis::RedisError| transport_err(format!("{}: {e}", settings.redacted));
        let info = settings.url.as_str().into_connection_info().map_err(bad_url)?;
        // Small request/reply exchanges: Nagle's delay would stall each round trip.
        let tcp = redis::io::tcp::TcpSettings::default().set_nodelay(true);
        let info = info.set_tcp_settings(tcp);
        let client = match &settings.ca_file {
            Some(path) => tls_client(info, path, &settings.redacted)?,
            None => Client::open(info).map_err(bad_url)?,
        };
        Ok(Self { settings: settings.clone(), client, conn: None, owed: 0 })
    }

    /// Sends `pipe` without waiting for its replies (they are read before the next request);
    /// if the connection is down, sends it the waiting way, retrying with backoff.
    fn post(&mut self, what: &str, pipe: &redis::Pipeline) -> Result<()> {
        if let Some(conn) = self.conn.as_mut() {
            // Replies owed for a while came back long ago: reading them then costs no wait and
            // keeps what is owed bounded.
            let drained = if self.owed >= OWED_LIMIT { Self::drain(conn, &mut self.owed) } else { Ok(()) };
            let sent = drained.and_then(|()| conn.send_packed_command(&pipe.get_packed_pipeline()));
            match sent {
                Ok(()) => {
                    // A transaction is answered by MULTI, a QUEUED per command and EXEC.
                    self.owed += pipe.len() + 2 * usize::from(pipe.is_transaction());
                    return Ok(());
                }
                Err(_) => {
                    self.conn = None;
                    self.owed = 0;
                }
            }
        }
        self.run(what, |c| pipe.exec(c))
    }

    /// Sends `pipe` and leaves its replies for [`Link::replies`]; `false` (nothing sent) when
    /// no connection is up or the write failed, for the caller to send it the waiting way.
    pub(super) fn send_unanswered(&mut self, pipe: &redis::Pipeline) -> bool {
        let Some(conn) = self.conn.as_mut() else { return false };
        match Self::drain(conn, &mut self.owed).and_then(|()| conn.send_packed_command(&pipe.get_packed_pipeline())) {
            Ok(()) => true,
            Err(_) => {
                self.conn = None;
                self.owed = 0;
                false
            }
        }
    }

    /// The `n` replies of a request [`Link::send_unanswered`] sent, waiting for them (at most
    /// `timeout`, if given). `Ok(None)`: the connection dropped first (it is closed; the
    /// request may or may not have run). A server error in a reply is an error, after every
    /// reply is read.
    pub(super) fn replies(&mut self, n: usize, timeout: Option<Duration>) -> Result<Option<Vec<Value>>> {
        let Some(conn) = self.conn.as_mut() else { return Ok(None) };
        if timeout.is_some() && conn.set_read_timeout(timeout).is_err() {
            self.conn = None;
            return Ok(None);
        }
        let (mut out, mut failed) = (Vec::with_capacity(n), None);
        for _ in 0..n {
            match conn.recv_response() {
                Ok(v) => out.push(v),
                Err(e) if is_connection_error(&e) => {
                    self.conn = None;
                    self.owed = 0;
                    return Ok(None);
                }
                Err(e) => {
                    failed.get_or_insert(e);
                    out.push(Value::Nil);
                }
            }
        }
        if timeout.is_some() && conn.set_read_timeout(None).is_err() {
            self.conn = None;
        }
        match failed {
            Some(e) => Err(transport_err(format!("{}: {e}", self.settings.redacted))),
            None => Ok(Some(out)),
        }
    }

    /// Reads the replies of posted requests; a server error in one (say, the run's keys lost
    /// in a restart) is handled by the next request, which sees it too.
    fn drain(conn: &mut Connection, owed: &mut usize) -> RedisResult<()> {
        while *owed > 0 {
            match conn.recv_response() {
                Ok(_) => *owed -= 1,
                Err(e) if is_connection_error(&e) => return Err(e),
                Err(_) => *owed -= 1,
            }
        }
        Ok(())
    }

    /// Runs `f` on a live connection, reconnecting with backoff while the server is away.
    pub(super) fn run<T>(&mut self, what: &str, mut f: impl FnMut(&mut Connection) -> RedisResult<T>) -> Result<T> {
        let started = Instant::now();
        let mut delay = Duration::from_millis(50);
        let mut said = false;
        loop {
            if self.conn.is_none() {
                match self.client.get_connection_with_timeout(Duration::from_secs(2)) {
                    Ok(c) => self.conn = Some(c),
                    Err(e) if is_connection_error(&e) => {
                        self.wait(what, &e, started, &mut delay, &mut said)?;
                        continue;
                    }
                    Err(e) => return Err(transport_err(format!("{}: {what}: {e}", self.settings.redacted))),
                }
            }
            let Some(conn) = self.conn.as_mut() else { continue };
            match Self::drain(conn, &mut self.owed).and_then(|()| f(conn)) {
                Ok(v) => {
                    if said {
                        eprintln!("redis {}: reconnected", self.settings.redacted);
                    }
                    return Ok(v);
                }
                Err(e) if is_connection_error(&e) => {
                    self.conn = None;
                    self.owed = 0;
                    self.wait(what, &e, started, &mut delay, &mut said)?;
                }
                Err(e) => return Err(transport_err(format!("{}: {what}: {e}", self.settings.redacted))),
            }
        }
    }

    fn wait(
        &self,
        what: &str,
        e: &redis::RedisError,
        started: Instant,
        delay: &mut Duration,
        said: &mut bool,
    ) -> Result<()> {
        if started.elapsed() > self.settings.retry_for {
            return Err(transport_err(format!(
                "{}: {what}: no connection for {:.0} s, giving up ({e})",
                self.settings.redacted,
                self.settings.retry_for.as_secs_f64()
            )));
        }
        if !*said {
            eprintln!("redis {}: connection lost while {what} ({e}); retrying with backoff", self.settings.redacted);
            *said = true;
        }
        std::thread::sleep(*delay);
        *delay = (*delay * 2).min(Duration::from_secs(2));
        Ok(())
    }
}

/// What a learner publishes for actors: enough to build the same environments and networks.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunSpec {
    /// Algorithm name.
    pub algo: String,
    /// Environment id.
    pub env_id: String,
    /// The learner's config as TOML.
    pub config: String,
    /// Options the environment is made with (`--option k=v`), so actors build the same one.
    #[serde(default)]
    pub env_options: Vec<(String, String)>,
    /// The learner's cap on the experience stream, which its actors follow (the learner owns
    /// the run); absent from older learners' specs, when actors keep their own.
    #[serde(default)]
    pub max_len: Option<usize>,
}

/// The learner's end over Redis.
pub struct RedisLearner {
    link: Link,
    consumer: String,
    spec_json: String,
    claimed: Vec<Delivery>,
    /// The newest parameters published, republished after a server restart lost them.
    last_params: Option<(u64, Vec<u8>)>,
    /// Entries read ahead of the learner's asks; pending in the group (unacknowledged), so a
    /// successor gets them if this learner dies.
    read_ahead: VecDeque<Delivery>,
    /// The reader thread's reports, and its stop flag.
    reader: Option<(Receiver<Read>, Arc<AtomicBool>)>,
}

/// The parameters and their version, written together (`MULTI`).
fn params_pipe(settings: &BrokerSettings, version: u64, bytes: &[u8]) -> redis::Pipeline {
    let mut pipe = redis::pipe();
    pipe.atomic().set(settings.key("params"), bytes).set(settings.key("params_version"), version);
    pipe
}

/// What the reader thread hands the learner.
enum Read {
    Entries(Vec<Delivery>),
    /// The server lost the group (it restarted empty): the learner sets the run up again.
    LostGroup,
    Failed(HarnessError),
}

/// Reads the run's stream in a thread of its own, `count` entries at a time, so the round trip
/// overlaps the learner's update instead of adding to it; at most two reads wait in the
/// channel.
fn spawn_reader(settings: &BrokerSettings, consumer: String, count: usize) -> (Receiver<Read>, Arc<AtomicBool>) {
    let (tx, rx) = sync_channel::<Read>(2);
    let stop = Arc::new(AtomicBool::new(false));
    let (settings, flag) = (settings.clone(), Arc::clone(&stop));
    std::thread::spawn(move || {
        let stream = settings.key("experience");
        let mut link = match Link::open(&settings) {
            Ok(l) => l,
            Err(e) => return drop(tx.send(Read::Failed(e))),
        };
        while !flag.load(Ordering::Relaxed) {
            let mut lost_group = false;
            let reply = link.run("reading experience", |c| {
                let read = redis::cmd("XREADGROUP")
                    .arg("GROUP")
                    .arg("learners")
                    .arg(&consumer)
                    .arg("COUNT")
                    .arg(count)
                    .arg("BLOCK")
                    .arg(100)
                    .arg("STREAMS")
                    .arg(&stream)
                    .arg(">")
                    .query::<Value>(c);
                match read {
                    Err(e) if is_no_group(&e) => {
                        lost_group = true;
                        Ok(Value::Nil)
                    }
                    other => other,
                }
            });
            let report = match reply {
                Err(e) => Read::Failed(e),
                Ok(_) if lost_group => Read::LostGroup,
                // [[stream, [entries...]]] or nil on timeout.
                Ok(Value::Array(streams)) => Read::Entries(
                    streams
                        .iter()
                        .filter_map(|s| match s {
                            Value::Array(kv) => kv.get(1).map(entries),
                            _ => None,
                        })
                        .flatten()
                        .collect(),
                ),
                Ok(_) => continue,
            };
            let (stop_after, wait) = (matches!(report, Read::Failed(_)), matches!(report, Read::LostGroup));
            if tx.send(report).is_err() || stop_after {
                return;
            }
            if wait {
                // Until the learner has created the group again.
                std::thread::sleep(Duration::from_millis(100));
            }
        }
    });
    (rx, stop)
}

pub(super) fn bytes_of(v: &Value) -> Option<Vec<u8>> {
    match v {
        Value::BulkString(b) => Some(b.clone()),
        Value::SimpleString(s) => Some(s.clone().into_bytes()),
        _ => None,
    }
}

/// Stream entries `[[id, [field, value, ...]], ...]` as deliveries (an entry without an `m`
/// field, or deleted meanwhile, becomes an empty message: counted as malformed and acked).
fn entries(v: &Value) -> Vec<Delivery> {
    let Value::Array(items) = v else { return Vec::new() };
    items
        .iter()
        .filter_map(|item| {
            let Value::Array(pair) = item else { return None };
            let id = String::from_utf8(bytes_of(pair.first()?)?).ok()?;
            let mut bytes = Vec::new();
            if let Some(Value::Array(fields)) = pair.get(1) {
                for kv in fields.chunks(2) {
                    if kv.len() == 2 && bytes_of(&kv[0]).as_deref() == Some(b"m") {
                        bytes = bytes_of(&kv[1]).unwrap_or_default();
                    }
                }
            }
            Some(Delivery { id, bytes })
        })
        .collect()
}

/// Whether a reply is Redis' "no such consumer group" (the server restarted empty).
fn is_no_group(e: &redis::RedisError) -> bool {
    // Inside a pipeline the code is wrapped in a "pipeline failure" that names it.
    e.code() == Some("NOGROUP") || e.to_string().contains("NOGROUP")
}

impl RedisLearner {
    /// Connects, publishes `spec`, marks the run `running`, creates the consumer group and
    /// takes over every entry a previous learner of this run received but did not acknowledge.
    /// A `fresh` learner (a new run, not a resume) first drops what an earlier run of the same
    /// name left in the stream.
    pub fn connect(settings: &BrokerSettings, spec: &RunSpec, fresh: bool) -> Result<Self> {
        let link = Link::open(settings)?;
        let spec_json = serde_json::to_string(spec).map_err(|e| transport_err(format!("run spec: {e}")))?;
        let consumer = format!("learner-{}-{}", std::process::id(), mix_time());
        let mut learner = Self {
            link,
            consumer,
            spec_json,
            claimed: Vec::new(),
            last_params: None,
            read_ahead: VecDeque::new(),
            reader: None,
        };
        if fresh {
            let stream = settings.key("experience");
            learner.link.run("clearing the previous run's experience", |c| redis::cmd("DEL").arg(&stream).exec(c))?;
        }
        learner.setup()?;
        let claimed = learner.claim()?;
        if !claimed.is_empty() {
            eprintln!("redis {}: took over {} unacknowledged unrolls", settings.redacted, claimed.len());
        }
        learner.claimed = claimed;
        learner.reader = Some(spawn_reader(settings, learner.consumer.clone(), READ_AHEAD));
        Ok(learner)
    }

    /// The spec, the `running` state, the consumer group and the newest parameters: what a
    /// restarted, empty server needs again.
    fn setup(&mut self) -> Result<()> {
        let s = &self.link.settings;
        let (stream, spec_key, state) = (s.key("experience"), s.key("spec"), s.key("state"));
        let spec_json = self.spec_json.clone();
        self.link.run("publishing the run spec", |c| {
            redis::pipe().atomic().set(&spec_key, &spec_json).set(&state, "running").exec(c)
        })?;
        self.link.run("creating the consumer group", |c| {
            match redis::cmd("XGROUP").arg("CREATE").arg(&stream).arg("learners").arg("0").arg("MKSTREAM").exec(c) {
                Err(e) if e.code() == Some("BUSYGROUP") => Ok(()),
                other => other,
            }
        })?;
        if let Some((version, bytes)) = &self.last_params {
            let pipe = params_pipe(&self.link.settings, *version, bytes);
            self.link.run("publishing parameters", |c| pipe.exec(c))?;
        }
        Ok(())
    }

    /// Every entry delivered to some consumer and never acknowledged, now this learner's.
    fn claim(&mut self) -> Result<Vec<Delivery>> {
        let stream = self.link.settings.key("experience");
        let consumer = self.consumer.clone();
        let mut claimed = Vec::new();
        let mut cursor = "0-0".to_string();
        loop {
            let reply: Value = self.link.run("claiming unacknowledged entries", |c| {
                redis::cmd("XAUTOCLAIM")
                    .arg(&stream)
                    .arg("learners")
                    .arg(&consumer)
                    .arg(0)
                    .arg(&cursor)
                    .arg("COUNT")
                    .arg(100)
                    .query(c)
            })?;
            let Value::Array(parts) = &reply else { break };
            let next = parts.first().and_then(bytes_of).and_then(|b| String::from_utf8(b).ok());
            claimed.extend(parts.get(1).map(entries).unwrap_or_default());
            match next {
                Some(n) if n != "0-0" => cursor = n,
                _ => break,
            }
        }
        Ok(claimed)
    }
}

fn mix_time() -> u64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_nanos() as u64 % 1_000_000)
}

impl LearnerTransport for RedisLearner {
    fn receive(&mut self, max: usize, timeout: Duration) -> Result<Vec<Delivery>> {
        if !self.claimed.is_empty() {
            let n = max.min(self.claimed.len());
            return Ok(self.claimed.drain(..n).collect());
        }
        let max = max.max(1);
        let deadline = Instant::now() + timeout;
        loop {
            let Some((reader, _)) = &self.reader else {
                return Err(transport_err("the learner's transport is closed"));
            };
            // Everything read so far, then (if still nothing) wait for the next read.
            let next = if self.read_ahead.is_empty() {
                match reader.recv_timeout(deadline.saturating_duration_since(Instant::now())) {
                    Ok(read) => Some(read),
                    Err(RecvTimeoutError::Timeout) => return Ok(Vec::new()),
                    Err(RecvTimeoutError::Disconnected) => {
                        return Err(transport_err("the stream reader stopped"));
                    }
                }
            } else {
                reader.try_recv().ok()
            };
            match next {
                Some(Read::Entries(e)) => self.read_ahead.extend(e),
                Some(Read::LostGroup) => {
                    eprintln!(
                        "redis {}: the server lost the run's keys (restarted empty); setting them up again",
                        self.link.settings.redacted
                    );
                    self.setup()?;
                }
                Some(Read::Failed(e)) => return Err(e),
                None => {
                    let n = max.min(self.read_ahead.len());
                    return Ok(self.read_ahead.drain(..n).collect());
                }
            }
        }
    }

    fn acknowledge(&mut self, ids: &[String]) -> Result<()> {
        if ids.is_empty() {
            return Ok(());
        }
        // Used: acknowledged and deleted without waiting for the reply (read before the next
        // request). A learner killed first leaves them pending, and its successor uses them
        // again rather than losing them.
        let stream = self.link.settings.key("experience");
        let mut pipe = redis::pipe();
        pipe.cmd("XACK").arg(&stream).arg("learners").arg(ids).cmd("XDEL").arg(&stream).arg(ids);
        self.link.post("acknowledging experience", &pipe)
    }

    fn publish(&mut self, version: u64, bytes: Vec<u8>) -> Result<()> {
        let pipe = params_pipe(&self.link.settings, version, &bytes);
        // Not waiting for the reply: the learner goes on to its next update at once.
        self.link.post("publishing parameters", &pipe)?;
        self.last_params = Some((version, bytes));
        Ok(())
    }

    fn close(&mut self) -> Result<()> {
        if let Some((_, stop)) = self.reader.take() {
            // It ends at its next read (within 100 ms) or when it finds the channel gone.
            stop.store(true, Ordering::Relaxed);
        }
        let (state, stream) = (self.link.settings.key("state"), self.link.settings.key("experience"));
        // Done: actors stop, and what they sent after the last update is not needed.
        self.link
            .run("marking the run done", |c| redis::pipe().atomic().set(&state, "done").cmd("DEL").arg(&stream).exec(c))
    }

    fn describe(&self) -> String {
        format!("redis {} (run `{}`)", self.link.settings.redacted, self.link.settings.run)
    }
}

/// Connects as the learner of a run of `algo` on `env_id` with `config` (serialised for the
/// actors) and the environment options `env_options`; `fresh`: a new run.
pub fn connect_learner<C: serde::Serialize>(
    broker: &BrokerSettings,
    algo: &str,
    env_id: &str,
    config: &C,
    env_options: &[(String, String)],
    fresh: bool,
) -> Result<Box<dyn crate::distributed::transport::LearnerTransport>> {
    let config = crate::harness::config::config_to_toml(config)?;
    let spec = RunSpec {
        algo: algo.into(),
        env_id: env_id.into(),
        config,
        env_options: env_options.to_vec(),
        max_len: Some(broker.max_len),
    };
    Ok(Box::new(RedisLearner::connect(broker, &spec, fresh)?))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn passwords_never_show_and_remote_servers_need_one() {
        assert_eq!(redact_url("redis://:s3cret@127.0.0.1:6379/0"), "redis://:***@127.0.0.1:6379/0");
        assert_eq!(redact_url("redis://bob:s3cret@db.invalid"), "redis://bob:***@db.invalid");
        assert_eq!(redact_url("redis://127.0.0.1:6379"), "redis://127.0.0.1:6379");
        // Decided before any connection: a `.invalid` host is never resolved.
        let err = BrokerSettings::new("redis://redis.example.invalid:6379", "r").unwrap_err().to_string();
        assert!(err.contains("without a password"), "{err}");
        let ok = BrokerSettings::new("redis://:pw@redis.example.invalid:6379", "r").unwrap();
        assert!(!format!("{ok:?}").contains("pw@"), "{ok:?}");
        for local in ["redis://127.0.0.1:1", "redis://localhost:1", "redis://[::1]:1", "unix:///tmp/redis.sock"] {
            BrokerSettings::new(local, "r").unwrap_or_else(|e| panic!("{local}: {e}"));
        }
        assert!(BrokerSettings::new("redis://127.0.0.1:1", "a b").is_err(), "run names are key-safe");
        assert!(BrokerSettings::new("http://127.0.0.1:1", "r").is_err());
    }
}
