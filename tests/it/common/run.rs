//! `bevplace-edge run` of the replay demo's configuration as a child process: its outputs as JSON
//! lines to a UDP socket of the test, its log on a channel line by line, SIGTERM and a bounded wait.

use std::io::{BufRead, BufReader, Read};
use std::net::UdpSocket;
use std::process::{Child, Command, Stdio};
use std::sync::mpsc::{channel, Receiver};
use std::time::{Duration, Instant};

use super::root;

/// A running `run --config config/replay-demo.toml`, killed when dropped.
pub struct Run {
    child: Child,
    outputs: UdpSocket,
    /// The run's log (stderr), line by line; it ends when the run does.
    pub log: Receiver<String>,
}

impl Run {
    /// Starts it with `--set` for each of `sets`.
    pub fn start(sets: &[String]) -> Run {
        let outputs = UdpSocket::bind("127.0.0.1:0").unwrap();
        outputs.set_read_timeout(Some(Duration::from_millis(100))).unwrap();
        let mut args = vec![
            "run".to_string(),
            "--config".into(),
            "config/replay-demo.toml".into(),
            "--set".into(),
            format!("outputs.udp.address=\"{}\"", outputs.local_addr().unwrap()),
        ];
        for set in sets {
            args.extend(["--set".to_string(), set.clone()]);
        }
        let mut child = Command::new(env!("CARGO_BIN_EXE_bevplace-edge"))
            .current_dir(root())
            .env("RUST_LOG", "info")
            .args(&args)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("run bevplace-edge");
        let stderr = child.stderr.take().unwrap();
        let (send, log) = channel();
        std::thread::spawn(move || {
            for line in BufReader::new(stderr).lines().map_while(Result::ok) {
                println!("| {line}");
                if send.send(line).is_err() {
                    break;
                }
            }
        });
        Run { child, outputs, log }
    }

    /// Output datagrams heard until `until` says stop (given the count so far and the time since
    /// the last one), or `limit` passes.
    pub fn listen(&self, limit: Duration, until: impl Fn(usize, Duration) -> bool) -> usize {
        let (start, mut last, mut heard) = (Instant::now(), Instant::now(), 0);
        let mut buf = [0u8; 4096];
        while start.elapsed() < limit && !until(heard, last.elapsed()) {
            if self.outputs.recv(&mut buf).is_ok() {
                heard += 1;
                last = Instant::now();
            }
        }
        heard
    }

    /// The first log line containing `text` within `limit`.
    pub fn wait_for_log(&self, text: &str, limit: Duration) -> Option<String> {
        let start = Instant::now();
        while let Some(left) = limit.checked_sub(start.elapsed()) {
            match self.log.recv_timeout(left) {
                Ok(line) if line.contains(text) => return Some(line),
                Ok(_) => {}
                Err(_) => return None,
            }
        }
        None
    }

    /// Waits up to `limit` for the run to end: its exit status, stdout and the time it took, or
    /// `None` (the run is then killed).
    pub fn wait(&mut self, limit: Duration) -> Option<(std::process::ExitStatus, String, Duration)> {
        let start = Instant::now();
        while start.elapsed() < limit {
            if let Some(status) = self.child.try_wait().unwrap() {
                let took = start.elapsed();
                let mut stdout = String::new();
                self.child.stdout.take().unwrap().read_to_string(&mut stdout).unwrap();
                println!("{stdout}");
                return Some((status, stdout, took));
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        let _ = self.child.kill();
        let _ = self.child.wait();
        None
    }

    /// Sends SIGTERM.
    pub fn terminate(&self) {
        // SAFETY: kill(2) on our own child's pid.
        assert_eq!(unsafe { libc::kill(self.child.id() as i32, libc::SIGTERM) }, 0);
    }
}

impl Drop for Run {
    fn drop(&mut self) {
        if self.child.try_wait().ok().flatten().is_none() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}
