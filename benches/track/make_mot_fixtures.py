"""Write the MOT Challenge gt/dt fixture pairs of crates/metrics/tests/fixtures/mot/.

Seeded and deterministic (Python's own random, no numpy), so the files are the same on
every run. Each case stresses one thing the metrics count, and the random ones mix them:

  perfect        three tracks, predicted exactly (ids renumbered)
  id_switch      two fruit cross; the tracker swaps their ids halfway
  fragmentation  one fruit lost for a few frames, re-found under its id, then under a new one
  false_pos      exact tracks plus boxes where no fruit is
  misses         one fruit never predicted, another skipped in some frames
  empty_pred     an empty prediction file
  crowded        12 fruit in a small patch, heavy overlaps, noisy boxes, id swaps
  ignored        gt rows with conf 0 (ignored; a prediction on them is a false positive)
  gaps           frames missing from both files, a gt id coming back after a gap,
                 predictions beyond the last gt frame
  shuffled       a random case with its rows in random order (order within a frame decides
                 motmetrics' and TrackEval's ties)
  ties           integer boxes: IoU exactly 0.5 (kept: distance 0.5 is not above the
                 0.5 gate) and exact ties between candidate pairs
  random_1..3    births, deaths, jitter, id switches, misses, false positives

Regenerate (then run reference.py for the expected metrics):
    python3 benches/track/make_mot_fixtures.py
"""

import pathlib
import random

OUT = pathlib.Path(__file__).resolve().parents[2] / "crates/metrics/tests/fixtures/mot"


def fmt(v):
    s = f"{v:.3f}".rstrip("0").rstrip(".")
    return s if s not in ("-0", "") else "0"


def write(name, gt, dt):
    """gt rows (frame, id, x, y, w, h, conf, vis); dt rows (frame, id, x, y, w, h, score)."""
    OUT.mkdir(parents=True, exist_ok=True)
    with open(OUT / f"{name}_gt.txt", "w") as f:
        for fr, i, x, y, w, h, conf, vis in gt:
            f.write(f"{fr},{i},{fmt(x)},{fmt(y)},{fmt(w)},{fmt(h)},{conf},1,{fmt(vis)}\n")
    with open(OUT / f"{name}_dt.txt", "w") as f:
        for fr, i, x, y, w, h, s in dt:
            f.write(f"{fr},{i},{fmt(x)},{fmt(y)},{fmt(w)},{fmt(h)},{fmt(s)},-1,-1,-1\n")


def sort_rows(rows):
    return sorted(rows, key=lambda r: (r[0], r[1]))


def linear_tracks(rng, n, frames, x0=50, y0=50, spread=400):
    """n fruit moving at constant velocity: {id: [(frame, x, y, w, h)]}."""
    out = {}
    for k in range(n):
        x, y = x0 + rng.uniform(0, spread), y0 + rng.uniform(0, spread)
        vx, vy = rng.uniform(-4, 4), rng.uniform(-2, 2)
        w = rng.uniform(25, 60)
        h = w * rng.uniform(0.9, 1.1)
        out[k + 1] = [(f, x + vx * f, y + vy * f, w, h) for f in range(1, frames + 1)]
    return out


def jitter(rng, box, s):
    x, y, w, h = box
    return (x + rng.gauss(0, s), y + rng.gauss(0, s), max(1.0, w + rng.gauss(0, s)),
            max(1.0, h + rng.gauss(0, s)))


def perfect():
    rng = random.Random(1)
    tr = linear_tracks(rng, 3, 20)
    gt = [(f, i, x, y, w, h, 1, 1.0) for i, rows in tr.items() for f, x, y, w, h in rows]
    dt = [(f, 100 + i, x, y, w, h, 0.9) for i, rows in tr.items() for f, x, y, w, h in rows]
    write("perfect", sort_rows(gt), sort_rows(dt))


