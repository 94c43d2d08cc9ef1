//! The claw's serial protocol over a pseudo-terminal pair (serialport's `TTYPort::pair`):
//! the master on the terminal side (what a USB-serial adapter looks like), the simulated
//! claw's driver on the other end.

use std::io::{Read, Write};
use std::time::{Duration, Instant};

use citrus_robot::claw::{ClawConfig, ClawController, ClawError, SimClaw, Stepper};
use citrus_robot::claw_serial::device::{ClawDevice, DeviceHandle};
use citrus_robot::claw_serial::master::{LinkOptions, SerialClaw};
use citrus_robot::claw_serial::proto::{ClawState, crc16_modbus};
use citrus_robot::claw_serial::{ClawLink, LinkError, open_port};
use serialport::TTYPort;
use std::sync::atomic::Ordering;

fn opts() -> LinkOptions {
    LinkOptions {
        addr: 1,
        timeout: Duration::from_millis(150),
        retries: 2,
    }
}

/// A simulated claw holding a fruit of `fruit` mm (none: empty), served on a pty, and the
/// master on the pty's terminal side.
fn rig(fruit: Option<f64>) -> (SerialClaw<TTYPort>, DeviceHandle) {
    let (pty_master, tty) = TTYPort::pair().expect("a pseudo-terminal pair");
    let mut claw = SimClaw::new(ClawConfig::default(), 7);
    claw.fruit_diameter_mm = fruit;
    // Moves run 1000x faster than real time so a grasp takes milliseconds.
    let dev = ClawDevice::new(claw, 1, 1000.0).spawn(pty_master);
    let m = SerialClaw::new(tty, ClawConfig::default(), opts()).expect("the claw answers");
    (m, dev)
}

/// The serial link's error inside a claw error (the claw carries it boxed).
fn link_error(e: &ClawError) -> Option<&LinkError> {
    match e {
        ClawError::Link(fault) => fault.0.downcast_ref::<LinkError>(),
        _ => None,
    }
}

#[test]
fn the_claw_controller_grasps_over_the_serial_line() {
    let (m, dev) = rig(Some(65.0));
    let mut c = ClawController::new(m, ClawConfig::default()).unwrap();
    c.open_max().unwrap();
    let g = c.grasp().unwrap();
    // As with the in-memory claw: contact within one increment plus the threshold's squeeze
    // and noise; the force is in cN on the wire, so within 0.005 N of the sensor.
    assert!(g.diameter_mm <= 65.0 && g.diameter_mm > 62.8, "{g:?}");
    assert!(g.force_n >= 4.0 && g.force_n < 12.0, "{g:?}");
    assert!(c.holding().unwrap());
    assert_eq!(c.hw.last.state, ClawState::Holding);
    assert!(c.hw.last.current_ma > 150 + 4 * 120 - 1, "{:?}", c.hw.last);
    c.release().unwrap();
    assert_eq!(c.hw.position(), 0);
    assert!(c.hw.last.at_open);
    assert_eq!(c.hw.stats.retries, 0);
    let dev = dev.stop().unwrap();
    assert_eq!(dev.claw.position(), 0, "the device agrees the claw is open");
}

#[test]
fn close_until_contact_cut_and_release() {
    let (mut m, dev) = rig(Some(58.0));
    let s = m.open(25.0).unwrap();
    assert!(s.at_open && !s.contact, "{s:?}");
    let s = m.close_until_contact(10.0, 1.0).unwrap();
    assert!(s.contact && s.state == ClawState::Holding, "{s:?}");
    let opening = ClawConfig::default().opening_mm(i64::from(s.position_steps));
    assert!(
        opening <= 58.0 && opening > 55.8,
        "closed to {opening} mm on a 58 mm fruit"
    );
    let s = m.cut(200).unwrap();
    assert!(s.contact, "still holding after the cut: {s:?}");
    let s = m.release().unwrap();
    assert!(s.at_open && s.position_steps == 0 && !s.contact, "{s:?}");
    // An empty claw closes to the closed stop without contact.
    let (mut e, dev2) = rig(None);
    let s = e.close_until_contact(25.0, 1.0).unwrap();
    assert!(s.at_closed && !s.contact, "{s:?}");
    assert_eq!(dev.stop().unwrap().cuts, 1);
    dev2.stop();
}

#[test]
fn a_bad_checksum_reply_is_retried() {
    let (mut m, dev) = rig(Some(65.0));
    dev.faults.corrupt_replies.store(1, Ordering::SeqCst);
    let s = m.status().unwrap();
    assert!(s.at_open);
    assert_eq!(
        (m.stats.retries, m.stats.bad_checksums),
        (1, 1),
        "{:?}",
        m.stats
    );
    dev.stop();
}

#[test]
fn persistent_bad_checksums_are_a_clear_error() {
    let (m, dev) = rig(Some(65.0));
    dev.faults.corrupt_replies.store(100, Ordering::SeqCst);
    let mut c = ClawController::new(m, ClawConfig::default()).unwrap();
    let e = c.grasp().unwrap_err();
    match link_error(&e) {
        Some(LinkError::BadChecksum {
            tries, got, want, ..
        }) => {
            assert_eq!(*tries, 3);
            assert_ne!(got, want);
        }
        _ => panic!("{e}"),
    }
    assert!(e.to_string().contains("bad checksum"), "{e}");
    dev.stop();
}

