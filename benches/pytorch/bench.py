"""PyTorch reference of the `bench` rows (crates/train/src/bin/bench): the same networks
(models.py), blocks, shapes, loss (loss.py) and optimizer, timed the same way (warm-up, then
repetitions within a time budget, median), each row in a child process with its peak RSS.
Inference rows run BN folded into the convs (ultralytics' `fuse()`), as ours do.

    python bench.py [--rows a,b] [--threads 2] [--json out.json] [--wait-policies default,PASSIVE]
        [--device cpu|cuda] [--autocast bf16]

Each row runs once per OpenMP wait policy (OMP_WAIT_POLICY unset, and PASSIVE) and reports
the faster median, with the policy that gave it (`omp_wait_policy`) and both medians.

`--device cuda` runs the rows on the GPU (eager; every timed run ends with a
`torch.cuda.synchronize()`, and rows report the CUDA allocator's peak memory); `--autocast bf16`
runs them under `torch.autocast(dtype=torch.bfloat16)`. Besides the listed rows, `infer/NAME`
and `train/NAME` take any configs/NAME.toml, as ours do.
"""

import argparse
import copy
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

import torch
import torch.nn.functional as F

sys.path.insert(0, str(Path(__file__).parent))
import models  # noqa: E402
from loss import YoloLoss  # noqa: E402

ROWS = [
    "gemm", "gemm/burn", "infer/ac-yolo-n", "infer/ac-yolo", "infer/ca-yolov7-n", "train/ac-yolo-n",
    "train/ca-yolov7-n", "train/ac-yolo",
    "block/conv-bn-act", "block/csp", "block/cbam", "block/ac-fusion", "block/upsample-concat",
    "op/batchnorm", "op/mish", "op/silu",
]
BLOCK_MODEL = "ac-yolo-n"
TARGETS_PER_IMAGE = 4
# Batch of train/ac-yolo (FULL_WIDTH_BATCH in rows.rs).
FULL_WIDTH_BATCH = 2
# The CPU-time sum spans at least this much wall time (extra runs of a fast row), at most
# MAX_CPU_RUNS runs: the same rule as ours (crates/train/src/bin/bench/measure.rs).
CPU_SPAN_S = 1.0
MAX_CPU_RUNS = 100_000