def id_switch():
    gt, dt = [], []
    for f in range(1, 21):
        a = (10 + 10 * f, 100, 40, 40)
        b = (210 - 10 * f, 104, 40, 40)
        gt += [(f, 1, *a, 1, 1.0), (f, 2, *b, 1, 1.0)]
        # The tracker swaps at the crossing (frame 11 on).
        ia, ib = (7, 8) if f <= 10 else (8, 7)
        dt += [(f, ia, a[0] + 1, a[1], 40, 40, 0.9), (f, ib, b[0] - 1, b[1] + 1, 40, 40, 0.8)]
    write("id_switch", sort_rows(gt), sort_rows(dt))


def fragmentation():
    rng = random.Random(3)
    gt, dt = [], []
    for f in range(1, 31):
        box = (100 + 3 * f, 80 + f, 50, 48)
        gt.append((f, 5, *box, 1, 1.0))
        if f in (8, 9, 10, 15):
            continue
        tid = 1 if f < 20 else 2
        dt.append((f, tid, *jitter(rng, box, 1.5), 0.9))
    write("fragmentation", gt, dt)


def false_pos():
    rng = random.Random(4)
    tr = linear_tracks(rng, 2, 15)
    gt = [(f, i, x, y, w, h, 1, 1.0) for i, rows in tr.items() for f, x, y, w, h in rows]
    dt = [(f, i, *jitter(rng, (x, y, w, h), 1.0), 0.9) for i, rows in tr.items()
          for f, x, y, w, h in rows]
    for f in range(1, 16):
        for k in range(rng.randint(0, 3)):
            dt.append((f, 50 + k, rng.uniform(600, 900), rng.uniform(0, 300), 30, 30, 0.4))
    write("false_pos", sort_rows(gt), sort_rows(dt))


def misses():
    rng = random.Random(5)
    tr = linear_tracks(rng, 3, 15)
    gt = [(f, i, x, y, w, h, 1, 1.0) for i, rows in tr.items() for f, x, y, w, h in rows]
    dt = []
    for i, rows in tr.items():
        if i == 2:
            continue
        for f, x, y, w, h in rows:
            if i == 3 and f % 4 == 0:
                continue
            dt.append((f, i, *jitter(rng, (x, y, w, h), 1.0), 0.9))
    write("misses", sort_rows(gt), sort_rows(dt))


def empty_pred():
    rng = random.Random(6)
    tr = linear_tracks(rng, 2, 10)
    gt = [(f, i, x, y, w, h, 1, 1.0) for i, rows in tr.items() for f, x, y, w, h in rows]
    write("empty_pred", sort_rows(gt), [])


def crowded():
    rng = random.Random(7)
    tr = linear_tracks(rng, 12, 15, x0=100, y0=100, spread=90)
    gt = [(f, i, x, y, w, h, 1, rng.uniform(0.2, 1)) for i, rows in tr.items()
          for f, x, y, w, h in rows]
    dt = []
    perm = list(tr)
    for f in range(1, 16):
        if f % 4 == 0:
            a, b = rng.sample(range(len(perm)), 2)
            perm[a], perm[b] = perm[b], perm[a]
        for k, i in enumerate(tr):
            if rng.random() < 0.1:
                continue
            _, x, y, w, h = tr[i][f - 1]
            dt.append((f, 20 + perm[k], *jitter(rng, (x, y, w, h), 4.0), rng.uniform(0.3, 1)))
        if rng.random() < 0.4:
            dt.append((f, 90, rng.uniform(100, 200), rng.uniform(100, 200), 40, 40, 0.3))
    write("crowded", sort_rows(gt), sort_rows(dt))


def ignored():
    rng = random.Random(8)
    tr = linear_tracks(rng, 3, 12)
    gt = []
    for i, rows in tr.items():
        for f, x, y, w, h in rows:
            conf = 0 if (i == 3 or (i == 1 and f in (4, 5))) else 1
            gt.append((f, i, x, y, w, h, conf, 1.0))
    dt = [(f, 10 + i, *jitter(rng, (x, y, w, h), 1.0), 0.9) for i, rows in tr.items()
          for f, x, y, w, h in rows]
    write("ignored", sort_rows(gt), sort_rows(dt))