#[test]
fn a_silent_claw_is_a_timeout() {
    // Nobody serves the other end of the pty.
    let (_quiet, tty) = TTYPort::pair().unwrap();
    let t0 = Instant::now();
    let Err(e) = SerialClaw::new(tty, ClawConfig::default(), opts()) else {
        panic!("a silent line answered");
    };
    let took = t0.elapsed();
    assert_eq!(
        e,
        LinkError::Timeout {
            cmd: "STATUS",
            tries: 3,
            timeout_ms: 150
        }
    );
    assert!(
        took >= Duration::from_millis(450) && took < Duration::from_secs(3),
        "{took:?}"
    );
    // A claw that falls silent mid-session: the controller's error names it.
    let (m, dev) = rig(Some(65.0));
    dev.faults.silent.store(true, Ordering::SeqCst);
    let mut c = ClawController::new(m, ClawConfig::default()).unwrap();
    let e = c.grasp().unwrap_err();
    assert!(
        matches!(link_error(&e), Some(LinkError::Timeout { .. })),
        "{e}"
    );
    assert!(e.to_string().contains("did not answer"), "{e}");
    dev.stop();
}

#[test]
fn refused_commands_are_not_retried() {
    let (mut m, dev) = rig(None);
    let e = m.move_steps(7000, 1000).unwrap_err();
    assert_eq!(
        e,
        LinkError::Nak {
            cmd: "MOVE_TO",
            code: 4,
            meaning: "target outside the travel"
        }
    );
    let e = m.move_steps(100, 1_000_000).unwrap_err();
    assert!(matches!(e, LinkError::Nak { code: 5, .. }), "{e}");
    let e = m.cut(0).unwrap_err();
    assert!(matches!(e, LinkError::Nak { code: 3, .. }), "{e}");
    let e = m.command(0x42, &[], Duration::ZERO).unwrap_err();
    assert!(matches!(e, LinkError::Nak { code: 2, .. }), "{e}");
    assert_eq!(m.stats.retries, 0);
    assert_eq!(dev.stop().unwrap().claw.position(), 0, "nothing moved");
}

#[test]
fn frames_on_the_wire_are_the_documented_bytes() {
    let (mut peer, tty) = TTYPort::pair().unwrap();
    let h = std::thread::spawn(move || {
        let mut got = Vec::new();
        let mut b = [0u8; 64];
        peer.set_read_timeout(Duration::from_millis(500)).unwrap();
        while got.len() < 6 {
            let n = peer.read(&mut b).unwrap();
            got.extend_from_slice(&b[..n]);
        }
        // Reply: status at 1200 steps, 4.25 N, 660 mA, holding, contact.
        let mut p = vec![0xA5, 0x01, 0x81, 10];
        p.extend_from_slice(&1200i32.to_le_bytes());
        p.extend_from_slice(&425u16.to_le_bytes());
        p.extend_from_slice(&660u16.to_le_bytes());
        p.extend_from_slice(&[2, 1]);
        let crc = crc16_modbus(&p[1..]);
        p.extend_from_slice(&crc.to_le_bytes());
        // Line noise first: the master must skip it.
        peer.write_all(&[0x00, 0xFF, 0x13]).unwrap();
        peer.write_all(&p).unwrap();
        std::thread::sleep(Duration::from_millis(200));
        got
    });
    let m = SerialClaw::new(tty, ClawConfig::default(), opts()).unwrap();
    let sent = h.join().unwrap();
    // STATUS to address 1: A5 01 01 00, then CRC-16/MODBUS of 01 01 00 = 0x9021, low first.
    assert_eq!(sent, [0xA5, 0x01, 0x01, 0x00, 0x21, 0x90]);
    assert_eq!(m.last.position_steps, 1200);
    assert!((m.last.force_n - 4.25).abs() < 1e-12);
    assert_eq!(m.last.current_ma, 660);
    assert!(m.last.contact && m.last.state == ClawState::Holding);
}

#[test]
fn the_port_opens_by_path_as_in_the_field() {
    // The production path: serialport opens the terminal by its name (here the pty's
    // /dev/pts/N, reopened after the pair's own handle is closed).
    let (pty_master, tty) = TTYPort::pair().unwrap();
    let path = serialport::SerialPort::name(&tty).expect("the pty's path");
    // Some sandboxes mount a devpts instance whose nodes are not visible by name: the wire
    // tests above cover the protocol; only opening by path needs the node.
    if !std::path::Path::new(&path).exists() {
        citrus_core::skip_test(
            "the_port_opens_by_path_as_in_the_field",
            &format!("the pty {path} has no node in this /dev/pts"),
        );
        return;
    }
    // The pair's own slave handle stays open until the port is opened by name, so the
    // node cannot go away in between.
    let mut claw = SimClaw::new(ClawConfig::default(), 3);
    claw.fruit_diameter_mm = Some(70.0);
    let dev = ClawDevice::new(claw, 1, 1000.0).spawn(pty_master);
    let port = open_port(&path, 115_200).unwrap();
    drop(tty);
    let mut m = SerialClaw::new(port, ClawConfig::default(), opts()).unwrap();
    let s = m.close_until_contact(10.0, 1.0).unwrap();
    assert!(s.contact, "{s:?}");
    dev.stop();
    let Err(e) = open_port("/dev/citrus-no-such-port", 115_200) else {
        panic!("opened a missing port");
    };
    assert!(matches!(e, LinkError::Open { .. }), "{e}");
    assert!(e.to_string().contains("/dev/citrus-no-such-port"), "{e}");
}
