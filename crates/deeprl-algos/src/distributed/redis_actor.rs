//! An actor's end over Redis ([`super::broker`] has the learner's end and the key layout).
//!
//! A send is one pipelined request: `XADD` of the message, `XLEN` (backpressure), the run's
//! state, and a server-side script returning the parameters' version and, when it changed, the
//! parameters. The actor does not wait for the reply: it reads it before its next send, so the
//! round trip overlaps the next unroll instead of stalling the actor (on a loaded two-core
//! machine each round trip costs 0.3–0.5 ms of scheduling). The parameters that reply brings
//! are used an unroll later than a waiting send would use them: one more unroll of policy lag,
//! which V-trace (IMPALA) and the replay learners' priorities are there to absorb.
//!
//! A connection lost before the reply sends the message again, the waiting way with backoff:
//! delivery is at least once (a message the server had stored before the loss arrives twice),
//! except for the last message of an actor that stops. The learner's run spec sets the
//! stream's cap (`max_len`) its actors wait at.

use std::sync::Arc;
use std::time::{Duration, Instant};

use redis::Value;

use crate::distributed::broker::{BrokerSettings, Link, RunSpec, bytes_of, transport_err};
use crate::distributed::transport::{ActorTransport, ParamsPoll};
use crate::harness::{HarnessError, Result};

/// Returns `{version}`, or `{version, parameters}` when the published version differs from
/// `ARGV[1]` (nothing before the first publication): an actor's send polls the version and
/// fetches new parameters in the same round trip, the parameters only when they changed.
const POLL_PARAMS: &str = r"
local v = redis.call('GET', KEYS[1])
if not v then return {} end
if v ~= ARGV[1] then return {v, redis.call('GET', KEYS[2])} end
return {v}
";

/// Replies of a send: `XADD`, `XLEN`, `GET state`, the poll script.
const SEND_REPLIES: usize = 4;

/// An actor's end over Redis.
pub struct RedisActor {
    link: Link,
    /// The parameters' version and the run's state as the last answered send saw them.
    seen_version: Option<u64>,
    /// Parameters an answered send fetched because they were newer than the actor's.
    fetched: Option<(u64, Arc<Vec<u8>>)>,
    /// The version the actor last took.
    have: Option<u64>,
    done: bool,
    /// The message of the send whose reply is not read yet: sent again if the connection drops
    /// before the reply comes.
    in_flight: Option<Vec<u8>>,
}

impl RedisActor {
    /// Connects and waits up to `wait` for a learner to publish its run spec.
    pub fn connect(settings: &BrokerSettings, wait: Duration) -> Result<(Self, RunSpec)> {
        let mut link = Link::open(settings)?;
        let key = settings.key("spec");
        let started = Instant::now();
        let mut said = false;
        // Polled often at first, so an actor started beside its learner joins within
        // milliseconds, then every 200 ms.
        let mut pause = Duration::from_millis(5);
        loop {
            let spec: Option<String> = link.run("reading the run spec", |c| redis::cmd("GET").arg(&key).query(c))?;
            if let Some(json) = spec {
                let spec: RunSpec = serde_json::from_str(&json)
                    .map_err(|e| HarnessError::Message(format!("run spec at {key}: {e}")))?;
                if let Some(max_len) = spec.max_len.filter(|&m| m > 0) {
                    link.settings.max_len = max_len;
                }
                let actor = Self { link, seen_version: None, fetched: None, have: None, done: false, in_flight: None };
                return Ok((actor, spec));
            }
            if started.elapsed() > wait {
                return Err(transport_err(format!(
                    "{}: no learner has published run `{}` within {:.0} s (start `deeprl learner` first)",
                    settings.redacted_url(),
                    settings.run,
                    wait.as_secs_f64()
                )));
            }
            if !said && pause >= Duration::from_millis(200) {
                eprintln!("redis {}: waiting for a learner of run `{}`", settings.redacted_url(), settings.run);
                said = true;
            }
            std::thread::sleep(pause);
            pause = (pause * 2).min(Duration::from_millis(200));
        }
    }

    /// The send request for `bytes`; the poll compares with the version the actor will have
    /// once it takes what it already fetched, so the same parameters never come twice.
    fn send_pipe(&self, bytes: &[u8]) -> redis::Pipeline {
        let s = &self.link.settings;
        let will_have = self.fetched.as_ref().map(|(v, _)| *v).or(self.have);
        let mut pipe = redis::pipe();
        pipe.cmd("XADD")
            .arg(s.key("experience"))
            .arg("MAXLEN")
            .arg("~")
            .arg(2 * s.max_len)
            .arg("*")
            .arg("m")
            .arg(bytes)
            .cmd("XLEN")
            .arg(s.key("experience"))
            .get(s.key("state"))
            .cmd("EVAL")
            .arg(POLL_PARAMS)
            .arg(2)
            .arg(s.key("params_version"))
            .arg(s.key("params"))
            .arg(will_have.map_or(String::new(), |h| h.to_string()));
        pipe
    }

