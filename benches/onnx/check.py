"""ONNX exports checked by onnx.checker, ONNX Runtime and OpenVINO against our `forward`.

For each case: `export` writes the .onnx (timed, size reported), `forward` runs the same
checkpoint on the same input and writes decoded.npy, then the file goes through
`onnx.checker.check_model(full_check=True)`, ONNX Runtime (CPU) and OpenVINO (CPU, f32
inference precision), and each runtime's `decoded` output is compared with decoded.npy:
max abs difference and max |diff| / max(1, |ref|).

Run from the repository root (needs onnx, onnxruntime, openvino, numpy):

    "${PYTHON:-python3}" benches/onnx/check.py [--imgsz 640] [--out-dir runs/onnx-check]

Cases: ac-yolo-n from the released synthetic-orchard checkpoint, and yolov7 (no released
weights: a seeded random network with non-trivial BN statistics, saved as a checkpoint by
`export --config --save-weights` so `forward` runs the same network).
"""

import argparse
import json
import os
import subprocess
import sys
import time

import numpy as np


def sh(cmd):
    t = time.perf_counter()
    p = subprocess.run(cmd, capture_output=True, text=True)
    dt = time.perf_counter() - t
    if p.returncode != 0:
        sys.exit(f"{' '.join(cmd)} failed ({p.returncode}):\n{p.stderr}")
    return p.stdout.strip(), dt


