//! `deploy aubo-sim`: the AUBO controller simulator behind the command line serves the
//! robot crate's client (the protocol's own tests are in crates/robot/tests/aubo.rs).

use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::time::Duration;

use citrus_robot::arm::AuboI5;
use citrus_robot::aubo::client::{AuboClient, ClientOptions};

const TARGET: [f64; 6] = [0.3, -0.1, 1.5, 0.3, 1.4, 0.2];

fn max_diff(a: &[f64], b: &[f64]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max)
}

/// Spawns `deploy aubo-sim --listen 127.0.0.1:0 ARGS` and returns it with its address.
fn spawn_cli(args: &[&str]) -> (std::process::Child, String) {
    let mut child = Command::new(env!("CARGO_BIN_EXE_deploy"))
        .args(["aubo-sim", "--listen", "127.0.0.1:0"])
        .args(args)
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    let mut line = String::new();
    BufReader::new(child.stdout.take().unwrap())
        .read_line(&mut line)
        .unwrap();
    let addr = line
        .trim()
        .strip_prefix("listening on ")
        .unwrap()
        .to_string();
    (child, addr)
}

#[test]
fn cli_aubo_sim_serves_the_rust_client() {
    let (mut child, addr) = spawn_cli(&["--time-scale", "10", "--password", "s3cret"]);
    let mut c = AuboClient::connect(&addr, AuboI5::default(), ClientOptions::default()).unwrap();
    c.login("aubo", "s3cret").unwrap();
    c.move_joint("rob1", &TARGET, 1.2, 0.8).unwrap();
    let end = c.wait_arrival("rob1", Duration::from_secs(10)).unwrap();
    assert!(max_diff(&end, &TARGET) < 1e-9);
    child.kill().unwrap();
    let _ = child.wait();
    let out = Command::new(env!("CARGO_BIN_EXE_deploy"))
        .args(["aubo-sim", "--time-scale", "0"])
        .output()
        .unwrap();
    assert_eq!(
        out.status.code(),
        Some(2),
        "a bad --time-scale is a usage error"
    );
}
