//! IMPALA, A3C, Ape-X and R2D2 across processes over a real Redis server (installed into
//! `.deps/redis/` by `scripts/install-redis.sh`): each test starts its own server on a free
//! loopback port with a password, runs `deeprl learner` and `deeprl actor` processes against
//! it and stops it.

use std::io::Read;
use std::net::TcpListener;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

use crate::common::temp;

/// Held by each learning test over Redis: their learners and actors (four processes each) then
/// never share the two cores with another such test, whose load changes how stale the actors'
/// policies get and so how fast the learner learns (the order messages arrive in is not
/// reproducible over a real server).
static LEARNING_OVER_REDIS: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn one_learning_run_at_a_time() -> std::sync::MutexGuard<'static, ()> {
    LEARNING_OVER_REDIS.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
}

fn workspace_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn redis_tool(name: &str) -> PathBuf {
    let path = workspace_root().join(".deps/redis/bin").join(name);
    assert!(path.exists(), "{} is missing: run `bash scripts/install-redis.sh` first", path.display());
    path
}

/// A redis-server of this test's own, on loopback, stopped on drop.
struct RedisServer {
    child: Option<Child>,
    port: u16,
    password: String,
    dir: PathBuf,
}

impl RedisServer {
    fn start(name: &str) -> Self {
        let port = TcpListener::bind("127.0.0.1:0").and_then(|l| l.local_addr()).expect("a free port").port();
        let password = format!("pw-{}-{port}", std::process::id());
        let mut server = Self { child: None, port, password, dir: temp(&format!("redis-{name}")) };
        server.spawn();
        server
    }