def diffs(got, ref):
    """(max abs diff, max |diff| / max(1, |ref|), max abs diff of the score columns 4..)."""
    d = np.abs(got.astype(np.float64) - ref.astype(np.float64))
    return (
        float(d.max()),
        float((d / np.maximum(1.0, np.abs(ref))).max()),
        float(d[..., 4:].max()),
    )


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--imgsz", type=int, default=640)
    ap.add_argument("--out-dir", default="runs/onnx-check")
    ap.add_argument("--no-build", action="store_true", help="use the built binaries as they are")
    ap.add_argument("--cases", default="ac-yolo-n,yolov7")
    a = ap.parse_args()

    import onnx
    import onnxruntime as ort
    import openvino as ov

    if not a.no_build:
        sh(["cargo", "build", "--release", "-p", "citrus-model", "--bin", "export", "--bin", "forward"])
    exe = lambda name: os.path.join("target", "release", name)
    os.makedirs(a.out_dir, exist_ok=True)
    rng = np.random.default_rng(0)
    x = rng.random((1, 3, a.imgsz, a.imgsz), dtype=np.float32)
    x_path = os.path.join(a.out_dir, "x.npy")
    np.save(x_path, x)
    core = ov.Core()
    cases = {
        "ac-yolo-n": ["--weights", "checkpoints/ac-yolo-n-synth-orchard.safetensors"],
        "yolov7": ["--config", "configs/yolov7.toml", "--seed", "0"],
        "ca-yolov7-n": ["--config", "configs/ca-yolov7-n.toml", "--seed", "0"],
    }
    results = []
    print(f"versions: onnx {onnx.__version__}, onnxruntime {ort.__version__}, openvino {ov.__version__}")
    for name in a.cases.split(","):
        src = cases[name]
        d = os.path.join(a.out_dir, name)
        os.makedirs(d, exist_ok=True)
        model = os.path.join(d, f"{name}-{a.imgsz}.onnx")
        weights = src[1]
        if src[0] == "--config":
            weights = os.path.join(d, "random.safetensors")
            src = src + ["--save-weights", weights]
        msg, export_wall = sh([exe("export"), *src, "--imgsz", str(a.imgsz), "--out", model])
        # The export binary prints the export step's own time (without loading weights).
        export_s = float(msg.rsplit(", ", 1)[-1].rstrip(" s)"))
        size_mb = os.path.getsize(model) / 1e6
        _, forward_s = sh([exe("forward"), "--weights", weights, "--input", x_path, "--out-dir", d])
        ref = np.load(os.path.join(d, "decoded.npy"))

        onnx.checker.check_model(model, full_check=True)
        sess = ort.InferenceSession(model, providers=["CPUExecutionProvider"])
        t = time.perf_counter()
        got_ort = sess.run(["decoded"], {"images": x})[0]
        ort_s = time.perf_counter() - t
        compiled = core.compile_model(core.read_model(model), "CPU", {"INFERENCE_PRECISION_HINT": "f32"})
        t = time.perf_counter()
        got_ov = compiled([x])[compiled.output(0)]
        ov_s = time.perf_counter() - t
        assert got_ort.shape == ref.shape == got_ov.shape, (got_ort.shape, ref.shape, got_ov.shape)
        r = {
            "case": name,
            "imgsz": a.imgsz,
            "export_s": export_s,
            "export_wall_s": round(export_wall, 2),
            "size_mb": round(size_mb, 2),
            "shape": list(ref.shape),
            "max_abs_ref": float(np.abs(ref).max()),
            "ort": diffs(got_ort, ref),
            "openvino": diffs(got_ov, ref),
            "forward_s": round(forward_s, 2),
            "ort_run_s": round(ort_s, 3),
            "openvino_run_s": round(ov_s, 3),
        }
        results.append(r)
        print(
            f"{name} @ {a.imgsz}: export {export_s:.2f} s ({export_wall:.2f} s with loading), "
            f"{size_mb:.2f} MB, decoded {list(ref.shape)} (|ref| up to {r['max_abs_ref']:.1f}); "
            f"max abs diff ORT {r['ort'][0]:.3e} (rel {r['ort'][1]:.3e}, scores {r['ort'][2]:.3e}), "
            f"OpenVINO {r['openvino'][0]:.3e} (rel {r['openvino'][1]:.3e}, scores {r['openvino'][2]:.3e}); "
            f"checker ok"
        )
    # Dynamic batch: the first case exported with a symbolic batch, run at batch 2 in ORT.
    name = a.cases.split(",")[0]
    src = cases[name] if cases[name][0] == "--weights" else ["--weights", os.path.join(a.out_dir, name, "random.safetensors")]
    d = os.path.join(a.out_dir, name)
    dyn = os.path.join(d, f"{name}-{a.imgsz}-dynamic.onnx")
    sh([exe("export"), *src, "--imgsz", str(a.imgsz), "--out", dyn, "--dynamic-batch"])
    onnx.checker.check_model(dyn, full_check=True)
    x2 = np.concatenate([x, x[:, :, ::-1].copy()], axis=0)
    x2_path = os.path.join(a.out_dir, "x2.npy")
    np.save(x2_path, x2)
    d2 = os.path.join(d, "batch2")
    sh([exe("forward"), "--weights", src[1], "--input", x2_path, "--out-dir", d2])
    ref2 = np.load(os.path.join(d2, "decoded.npy"))
    got2 = ort.InferenceSession(dyn, providers=["CPUExecutionProvider"]).run(["decoded"], {"images": x2})[0]
    dyn_diff = diffs(got2, ref2)
    print(
        f"{name} dynamic batch, batch 2: ORT max abs diff {dyn_diff[0]:.3e} "
        f"(rel {dyn_diff[1]:.3e}, scores {dyn_diff[2]:.3e})"
    )
    results.append({"case": f"{name}-dynamic-batch2", "ort": dyn_diff})
    with open(os.path.join(a.out_dir, "results.json"), "w") as f:
        json.dump(results, f, indent=1)
    worst = max(max(r["ort"][1], r.get("openvino", (0, 0, 0))[1]) for r in results)
    print(f"worst relative difference {worst:.3e} ({'within' if worst < 1e-4 else 'OVER'} 1e-4)")
    sys.exit(0 if worst < 1e-4 else 1)


if __name__ == "__main__":
    main()