    /// Takes in a send's replies; returns the stream's length after it.
    fn take_reply(&mut self, replies: Vec<Value>) -> Result<usize> {
        let bad = |e: redis::ParsingError| transport_err(format!("a send's reply: {e}"));
        let mut replies = replies.into_iter().skip(1);
        let len: usize = redis::from_redis_value(replies.next().unwrap_or(Value::Nil)).map_err(bad)?;
        let run_state: Option<String> = redis::from_redis_value(replies.next().unwrap_or(Value::Nil)).map_err(bad)?;
        let polled = match replies.next() {
            Some(Value::Array(items)) => items,
            _ => Vec::new(),
        };
        let version = polled
            .first()
            .and_then(bytes_of)
            .and_then(|v| std::str::from_utf8(&v).ok().and_then(|v| v.parse::<u64>().ok()));
        if let (Some(v), Some(p)) = (version, polled.get(1).and_then(bytes_of)) {
            self.fetched = Some((v, Arc::new(p)));
        }
        self.seen_version = version;
        self.done |= run_state.as_deref() == Some("done");
        Ok(len)
    }

    /// Reads the reply of the send in flight (sending it again if the connection dropped),
    /// then waits while the stream is full.
    fn settle(&mut self) -> Result<()> {
        let Some(bytes) = self.in_flight.take() else { return Ok(()) };
        let replies = match self.link.replies(SEND_REPLIES, None)? {
            Some(replies) => replies,
            None => {
                let pipe = self.send_pipe(&bytes);
                self.link.run("sending an unroll", |c| pipe.query::<Vec<Value>>(c))?
            }
        };
        let mut len = self.take_reply(replies)?;
        let (stream, state) = (self.link.settings.key("experience"), self.link.settings.key("state"));
        let mut pause = Duration::from_micros(500);
        while !self.done && len >= self.link.settings.max_len {
            // The learner is behind (or restarting): wait before the next unroll rather than
            // grow the stream; the actor's next unroll is then fresher too. The pause doubles
            // (to 16 ms) so a waiting actor leaves the cores to the learner and the server.
            std::thread::sleep(pause);
            pause = (pause * 2).min(Duration::from_millis(16));
            let (l, run_state): (usize, Option<String>) = self.link.run("checking the experience stream", |c| {
                redis::pipe().cmd("XLEN").arg(&stream).get(&state).query(c)
            })?;
            self.done = run_state.as_deref() == Some("done");
            len = l;
        }
        Ok(())
    }
}

impl ActorTransport for RedisActor {
    fn send(&mut self, bytes: Vec<u8>) -> Result<bool> {
        self.settle()?;
        if self.done {
            return Ok(false);
        }
        let pipe = self.send_pipe(&bytes);
        if self.link.send_unanswered(&pipe) {
            self.in_flight = Some(bytes);
        } else {
            // No connection up: send it the waiting way (reconnecting with backoff).
            let replies = self.link.run("sending an unroll", |c| pipe.query::<Vec<Value>>(c))?;
            self.take_reply(replies)?;
        }
        Ok(true)
    }

    fn params(&mut self, have: Option<u64>, at_least: u64, timeout: Duration) -> Result<ParamsPoll> {
        if !timeout.is_zero() {
            // A poll that may wait may as well read the reply in flight first.
            self.settle()?;
        }
        let (version_key, params_key, state) = (
            self.link.settings.key("params_version"),
            self.link.settings.key("params"),
            self.link.settings.key("state"),
        );
        let deadline = Instant::now() + timeout;
        let mut fresh = false;
        if let Some((v, bytes)) = self.fetched.take()
            && v >= at_least
            && have.is_none_or(|h| v > h)
        {
            self.have = Some(v);
            return Ok(ParamsPoll::New(v, bytes));
        }
        loop {
            if self.done {
                return Ok(ParamsPoll::Closed);
            }
            if timeout.is_zero() {
                // The last answered send just looked: no round trip for a poll that may not
                // wait (and none may pass a send in flight).
                return Ok(ParamsPoll::Unchanged);
            }
            if let Some(v) = self.seen_version
                && v >= at_least
                && have.is_none_or(|h| v > h)
            {
                let bytes: Option<Vec<u8>> =
                    self.link.run("fetching the parameters", |c| redis::cmd("GET").arg(&params_key).query(c))?;
                if let Some(bytes) = bytes {
                    self.have = Some(v);
                    return Ok(ParamsPoll::New(v, Arc::new(bytes)));
                }
            }
            if fresh && Instant::now() >= deadline {
                return Ok(ParamsPoll::Unchanged);
            }
            if fresh {
                std::thread::sleep(Duration::from_millis(5));
            }
            let (version, run_state): (Option<u64>, Option<String>) =
                self.link.run("polling the parameters", |c| redis::pipe().get(&version_key).get(&state).query(c))?;
            self.seen_version = version;
            self.done = run_state.as_deref() == Some("done");
            fresh = true;
        }
    }
}

impl Drop for RedisActor {
    fn drop(&mut self) {
        // The last message is on its way; waiting briefly for its reply lets an actor that
        // stops (a frame limit, the learner done) know the server has it before it hangs up.
        if self.in_flight.take().is_some() {
            let _ = self.link.replies(SEND_REPLIES, Some(Duration::from_secs(1)));
        }
    }
}