    fn spawn(&mut self) {
        let child = Command::new(redis_tool("redis-server"))
            .args(["--port", &self.port.to_string(), "--bind", "127.0.0.1", "--requirepass", &self.password])
            .args(["--save", "", "--appendonly", "no", "--dir"])
            .arg(&self.dir)
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("redis-server starts");
        self.child = Some(child);
        let started = Instant::now();
        while !self.cli(&["PING"]).status.success()
            || !String::from_utf8_lossy(&self.cli(&["PING"]).stdout).contains("PONG")
        {
            assert!(started.elapsed() < Duration::from_secs(10), "redis-server did not answer within 10 s");
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    fn stop(&mut self) {
        if let Some(mut child) = self.child.take() {
            let _ = child.kill();
            let _ = child.wait();
        }
    }

    fn url(&self) -> String {
        format!("redis://:{}@127.0.0.1:{}", self.password, self.port)
    }

    /// `redis-cli -x`: the last argument is `stdin` (binary-safe).
    fn cli_with_stdin(&self, args: &[&str], stdin: &[u8]) -> bool {
        let mut child = Command::new(redis_tool("redis-cli"))
            .args(["-h", "127.0.0.1", "-p", &self.port.to_string(), "-a", &self.password, "--no-auth-warning", "-x"])
            .args(args)
            .stdin(Stdio::piped())
            .stdout(Stdio::null())
            .spawn()
            .expect("redis-cli runs");
        use std::io::Write;
        child.stdin.take().expect("stdin").write_all(stdin).expect("write to redis-cli");
        child.wait().expect("redis-cli exits").success()
    }

    fn cli(&self, args: &[&str]) -> Output {
        Command::new(redis_tool("redis-cli"))
            .args(["-h", "127.0.0.1", "-p", &self.port.to_string(), "-a", &self.password, "--no-auth-warning"])
            .args(args)
            .output()
            .expect("redis-cli runs")
    }
}

impl Drop for RedisServer {
    fn drop(&mut self) {
        self.stop();
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

fn deeprl_cmd(args: &[&str], url: &str) -> Command {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_deeprl"));
    cmd.args(args).env("DEEPRL_REDIS_URL", url).stdout(Stdio::piped()).stderr(Stdio::piped());
    cmd
}

fn learner(run: &str, runs_dir: &Path, url: &str, extra: &[&str]) -> Child {
    learner_of("impala", run, runs_dir, url, extra)
}

fn learner_of(algo: &str, run: &str, runs_dir: &Path, url: &str, extra: &[&str]) -> Child {
    learner_on(algo, "CartPole-v1", run, runs_dir, url, extra)
}

fn learner_on(algo: &str, env: &str, run: &str, runs_dir: &Path, url: &str, extra: &[&str]) -> Child {
    let dir = runs_dir.to_str().expect("utf-8 temp path");
    let mut args = vec!["learner", algo, "--env", env, "--run", run, "--runs-dir", dir, "--quiet"];
    args.extend_from_slice(extra);
    deeprl_cmd(&args, url).spawn().expect("deeprl learner starts")
}

fn actor(run: &str, id: u64, url: &str) -> Child {
    let id = id.to_string();
    deeprl_cmd(&["actor", "--run", run, "--actor-id", &id, "--seed", &id, "--wait", "30"], url)
        .spawn()
        .expect("deeprl actor starts")
}

/// Waits for `child` (at most `limit`), returning its exit status and output.
fn finish(mut child: Child, limit: Duration, what: &str) -> (bool, String, String) {
    let started = Instant::now();
    loop {
        if let Some(status) = child.try_wait().expect("wait") {
            let (mut out, mut err) = (String::new(), String::new());
            child.stdout.take().map(|mut s| s.read_to_string(&mut out));
            child.stderr.take().map(|mut s| s.read_to_string(&mut err));
            return (status.success(), out, err);
        }
        if started.elapsed() > limit {
            let _ = child.kill();
            let (mut out, mut err) = (String::new(), String::new());
            child.stdout.take().map(|mut s| s.read_to_string(&mut out));
            child.stderr.take().map(|mut s| s.read_to_string(&mut err));
            panic!("{what} did not finish within {limit:?}\nstdout: {out}\nstderr: {err}");
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

fn wait_for_key(server: &RedisServer, key: &str) {
    let started = Instant::now();
    while String::from_utf8_lossy(&server.cli(&["EXISTS", key]).stdout).trim() != "1" {
        assert!(started.elapsed() < Duration::from_secs(30), "{key} never appeared");
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// The best `eval/mean_return` and the last `train/dropped_messages` in a run's metrics.
fn metrics_of(run_dir: &Path) -> (f64, f64) {
    let csv = std::fs::read_to_string(run_dir.join("metrics.csv")).expect("metrics.csv");
    let (mut best, mut dropped) = (f64::NEG_INFINITY, 0.0);
    for line in csv.lines().skip(1) {
        let cols: Vec<&str> = line.split(',').collect();
        let value = cols.get(3).and_then(|v| v.parse::<f64>().ok()).unwrap_or(f64::NAN);
        match cols.get(2) {
            Some(&"eval/mean_return") => best = best.max(value),
            Some(&"train/dropped_messages") => dropped = value,
            _ => {}
        }
    }
    (best, dropped)
}

fn run_dir_of(stdout: &str) -> PathBuf {
    let line = stdout.lines().rev().find(|l| l.contains("\"event\":\"done\"")).expect("a done line");
    let v: serde_json::Value = serde_json::from_str(line).expect("json");
    PathBuf::from(v["run_dir"].as_str().expect("run_dir"))
}

#[test]
fn impala_learns_cart_pole_from_two_actor_processes_and_drops_garbage_messages() {
    let _one = one_learning_run_at_a_time();
    let server = RedisServer::start("learn");
    let runs = temp("impala-redis-learn");
    let url = server.url();
    // Real processes: the actors' lag varies from run to run (one CI run peaked at 449.9 by 400k
    // frames), so the budget is a generous limit and the learner stops at 475.
    let learner = learner("learn", &runs, &url, &["--steps", "1200000", "--eval-every", "20000", "--stop-at", "475"]);
    wait_for_key(&server, "deeprl:learn:spec");
    // Garbage on the stream: not a message, a truncated header, a wrong version, no `m` field.
    let stream = "deeprl:learn:experience";
    let mut wrong_version = b"DRLM".to_vec();
    wrong_version.extend_from_slice(&[9, 0, 1, 0]);
    wrong_version.extend_from_slice(&[0u8; 16]);
    for payload in [&b"garbage"[..], b"DRLM", &wrong_version] {
        assert!(server.cli_with_stdin(&["XADD", stream, "*", "m"], payload));
    }
    assert!(server.cli(&["XADD", stream, "*", "other", "field"]).status.success());
    let actors: Vec<Child> = (0..2).map(|i| actor("learn", i, &url)).collect();
    let (ok, out, err) = finish(learner, Duration::from_secs(420), "the learner");
    assert!(ok, "learner failed\nstdout: {out}\nstderr: {err}");
    assert!(!err.contains(&server.password), "the password was printed: {err}");
    assert!(err.contains("dropped a message"), "garbage was not reported once: {err}");
    for (i, a) in actors.into_iter().enumerate() {
        let (ok, out, err) = finish(a, Duration::from_secs(30), "an actor");
        assert!(ok && out.contains("sent"), "actor {i} did not stop cleanly when the learner finished: {out} {err}");
    }
    let (best, dropped) = metrics_of(&run_dir_of(&out));
    assert!(dropped >= 4.0, "{dropped} messages counted as dropped, 4 were garbage");
    assert!(best >= 475.0, "IMPALA over Redis reached only {best} on CartPole-v1 in 1.2M frames");
}

#[test]
fn a3c_learns_cart_pole_from_the_gradients_of_two_worker_processes() {
    let _one = one_learning_run_at_a_time();
    let server = RedisServer::start("a3c");
    let runs = temp("a3c-redis-learn");
    let url = server.url();
    let learner =
        learner_of("a3c", "a3c", &runs, &url, &["--steps", "900000", "--eval-every", "25000", "--stop-at", "475"]);
    let workers: Vec<Child> = (0..2).map(|i| actor("a3c", i, &url)).collect();
    let (ok, out, err) = finish(learner, Duration::from_secs(420), "the A3C learner");
    assert!(ok, "A3C learner failed\nstdout: {out}\nstderr: {err}");
    for (i, w) in workers.into_iter().enumerate() {
        let (ok, out, err) = finish(w, Duration::from_secs(30), "an A3C worker");
        assert!(ok && out.contains("sent"), "worker {i} did not stop cleanly: {out} {err}");
        assert!(err.contains("A3C run"), "worker {i} did not take the learner's spec: {err}");
    }
    let (best, _) = metrics_of(&run_dir_of(&out));
    assert!(best >= 475.0, "A3C over Redis reached only {best} on CartPole-v1 in 900k frames");
}

#[test]
fn apex_learns_cart_pole_from_the_prioritized_transitions_of_two_actor_processes() {
    let _one = one_learning_run_at_a_time();
    let server = RedisServer::start("apex");
    let runs = temp("apex-redis-learn");
    let url = server.url();
    let learner =
        learner_of("apex", "apex", &runs, &url, &["--steps", "1000000", "--eval-every", "20000", "--stop-at", "475"]);
    let actors: Vec<Child> = (0..2).map(|i| actor("apex", i, &url)).collect();
    let (ok, out, err) = finish(learner, Duration::from_secs(420), "the Ape-X learner");
    assert!(ok, "Ape-X learner failed\nstdout: {out}\nstderr: {err}");
    for (i, a) in actors.into_iter().enumerate() {
        let (ok, out, err) = finish(a, Duration::from_secs(30), "an Ape-X actor");
        assert!(ok && out.contains("sent"), "actor {i} did not stop cleanly: {out} {err}");
        // Each actor takes its rung of the ε ladder from the learner's spec.
        let epsilon = if i == 0 { "ε = 0.4000" } else { "ε = 0.0007" };
        assert!(err.contains("Ape-X run") && err.contains(epsilon), "actor {i}: {err}");
    }
    let (best, _) = metrics_of(&run_dir_of(&out));
    assert!(best >= 475.0, "Ape-X over Redis reached only {best} on CartPole-v1 in 1M frames");
}

#[test]
fn r2d2_learns_the_memory_task_from_the_sequences_of_two_actor_processes() {
    let _one = one_learning_run_at_a_time();
    let server = RedisServer::start("r2d2");
    let runs = temp("r2d2-redis-learn");
    let url = server.url();
    // A limit, not a budget: the learner stops at 120 (asynchronous actors vary run to run).
    let extra = ["--steps", "150000", "--eval-every", "20000", "--eval-episodes", "20", "--stop-at", "120"];
    let learner = learner_on("r2d2", "CartPoleNoVel-v1", "r2d2", &runs, &url, &extra);
    let actors: Vec<Child> = (0..2).map(|i| actor("r2d2", i, &url)).collect();
    let (ok, out, err) = finish(learner, Duration::from_secs(420), "the R2D2 learner");
    assert!(ok, "R2D2 learner failed\nstdout: {out}\nstderr: {err}");
    for (i, a) in actors.into_iter().enumerate() {
        let (ok, out, err) = finish(a, Duration::from_secs(30), "an R2D2 actor");
        assert!(ok && out.contains("sent"), "actor {i} did not stop cleanly: {out} {err}");
        assert!(err.contains("R2D2 run") && err.contains("sequences of 24"), "actor {i}: {err}");
    }
    // In-process the same budget reaches 194; a feed-forward DQN stays below 50 (algos tests).
    let (best, dropped) = metrics_of(&run_dir_of(&out));
    assert!(best >= 120.0, "R2D2 over Redis reached only {best} on CartPoleNoVel-v1 in 150k frames");
    assert_eq!(dropped, 0.0, "the learner dropped well-formed sequences");
}

#[test]
fn killed_actors_and_a_killed_learner_are_replaced_and_training_goes_on() {
    let server = RedisServer::start("faults");
    let runs = temp("impala-redis-faults");
    let url = server.url();
    let extra = ["--steps", "200000", "--eval-every", "0", "--checkpoint-every", "20000"];
    let first = learner("faults", &runs, &url, &extra);
    let mut doomed = actor("faults", 0, &url);
    // Kill the actor once the learner has trained on some of its experience.
    wait_for_key(&server, "deeprl:faults:params_version");
    let started = Instant::now();
    let version =
        || String::from_utf8_lossy(&server.cli(&["GET", "deeprl:faults:params_version"]).stdout).trim().parse::<u64>();
    while version().unwrap_or(0) < 5 {
        assert!(started.elapsed() < Duration::from_secs(30), "no learner update within 30 s");
        std::thread::sleep(Duration::from_millis(20));
    }
    doomed.kill().expect("SIGKILL the actor");
    let _ = doomed.wait();
    let survivor = actor("faults", 1, &url);
    // Kill the learner after its first checkpoint; the actor keeps trying meanwhile.
    let started = Instant::now();
    let run_dir = loop {
        let found = std::fs::read_dir(&runs).ok().and_then(|mut d| d.next()).and_then(|e| e.ok()).map(|e| e.path());
        if let Some(dir) = found
            && dir.join("checkpoints").read_dir().is_ok_and(|mut d| d.next().is_some())
        {
            break dir;
        }
        assert!(started.elapsed() < Duration::from_secs(60), "no checkpoint within 60 s");
        std::thread::sleep(Duration::from_millis(20));
    };
    std::thread::sleep(Duration::from_millis(200));
    let mut first = first;
    first.kill().expect("SIGKILL the learner");
    let _ = first.wait();
    let dir = run_dir.to_str().expect("utf-8");
    let resumed = deeprl_cmd(&["learner", "--resume", dir, "--run", "faults", "--quiet"], &url)
        .spawn()
        .expect("resumed learner starts");
    let (ok, out, err) = finish(resumed, Duration::from_secs(240), "the resumed learner");
    assert!(ok, "resumed learner failed\nstdout: {out}\nstderr: {err}");
    assert!(err.contains("resuming from"), "{err}");
    let (ok, out, err) = finish(survivor, Duration::from_secs(30), "the surviving actor");
    assert!(ok && out.contains("sent"), "the actor did not follow the resumed learner to the end: {out} {err}");
    let summary: serde_json::Value =
        serde_json::from_str(std::fs::read_to_string(run_dir.join("eval.json")).expect("eval.json").as_str())
            .expect("eval.json parses");
    assert!(summary["mean"].as_f64().is_some(), "{summary}");
}

#[test]
fn a_redis_restart_is_retried_with_backoff_on_both_sides() {
    let mut server = RedisServer::start("restart");
    let runs = temp("impala-redis-restart");
    let url = server.url();
    let learner = learner("restart", &runs, &url, &["--steps", "200000", "--eval-every", "0"]);
    let actor = actor("restart", 0, &url);
    wait_for_key(&server, "deeprl:restart:params_version");
    std::thread::sleep(Duration::from_millis(300));
    // The server goes away (losing every key: no persistence) and comes back on the same port.
    server.stop();
    std::thread::sleep(Duration::from_millis(700));
    server.spawn();
    let (ok, out, err) = finish(learner, Duration::from_secs(420), "the learner");
    assert!(ok, "learner failed after the restart\nstdout: {out}\nstderr: {err}");
    assert!(err.contains("connection lost") && err.contains("reconnected"), "no retry was reported: {err}");
    let (ok, _, err) = finish(actor, Duration::from_secs(30), "the actor");
    assert!(ok, "actor failed after the restart: {err}");
}

#[test]
fn an_actors_send_reads_its_reply_at_the_next_send_and_survives_a_restart_in_between() {
    use deeprl_algos::distributed::transport::{ActorTransport, ParamsPoll};
    use deeprl_algos::distributed::{BrokerSettings, RedisActor};
    let mut server = RedisServer::start("pipelined");
    let spec = r#"{"algo":"impala","env_id":"CartPole-v1","config":""}"#;
    for (key, value) in [("spec", spec), ("params_version", "3"), ("params", "p3"), ("state", "running")] {
        assert!(server.cli(&["SET", &format!("deeprl:pipe:{key}"), value]).status.success());
    }
    let settings = BrokerSettings::new(&server.url(), "pipe").expect("settings");
    let (mut actor, got) = RedisActor::connect(&settings, Duration::from_secs(10)).expect("connects");
    assert_eq!(got.env_id, "CartPole-v1");
    let stream = |server: &RedisServer| {
        String::from_utf8_lossy(&server.cli(&["XRANGE", "deeprl:pipe:experience", "-", "+"]).stdout).to_string()
    };
    assert!(actor.send(b"one".to_vec()).expect("send"));
    // The reply (with version 3's parameters) is not read yet, and a poll that may not wait
    // makes no round trip of its own.
    assert_eq!(actor.params(None, 0, Duration::ZERO).expect("poll"), ParamsPoll::Unchanged);
    assert!(actor.send(b"two".to_vec()).expect("send"));
    assert_eq!(
        actor.params(None, 0, Duration::ZERO).expect("poll"),
        ParamsPoll::New(3, std::sync::Arc::new(b"p3".to_vec())),
        "the first send's reply brought the parameters"
    );
    let before = stream(&server);
    assert!(before.contains("one") && before.contains("two"), "{before}");

    // The server goes away (losing every key) with `three` sent and its reply unread, then
    // comes back. `three` may have been stored (and lost) before the kill; `four` goes out on
    // the dead connection, and its lost reply makes the next send send it again, before its
    // own, to the restarted server.
    assert!(actor.send(b"three".to_vec()).expect("send"));
    server.stop();
    std::thread::sleep(Duration::from_millis(300));
    server.spawn();
    assert!(actor.send(b"four".to_vec()).expect("send after the restart"));
    assert!(actor.send(b"five".to_vec()).expect("send after the restart"));
    // A poll that may wait reads the reply in flight first.
    assert_eq!(actor.params(Some(3), 0, Duration::from_millis(50)).expect("poll"), ParamsPoll::Unchanged);
    let after = stream(&server);
    assert!(after.contains("four") && after.contains("five") && !after.contains("two"), "{after}");
    assert!(after.find("four") < after.find("five"), "{after}");
    drop(actor);

    // The learner is done: the next send says so instead of sending.
    assert!(server.cli(&["SET", "deeprl:pipe:spec", spec]).status.success());
    assert!(server.cli(&["SET", "deeprl:pipe:state", "done"]).status.success());
    let (mut actor, _) = RedisActor::connect(&settings, Duration::from_secs(10)).expect("connects");
    assert!(actor.send(b"five".to_vec()).expect("send"), "the first send cannot know yet");
    assert!(!actor.send(b"six".to_vec()).expect("send"), "its reply said done");
    assert!(!stream(&server).contains("six"));
}

#[test]
fn actors_make_the_environment_with_the_learners_options() {
    let server = RedisServer::start("options");
    let runs = temp("impala-redis-options");
    let url = server.url();
    let dir = runs.to_str().expect("utf-8 temp path");
    let args = [
        "learner",
        "impala",
        "--env",
        "Pendulum-v1",
        "--option",
        "g=9.5",
        "--run",
        "options",
        "--runs-dir",
        dir,
        "--quiet",
        "--steps",
        "4096",
        "--eval-every",
        "0",
        "--eval-episodes",
        "1",
    ];
    let learner = deeprl_cmd(&args, &url).spawn().expect("deeprl learner starts");
    let actor = actor("options", 0, &url);
    let (ok, out, err) = finish(learner, Duration::from_secs(120), "the learner");
    assert!(ok, "learner failed\nstdout: {out}\nstderr: {err}");
    let (ok, _, err) = finish(actor, Duration::from_secs(30), "the actor");
    assert!(ok && err.contains("environment options g=9.5"), "the actor did not take the learner's options: {err}");
}

#[test]
fn a_learner_refuses_a_remote_server_without_a_password_before_connecting() {
    let runs = temp("impala-redis-refuse");
    let dir = runs.to_str().expect("utf-8");
    let out = deeprl_cmd(
        &["learner", "impala", "--env", "CartPole-v1", "--runs-dir", dir],
        "redis://broker.example.invalid:6379",
    )
    .output()
    .expect("runs");
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("without a password"), "{err}");
    assert!(std::fs::read_dir(&runs).expect("dir").next().is_none(), "a refused learner created a run directory");
    let out = deeprl_cmd(&["learner", "ppo", "--env", "CartPole-v1", "--runs-dir", dir], "redis://127.0.0.1:1")
        .output()
        .expect("runs");
    assert!(String::from_utf8_lossy(&out.stderr).contains("only impala"), "{}", String::from_utf8_lossy(&out.stderr));
    // A stream cap that would make the actors wait for every batch to be used.
    let out = deeprl_cmd(
        &["learner", "impala", "--env", "CartPole-v1", "--runs-dir", dir, "--max-len", "3"],
        "redis://127.0.0.1:1",
    )
    .output()
    .expect("runs");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("at least twice batch_unrolls (2): give --max-len 4"), "{err}");
}

#[cfg(feature = "redis-tls")]
fn openssl() -> PathBuf {
    // scripts/install-redis.sh unpacks one here when the machine has none.
    let local = workspace_root().join(".deps/openssl/bin/openssl");
    if local.exists() { local } else { PathBuf::from("openssl") }
}

/// A certificate authority and a server certificate for 127.0.0.1, made with `openssl`.
#[cfg(feature = "redis-tls")]
fn tls_files(dir: &Path) -> (PathBuf, PathBuf, PathBuf) {
    let run = |args: &[&str]| {
        let out = Command::new(openssl()).args(args).current_dir(dir).output().expect("openssl runs");
        assert!(out.status.success(), "openssl {args:?}: {}", String::from_utf8_lossy(&out.stderr));
    };
    run(&[
        "req",
        "-x509",
        "-newkey",
        "rsa:2048",
        "-nodes",
        "-keyout",
        "ca.key",
        "-out",
        "ca.crt",
        "-days",
        "2",
        "-subj",
        "/CN=deeprl test CA",
        "-addext",
        "basicConstraints=critical,CA:TRUE",
        "-addext",
        "keyUsage=critical,keyCertSign",
    ]);
    let ext = "subjectAltName=IP:127.0.0.1\nbasicConstraints=CA:FALSE\nextendedKeyUsage=serverAuth\n";
    std::fs::write(dir.join("san.ext"), ext).expect("write");
    run(&[
        "req",
        "-newkey",
        "rsa:2048",
        "-nodes",
        "-keyout",
        "server.key",
        "-out",
        "server.csr",
        "-subj",
        "/CN=127.0.0.1",
    ]);
    run(&[
        "x509",
        "-req",
        "-in",
        "server.csr",
        "-CA",
        "ca.crt",
        "-CAkey",
        "ca.key",
        "-CAcreateserial",
        "-out",
        "server.crt",
        "-days",
        "2",
        "-extfile",
        "san.ext",
    ]);
    (dir.join("ca.crt"), dir.join("server.crt"), dir.join("server.key"))
}

#[cfg(feature = "redis-tls")]
#[test]
fn learner_and_actor_talk_over_tls_with_a_private_ca_and_refuse_an_unknown_one() {
    let dir = temp("redis-tls");
    let version = Command::new(openssl()).arg("version").output();
    assert!(
        version.is_ok_and(|o| o.status.success()),
        "openssl makes the test's certificates: run `bash scripts/install-redis.sh` first"
    );
    let (ca, cert, key) = tls_files(&dir);
    let port = TcpListener::bind("127.0.0.1:0").and_then(|l| l.local_addr()).expect("a free port").port();
    let password = format!("tls-{port}");
    let mut server = Command::new(redis_tool("redis-server"))
        .args(["--port", "0", "--tls-port", &port.to_string(), "--bind", "127.0.0.1", "--requirepass", &password])
        .args(["--tls-auth-clients", "no", "--save", "", "--appendonly", "no", "--dir"])
        .arg(&dir)
        .arg("--tls-cert-file")
        .arg(&cert)
        .arg("--tls-key-file")
        .arg(&key)
        .arg("--tls-ca-cert-file")
        .arg(&ca)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("redis-server starts");
    let started = Instant::now();
    while std::net::TcpStream::connect(("127.0.0.1", port)).is_err() {
        assert!(started.elapsed() < Duration::from_secs(10), "the TLS server did not listen within 10 s");
        std::thread::sleep(Duration::from_millis(50));
    }
    let url = format!("rediss://:{password}@127.0.0.1:{port}");
    let runs = temp("impala-redis-tls");
    let ca_arg = ca.to_str().expect("utf-8");
    let extra = ["--steps", "8192", "--eval-every", "0", "--eval-episodes", "1", "--redis-ca", ca_arg];
    let learner = learner("tls", &runs, &url, &extra);
    let actor = deeprl_cmd(&["actor", "--run", "tls", "--wait", "30", "--redis-ca", ca_arg], &url)
        .spawn()
        .expect("deeprl actor starts");
    let (ok, out, err) = finish(learner, Duration::from_secs(120), "the TLS learner");
    assert!(ok, "learner over TLS failed\nstdout: {out}\nstderr: {err}");
    let (ok, _, err) = finish(actor, Duration::from_secs(30), "the TLS actor");
    assert!(ok, "actor over TLS failed: {err}");
    // Without the CA the server's certificate is not trusted: an error that says so at once (no
    // retrying), no panic.
    let refused = Instant::now();
    let out = deeprl_cmd(&["actor", "--run", "tls", "--wait", "5"], &url).output().expect("runs");
    assert!(refused.elapsed() < Duration::from_secs(20), "an untrusted certificate was retried");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && !err.contains("panicked"), "{err}");
    assert!(err.to_lowercase().contains("certificate"), "the refusal does not name the certificate: {err}");
    assert!(!err.contains(&password), "the password was printed: {err}");
    let _ = server.kill();
    let _ = server.wait();
    let _ = std::fs::remove_dir_all(&dir);
}
