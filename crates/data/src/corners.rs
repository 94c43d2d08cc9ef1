//! The verdict on a box given by its corners in pixels (labelme rectangles, CVAT boxes):
//! the rules every reader applies, with the same words as the COCO reader's.

use crate::label::{BoxCheck, BoxOutcome, Label, LabelCheck, check_box};
use crate::report::Action;

/// Checks the corners `[x1, y1, x2, y2]` (pixels, `x1 <= x2`, `y1 <= y2`) of a box of
/// `class` in a `w` x `h` image: a zero-size box is dropped, one slightly outside is
/// clipped, one far outside rejects the sample, one under `check.min_size_px` is dropped.
/// Each problem goes to `push` (message, action); `what` names the box in it ("box",
/// "rectangle").
pub(crate) fn corner_outcome(
    class: usize,
    c: [f64; 4],
    (w, h): (u32, u32),
    check: &LabelCheck,
    what: &str,
    push: &mut dyn FnMut(String, Action),
) -> BoxOutcome {
    let [x1, y1, x2, y2] = c;
    if x2 == x1 || y2 == y1 {
        push(
            format!("zero-size {what} ({x1}, {y1}, {x2}, {y2}) dropped"),
            Action::Fixed,
        );
        return BoxOutcome::Dropped;
    }
    let (fw, fh) = (w as f64, h as f64);
    let b = [
        (x1 / fw) as f32,
        (y1 / fh) as f32,
        (x2 / fw) as f32,
        (y2 / fh) as f32,
    ];
    match check_box(b, w, h, check) {
        BoxCheck::Ok(b) => BoxOutcome::Kept(Label::from_xyxy(class, b)),
        BoxCheck::Clipped(b) => {
            push(
                format!("{what} slightly outside the image, clipped"),
                Action::Fixed,
            );
            BoxOutcome::Clipped(Label::from_xyxy(class, b))
        }
        BoxCheck::Far(_) => {
            push(
                format!("{what} ({x1}, {y1}, {x2}, {y2}) far outside the {w}x{h} image"),
                Action::Skipped,
            );
            BoxOutcome::Rejected
        }
        BoxCheck::TooSmall(wp, hp) => {
            push(
                format!("{what} {wp:.2} x {hp:.2} px dropped as zero-size"),
                Action::Fixed,
            );
            BoxOutcome::Dropped
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn verdicts_follow_the_shared_rules() {
        let mut said = Vec::new();
        let mut push = |m: String, a: Action| said.push((m, a));
        let check = LabelCheck::default();
        let v = |c, push: &mut dyn FnMut(String, Action)| {
            corner_outcome(1, c, (100, 50), &check, "box", push)
        };
        assert!(matches!(
            v([0.0, 0.0, 100.0, 50.0], &mut push),
            BoxOutcome::Kept(_)
        ));
        assert!(matches!(
            v([10.0, 5.0, 10.0, 20.0], &mut push),
            BoxOutcome::Dropped
        ));
        assert!(matches!(
            v([10.0, 5.0, 101.0, 20.0], &mut push),
            BoxOutcome::Clipped(_)
        ));
        assert!(matches!(
            v([10.0, 5.0, 300.0, 20.0], &mut push),
            BoxOutcome::Rejected
        ));
        assert!(matches!(
            v([10.0, 5.0, 10.5, 20.0], &mut push),
            BoxOutcome::Dropped
        ));
        let words: Vec<&str> = said.iter().map(|(m, _)| m.as_str()).collect();
        assert_eq!(words.len(), 4, "{words:?}");
        assert!(
            words[2].contains("far outside the 100x50 image"),
            "{words:?}"
        );
    }
}
