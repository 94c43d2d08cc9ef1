//! `assign::linear_sum_assignment` against scipy's pairs on 400 small tie-heavy matrices
//! (tests/fixtures/scipy_lsa.txt, written by benches/track/lsa_reference.py; this test needs
//! no Python). The same total is not enough: the MOT metrics follow the pairs scipy picks.

use std::path::Path;

use citrus_track::assign::linear_sum_assignment;

#[test]
fn same_pairs_as_scipy() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/scipy_lsa.txt");
    let text = std::fs::read_to_string(&path).unwrap();
    let mut cases = 0;
    let mut wrong = Vec::new();
    for (n, line) in text.lines().enumerate() {
        if line.starts_with('#') || line.trim().is_empty() {
            continue;
        }
        let (lhs, rhs) = line.split_once('|').expect("a '|' in every case");
        let f: Vec<&str> = lhs.split_whitespace().collect();
        let (rows, cols): (usize, usize) = (f[0].parse().unwrap(), f[1].parse().unwrap());
        let cost: Vec<f64> = f[3..]
            .iter()
            .map(|v| {
                let v: f64 = v.parse().unwrap();
                if f[2] == "t" { v * 0.1 - 0.3 } else { v }
            })
            .collect();
        let want: Vec<(usize, usize)> = rhs
            .split_whitespace()
            .map(|p| {
                let (i, j) = p.split_once(':').unwrap();
                (i.parse().unwrap(), j.parse().unwrap())
            })
            .collect();
        let got = linear_sum_assignment(&cost, rows, cols).unwrap();
        if got != want {
            wrong.push(format!("line {}: ours {got:?}, scipy {want:?}", n + 1));
        }
        cases += 1;
    }
    assert_eq!(cases, 400);
    assert!(
        wrong.is_empty(),
        "{} of {cases} differ:\n{}",
        wrong.len(),
        wrong.join("\n")
    );
}
