"""Reference MOT metrics for the fixtures of crates/metrics/tests/fixtures/mot/: motmetrics'
CLEAR MOT and ID measures, TrackEval's HOTA (and its Identity, as a cross-check of
motmetrics' IDF1), written as CASE_expected.json beside each CASE_gt.txt / CASE_dt.txt pair.
crates/metrics/tests/mot_fixtures.rs compares citrus_metrics::mot against these files to
1e-9 and needs no Python.

Regenerate (outside the repo, not in CI):
    python3 -m venv /tmp/motvenv
    /tmp/motvenv/bin/pip install motmetrics trackeval numpy scipy
    python3 benches/track/make_mot_fixtures.py        # the fixture files (seeded)
    /tmp/motvenv/bin/python benches/track/reference.py

Conventions, the same on both sides:
- gt rows with conf 0 are ignored (MOT Challenge's "do not evaluate" mark; motmetrics'
  eval_motchallenge drops them with min_confidence=1, TrackEval as zero_marked); every other
  gt row is a fruit, whatever its class and visibility; prediction rows are all kept;
- motmetrics as `compare_to_groundtruth(gt, dt, 'iou', distth=0.5)` (its default use): the
  boxes it loads are shifted by (-1, -1), which leaves every IoU as it is;
- TrackEval's HOTA and Identity on its data layout built here (ids renumbered 0.. in sorted
  order, boxes' IoU by its own `_calculate_box_ious`, timesteps 1..last frame), without its
  MOT17 preprocessing (no distractor classes in our files);
- a float that is not finite (motmetrics' MOTP with no match) is written as "nan", "inf"
  or "-inf".

motmetrics 1.4 calls np.asfarray, gone in NumPy 2: it is restored below before the import.
"""

import json
import math
import pathlib
import sys

import numpy as np

np.asfarray = lambda a, dtype=float: np.asarray(a, dtype=dtype)  # noqa: E731

import motmetrics as mm  # noqa: E402
import pandas as pd  # noqa: E402
import trackeval  # noqa: E402
from trackeval.datasets._base_dataset import _BaseDataset  # noqa: E402

FIXTURES = pathlib.Path(__file__).resolve().parents[2] / "crates/metrics/tests/fixtures/mot"
COLUMNS = ["FrameId", "Id", "X", "Y", "Width", "Height", "Confidence", "ClassId", "Visibility"]

MM_METRICS = {
    "num_frames": "num_frames",
    "num_objects": "num_objects",
    "num_predictions": "num_predictions",
    "num_gt_ids": "num_unique_objects",
    "num_matches": "num_matches",
    "id_switches": "num_switches",
    "num_transfer": "num_transfer",
    "num_ascend": "num_ascend",
    "num_migrate": "num_migrate",
    "num_false_positives": "num_false_positives",
    "num_misses": "num_misses",
    "num_fragmentations": "num_fragmentations",
    "mostly_tracked": "mostly_tracked",
    "partially_tracked": "partially_tracked",
    "mostly_lost": "mostly_lost",
    "mota": "mota",
    "motp": "motp",
    "precision": "precision",
    "recall": "recall",
    "idf1": "idf1",
    "idp": "idp",
    "idr": "idr",
    "idtp": "idtp",
    "idfp": "idfp",
    "idfn": "idfn",
}
HOTA_ARRAYS = ["HOTA", "DetA", "AssA", "DetRe", "DetPr", "AssRe", "AssPr", "LocA", "OWTA"]


def num(v):
    v = float(v)
    if math.isnan(v):
        return "nan"
    if math.isinf(v):
        return "inf" if v > 0 else "-inf"
    return v


def dumps(out):
    """One key a line, each per-alpha array on its line (small diffs, small files)."""
    def line(k, v, indent):
        return f'{indent}{json.dumps(k)}: {json.dumps(v)}'
    inner = [line(k, v, "  ") for k, v in sorted(out["hota_alpha"].items())]
    rows = [line(k, v, " ") for k, v in sorted(out.items()) if k != "hota_alpha"]
    rows.append(' "hota_alpha": {\n' + ",\n".join(inner) + "\n }")
    return "{\n" + ",\n".join(sorted(rows, key=lambda r: r.split(":")[0])) + "\n}\n"


def load(path, is_gt):
    if path.stat().st_size == 0:
        idx = pd.MultiIndex.from_arrays([[], []], names=["FrameId", "Id"])
        return pd.DataFrame({c: [] for c in COLUMNS[2:]}, index=idx)
    df = mm.io.loadtxt(str(path), fmt="mot15-2D", min_confidence=-1)
    if is_gt:
        df = df[df["Confidence"] != 0]
    df.index = df.index.remove_unused_levels()
    return df


def motmetrics_summary(gt, dt):
    acc = mm.utils.compare_to_groundtruth(gt, dt, "iou", distth=0.5)
    mh = mm.metrics.create()
    names = list(MM_METRICS.values()) + ["pred_frequencies"]
    s = mh.compute(acc, metrics=names, return_dataframe=False)
    out = {ours: num(s[theirs]) for ours, theirs in MM_METRICS.items()}
    out["num_pred_ids"] = len(s["pred_frequencies"])
    return out