def synthetic_targets(batch):
    """The same boxes as `synthetic_targets` in rows.rs."""
    frac = lambda v: v - int(v // 1)
    out = []
    for i in range(batch * TARGETS_PER_IMAGE):
        size = 0.04 + 0.12 * frac(i * 0.569840291)
        out.append((i // TARGETS_PER_IMAGE, 0, 0.1 + 0.8 * frac(i * 0.6180339887),
                    0.1 + 0.8 * frac(i * 0.7548776662), size, size * 1.2))
    return out


def config(a, name):
    return models.Config(Path(a.configs) / f"{name}.toml")


def prepare(row, a):
    """Returns (closure, params, shape description)."""
    torch.manual_seed(0)
    kind, _, name = row.partition("/")
    if row in ("gemm", "gemm/burn"):
        n = a.gemm
        x, y = torch.rand(n, n) * 2 - 1, torch.rand(n, n) * 2 - 1
        return (lambda: torch.matmul(x, y)), None, f"{n}x{n} @ {n}x{n}"
    if kind == "infer":
        m = models.Detector(config(a, name)).eval()
        params = models.num_params(m)
        models.fuse(m)
        x = torch.rand(1, 3, a.imgsz, a.imgsz)

        def run():
            with torch.inference_mode():
                m(x)
        return run, params, str(list(x.shape))
    if kind == "train":
        cfg = config(a, name)
        m = models.Detector(cfg).train()
        loss = YoloLoss(cfg, a.train_imgsz)
        # build_optimizer: SGD, Nesterov momentum 0.937; weight decay (5e-4 scaled to the
        # nominal batch 64) on the conv kernels only, not on BN parameters, biases or implicits.
        decay = [p for p in m.parameters() if p.ndim == 4 and p.shape[0] > 1 or p.ndim == 4
                 and p.shape[1] > 1]
        ids = {id(p) for p in decay}
        plain = [p for p in m.parameters() if id(p) not in ids]
        batch = a.full_width_batch if name == "ac-yolo" else a.train_batch
        accumulate = max(round(64 / batch), 1)
        wd = 5e-4 * batch * accumulate / 64
        opt = torch.optim.SGD([{"params": plain}, {"params": decay, "weight_decay": wd}],
                              lr=0.01, momentum=0.937, nesterov=True)
        x = torch.rand(batch, 3, a.train_imgsz, a.train_imgsz)
        targets = synthetic_targets(batch)

        def run():
            opt.zero_grad(set_to_none=True)
            loss(m(x), targets).backward()
            opt.step()
        return run, models.num_params(m), str(list(x.shape))
    # Block and op rows: modules of the block model at the shapes they see inside it.
    cfg = config(a, BLOCK_MODEL)
    # Parameter counts and the BN of op/batchnorm from the model as built; the blocks timed
    # from its fused copy, as the inference rows run.
    plain = models.Detector(cfg).eval()
    m = models.fuse(copy.deepcopy(plain))
    bb, neck = m.net.backbone, m.net.neck
    pb, pn = plain.net.backbone, plain.net.neck
    l0 = cfg.levels[0]
    side = lambda l: a.imgsz >> l
    conv = bb.stages[l0 - 1].blocks[0].cv2
    conv_in = [1, conv.conv.in_channels, side(l0), side(l0)]
    conv_out = [1, conv.conv.out_channels, side(l0), side(l0)]
    lowest = [1, bb.stages[l0 - 1].fuse.conv.out_channels, side(l0), side(l0)]

    def timed(mod, *xs):
        def run():
            with torch.inference_mode():
                mod(*xs)
        return run
    if name == "conv-bn-act":
        return (timed(conv, torch.rand(conv_in)), models.num_params(pb.stages[l0 - 1].blocks[0].cv2),
                f"{conv_in} k{conv.conv.kernel_size[0]}")
    if name == "csp":
        st = bb.stages[l0]
        return timed(st, torch.rand(lowest)), models.num_params(pb.stages[l0]), \
            f"{lowest}, {len(st.blocks)} res units"
    if name == "cbam":
        return timed(neck.cbam, torch.rand(lowest)), models.num_params(pn.cbam), str(lowest)
    if name == "ac-fusion":
        l, w = cfg.levels[1], lambda l: models.Panet.width(cfg, l)
        shapes = [[1, w(l), side(l), side(l)], [1, w(l - 1), side(l - 1), side(l - 1)],
                  [1, w(l + 1), side(l + 1), side(l + 1)]]
        xs = [torch.rand(s) for s in shapes]
        return timed(neck.ac[1], *xs), models.num_params(pn.ac[1]), " + ".join(map(str, shapes))
    if name == "upsample-concat":
        c = models.Panet.width(cfg, l0)
        up, lat = [1, c, side(l0 + 1), side(l0 + 1)], [1, c, side(l0), side(l0)]
        u, x = torch.rand(up), torch.rand(lat)
        return timed(lambda: torch.cat([x, models.upsample2(u)], 1)), 0, f"up {up}, cat {lat}"
    x = torch.rand(conv_out)
    fn = {"batchnorm": pb.stages[l0 - 1].blocks[0].cv2.bn, "mish": F.mish, "silu": F.silu}[name]
    return timed(fn, x), 0, str(conv_out)


def peak_rss_mib():
    for line in open("/proc/self/status"):
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024.0
    return None


def on_device(run, a):
    """`run` under autocast where asked, and on a GPU waiting for the device to finish."""
    if a.autocast:
        inner = run

        def run():
            with torch.autocast(device_type=a.device, dtype=torch.bfloat16):
                inner()
    if a.device == "cuda":
        queued = run

        def run():
            queued()
            torch.cuda.synchronize()
    return run


def run_row(row, a):
    torch.set_num_threads(a.threads)
    torch.set_num_interop_threads(1)
    if a.device == "cuda":
        # Models, inputs and the loss's tensors are all made with the default device.
        torch.set_default_device("cuda")
    run, params, shape = prepare(row, a)
    run = on_device(run, a)
    last = float("inf")
    for _ in range(max(a.warmup, 1)):
        t = time.perf_counter()
        run()
        last = time.perf_counter() - t
    reps = min(max(int(a.budget / max(last, 1e-9)), max(a.min_reps, 1)), max(a.reps, 1))
    try:
        Path("/proc/self/clear_refs").write_text("5")
    except OSError:
        pass
    if a.device == "cuda":
        torch.cuda.reset_peak_memory_stats()
    # process_time is clock_gettime(CLOCK_PROCESS_CPUTIME_ID): nanoseconds, all threads.
    secs, cpu0, span = [], time.process_time(), time.perf_counter()
    for _ in range(reps):
        t = time.perf_counter()
        run()
        secs.append(time.perf_counter() - t)
    # Fast rows: the CPU time is summed over more runs, until they span CPU_SPAN_S (as ours).
    cpu_runs = reps
    while time.perf_counter() - span < CPU_SPAN_S and cpu_runs < MAX_CPU_RUNS:
        run()
        cpu_runs += 1
    cpu_ms = (time.process_time() - cpu0) * 1e3 / cpu_runs
    backend = f"torch {torch.__version__}"
    device_mib = {}
    if a.device == "cuda":
        backend += f" cuda {torch.cuda.get_device_name()}"
        device_mib = dict(device_reserved_mib=torch.cuda.max_memory_reserved() / 2**20,
                          device_peak_allocated_mib=torch.cuda.max_memory_allocated() / 2**20)
    if a.autocast:
        backend += f" autocast {a.autocast}"
    return dict(row=row, implementation="pytorch", backend=backend,
                threads=a.threads, shape=shape, median_ms=statistics.median(secs) * 1e3,
                min_ms=min(secs) * 1e3, reps=reps, cpu_ms=cpu_ms, cpu_runs=cpu_runs,
                peak_rss_mib=peak_rss_mib(), params=params, gflops=None, gflops_per_s=None,
                **device_mib)


def run_child(r, a, policy):
    """One row in a fresh process under OMP_WAIT_POLICY `policy` ("default": unset)."""
    env = dict(os.environ, OMP_NUM_THREADS=str(a.threads), MKL_NUM_THREADS=str(a.threads))
    env.pop("OMP_WAIT_POLICY", None)
    if policy != "default":
        env["OMP_WAIT_POLICY"] = policy
    args = [sys.executable, __file__, "--child", "--rows", r] + [
        x for k in ("threads", "configs", "imgsz", "train_imgsz", "train_batch",
                    "full_width_batch", "gemm", "warmup", "reps", "min_reps", "budget", "device",
                    "autocast")
        if getattr(a, k) is not None
        for x in (f"--{k.replace('_', '-')}", str(getattr(a, k)))]
    out = subprocess.run(args, env=env, capture_output=True, text=True)
    if out.returncode != 0:
        sys.exit(f"row {r} (OMP_WAIT_POLICY {policy}) failed:\n{out.stderr}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--rows", default=",".join(ROWS))
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--configs", default=str(Path(__file__).parents[2] / "configs"))
    p.add_argument("--imgsz", type=int, default=640)
    p.add_argument("--train-imgsz", type=int, default=320)
    p.add_argument("--train-batch", type=int, default=8)
    p.add_argument("--full-width-batch", type=int, default=FULL_WIDTH_BATCH,
                   help="batch of train/ac-yolo (16 on a GPU)")
    p.add_argument("--gemm", type=int, default=2048)
    p.add_argument("--warmup", type=int, default=2)
    p.add_argument("--reps", type=int, default=15)
    p.add_argument("--min-reps", type=int, default=3)
    p.add_argument("--budget", type=float, default=10.0)
    p.add_argument("--json")
    p.add_argument("--wait-policies",
                   help="OMP_WAIT_POLICY values to run each row under; the fastest is reported "
                        "(default: default,PASSIVE on the CPU, default alone on cuda)")
    # `--backend` is the name ours gives the same option.
    p.add_argument("--device", "--backend", choices=["cpu", "flex", "cuda"], default="cpu",
                   help="flex means cpu, so one set of arguments serves both benchmarks")
    p.add_argument("--autocast", choices=["bf16"],
                   help="run under torch.autocast(dtype=torch.bfloat16)")
    p.add_argument("--child", action="store_true")
    a = p.parse_args()
    if a.device == "flex":
        a.device = "cpu"
    if a.device == "cuda" and not torch.cuda.is_available():
        sys.exit(f"--device cuda: torch {torch.__version__} sees no CUDA device")
    if a.autocast and a.device != "cuda":
        sys.exit("--autocast bf16 is for --device cuda")
    if a.wait_policies is None:
        # The GPU does the work: the OpenMP policy only matters to the CPU rows.
        a.wait_policies = "default" if a.device == "cuda" else "default,PASSIVE"
    rows = [r for r in a.rows.split(",") if r]
    for r in rows:
        kind, _, name = r.partition("/")
        config_row = kind in ("infer", "train") and name and "/" not in name and "." not in name \
            and (Path(a.configs) / f"{name}.toml").is_file()
        if r not in ROWS and not config_row:
            sys.exit(f"unknown row {r!r} (rows: {', '.join(ROWS)}; or infer/NAME, train/NAME "
                     f"for a config {a.configs}/NAME.toml)")
    if a.child:
        print(json.dumps(run_row(rows[0], a)))
        return
    policies = [p for p in a.wait_policies.split(",") if p]
    if not policies:
        sys.exit("--wait-policies names no policy")
    for p in policies:
        if p not in ("default", "PASSIVE", "ACTIVE"):
            sys.exit(f"unknown OMP wait policy {p!r} (default, PASSIVE, ACTIVE)")
    results = []
    # OpenMP threads that spin at a barrier wait for a peer that another job has descheduled:
    # on a loaded machine PASSIVE won by up to 10x on small ops (mish 12 ms active vs 1.7 ms
    # passive), while on an idle machine spinning can win. Each row runs under every policy
    # and reports the fastest median, so PyTorch is measured at its best either way.
    for r in rows:
        tried = {p: run_child(r, a, p) for p in policies}
        best = min(tried, key=lambda p: tried[p]["median_ms"])
        res = dict(tried[best], omp_wait_policy=best,
                   median_ms_by_policy={p: t["median_ms"] for p, t in tried.items()})
        by = ", ".join(f"{p} {t['median_ms']:.2f}" for p, t in tried.items())
        print(f"{r:<24} {res['median_ms']:>10.2f} ms ({best}; {by})  params {res['params']}",
              file=sys.stderr)
        results.append(res)
    if a.json:
        Path(a.json).write_text(json.dumps({"implementation": "pytorch", "rows": results}, indent=1))


if __name__ == "__main__":
    main()
