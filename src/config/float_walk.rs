//! Every float setting is range-checked: a configuration with every optional section present is
//! serialized, and each float leaf of that tree (so a new float field is walked without being
//! listed here) is set in turn to NaN, a large negative and a huge value, which validation must
//! refuse with an error naming the key.

use super::Config;
use crate::bev::BevParams;

/// Every section present; `source` is filled in per variant.
const FULL: &str = r#"
[sensor]
model = "VLP-16"
azimuth_window_deg = [10.0, 350.0]
[model]
path = "m.onnx"
[map]
path = "m.map"
[geodetic]
lat_deg = 47.4
lon_deg = 8.5
alt_m = 400.0
heading_deg = 0.0
[outputs.mavlink]
device = "/dev/null"
baud = 57600
[outputs.nmea]
device = "/dev/null"
baud = 9600
[outputs.can]
interface = "can0"
node_id = 10
[outputs.udp]
address = "127.0.0.1:9000"
"#;

const SOURCES: [&str; 2] =
    [r#"{kind = "pcap", path = "capture.pcap"}"#, r#"{kind = "udp", bind = "0.0.0.0:2368", sensor_ip = "10.0.0.2"}"#];

/// Values no setting may take, unless allowed below.
const BAD: [f64; 3] = [f64::NAN, -1e9, 1e300];

/// Settings that accept a bad value, with why. NaN is never allowed.
const ALLOWED: [(&str, f64, &str); 0] = [];

#[derive(Debug, Clone, PartialEq)]
enum Step {
    Key(String),
    Index(usize),
}

fn name(path: &[Step]) -> String {
    let mut out = String::new();
    for step in path {
        match step {
            Step::Key(k) if out.is_empty() => out.push_str(k),
            Step::Key(k) => out.push_str(&format!(".{k}")),
            Step::Index(i) => out.push_str(&format!("[{i}]")),
        }
    }
    out
}

/// The last key of a path: what an error must name.
fn key(path: &[Step]) -> &str {
    path.iter()
        .rev()
        .find_map(|s| match s {
            Step::Key(k) => Some(k.as_str()),
            Step::Index(_) => None,
        })
        .expect("a key")
}

fn floats(value: &toml::Value, path: &mut Vec<Step>, out: &mut Vec<Vec<Step>>) {
    match value {
        toml::Value::Float(_) => out.push(path.clone()),
        toml::Value::Table(t) => {
            for (k, v) in t {
                path.push(Step::Key(k.clone()));
                floats(v, path, out);
                path.pop();
            }
        }
        toml::Value::Array(a) => {
            for (i, v) in a.iter().enumerate() {
                path.push(Step::Index(i));
                floats(v, path, out);
                path.pop();
            }
        }
        _ => {}
    }
}

fn leaf<'a>(value: &'a mut toml::Value, path: &[Step]) -> &'a mut toml::Value {
    path.iter().fold(value, |v, step| match step {
        Step::Key(k) => v.get_mut(k.as_str()).expect("walked key"),
        Step::Index(i) => v.get_mut(*i).expect("walked index"),
    })
}

fn check(tree: toml::Value) -> Result<(), String> {
    let config: Config = tree.try_into().map_err(|e| e.to_string())?;
    config.validate().map_err(|e| e.to_string())
}

#[test]
fn every_float_setting_refuses_nan_negative_and_huge_values() {
    let mut walked = std::collections::BTreeSet::new();
    let mut accepted = std::collections::BTreeSet::new();
    for source in SOURCES {
        let mut config = Config::from_str_with(FULL, "full", &[format!("source={source}")]).unwrap();
        config.bev.params = Some(BevParams::kitti_published_images());
        let tree = toml::Value::try_from(&config).unwrap();
        check(tree.clone()).unwrap_or_else(|e| panic!("the full configuration: {e}"));
        let mut paths = Vec::new();
        floats(&tree, &mut Vec::new(), &mut paths);
        for path in paths {
            for bad in BAD {
                let mut changed = tree.clone();
                *leaf(&mut changed, &path) = toml::Value::Float(bad);
                let setting = name(&path);
                match check(changed) {
                    Ok(()) if ALLOWED.iter().any(|&(s, v, _)| s == setting && v == bad) => {}
                    Ok(()) => {
                        accepted.insert(format!("{setting} = {bad:e} accepted"));
                    }
                    Err(e) if !e.contains(key(&path)) => {
                        accepted.insert(format!("{setting} = {bad:e}: {e}"));
                    }
                    Err(_) => {}
                }
            }
            walked.insert(name(&path));
        }
    }
    println!("{} float settings walked: {}", walked.len(), walked.iter().cloned().collect::<Vec<_>>().join(", "));
    assert!(walked.len() >= 40, "the walk found only {}", walked.len());
    let accepted: Vec<String> = accepted.into_iter().collect();
    assert!(accepted.is_empty(), "{} not refused with the key named:\n{}", accepted.len(), accepted.join("\n"));
}