def rows_by_frame(path, is_gt):
    """[(frame, id, x, y, w, h)] in file order, gt conf-0 rows left out."""
    rows = []
    for line in path.read_text().splitlines():
        if not line.strip():
            continue
        f = [float(v) for v in line.split(",")]
        if is_gt and f[6] == 0:
            continue
        rows.append((int(f[0]), int(f[1]), f[2], f[3], f[4], f[5]))
    return rows


def trackeval_data(gt_rows, dt_rows):
    last = max([r[0] for r in gt_rows + dt_rows], default=0)
    gt_ids = sorted({r[1] for r in gt_rows})
    dt_ids = sorted({r[1] for r in dt_rows})
    gmap = {v: k for k, v in enumerate(gt_ids)}
    dmap = {v: k for k, v in enumerate(dt_ids)}
    data = {
        "num_timesteps": last,
        "num_gt_ids": len(gt_ids),
        "num_tracker_ids": len(dt_ids),
        "num_gt_dets": len(gt_rows),
        "num_tracker_dets": len(dt_rows),
        "gt_ids": [],
        "tracker_ids": [],
        "similarity_scores": [],
        "seq": "fixture",
    }
    for t in range(1, last + 1):
        g = [r for r in gt_rows if r[0] == t]
        d = [r for r in dt_rows if r[0] == t]
        data["gt_ids"].append(np.array([gmap[r[1]] for r in g], dtype=int))
        data["tracker_ids"].append(np.array([dmap[r[1]] for r in d], dtype=int))
        gb = np.array([r[2:] for r in g], dtype=float).reshape(-1, 4)
        db = np.array([r[2:] for r in d], dtype=float).reshape(-1, 4)
        data["similarity_scores"].append(_BaseDataset._calculate_box_ious(gb, db, box_format="xywh"))
    return data


def trackeval_summary(gt_rows, dt_rows):
    data = trackeval_data(gt_rows, dt_rows)
    h = trackeval.metrics.HOTA().eval_sequence(data)
    ident = trackeval.metrics.Identity({"THRESHOLD": 0.5, "PRINT_CONFIG": False}).eval_sequence(data)
    out = {
        "hota": num(np.mean(h["HOTA"])),
        "deta": num(np.mean(h["DetA"])),
        "assa": num(np.mean(h["AssA"])),
        "detre": num(np.mean(h["DetRe"])),
        "detpr": num(np.mean(h["DetPr"])),
        "assre": num(np.mean(h["AssRe"])),
        "asspr": num(np.mean(h["AssPr"])),
        "loca": num(np.mean(h["LocA"])),
        "owta": num(np.mean(h["OWTA"])),
        "hota0": num(h["HOTA(0)"]),
        "loca0": num(h["LocA(0)"]),
        "hotaloca0": num(h["HOTALocA(0)"]),
        "hota_alpha": {
            "alpha": [float(a) for a in trackeval.metrics.HOTA().array_labels],
            **{k.lower(): [num(v) for v in h[k]] for k in HOTA_ARRAYS},
            "tp": [num(v) for v in h["HOTA_TP"]],
            "fn": [num(v) for v in h["HOTA_FN"]],
            "fp": [num(v) for v in h["HOTA_FP"]],
        },
    }
    cross = {"IDF1": ident["IDF1"], "IDTP": ident["IDTP"], "IDFP": ident["IDFP"], "IDFN": ident["IDFN"]}
    return out, cross


def main():
    cases = sorted(p.name[: -len("_gt.txt")] for p in FIXTURES.glob("*_gt.txt"))
    if not cases:
        sys.exit(f"no fixtures in {FIXTURES}: run make_mot_fixtures.py first")
    for case in cases:
        gt_path, dt_path = FIXTURES / f"{case}_gt.txt", FIXTURES / f"{case}_dt.txt"
        out = motmetrics_summary(load(gt_path, True), load(dt_path, False))
        hota, cross = trackeval_summary(rows_by_frame(gt_path, True), rows_by_frame(dt_path, False))
        out.update(hota)
        # motmetrics' and TrackEval's ID measures must agree, or one of them is being misused.
        for mine, theirs in (("idf1", "IDF1"), ("idtp", "IDTP"), ("idfp", "IDFP"), ("idfn", "IDFN")):
            a, b = out[mine], num(cross[theirs])
            if not (a == b or (isinstance(a, float) and isinstance(b, float) and abs(a - b) < 1e-12)):
                if not (a == "nan" and b == 0.0):
                    sys.exit(f"{case}: motmetrics {mine} {a} != TrackEval {theirs} {b}")
        out["_reference"] = (
            f"motmetrics {mm.__version__}, trackeval {getattr(trackeval, '__version__', '?')}, "
            f"numpy {np.__version__}, pandas {pd.__version__}; benches/track/reference.py"
        )
        path = FIXTURES / f"{case}_expected.json"
        path.write_text(dumps(out))
        print(f"{case}: MOTA {out['mota']} IDF1 {out['idf1']} HOTA {out['hota']} "
              f"IDSW {out['id_switches']} FP {out['num_false_positives']} FN {out['num_misses']}")


if __name__ == "__main__":
    main()