def gaps():
    rng = random.Random(9)
    tr = linear_tracks(rng, 3, 30)
    keep = lambda f: not (10 <= f <= 13)
    gt, dt = [], []
    for i, rows in tr.items():
        for f, x, y, w, h in rows:
            if not keep(f) or (i == 2 and 18 <= f <= 22):
                continue
            gt.append((f, i, x, y, w, h, 1, 1.0))
            if f % 7 != 3:
                dt.append((f, i + (3 if f > 20 and i == 1 else 0), *jitter(rng, (x, y, w, h), 2.0), 0.9))
    for f in (31, 32, 35):
        dt.append((f, 1, 100, 100, 40, 40, 0.5))
    write("gaps", sort_rows(gt), sort_rows(dt))


def random_case(seed, frames=30, n=8):
    rng = random.Random(seed)
    gt, dt = [], []
    next_tid = 1
    for i in range(1, n + 1):
        start = rng.randint(1, frames // 2)
        end = rng.randint(start + 3, frames)
        x, y = rng.uniform(0, 500), rng.uniform(0, 300)
        vx, vy = rng.uniform(-6, 6), rng.uniform(-3, 3)
        w = rng.uniform(20, 70)
        h = w * rng.uniform(0.8, 1.2)
        tid = next_tid
        next_tid += 1
        for f in range(start, end + 1):
            box = (x + vx * f, y + vy * f, w, h)
            gt.append((f, i, *box, 1, rng.uniform(0, 1)))
            r = rng.random()
            if r < 0.1:
                continue
            if r < 0.15:
                tid = next_tid
                next_tid += 1
            dt.append((f, tid, *jitter(rng, box, rng.choice([0.5, 2.0, 6.0])), rng.uniform(0.2, 1)))
    for f in range(1, frames + 1):
        if rng.random() < 0.3:
            dt.append((f, 500 + rng.randint(0, 3), rng.uniform(0, 500), rng.uniform(0, 300),
                       rng.uniform(20, 60), rng.uniform(20, 60), 0.3))
    # A false positive id must not repeat inside a frame.
    seen, dt2 = set(), []
    for r in dt:
        if (r[0], r[1]) not in seen:
            seen.add((r[0], r[1]))
            dt2.append(r)
    return sort_rows(gt), sort_rows(dt2)


def shuffled():
    gt, dt = random_case(21)
    rng = random.Random(22)
    rng.shuffle(gt)
    rng.shuffle(dt)
    write("shuffled", gt, dt)


def ties():
    gt, dt = [], []
    for f in range(1, 9):
        # IoU exactly 0.5: a 40 x 20 box inside a 40 x 40 one (800 / 1600).
        gt.append((f, 1, 0, 0, 40, 40, 1, 1.0))
        dt.append((f, 1, 0, 0, 40, 20, 0.9))
        # Two gt boxes and two predictions placed symmetrically: equal costs both ways.
        gt.append((f, 2, 100, 0, 20, 20, 1, 1.0))
        gt.append((f, 3, 110, 0, 20, 20, 1, 1.0))
        dt.append((f, 2 if f < 5 else 3, 105, 0, 20, 20, 0.8))
        dt.append((f, 3 if f < 5 else 2, 105, 0, 20, 20, 0.8))
        # IoU 0.5 minus a little (never matched) and plus a little.
        gt.append((f, 4, 200, 0, 40, 40, 1, 1.0))
        dt.append((f, 4, 200, 0, 40, 19.99 if f % 2 else 20.01, 0.7))
    write("ties", gt, dt)


def main():
    perfect()
    id_switch()
    fragmentation()
    false_pos()
    misses()
    empty_pred()
    crowded()
    ignored()
    gaps()
    shuffled()
    ties()
    for k, seed in enumerate((31, 32, 33), 1):
        write(f"random_{k}", *random_case(seed))
    print(f"wrote {len(list(OUT.glob('*_gt.txt')))} cases to {OUT}")


if __name__ == "__main__":
    main()
