//! Driving a running learner from tests: status through the real `stride status` command,
//! polling for a condition, and a two-host network (namespaces joined by a veth pair) whose
//! link can be cut and restored.

use std::process::{Command, Output};
use std::time::{Duration, Instant};

use crate::Process;

/// `stride status --learner url ARGS` with `token` in the environment, as it ran.
fn run_status(stride: &str, url: &str, token: &str, args: &[&str]) -> std::io::Result<Output> {
    Command::new(stride)
        .args(["status", "--learner", url])
        .args(args)
        .env("STRIDE_TOKEN", token)
        .output()
}

/// What `stride status --learner url ARGS` prints with `token`; panics if it fails.
pub fn status_text(stride: &str, url: &str, token: &str, args: &[&str]) -> String {
    let out = run_status(stride, url, token, args).expect("running stride status");
    assert!(
        out.status.success(),
        "status failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).expect("status prints UTF-8")
}

/// `stride status --json` against `url` with `token`, parsed.
pub fn status(stride: &str, url: &str, token: &str) -> serde_json::Value {
    serde_json::from_str(&status_text(stride, url, token, &["--json"])).expect("status prints JSON")
}

/// Like [`status`], but `None` while the learner cannot be reached (it is restarting).
pub fn try_status(stride: &str, url: &str, token: &str) -> Option<serde_json::Value> {
    let out = run_status(stride, url, token, &["--json"]).ok()?;
    if !out.status.success() {
        return None;
    }
    serde_json::from_slice(&out.stdout).ok()
}

/// Polls `probe` every 200 ms until it gives a value for which `done` holds, or panics with
/// `what` and the last value after `secs` seconds.
pub fn wait_for<T: std::fmt::Debug>(
    secs: u64,
    what: &str,
    mut probe: impl FnMut() -> Option<T>,
    done: impl Fn(&T) -> bool,
) -> T {
    let deadline = Instant::now() + Duration::from_secs(secs);
    let mut last = None;
    loop {
        if let Some(v) = probe() {
            if done(&v) {
                return v;
            }
            last = Some(v);
        }
        assert!(
            Instant::now() < deadline,
            "timed out after {secs} s waiting for {what}; last seen: {last:?}"
        );
        std::thread::sleep(Duration::from_millis(200));
    }
}

/// Polls the status until `done` holds, or panics after `secs` seconds.
pub fn wait_until(
    stride: &str,
    url: &str,
    token: &str,
    secs: u64,
    what: &str,
    done: impl Fn(&serde_json::Value) -> bool,
) -> serde_json::Value {
    wait_for(secs, what, || Some(status(stride, url, token)), done)
}

/// Ids of the actors the status shows connected.
pub fn connected_actors(s: &serde_json::Value) -> Vec<u64> {
    s["actors"]
        .as_array()
        .map(|a| {
            a.iter()
                .filter(|a| a["connected"].as_bool() == Some(true))
                .filter_map(|a| a["actor_id"].as_u64())
                .collect()
        })
        .unwrap_or_default()
}

/// A status field as u64 (0 when absent: proto3 JSON omits zeros).
pub fn field(s: &serde_json::Value, name: &str) -> u64 {
    s[name].as_u64().unwrap_or(0)
}

/// A free loopback port (bound and released; fine for tests that restart a server on it).
pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .expect("a free port")
}

/// Network namespaces joined by a veth pair, removed on drop.
pub struct TwoHosts {
    /// The learner's namespace (10.77.0.1).
    pub learner_ns: String,
    /// The actors' namespace (10.77.0.2).
    pub actor_ns: String,
    veth_actor: String,
}

fn ip(args: &[&str]) {
    let out = Command::new("ip")
        .args(args)
        .output()
        .expect("running ip (iproute2)");
    assert!(
        out.status.success(),
        "ip {args:?} failed (this test needs root): {}",
        String::from_utf8_lossy(&out.stderr)
    );
}

impl TwoHosts {
    /// Namespaces `stride-l<tag>-<pid>` and `stride-a<tag>-<pid>`. Needs root and iproute2,
    /// as CI has. `tag` keeps tests of one binary apart.
    pub fn create(tag: &str) -> TwoHosts {
        let pid = std::process::id();
        let hosts = TwoHosts {
            learner_ns: format!("stride-l{tag}-{pid}"),
            actor_ns: format!("stride-a{tag}-{pid}"),
            veth_actor: format!("sa{tag}{}", pid % 100_000),
        };
        let veth_l = format!("sl{tag}{}", pid % 100_000);
        let (l, a, veth_a) = (
            hosts.learner_ns.as_str(),
            hosts.actor_ns.as_str(),
            hosts.veth_actor.as_str(),
        );
        ip(&["netns", "add", l]);
        ip(&["netns", "add", a]);
        ip(&[
            "link", "add", &veth_l, "type", "veth", "peer", "name", veth_a,
        ]);
        ip(&["link", "set", &veth_l, "netns", l]);
        ip(&["link", "set", veth_a, "netns", a]);
        ip(&["-n", l, "addr", "add", "10.77.0.1/24", "dev", &veth_l]);
        ip(&["-n", a, "addr", "add", "10.77.0.2/24", "dev", veth_a]);
        for (ns, dev) in [(l, veth_l.as_str()), (a, veth_a)] {
            ip(&["-n", ns, "link", "set", dev, "up"]);
            ip(&["-n", ns, "link", "set", "lo", "up"]);
        }
        hosts
    }

    /// Starts `binary args` inside namespace `ns`.
    pub fn start(&self, ns: &str, binary: &str, args: &[&str], envs: &[(&str, &str)]) -> Process {
        let mut argv = vec!["netns", "exec", ns, binary];
        argv.extend_from_slice(args);
        Process::start("ip", &argv, envs)
    }

    /// Runs `binary args` inside `ns` to completion.
    pub fn output(&self, ns: &str, binary: &str, args: &[&str], envs: &[(&str, &str)]) -> Output {
        let mut command = Command::new("ip");
        command.args(["netns", "exec", ns, binary]).args(args);
        for (k, v) in envs {
            command.env(k, v);
        }
        command.output().expect("running a command in a namespace")
    }

    /// Takes the actors' end of the link down (a partition) or back up.
    pub fn set_link(&self, up: bool) {
        let state = if up { "up" } else { "down" };
        ip(&["-n", &self.actor_ns, "link", "set", &self.veth_actor, state]);
    }
}

impl Drop for TwoHosts {
    fn drop(&mut self) {
        for ns in [&self.learner_ns, &self.actor_ns] {
            let _ = Command::new("ip").args(["netns", "del", ns]).status();
        }
    }
}
