//! Helpers shared by the integration tests: honest skips, ../shared, Python peers on pseudo-terminals.

#![allow(dead_code)]

pub mod live;
pub mod run;

use serde_json::Value;
use std::fs::File;
use std::io::{self, BufRead, BufReader, Read, Write};
use std::os::fd::FromRawFd;
use std::path::PathBuf;
use std::process::{Command, Stdio};

/// Say that `test` cannot run and why: one `SKIP <test>: <reason>` line on stdout (seen with
/// `--nocapture`) and, when `BEVPLACE_SKIP_LOG` names a file, the same line appended to it, so that
/// CI can refuse a run that skipped anything.
pub fn skip(test: &str, reason: &str) {
    let line = format!("SKIP {test}: {reason}");
    println!("{line}");
    if let Some(path) = std::env::var_os("BEVPLACE_SKIP_LOG") {
        let written = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&path)
            .and_then(|mut f| f.write_all(format!("{line}\n").as_bytes()));
        if let Err(e) = written {
            panic!("cannot append to BEVPLACE_SKIP_LOG {}: {e}", PathBuf::from(path).display());
        }
    }
}

/// The repository root.
pub fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// The reference images of `set` (KITTI or KITTIRot) sequence 00 listed in `shared`'s
/// `reference/manifest.json`, and the authors' descriptors of them (one row each).
pub fn reference_set(shared: &std::path::Path, set: &str) -> (Vec<PathBuf>, bevplace_edge::npy::NpyF32) {
    let manifest: Value =
        serde_json::from_str(&std::fs::read_to_string(shared.join("reference/manifest.json")).unwrap()).unwrap();
    let images = manifest[set]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| shared.join(format!("datasets/kitti_bev/{set}/00/imgs/{}", v.as_str().unwrap())))
        .collect();
    let expected = bevplace_edge::npy::read_f32(&shared.join(format!("reference/{set}_00_descriptors.npy"))).unwrap();
    (images, expected)
}

/// `../shared/<relative>` beside the checkout, or `None` after a [`skip`] line for `test`.
pub fn shared_path(test: &str, relative: &str) -> Option<PathBuf> {
    let path = root().join("..").join("shared").join(relative);
    if path.exists() {
        Some(path)
    } else {
        skip(test, &format!("{} is not beside the checkout", path.display()));
        None
    }
}

pub fn peers_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tools").join("peers")
}

/// True when python3 imports every module; otherwise prints SKIP with the reason.
pub fn python_has(test: &str, modules: &str) -> bool {
    match Command::new("python3").arg("-c").arg(format!("import {modules}")).output() {
        Err(err) => {
            skip(test, &format!("python3 not runnable ({err})"));
            false
        }
        Ok(out) if !out.status.success() => {
            let stderr = String::from_utf8_lossy(&out.stderr);
            let why = stderr.trim().lines().last().unwrap_or("");
            skip(
                test,
                &format!("python3 lacks {modules} ({}); pip install -r tools/peers/requirements.txt", why.trim()),
            );
            false
        }
        Ok(_) => true,
    }
}

pub struct Pty {
    /// The master side.
    pub master: File,
    /// The slave side, kept open so written bytes wait for a reader.
    pub slave: File,
    /// The slave's device path.
    pub path: String,
}

/// An openpty pair with the slave in raw mode; we keep the slave open so written bytes wait for the peer.
pub fn open_pty() -> io::Result<Pty> {
    let (mut master, mut slave) = (-1, -1);
    // SAFETY: openpty writes two descriptors; the name, termios and winsize pointers may be null.
    let rc =
        unsafe { libc::openpty(&mut master, &mut slave, std::ptr::null_mut(), std::ptr::null(), std::ptr::null()) };
    if rc != 0 {
        return Err(io::Error::last_os_error());
    }
    // SAFETY: both descriptors are fresh and owned by us from here on.
    let (master_file, slave_file) = unsafe { (File::from_raw_fd(master), File::from_raw_fd(slave)) };
    let mut name = [0 as libc::c_char; 256];
    // SAFETY: termios is plain data; the descriptor is valid; the name buffer has the given length.
    unsafe {
        let mut t: libc::termios = std::mem::zeroed();
        if libc::tcgetattr(slave, &mut t) != 0 {
            return Err(io::Error::last_os_error());
        }
        libc::cfmakeraw(&mut t);
        if libc::tcsetattr(slave, libc::TCSANOW, &t) != 0 {
            return Err(io::Error::last_os_error());
        }
        if libc::ttyname_r(slave, name.as_mut_ptr(), name.len()) != 0 {
            return Err(io::Error::last_os_error());
        }
    }
    // SAFETY: ttyname_r wrote a NUL-terminated string.
    let path = unsafe { std::ffi::CStr::from_ptr(name.as_ptr()) }.to_string_lossy().into_owned();
    Ok(Pty { master: master_file, slave: slave_file, path })
}

/// Runs `script DEVICE COUNT` on the slave side, writes `bytes` to the master once it says READY, and
/// returns the JSON lines it printed (the last one is its summary).
pub fn run_serial_peer(script: &str, bytes: &[u8], count: usize) -> Vec<Value> {
    let mut pty = open_pty().expect("openpty");
    let mut child = Command::new("python3")
        .arg(peers_dir().join(script))
        .arg(&pty.path)
        .arg(count.to_string())
        .arg("10")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn python3");
    let mut stdout = BufReader::new(child.stdout.take().unwrap());
    let mut first = String::new();
    stdout.read_line(&mut first).unwrap();
    if first.trim() != "READY" {
        let mut err = String::new();
        child.stderr.take().unwrap().read_to_string(&mut err).unwrap();
        panic!("{script} did not start: {first} {err}");
    }
    pty.master.write_all(bytes).unwrap();
    pty.master.flush().unwrap();
    let lines: Vec<Value> =
        stdout.lines().map(|l| serde_json::from_str(&l.unwrap()).expect("peer prints JSON")).collect();
    let status = child.wait().unwrap();
    let mut err = String::new();
    child.stderr.take().unwrap().read_to_string(&mut err).unwrap();
    assert!(status.success(), "{script} failed: {err}");
    lines
}

static EXPORT: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// `export.py --out target/models/NAME [ARGS]` (a split folder when NAME has no `.onnx`), reused
/// while newer than every exporter source, one export at a time; `None` (after a skip line)
/// without torch.
pub fn export_model(test: &str, name: &str, args: &[&std::ffi::OsStr]) -> Option<PathBuf> {
    let _once = EXPORT.lock().unwrap_or_else(|e| e.into_inner());
    let out = root().join("target/models").join(name);
    let newest_source = std::fs::read_dir(root().join("tools/export"))
        .unwrap()
        .filter_map(|e| e.ok())
        .filter(|e| e.path().extension().is_some_and(|x| x == "py"))
        .filter_map(|e| e.metadata().ok()?.modified().ok())
        .max();
    let made = if name.ends_with(".onnx") { out.clone() } else { out.join("split.json") };
    if std::fs::metadata(&made).ok().and_then(|m| m.modified().ok()) >= newest_source {
        return Some(out);
    }
    let has_torch = Command::new("python3").args(["-c", "import torch, onnx"]).status().is_ok_and(|s| s.success());
    if !has_torch {
        skip(test, "python3 with torch and onnx is not installed (pip install -r tools/export/requirements.txt)");
        return None;
    }
    let status = Command::new("python3")
        .arg(root().join("tools/export/export.py"))
        .arg("--out")
        .arg(&out)
        .args(args)
        .status()
        .expect("run exporter");
    assert!(status.success(), "exporting {name} failed");
    Some(out)
}
