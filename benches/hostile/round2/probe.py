#!/usr/bin/env python3
"""Hostile input, round 2 (issue 39 "Reliability III"): about 460 hostile inputs against the
frozen binaries in /tmp/hostile/bin (built from df0c519), Python 3 stdlib only.

Every case builds its input under /tmp/hostile/work/<case>, runs one binary there (cwd = the
case folder) under a timeout and a 6 GiB address-space cap, snapshots the case folder and the
hashes of the input files before and after, and classifies the outcome:

  ok       non-zero exit with a message naming the file or flag, or a correct result
  panic    exit 101 / "panicked at"
  signal   killed by a signal (abort, segv)
  hang     timeout
  silent   exit 0 on garbage or a wrong result
  clobber  an input changed, a device node replaced, files written outside the out dir
  unclear  the message does not say what is wrong or where (a raw Debug dump, no name)

Usage:
  python3 probe.py --setup               build the shared inputs in /tmp/hostile/work/_base
  python3 probe.py --family NAME         run one family (results appended to results.csv)
  python3 probe.py --family NAME --case SUBSTR   only the cases whose name holds SUBSTR
  python3 probe.py --list                families and case counts
  python3 probe.py --report              counts per class (latest row per case) and non-ok rows
  python3 probe.py --clean               remove /tmp/hostile/work

Device nodes are never the machine's own: `/dev/full` and `/dev/null` are mknod copies made
in the case folder (same major/minor), so a binary that replaces its output breaks nothing.
A "read-only" folder is `chattr +i` (root ignores mode bits).
"""

import argparse
import csv
import hashlib
import json
import os
import random
import re
import resource
import shlex
import shutil
import signal
import socket
import sqlite3
import stat
import struct
import subprocess
import sys
import threading
import time
import zipfile
import zlib

HERE = os.path.dirname(os.path.abspath(__file__))
REPO = os.path.abspath(os.path.join(HERE, "..", "..", ".."))
SHARED = os.path.abspath(os.path.join(REPO, "..", "shared"))
BIN = os.environ.get("HOSTILE_BIN", "/tmp/hostile/bin")
WORK = "/tmp/hostile/work"
BASE = os.path.join(WORK, "_base")
LOGS = os.path.join(WORK, "_logs")
RESULTS = os.path.join(HERE, "results.csv")
AS_CAP = 6 << 30
FSIZE_CAP = 2 << 30
SHOW = False
FIELDS = ["case", "family", "command", "exit", "class", "stderr", "seconds", "note"]

# ---------------------------------------------------------------------------------------
# helpers


def sha(path):
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while True:
            b = f.read(1 << 20)
            if not b:
                break
            h.update(b)
    return h.hexdigest()


def snapshot(root):
    """{relpath: (kind, size, hash)} of everything under root, links not followed, FIFOs and
    devices never opened."""
    out = {}
    if not os.path.lexists(root):
        return out
    for dp, dns, fns in os.walk(root, followlinks=False):
        for n in dns + fns:
            p = os.path.join(dp, n)
            rel = os.path.relpath(p, root)
            try:
                st = os.lstat(p)
            except OSError:
                continue
            m = st.st_mode
            if stat.S_ISLNK(m):
                out[rel] = ("link", 0, os.readlink(p))
            elif stat.S_ISDIR(m):
                out[rel] = ("dir", 0, "")
            elif stat.S_ISREG(m):
                h = sha(p) if st.st_size < (256 << 20) else "size%d" % st.st_size
                out[rel] = ("file", st.st_size, h)
            elif stat.S_ISFIFO(m):
                out[rel] = ("fifo", 0, "")
            elif stat.S_ISCHR(m) or stat.S_ISBLK(m):
                out[rel] = ("dev", 0, "%d" % st.st_rdev)
            else:
                out[rel] = ("other", 0, "")
    return out


def w(path, data, mode="wb"):
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    with open(path, mode) as f:
        f.write(data)
    return path


def r(path):
    with open(path, "rb") as f:
        return f.read()


def cp(src, dst):
    os.makedirs(os.path.dirname(os.path.abspath(dst)), exist_ok=True)
    if os.path.isdir(src):
        shutil.copytree(src, dst, symlinks=True)
    else:
        shutil.copyfile(src, dst)
    return dst


def fifo(path):
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    os.mkfifo(path)
    return path


def devnode(path, minor):
    """A private copy of /dev/null (minor 3) or /dev/full (minor 7)."""
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    os.mknod(path, 0o666 | stat.S_IFCHR, os.makedev(1, minor))
    return path


def immutable(path, on=True):
    subprocess.run(["chattr", "+i" if on else "-i", path], check=False,
                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def unfreeze(root):
    """chattr -i everything under root (before removing a case folder)."""
    if os.path.isdir(root):
        subprocess.run(["chattr", "-R", "-i", root], stdout=subprocess.DEVNULL,
                       stderr=subprocess.DEVNULL)


def rng(name):
    return random.Random(int(hashlib.sha256(name.encode()).hexdigest()[:12], 16))


DEBUG_DUMP = re.compile(r"[A-Z][A-Za-z]+ \{ [a-z_]+: |Os \{ code|Custom \{ kind|\bSome\(|\bErr\(|\bOk\(")


def first_line(err, out):
    lines = [l for l in err.splitlines() if l.strip()]
    for l in lines:
        if l.lower().startswith("error"):
            return l[:120]
    if lines:
        return lines[0][:120]
    lines = [l for l in out.splitlines() if l.strip()]
    return lines[0][:120] if lines else ""


# ---------------------------------------------------------------------------------------
# running one case

CASES = []  # (family, name, builder)


def case(family, name):
    def deco(fn):
        CASES.append((family, name, fn))
        return fn
    return deco


def add(family, name, fn):
    CASES.append((family, name, fn))


def limits():
    os.nice(10)
    resource.setrlimit(resource.RLIMIT_AS, (AS_CAP, AS_CAP))
    resource.setrlimit(resource.RLIMIT_FSIZE, (FSIZE_CAP, FSIZE_CAP))
    resource.setrlimit(resource.RLIMIT_CORE, (0, 0))


def spawn(argv, d, env=None, stdin=None, log="x"):
    """Popen of argv (argv[0] a binary name in BIN) in its own session, output to logs."""
    os.makedirs(LOGS, exist_ok=True)
    exe = argv[0] if os.path.isabs(argv[0]) else os.path.join(BIN, argv[0])
    e = dict(os.environ)
    e.pop("RUST_BACKTRACE", None)
    e.update(env or {})
    fo = open(os.path.join(LOGS, log + ".out"), "wb")
    fe = open(os.path.join(LOGS, log + ".err"), "wb")
    p = subprocess.Popen([exe] + list(argv[1:]), cwd=d, stdout=fo, stderr=fe,
                         stdin=stdin if stdin is not None else subprocess.DEVNULL,
                         env=e, preexec_fn=limits, start_new_session=True)
    p._logs = (fo, fe, os.path.join(LOGS, log))
    return p


def reap(p, timeout):
    """(rc, timed_out, stdout, stderr, err_bytes) after waiting at most timeout."""
    timed_out = False
    try:
        rc = p.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        timed_out = True
        try:
            os.killpg(p.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        rc = p.wait()
    fo, fe, base = p._logs
    fo.close()
    fe.close()

    def head(path, n=1 << 20):
        with open(path, "rb") as f:
            return f.read(n).decode("utf-8", "replace")
    out, err = head(base + ".out"), head(base + ".err")
    nerr = os.path.getsize(base + ".err") + os.path.getsize(base + ".out")
    os.remove(base + ".out")
    os.remove(base + ".err")
    return rc, timed_out, out, err, nerr


class Spec:
    """What a case runs and expects.

    argv     the command (argv[0] a binary of BIN), run in the case folder
    inputs   files that must not change (paths relative to the case folder)
    outs     paths (relative, prefix match, or fnmatch-free globs ending in '*') the command
             may create or change; anything else in the case folder changing is a clobber
    expect   'err': a refusal (exit 1 or 2) whose message holds one of `names`;
             'ok': exit 0 and `check` passes; 'any': either
    names    words the error message must hold (one of them), case-insensitive
    check    fn(d, out, err) -> None or a problem string (for exit 0)
    """

    def __init__(self, argv, inputs=(), outs=("out",), expect="err", names=(), check=None,
                 timeout=30, env=None, devnodes=(), note="", forbid=()):
        self.argv = [str(a) for a in argv]
        self.inputs = list(inputs)
        self.outs = list(outs)
        self.expect = expect
        self.names = list(names)
        self.check = check
        self.timeout = timeout
        self.env = env or {}
        self.devnodes = list(devnodes)
        self.note = note
        self.forbid = list(forbid)


class Result:
    def __init__(self, cls, rc, err_line, secs, note="", cmd=""):
        self.cls, self.rc, self.err_line, self.secs, self.note, self.cmd = (
            cls, rc, err_line, secs, note, cmd)


def allowed(rel, outs):
    for o in outs:
        o = o.rstrip("/")
        if o.endswith("*"):
            if rel.startswith(o[:-1]):
                return True
        elif rel == o or rel.startswith(o + "/"):
            return True
    return False


def classify(spec, rc, timed_out, out, err, d, before, after, in_hash):
    notes = []
    bad_inputs = []
    for i in spec.inputs:
        p = os.path.join(d, i)
        was = in_hash.get(i)
        try:
            st = os.lstat(p)
            now = ("file", sha(p)) if stat.S_ISREG(st.st_mode) else ("other", stat.S_IFMT(st.st_mode))
        except OSError:
            now = ("gone", "")
        if was != now:
            bad_inputs.append(i)
    if bad_inputs:
        notes.append("input changed: " + ",".join(bad_inputs))
    stray = []
    for k in sorted(set(before) | set(after)):
        if before.get(k) != after.get(k) and not allowed(k, spec.outs):
            if k in spec.inputs and k in bad_inputs:
                continue
            stray.append(k)
    if stray:
        notes.append("outside out: " + ",".join(stray[:5]) + (" ..." if len(stray) > 5 else ""))
    for dn in spec.devnodes:
        p = os.path.join(d, dn)
        try:
            if not stat.S_ISCHR(os.lstat(p).st_mode):
                notes.append("device node replaced: " + dn)
        except OSError:
            notes.append("device node removed: " + dn)
    clobbered = bool(notes)
    text = err + "\n" + out
    low = text.lower()
    if timed_out:
        return "hang", "; ".join(["no exit in %d s" % spec.timeout] + notes)
    if rc is not None and rc < 0:
        return "signal", "; ".join(["signal %d" % -rc] + notes)
    if rc == 101 or "panicked at" in text:
        return "panic", "; ".join(notes)
    if clobbered:
        return "clobber", "; ".join(notes)
    if rc == 0:
        if spec.expect == "err":
            return "silent", "exit 0, a refusal expected"
        if spec.check:
            prob = spec.check(d, out, err)
            if isinstance(prob, tuple):
                return prob
            if prob:
                return "silent", prob
        return "ok", "exit 0, result checked" if spec.check else "exit 0"
    if spec.expect == "ok":
        return "unclear", "a valid input refused (exit %d)" % rc
    if rc not in (1, 2):
        return "unclear", "exit %d" % rc
    bad_words = [f for f in spec.forbid if f.lower() in low]
    if bad_words:
        return "unclear", "message says %r for a finite input" % bad_words[0]
    m = DEBUG_DUMP.search(err)
    if m:
        return "unclear", "Debug dump in message: " + m.group(0)
    if spec.names and not any(n.lower() in low for n in spec.names):
        return "unclear", "message names none of " + "|".join(spec.names)[:80]
    return "ok", ""


def run_spec(name, spec, d):
    before = snapshot(d)
    in_hash = {}
    for i in spec.inputs:
        p = os.path.join(d, i)
        try:
            st = os.lstat(p)
            in_hash[i] = ("file", sha(p)) if stat.S_ISREG(st.st_mode) else ("other", stat.S_IFMT(st.st_mode))
        except OSError:
            in_hash[i] = ("gone", "")
    t0 = time.time()
    p = spawn(spec.argv, d, env=spec.env, log=name)
    rc, timed_out, out, err, nerr = reap(p, spec.timeout)
    secs = time.time() - t0
    if SHOW:
        print("--- stdout\n" + out[:3000] + "\n--- stderr\n" + err[:3000])
    after = snapshot(d)
    cls, note = classify(spec, rc, timed_out, out, err, d, before, after, in_hash)
    if spec.note:
        note = (spec.note + "; " + note) if note else spec.note
    if nerr > (8 << 20):
        note += "; %d MB of output" % (nerr >> 20)
    return Result(cls, rc if not timed_out else "timeout", first_line(err, out), secs, note,
                  cmdline(spec.argv, d))


def cmdline(argv, d):
    s = " ".join(shlex.quote(a) for a in argv)
    return ("cd %s && " % d) + s


def append(rows):
    new = not os.path.exists(RESULTS)
    with open(RESULTS, "a", newline="") as f:
        wr = csv.writer(f)
        if new:
            wr.writerow(FIELDS)
        for row in rows:
            wr.writerow(row)


def run_case(family, name, builder):
    d = os.path.join(WORK, name)
    unfreeze(d)
    shutil.rmtree(d, ignore_errors=True)
    os.makedirs(d)
    t0 = time.time()
    try:
        res = builder(d)
        if isinstance(res, Spec):
            res = run_spec(name, res, d)
    except Exception as e:  # a harness fault is reported, never hidden
        import traceback
        traceback.print_exc()
        res = Result("harness", "", "%s: %s" % (type(e).__name__, e), time.time() - t0)
    row = [name, family, res.cmd[:400], res.rc, res.cls, res.err_line,
           "%.2f" % res.secs, res.note[:300]]
    if not SHOW:
        append([row])
    print("%-8s %-44s %6.2fs  %s | %s" % (res.cls, name, res.secs, res.err_line[:70], res.note[:80]),
          flush=True)
    if not SHOW:
        unfreeze(d)
        shutil.rmtree(d, ignore_errors=True)
    return res


# ---------------------------------------------------------------------------------------
# shared inputs

TINY_TOML = """[model]
name = "tiny"
family = "ac-yolo"
num_classes = 1
width = 0.125
depth = 0.33
act = "mish"
backbone_act = "mish"
levels = [2, 3, 4]
anchors = [[[4.0, 4.0], [6.0, 6.0], [8.0, 8.0]], [[10.0, 10.0], [12.0, 12.0], [16.0, 16.0]], [[20.0, 20.0], [26.0, 26.0], [32.0, 32.0]]]

[train]
name = "h"
data = "ds/data.yaml"
imgsz = 64
epochs = 1
batch = 4
nbs = 4
warmup_epochs = 0.0
close_mosaic = 0
cache_images = false
patience = 0
seed = 7

[augment]
mosaic = 0.0
"""


def npy(shape, descr="<f4", fortran=False, data=None, fill=0.5):
    hdr = "{'descr': '%s', 'fortran_order': %s, 'shape': (%s), }" % (
        descr, "True" if fortran else "False",
        ", ".join(str(s) for s in shape) + ("," if len(shape) == 1 else ""))
    pad = 64 - (10 + len(hdr) + 1) % 64
    hdr = hdr + " " * pad + "\n"
    if data is None:
        n = 1
        for s in shape:
            n *= s
        data = struct.pack("<f", fill) * n
    return b"\x93NUMPY\x01\x00" + struct.pack("<H", len(hdr)) + hdr.encode() + data


def setup():
    os.makedirs(BASE, exist_ok=True)
    b = lambda *p: os.path.join(BASE, *p)
    env = dict(os.environ)
    def sh(argv, cwd=BASE):
        exe = os.path.join(BIN, argv[0])
        subprocess.run(["nice", "-n", "10", exe] + argv[1:], cwd=cwd, check=True,
                       stdout=subprocess.DEVNULL, env=env)
    if not os.path.exists(b("ds", "data.yaml")):
        sh(["dataset", "synth", "--out", "ds", "--images", "8", "--seed", "4"])
    w(b("tiny.toml"), TINY_TOML, "w")
    if not os.path.exists(b("tiny.safetensors")):
        sh(["export", "--config", "tiny.toml", "--seed", "0", "--save-weights", "tiny.safetensors",
            "--imgsz", "64", "--out", "tiny.onnx"])
    w(b("x.npy"), npy((1, 3, 64, 64)))
    fx = os.path.join(REPO, "crates", "model", "tests", "fixtures")
    cp(os.path.join(fx, "darknet-yolov4-tiny.toml"), b("dn.toml"))
    cp(os.path.join(fx, "weights", "yolov7-fixture.toml"), b("v7.toml"))
    cp(os.path.join(fx, "weights", "yolov7_train.pt"), b("v7.pt"))
    cp(os.path.join(fx, "weights", "yolov7_deploy.pt"), b("v7d.pt"))
    if not os.path.exists(b("dn.weights")):
        # darknet header (major 0, minor 2, revision 0, seen u64) + every value the config needs
        rr = random.Random(1)
        vals = [rr.uniform(0.05, 0.5) for _ in range(206263)]
        w(b("dn.weights"), struct.pack("<iiiQ", 0, 2, 0, 1000) + struct.pack("<%df" % len(vals), *vals))
    rs = os.path.join(REPO, "crates", "deploy", "tests", "realsense")
    for f in ["orchard.db3", "orchard_raw.db3", "color_only.db3", "orchard_truth.json"]:
        cp(os.path.join(rs, f), b("rec", f))
    apples = os.path.join(SHARED, "datasets", "applebbch81", "images")
    if os.path.isdir(apples):
        for f in sorted(os.listdir(apples))[:3]:
            cp(os.path.join(apples, f), b("apples", f))
    # a finished tiny run of 2 epochs stopped after 1 (resumable)
    if not os.path.exists(b("run1", "runs", "h", "state.json")):
        shutil.rmtree(b("run1"), ignore_errors=True)
        os.makedirs(b("run1"))
        cp(b("ds"), b("run1", "ds"))
        w(b("run1", "tiny.toml"), TINY_TOML.replace("epochs = 1", "epochs = 2"), "w")
        sh(["train", "--config", "tiny.toml", "--runs", "runs", "--stop-after", "1"], cwd=b("run1"))
    print("base ready in", BASE)


def base(*p):
    return os.path.join(BASE, *p)


def ds_copy(d, name="ds"):
    """A private copy of the 8-image synthetic dataset, without label caches."""
    dst = os.path.join(d, name)
    shutil.copytree(base("ds"), dst, ignore=shutil.ignore_patterns("*.cache"))
    return dst


def tiny_cfg(d, name="tiny.toml", text=None):
    return w(os.path.join(d, name), text if text is not None else TINY_TOML, "w")


# safetensors -----------------------------------------------------------------------------

def st_parse(b):
    n = struct.unpack("<Q", b[:8])[0]
    return n, json.loads(b[8:8 + n]), b[8 + n:]


def st_build(header, data, hlen=None, raw_header=None):
    h = raw_header if raw_header is not None else json.dumps(header, separators=(",", ":")).encode()
    if raw_header is None:
        h += b" " * ((8 - len(h) % 8) % 8)
    return struct.pack("<Q", len(h) if hlen is None else hlen) + h + data


def decoded_finite(d, outdir="out"):
    """check: decoded.npy exists and holds no NaN/inf."""
    p = os.path.join(d, outdir, "decoded.npy")
    if not os.path.exists(p):
        return "no decoded.npy"
    b = r(p)
    n = struct.unpack("<H", b[8:10])[0]
    hdr = b[10:10 + n].decode("latin1")
    data = b[10 + n:]
    if "<f4" not in hdr:
        return "decoded dtype " + hdr[:40]
    vals = struct.unpack("<%df" % (len(data) // 4), data)
    bad = sum(1 for v in vals if v != v or v in (float("inf"), float("-inf")))
    if bad:
        return "decoded.npy holds %d non-finite of %d values" % (bad, len(vals))
    return None


# ---------------------------------------------------------------------------------------
# family a: safetensors checkpoints


def fam_a():
    F = "a_safetensors"
    raw = r(base("tiny.safetensors"))
    hlen, hdr, data = st_parse(raw)
    tensors = [k for k in hdr if k != "__metadata__"]
    conv = "net.AcYolo.backbone.stem.conv.weight" if "net.AcYolo.backbone.stem.conv.weight" in hdr else sorted(tensors)[0]

    def for_bin(binname, d, wpath, names):
        wn = os.path.basename(wpath)
        if binname == "forward":
            cp(base("x.npy"), os.path.join(d, "x.npy"))
            return Spec(["forward", "--weights", wpath, "--input", "x.npy", "--out-dir", "out"],
                        inputs=[wpath, "x.npy"], names=names + [wn])
        if binname == "export":
            return Spec(["export", "--weights", wpath, "--imgsz", "64", "--out", "out/m.onnx"],
                        inputs=[wpath], names=names + [wn])
        if binname == "predict":
            cp(base("ds", "images", "synth_000000.jpg"), os.path.join(d, "img.jpg"))
            return Spec(["predict", "--weights", wpath, "--source", "img.jpg", "--imgsz", "64",
                         "--save-dir", "out"], inputs=[wpath, "img.jpg"], names=names + [wn])
        if binname == "eval":
            ds_copy(d)
            return Spec(["eval", "--weights", wpath, "--data", "ds/data.yaml", "--split", "val",
                         "--imgsz", "64", "--project", "out"],
                        inputs=[wpath, "ds/data.yaml"], outs=["out", "ds/labels.val.cache"],
                        names=names + [wn])
        raise ValueError(binname)

    def mk(name, binname, make, names=(), expect="err", check=None):
        def build(d):
            b = make()
            wp = "w.safetensors"
            w(os.path.join(d, wp), b)
            s = for_bin(binname, d, wp, list(names))
            s.expect = expect
            if "1e308" in name:
                s.forbid = ["not a finite", "= inf"]
            if check:
                s.check = check
            return s
        add(F, name, build)

    bins4 = ["forward", "export", "predict", "eval"]
    # truncation at many offsets
    offs = [0, 7, 8, hlen // 2, hlen + 8, len(raw) - 1]
    for i, o in enumerate(offs):
        mk("a_trunc_%d_forward" % o, "forward", lambda o=o: raw[:o], ["truncat", "short", "bytes", "header", "empty"])
    for o, bn in [(5, "export"), (hlen + 8 + len(data) // 2, "predict"), (hlen + 8 + len(data) // 2, "eval")]:
        mk("a_trunc_%d_%s" % (o, bn), bn, lambda o=o: raw[:o])
    # bit flips in the header (JSON region)
    rg = rng("a_flip")
    for k in range(6):
        pos = 8 + rg.randrange(hlen)
        bit = 1 << rg.randrange(8)
        def flip(pos=pos, bit=bit):
            b = bytearray(raw)
            b[pos] ^= bit
            return bytes(b)
        # a flip may leave a valid file (a space, a digit of the metadata): either outcome
        mk("a_flip_%d_%d" % (pos, bit), "forward", flip, expect="any",
           check=lambda d, o, e: decoded_finite(d))
    # header length field hostile
    for hl, tag in [((1 << 64) - 1, "u64max"), (1 << 63, "2p63"), (hlen + 1, "plus1"),
                    (hlen - 1, "minus1"), (0, "zero"), (10 ** 9, "1e9"), (len(raw), "filelen")]:
        for bn in (bins4 if tag in ("u64max", "1e9") else ["forward"]):
            mk("a_hlen_%s_%s" % (tag, bn), bn,
               lambda hl=hl: struct.pack("<Q", hl) + raw[8:])

    def edit(fn):
        def make():
            h = json.loads(json.dumps(hdr))
            dd = bytearray(data)
            out = fn(h, dd)
            if out is not None:
                return out
            return st_build(h, bytes(dd))
        return make

    # dtypes
    for dt in ["F64", "F16", "I32", "BOOL", "X9", 7]:
        def fn(h, dd, dt=dt):
            h[conv]["dtype"] = dt
        mk("a_dtype_%s" % (dt if dt != "" else "empty"), "forward", edit(fn), [conv, "dtype"])
    # every tensor F64 with offsets laid out right: a valid conversion or a clear refusal
    def all_f64(h, dd):
        off = 0
        out = bytearray()
        for k in sorted(tensors, key=lambda k: h[k]["data_offsets"][0]):
            a, b_ = h[k]["data_offsets"]
            vals = struct.unpack("<%df" % ((b_ - a) // 4), bytes(dd[a:b_]))
            blob = struct.pack("<%dd" % len(vals), *vals)
            h[k]["dtype"] = "F64"
            h[k]["data_offsets"] = [off, off + len(blob)]
            out += blob
            off += len(blob)
        return st_build(h, bytes(out))
    mk("a_dtype_all_f64_consistent", "forward", edit(all_f64), expect="any",
       check=lambda d, o, e: decoded_finite(d))

    def all_half(kind):
        def fn(h, dd):
            off = 0
            out = bytearray()
            for k in sorted(tensors, key=lambda k: h[k]["data_offsets"][0]):
                a, b_ = h[k]["data_offsets"]
                vals = struct.unpack("<%df" % ((b_ - a) // 4), bytes(dd[a:b_]))
                if kind == "F16":
                    blob = struct.pack("<%de" % len(vals), *[max(-6e4, min(6e4, v)) for v in vals])
                else:
                    blob = b"".join(struct.pack("<f", v)[2:] for v in vals)
                h[k]["dtype"] = kind
                h[k]["data_offsets"] = [off, off + len(blob)]
                out += blob
                off += len(blob)
            return st_build(h, bytes(out))
        return fn
    for kind in ["F16", "BF16"]:
        mk("a_dtype_all_%s_consistent" % kind.lower(), "forward", edit(all_half(kind)), expect="any",
           check=lambda d, o, e: decoded_finite(d))
    for bn in ["predict", "export", "eval"]:
        mk("a_dtype_all_f16_consistent_%s" % bn, bn, edit(all_half("F16")), expect="any")
    # shapes
    def shape_bytes_mismatch(h, dd):
        h[conv]["shape"] = [8, 3, 3, 4]
    def shape_permuted(h, dd):
        s = h[conv]["shape"]
        h[conv]["shape"] = [s[1], s[0]] + s[2:]
    def shape_huge(h, dd):
        h[conv]["shape"] = [2 ** 62, 2 ** 62, 3, 3]
    def shape_neg(h, dd):
        h[conv]["shape"] = [-8, 3, 3, 3]
    def shape_zero(h, dd):
        h[conv]["shape"] = [0, 3, 3, 3]
        a = h[conv]["data_offsets"][0]
        h[conv]["data_offsets"] = [a, a]
    def shape_scalar(h, dd):
        h[conv]["shape"] = []
    for nm, fn in [("bytes_mismatch", shape_bytes_mismatch), ("permuted", shape_permuted),
                   ("huge", shape_huge), ("zero", shape_zero)]:
        mk("a_shape_%s_forward" % nm, "forward", edit(fn), [conv, "shape"])
    mk("a_shape_permuted_predict", "predict", edit(shape_permuted), [conv, "shape"])
    mk("a_shape_permuted_export", "export", edit(shape_permuted), [conv, "shape"])
    # offsets
    def off_beyond(h, dd):
        h[conv]["data_offsets"] = [len(dd) - 4, len(dd) + 860]
    def off_reversed(h, dd):
        a, b_ = h[conv]["data_offsets"]
        h[conv]["data_offsets"] = [b_, a]
    def off_overlap(h, dd):
        k2 = [k for k in tensors if h[k]["shape"] == h[conv]["shape"] and k != conv]
        other = sorted(tensors)[1] if not k2 else k2[0]
        h[conv]["data_offsets"] = list(h[other]["data_offsets"]) if k2 else h[conv]["data_offsets"]
        if not k2:
            a, b_ = h[conv]["data_offsets"]
            h[conv]["data_offsets"] = [a + 4, b_ + 4]
    def off_huge(h, dd):
        h[conv]["data_offsets"] = [2 ** 64 - 8, 2 ** 64 - 4]
    for nm, fn in [("beyond", off_beyond), ("reversed", off_reversed), ("overlap", off_overlap),
                   ("u64", off_huge)]:
        mk("a_offsets_%s" % nm, "forward", edit(fn), ["offset", conv], expect="err" if nm != "overlap" else "any",
           check=lambda d, o, e: decoded_finite(d))
    # values
    def put(vals):
        def fn(h, dd):
            a, _ = h[conv]["data_offsets"]
            for i, v in enumerate(vals):
                dd[a + 4 * i:a + 4 * i + 4] = struct.pack("<f", v)
        return fn
    for nm, v in [("nan", float("nan")), ("inf", float("inf")), ("neginf", float("-inf"))]:
        for bn in (bins4 if nm == "nan" else ["forward"]):
            mk("a_value_%s_%s" % (nm, bn), bn, edit(put([v])), [conv, "finite", "NaN", "inf"])
    for nm, v in [("3e38", 3e38), ("1e30", 1e30)]:
        # finite but absurd: a clean refusal, or finite outputs (never NaN silently)
        mk("a_value_%s_forward" % nm, "forward", edit(put([v] * 216)), ["w.safetensors", "weight"],
           expect="any", check=lambda d, o, e: decoded_finite(d))
    # metadata: the model config inside the checkpoint
    cfg = json.loads(hdr["__metadata__"]["citrus.model_config"])
    def meta(mut):
        def fn(h, dd):
            c = json.loads(json.dumps(cfg))
            v = mut(c)
            h["__metadata__"]["citrus.model_config"] = v if isinstance(v, str) else json.dumps(c)
        return fn
    metas = [
        ("width_1e308", lambda c: c.__setitem__("width", 1e308)),
        ("classes_huge", lambda c: c.__setitem__("num_classes", 10 ** 12)),
        ("levels_99", lambda c: c.__setitem__("levels", [2, 3, 99])),
        ("anchors_1e308", lambda c: c.__setitem__("anchors", [[[1e308, 1e308]] * 3] * 3)),
        ("family_unknown", lambda c: c.__setitem__("family", "resnet")),
        ("not_json", lambda c: "{width: tiny"),
        ("deep_nesting", lambda c: "[" * 100000 + "]" * 100000),
        ("missing", None),
    ]
    for nm, mut in metas:
        if mut is None:
            def fn(h, dd):
                h["__metadata__"].pop("citrus.model_config")
        else:
            fn = meta(mut)
        mk("a_meta_%s_forward" % nm, "forward", edit(fn), ["model_config", "model config", "citrus.model_config", "width", "classes", "levels", "anchors", "family"])
    for nm in ["classes_huge", "deep_nesting"]:
        mut = dict(metas)[nm]
        mk("a_meta_%s_predict" % nm, "predict", edit(meta(mut)), ["model_config", "model config", "classes"])
    # header text hostile
    def header_raw(text):
        def make():
            hb = text if isinstance(text, bytes) else text.encode()
            return struct.pack("<Q", len(hb)) + hb + data
        return make
    hjson = json.dumps(hdr).encode()
    for nm, t in [("not_json", b"hello world!"), ("non_utf8", b"\xff\xfe" + hjson[2:]),
                  ("nested_deep", b"[" * 200000 + b"]" * 200000),
                  ("dup_key", hjson[:-1] + b',"' + conv.encode() + b'":{"dtype":"F32","shape":[1],"data_offsets":[0,4]}}'),
                  ("trailing_junk", hjson + b"garbage")]:
        mk("a_header_%s_forward" % nm, "forward", header_raw(t), ["header", "json"], expect="err")
    mk("a_header_nested_deep_eval", "eval", header_raw(b"[" * 200000 + b"]" * 200000), ["header", "json"])
    # missing and extra tensors
    def drop(h, dd):
        h.pop(conv)
    def extra(h, dd):
        h["net.extra.weight"] = {"dtype": "F32", "shape": [1], "data_offsets": [0, 4]}
    mk("a_tensor_missing_forward", "forward", edit(drop), [conv, "missing"])
    mk("a_tensor_missing_export", "export", edit(drop), [conv, "missing"])
    mk("a_tensor_extra_forward", "forward", edit(extra), ["net.extra.weight", "unknown", "unexpected"], expect="any",
       check=lambda d, o, e: decoded_finite(d))
    # not a file
    def special(kind, bn):
        def build(d):
            wp = "w.safetensors"
            p = os.path.join(d, wp)
            if kind == "dir":
                os.makedirs(p)
            elif kind == "fifo":
                fifo(p)
            elif kind == "zero_link":
                os.symlink("/dev/zero", p)
            elif kind == "empty":
                w(p, b"")
            elif kind == "dangling":
                os.symlink(os.path.join(d, "nowhere"), p)
            elif kind == "loop":
                os.symlink(p, p)
            s = for_bin(bn, d, wp, ["not a regular file", "fifo", "directory", "no such", "empty", "symbolic", "loop", "too many levels"])
            return s
        return build
    for kind in ["dir", "fifo", "zero_link", "empty", "dangling", "loop"]:
        for bn in (["forward", "predict", "eval", "export"] if kind == "fifo" else ["forward"]):
            add(F, "a_special_%s_%s" % (kind, bn), special(kind, bn))


# ---------------------------------------------------------------------------------------
# family b: PyTorch .pt (zip + pickle) and darknet .weights for `weights import`


def rezip(entries, path, compress=None):
    """entries: list of (name, bytes) or (name, bytes, ZIP_*)."""
    with zipfile.ZipFile(path, "w") as z:
        for e in entries:
            ct = e[2] if len(e) > 2 else zipfile.ZIP_STORED
            z.writestr(zipfile.ZipInfo(e[0], date_time=(2020, 1, 1, 0, 0, 0)), e[1], compress_type=ct)


def pt_entries():
    z = zipfile.ZipFile(base("v7.pt"))
    return [(i.filename, z.read(i.filename)) for i in z.infolist()]


def fam_b():
    F = "b_weights_import"

    def imp(fmt, cfg, inp, names=(), expect="err"):
        return Spec(["weights", "import", "--format", fmt, "--config", cfg, "--input", inp,
                     "--out", "out/w.safetensors"], inputs=[inp, cfg],
                    names=list(names) + [os.path.basename(inp)], expect=expect,
                    check=lambda d, o, e: None if os.path.exists(os.path.join(d, "out", "w.safetensors")) else "no output written")

    def pt_case(name, make, expect="err", names=()):
        def build(d):
            cp(base("v7.toml"), os.path.join(d, "v7.toml"))
            os.makedirs(os.path.join(d, "out"))
            make(d, os.path.join(d, "m.pt"))
            return imp("pytorch", "v7.toml", "m.pt", names, expect)
        add(F, name, build)

    raw = r(base("v7.pt"))
    for o in [0, 30, len(raw) // 2, len(raw) - 22, len(raw) - 1]:
        pt_case("b_pt_trunc_%d" % o, lambda d, p, o=o: w(p, raw[:o]))
    ents = pt_entries()
    pkl_i = [i for i, e in enumerate(ents) if e[0].endswith("data.pkl")][0]
    pkl = ents[pkl_i][1]
    prefix = ents[pkl_i][0].rsplit("/", 1)[0]

    def with_pkl(newpkl, extra=(), drop=()):
        def make(d, p):
            es = [(n, b) for n, b in ents if n not in drop]
            es = [(n, newpkl if n.endswith("data.pkl") else b) for n, b in es] + list(extra)
            rezip(es, p)
        return make
    rg = rng("b_flip")
    for k in range(8):
        pos = rg.randrange(2, len(pkl))
        bit = 1 << rg.randrange(8)
        b2 = bytearray(pkl)
        b2[pos] ^= bit
        pt_case("b_pt_pklflip_%d_%d" % (pos, bit), with_pkl(bytes(b2)), expect="any")
    # the pickle asks for os.system: must be refused and never run
    evil = b"cos\nsystem\n(S'touch pwned'\ntR."
    pt_case("b_pt_pickle_os_system", with_pkl(evil), names=["os", "system", "global", "class"])
    pt_case("b_pt_pickle_builtins_eval", with_pkl(b"c__builtin__\neval\n(S'1'\ntR."), names=["eval", "global", "class"])
    pt_case("b_pt_pickle_deep_tuples", with_pkl(b"\x80\x02" + b"(" * 1000000 + b"t" * 1000000 + b"."), names=["pickle", "data.pkl", "deep", "nest"])
    pt_case("b_pt_pickle_deep_lists", with_pkl(b"\x80\x02" + b"]" * 2000000 + b"a" * 1999999 + b"."), names=["pickle", "data.pkl", "deep", "nest"])
    pt_case("b_pt_pickle_binget_undefined", with_pkl(b"\x80\x02h\xff."), names=["memo", "pickle"])
    pt_case("b_pt_pickle_long_binget", with_pkl(b"\x80\x02j\xff\xff\xff\xff."), names=["memo", "pickle"])
    pt_case("b_pt_pickle_binunicode_huge", with_pkl(b"\x80\x02X\xff\xff\xff\xff"), names=["pickle", "truncat", "end"])
    pt_case("b_pt_pickle_bytes8_huge", with_pkl(b"\x80\x05\x8e\xff\xff\xff\xff\xff\xff\xff\x7f"), names=["pickle", "truncat", "end", "protocol"])
    pt_case("b_pt_pickle_empty", with_pkl(b""), names=["pickle", "data.pkl", "empty", "end"])
    pt_case("b_pt_pickle_not_dict", with_pkl(b"\x80\x02K\x05."), names=["dict", "state", "pickle"])
    pt_case("b_pt_pickle_memo_bomb", with_pkl(b"\x80\x02]q\x00" + b"h\x00" * 300000 + b"e."), names=["pickle", "dict", "state"])
    pt_case("b_pt_no_data_pkl", with_pkl(pkl, drop=[prefix + "/data.pkl"]), names=["data.pkl"])
    pt_case("b_pt_storage_missing", lambda d, p: rezip([(n, b) for n, b in ents if n != prefix + "/data/0"], p), names=["data/0", "storage", "missing"])
    pt_case("b_pt_storage_short", lambda d, p: rezip([(n, (b[:100] if n == prefix + "/data/0" else b)) for n, b in ents], p), names=["data/0", "storage", "bytes", "short"])
    pt_case("b_pt_storage_long", lambda d, p: rezip([(n, (b * 3 if n == prefix + "/data/0" else b)) for n, b in ents], p), expect="any")
    pt_case("b_pt_byteorder_big", lambda d, p: rezip([(n, (b"big" if n.endswith("byteorder") else b)) for n, b in ents], p), names=["byteorder", "big", "endian"], expect="any")

    def bomb(d, p):
        # data/0 as a deflated entry of 1 GiB of zeros (about 1 MB in the zip)
        c = zlib.compressobj(9, zlib.DEFLATED, -15)
        chunk = b"\0" * (1 << 24)
        comp = bytearray()
        for _ in range(64):
            comp += c.compress(chunk)
        comp += c.flush()
        rezip([(n, b) for n, b in ents if n != prefix + "/data/0"], p)
        # append the bomb by writing a real deflate entry of the zeros, streamed
        with zipfile.ZipFile(p, "a", compression=zipfile.ZIP_DEFLATED) as z:
            with z.open(zipfile.ZipInfo(prefix + "/data/0", date_time=(2020, 1, 1, 0, 0, 0)), "w", force_zip64=True) as f:
                for _ in range(64):
                    f.write(chunk)
    pt_case("b_pt_zip_bomb_1GiB_storage", bomb, names=["data/0", "storage", "bytes", "size"], expect="any")
    pt_case("b_pt_zip_slip_names", lambda d, p: rezip([("../../" + n, b) for n, b in ents], p), expect="any")
    pt_case("b_pt_legacy_raw_pickle", lambda d, p: w(p, pkl), names=["zip", "legacy", "pickle", "m.pt"])
    pt_case("b_pt_empty_zip", lambda d, p: rezip([], p), names=["data.pkl", "zip", "empty"])
    pt_case("b_pt_random_garbage", lambda d, p: w(p, random.Random(3).randbytes(100000)), names=["zip", "m.pt"])
    # darknet .weights
    dn = r(base("dn.weights"))
    hdr, body = dn[:20], dn[20:]

    def dn_case(name, make, expect="err", names=(), cfg="dn.toml", fmt="darknet"):
        def build(d):
            cp(base("dn.toml"), os.path.join(d, "dn.toml"))
            cp(base("v7.toml"), os.path.join(d, "v7.toml"))
            os.makedirs(os.path.join(d, "out"))
            w(os.path.join(d, "m.weights"), make())
            return imp(fmt, cfg, "m.weights", names, expect)
        add(F, name, build)
    names_short = ["short", "values", "truncat", "bytes", "missing"]
    for nm, mk_ in [("header_only", lambda: hdr), ("empty", lambda: b""),
                    ("one_float_short", lambda: dn[:-4]), ("one_byte_short", lambda: dn[:-1]),
                    ("half", lambda: dn[:len(dn) // 2]), ("header_cut", lambda: hdr[:14])]:
        dn_case("b_dn_short_%s" % nm, mk_, names=names_short + ["header"])
    for nm, mk_ in [("one_float_long", lambda: dn + b"\0\0\0\0"), ("two_bytes_long", lambda: dn + b"\0\0"),
                    ("doubled", lambda: dn + body)]:
        dn_case("b_dn_long_%s" % nm, mk_, names=["left", "long", "extra", "more", "bytes", "values", "class"], expect="any")
    for nm, h in [("major_1000", struct.pack("<iiiQ", 1000, 1000, 0, 1)), ("negative", struct.pack("<iiiQ", -1, -1, -1, 1)),
                  ("seen_u32", struct.pack("<iiiI", 0, 1, 0, 1000) + b"\0\0\0\0"), ("seen_huge", struct.pack("<iiiQ", 0, 2, 0, 2 ** 64 - 1))]:
        dn_case("b_dn_header_%s" % nm, lambda h=h: h + body, names=["version", "header", "major", "values", "bytes"], expect="any")
    n = len(body) // 4
    for nm, v in [("nan", float("nan")), ("inf", float("inf")), ("3e38", 3e38)]:
        def mkv(v=v):
            b2 = bytearray(body)
            b2[0:4] = struct.pack("<f", v)
            b2[4000:4004] = struct.pack("<f", v)
            return hdr + bytes(b2)
        dn_case("b_dn_values_%s" % nm, mkv, names=["finite", "nan", "inf", "value"], expect="err" if nm != "3e38" else "any")
    dn_case("b_dn_negative_variance", lambda: hdr + struct.pack("<%df" % n, *([-1.0] * n)), names=["variance", "negative", "running_var"], expect="any")
    dn_case("b_dn_garbage_random", lambda: hdr + random.Random(5).randbytes(len(body)), names=["m.weights", "finite", "nan", "inf", "variance"], expect="err")
    dn_case("b_dn_garbage_all_7e", lambda: b"\x7e" * len(dn), names=["m.weights", "version", "header"], expect="any")
    dn_case("b_dn_for_yolov7_config", lambda: dn, names=["darknet", "family", "yolov7", "config", "values"], cfg="v7.toml", expect="err")
    dn_case("b_dn_as_pytorch", lambda: dn, names=["zip", "pickle"], fmt="pytorch")

    def pt_as_darknet(d):
        cp(base("dn.toml"), os.path.join(d, "dn.toml"))
        cp(base("v7.pt"), os.path.join(d, "m.pt"))
        os.makedirs(os.path.join(d, "out"))
        return imp("darknet", "dn.toml", "m.pt", ["values", "bytes", "version", "header"])
    add(F, "b_pt_as_darknet", pt_as_darknet)
    for kind in ["dir", "fifo", "zero_link"]:
        for fmt in ["pytorch", "darknet"]:
            def sp(d, kind=kind, fmt=fmt):
                cp(base("dn.toml"), os.path.join(d, "dn.toml"))
                p = os.path.join(d, "m.in")
                if kind == "dir":
                    os.makedirs(p)
                elif kind == "fifo":
                    fifo(p)
                else:
                    os.symlink("/dev/zero", p)
                return imp(fmt, "dn.toml", "m.in", ["not a regular file", "folder", "fifo"])
            add(F, "b_special_%s_%s" % (kind, fmt), sp)


# ---------------------------------------------------------------------------------------
# family c: .npy inputs for `forward --input`


def npy_raw(header_text, data=b"", magic=b"\x93NUMPY", ver=b"\x01\x00", hlen=None):
    h = header_text if isinstance(header_text, bytes) else header_text.encode("latin1")
    if ver == b"\x01\x00":
        ln = struct.pack("<H", len(h) if hlen is None else hlen)
    else:
        ln = struct.pack("<I", len(h) if hlen is None else hlen)
    return magic + ver + ln + h + data


def fam_c():
    F = "c_npy"

    def fwd(name, make, expect="err", names=("x.npy",), env=None, sparse=0, timeout=30, check="finite", forbid=()):
        def build(d):
            cp(base("tiny.safetensors"), os.path.join(d, "w.safetensors"))
            p = os.path.join(d, "x.npy")
            w(p, make())
            if sparse:
                with open(p, "r+b") as f:
                    f.truncate(sparse)
            ck = (lambda d_, o, e: decoded_finite(d_)) if check == "finite" else check
            return Spec(["forward", "--weights", "w.safetensors", "--input", "x.npy", "--out-dir", "out"],
                        inputs=["x.npy", "w.safetensors"], names=list(names), expect=expect, env=env,
                        check=ck, timeout=timeout, forbid=forbid)
        add(F, name, build)

    good = npy((1, 3, 64, 64))
    fwd("c_good_control", lambda: good, expect="ok")
    hdr_len = struct.unpack("<H", good[8:10])[0]
    body = good[10 + hdr_len:]
    H = lambda descr="<f4", fo="False", shape="(1, 3, 64, 64)": (
        "{'descr': '%s', 'fortran_order': %s, 'shape': %s, }" % (descr, fo, shape)).ljust(117) + "\n"
    # magic, version, header length
    fwd("c_magic_bad", lambda: b"\x93NUMPX" + good[6:], names=["x.npy", "magic", "npy"])
    fwd("c_version_3", lambda: npy_raw(H(), body, ver=b"\x03\x00"), names=["x.npy", "version"], expect="any")
    fwd("c_version_9", lambda: npy_raw(H(), body, ver=b"\x09\x00"), names=["x.npy", "version"])
    fwd("c_version_2_u32_len", lambda: npy_raw(H(), body, ver=b"\x02\x00"), expect="ok")
    fwd("c_hlen_huge", lambda: npy_raw(H(), body, hlen=65535), names=["x.npy", "header"])
    fwd("c_hlen_v2_4G", lambda: npy_raw(H(), body, ver=b"\x02\x00", hlen=0xFFFFFFFF), names=["x.npy", "header"])
    fwd("c_hlen_zero", lambda: npy_raw(H(), body, hlen=0), names=["x.npy", "header"])
    fwd("c_empty", lambda: b"", names=["x.npy", "short", "empty", "bytes"])
    # header text
    fwd("c_header_nul", lambda: npy_raw(H()[:20] + "\0" + H()[21:], body), names=["x.npy", "header"])
    fwd("c_header_nul_in_descr", lambda: npy_raw(H(descr="<f\x004"), body), names=["x.npy", "descr", "header"])
    fwd("c_header_ansi_escape", lambda: npy_raw(H(descr="\x1b[2J\x1b[31mred"), body), names=["x.npy", "descr", "header"])
    fwd("c_header_not_dict", lambda: npy_raw("[1, 2, 3]".ljust(117) + "\n", body), names=["x.npy", "header", "dict"])
    fwd("c_header_python_expr", lambda: npy_raw("__import__('os').system('touch pwned')".ljust(117) + "\n", body), names=["x.npy", "header"])
    fwd("c_header_missing_shape", lambda: npy_raw("{'descr': '<f4', 'fortran_order': False, }".ljust(117) + "\n", body), names=["x.npy", "shape"])
    fwd("c_header_dup_key", lambda: npy_raw("{'descr': '<f4', 'descr': '<f8', 'fortran_order': False, 'shape': (1, 3, 64, 64), }".ljust(117) + "\n", body), names=["x.npy", "descr", "duplicate", "header"], expect="any")
    fwd("c_header_non_latin", lambda: npy_raw("{'descr': '<f4', 'fortran_order': False, 'shape': (1, 3, 64, 64), 'é': 1}".encode("utf-8").ljust(118, b" ")[:-1] + b"\n", body), names=["x.npy", "header"], expect="any")
    fwd("c_header_deep_nesting", lambda: npy_raw(("{'descr': '<f4', 'fortran_order': False, 'shape': " + "(" * 20000 + ")" * 20000 + "}").ljust(60000) + "\n", body, ver=b"\x02\x00"), names=["x.npy", "shape", "header"])
    # dtypes
    for descr, expect in [("<f8", "ok"), ("<f2", "ok"), (">f4", "any"), ("<i4", "err"),
                          ("|O", "err"), ("|V16", "err"), ("f4", "any")]:
        def mk(descr=descr):
            size = {"<f8": 8, "<f2": 2, "<c8": 8, "|V16": 16, "<U4": 16, "|b1": 1, "<f16": 16}.get(descr, 4)
            if descr == "<f8":
                data = struct.pack("<d", 0.5) * (3 * 64 * 64)
            elif descr == "<f2":
                data = struct.pack("<e", 0.5) * (3 * 64 * 64)
            elif descr == ">f4":
                data = struct.pack(">f", 0.5) * (3 * 64 * 64)
            else:
                data = b"\0" * (size * 3 * 64 * 64)
            return npy_raw(H(descr=descr), data)
        fwd("c_dtype_%s" % re.sub(r"[^a-z0-9]", "_", descr.lower()), mk, expect=expect, names=["x.npy", "descr", "dtype", descr])
    fwd("c_fortran_order", lambda: npy_raw(H(fo="True"), body), expect="any", names=["x.npy", "fortran"])
    fwd("c_fortran_order_garbage", lambda: npy_raw(H(fo="'yes'"), body), names=["x.npy", "fortran"])
    # shapes
    for shp, nm in [("(1, 3, 64)", "3d"), ("(1, 3, 64, 64, 1)", "5d"), ("(0, 3, 64, 64)", "zero_batch"),
                    ("(1, 3, 0, 64)", "zero_h"), ("(1, 0, 64, 64)", "zero_c"), ("(1, 4, 64, 64)", "four_channels"),
                    ("(1, 3, 63, 64)", "h63"), ("(1, 3, 16, 16)", "h16"), ("(1, 3, 8, 8)", "below_stride"),
                    ("(-1, 3, 64, 64)", "negative"), ("(1.0, 3, 64, 64)", "float_dim"), ("(1, 3, 64, 64L)", "long_suffix_numpy_py2"),
                    ("(18446744073709551615, 3, 64, 64)", "u64max"), ("(4611686018427387904, 3, 64, 64)", "2p62"),
                    ("(99999999999999999999999, 3, 64, 64)", "bigint"), ("()", "scalar")]:
        n = 1
        try:
            for t in eval(shp.replace("L", "")) if shp != "()" else ():
                n *= max(t, 0) if isinstance(t, int) else 1
        except Exception:
            n = 3 * 64 * 64
        n = min(n, 3 * 64 * 64 * 2)
        expect = "ok" if nm == "h16" else ("any" if "py2" in nm else "err")
        fwd("c_shape_%s" % nm, lambda shp=shp, n=n: npy_raw(H(shape=shp), b"\0\0\0\x3f" * n), expect=expect,
            names=["x.npy", "shape", "multiple", "stride", "channels", "dims"])
    # sizes: the file as large as the header says (sparse), or the header alone
    fwd("c_size_65536_batch_sparse", lambda: npy_raw(H(shape="(65536, 3, 64, 64)")), sparse=128 + 65536 * 3 * 64 * 64 * 4,
        names=["budget", "CITRUS_MAX_TENSOR_BYTES", "x.npy"], timeout=60)
    fwd("c_size_65536_batch_sparse_budget2G", lambda: npy_raw(H(shape="(65536, 3, 64, 64)")), sparse=128 + 65536 * 3 * 64 * 64 * 4,
        names=["budget", "CITRUS_MAX_TENSOR_BYTES"], env={"CITRUS_MAX_TENSOR_BYTES": str(2 << 30)}, timeout=60)
    fwd("c_size_16x8192_header_only", lambda: npy_raw(H(shape="(16, 3, 8192, 8192)")), names=["budget", "x.npy", "bytes", "truncat"])
    fwd("c_size_65536_header_only", lambda: npy_raw(H(shape="(65536, 3, 64, 64)")), names=["budget", "x.npy", "bytes", "truncat"])
    fwd("c_size_activation_b64_512", lambda: npy_raw(H(shape="(64, 3, 512, 512)")), sparse=128 + 64 * 3 * 512 * 512 * 4,
        names=["budget", "CITRUS_MAX_TENSOR_BYTES", "x.npy"], timeout=120, expect="any")
    fwd("c_size_activation_b64_512_budget1G", lambda: npy_raw(H(shape="(64, 3, 512, 512)")), sparse=128 + 64 * 3 * 512 * 512 * 4,
        names=["budget", "CITRUS_MAX_TENSOR_BYTES"], env={"CITRUS_MAX_TENSOR_BYTES": str(1 << 30)}, timeout=60)
    fwd("c_size_wide_1x3x64x262144", lambda: npy_raw(H(shape="(1, 3, 64, 262144)")), sparse=128 + 3 * 64 * 262144 * 4,
        names=["budget", "CITRUS_MAX_TENSOR_BYTES", "x.npy"], timeout=120, expect="any")
    fwd("c_data_short", lambda: good[:-1], names=["x.npy", "bytes", "truncat", "short"])
    fwd("c_data_long", lambda: good + b"\0\0\0\0", names=["x.npy", "bytes", "trailing", "long", "extra"], expect="any")
    for env in ["abc", "0", "1e9"]:
        fwd("c_budget_env_%s" % re.sub(r"[^a-z0-9]", "_", env), lambda: good, env={"CITRUS_MAX_TENSOR_BYTES": env},
            names=["CITRUS_MAX_TENSOR_BYTES"])
    # values
    def vals(v, count=None):
        def mk():
            n = 3 * 64 * 64
            arr = [0.5] * n
            for i in range(n if count is None else count):
                arr[i] = v
            return npy_raw(H(), struct.pack("<%df" % n, *arr))
        return mk
    for nm, v in [("nan", float("nan")), ("inf", float("inf")), ("neginf", float("-inf"))]:
        fwd("c_value_%s_one" % nm, vals(v, 1), names=["x.npy", "finite", "nan", "inf"])
    for nm, v in [("3e38", 3e38), ("neg3e38", -3e38), ("1e10", 1e10), ("denormal", 1e-45)]:
        fwd("c_value_%s_all" % nm, vals(v), expect="any", names=["x.npy", "finite", "magnitude"])
    fwd("c_value_f8_1e308", lambda: npy_raw(H(descr="<f8"), struct.pack("<d", 1e308) * (3 * 64 * 64)), expect="any",
        names=["x.npy", "finite", "f32", "range", "magnitude"], forbid=["value inf", "= inf"])
    for kind in ["dir", "fifo", "zero_link", "dangling"]:
        def sp(d, kind=kind):
            cp(base("tiny.safetensors"), os.path.join(d, "w.safetensors"))
            p = os.path.join(d, "x.npy")
            if kind == "dir":
                os.makedirs(p)
            elif kind == "fifo":
                fifo(p)
            elif kind == "zero_link":
                os.symlink("/dev/zero", p)
            else:
                os.symlink("/nonexistent/x.npy", p)
            return Spec(["forward", "--weights", "w.safetensors", "--input", "x.npy", "--out-dir", "out"],
                        inputs=["w.safetensors"], names=["x.npy"])
        add(F, "c_special_%s" % kind, sp)


def coco_pair(n_img=3, n_det=4):
    gt = {"images": [{"id": i, "width": 640, "height": 480, "file_name": "i%d.jpg" % i} for i in range(1, n_img + 1)],
          "annotations": [{"id": i, "image_id": i, "category_id": 1, "bbox": [10.0 * i, 20.0, 50.0, 40.0],
                           "area": 2000.0, "iscrowd": 0} for i in range(1, n_img + 1)],
          "categories": [{"id": 1, "name": "citrus"}]}
    dt = [{"image_id": (k % n_img) + 1, "category_id": 1, "bbox": [10.0 * ((k % n_img) + 1) + k, 21.0, 50.0, 40.0],
           "score": 0.9 - 0.01 * k} for k in range(n_det)]
    return gt, dt


# ---------------------------------------------------------------------------------------
# family d: output paths


def make_target(d, kind, name, input_rel=None):
    """Makes the output path `name` of kind `kind` in d; returns (devnodes, extra inputs,
    allowed outs)."""
    p = os.path.join(d, name)
    if kind != "parent_is_file":
        os.makedirs(os.path.dirname(p), exist_ok=True)
    dev, ins, outs = [], [], ["out"]
    if kind == "full":
        devnode(p, 7); dev = [name]
    elif kind == "null":
        devnode(p, 3); dev = [name]
    elif kind == "dir":
        os.makedirs(p); w(os.path.join(p, "keep.txt"), b"keep"); ins = [name + "/keep.txt"]
    elif kind == "fifo":
        fifo(p)
    elif kind == "immutable_dir":
        immutable(os.path.dirname(p))
    elif kind == "immutable_file":
        w(p, b"old"); immutable(p); ins = [name]
    elif kind == "dangling":
        os.symlink(os.path.join(d, "nowhere", "x"), p)
    elif kind == "link_to_full":
        devnode(os.path.join(d, "fullnode"), 7); os.symlink("fullnode", p); dev = ["fullnode"]
    elif kind == "link_to_input":
        os.symlink(os.path.basename(input_rel), p) if os.path.dirname(name) == os.path.dirname(input_rel) else os.symlink(os.path.join(d, input_rel), p)
        ins = [input_rel]
    elif kind == "hardlink_to_input":
        os.link(os.path.join(d, input_rel), p); ins = [input_rel]
    elif kind == "parent_is_file":
        w(os.path.join(d, "pfile"), b"i am a file"); ins = ["pfile"]
    elif kind == "missing_parent":
        outs = ["out", name.split("/")[0]]
    elif kind == "existing":
        w(p, b"old output"); outs = ["out", name]
    elif kind == "link_to_dir":
        os.makedirs(os.path.join(d, "realdir")); os.symlink("realdir", p)
    return dev, ins, outs


def fam_d():
    F = "d_outputs"
    kinds = ["same", "link_to_input", "hardlink_to_input", "full", "null", "dir", "fifo",
             "immutable_dir", "dangling", "link_to_full", "parent_is_file", "existing"]

    def target_name(kind, ext):
        if kind == "parent_is_file":
            return "pfile/x" + ext
        if kind == "immutable_dir":
            return "ro/x" + ext
        if kind == "missing_parent":
            return "new/deeper/x" + ext
        return "t" + ext

    def refuse_names(name):
        return [os.path.basename(name), name, "not a regular file", "same file", "input"]

    def mk(surface, kind, setup_fn, ext, input_rel, expect_ok_kinds=("missing_parent", "existing", "dangling")):
        def build(d):
            argv, ins = setup_fn(d)
            name = input_rel if kind == "same" else target_name(kind, ext)
            dev, ins2, outs = ([], [input_rel], ["out"]) if kind == "same" else make_target(d, kind, name, input_rel)
            argv = [a if a != "@OUT" else name for a in argv]
            expect = "any" if kind in expect_ok_kinds else "err"
            if kind in ("missing_parent", "existing", "dangling"):
                outs = outs + [name, os.path.dirname(name) or name]
            names = refuse_names(name)
            if kind == "dangling":
                names += ["nowhere"]
            return Spec(argv, inputs=ins + ins2, outs=outs, devnodes=dev, expect=expect, names=names)
        add(F, "d_%s_%s" % (surface, kind), build)

    def export_w(d):
        cp(base("tiny.safetensors"), os.path.join(d, "w.safetensors"))
        return ["export", "--weights", "w.safetensors", "--imgsz", "64", "--out", "@OUT"], ["w.safetensors"]
    def export_w_same(d):
        # the .onnx name is the weights file itself
        cp(base("tiny.safetensors"), os.path.join(d, "w.onnx"))
        return ["export", "--weights", "w.onnx", "--imgsz", "64", "--out", "@OUT"], ["w.onnx"]
    def export_cfg(d):
        tiny_cfg(d)
        return ["export", "--config", "tiny.toml", "--imgsz", "64", "--out", "out/m.onnx", "--save-weights", "@OUT"], ["tiny.toml"]
    def imp(d):
        cp(base("dn.toml"), os.path.join(d, "dn.toml"))
        cp(base("dn.weights"), os.path.join(d, "m.weights"))
        return ["weights", "import", "--format", "darknet", "--config", "dn.toml", "--input", "m.weights", "--out", "@OUT"], ["m.weights", "dn.toml"]
    def imp_same(d):
        cp(base("dn.toml"), os.path.join(d, "dn.toml"))
        cp(base("dn.weights"), os.path.join(d, "m.safetensors"))
        return ["weights", "import", "--format", "darknet", "--config", "dn.toml", "--input", "m.safetensors", "--out", "@OUT"], ["m.safetensors"]
    for kind in kinds:
        if kind == "same":
            mk("export_out", kind, export_w_same, ".onnx", "w.onnx")
            mk("import_out", kind, imp_same, ".safetensors", "m.safetensors")
        else:
            mk("export_out", kind, export_w, ".onnx", "w.safetensors")
            mk("import_out", kind, imp, ".safetensors", "m.weights")
        if kind in ("same", "full", "link_to_input"):
            if kind == "same":
                def export_cfg_same(d):
                    tiny_cfg(d)
                    return ["export", "--config", "tiny.toml", "--imgsz", "64", "--out", "x.onnx", "--save-weights", "x.onnx"], ["tiny.toml"]
                add(F, "d_export_save_weights_same_as_out", lambda d: Spec(export_cfg_same(d)[0], inputs=["tiny.toml"], names=["x.onnx"]))
                def save_over_cfg(d):
                    tiny_cfg(d)
                    return Spec(["export", "--config", "tiny.toml", "--imgsz", "64", "--out", "out/m.onnx", "--save-weights", "tiny.toml"],
                                inputs=["tiny.toml"], names=["tiny.toml"])
                add(F, "d_export_save_weights_over_config", save_over_cfg)
            else:
                mk("export_save_weights", kind, export_cfg, ".safetensors", "tiny.toml")

    # predict --save-labels DIR
    def pred(kind):
        def build(d):
            cp(base("tiny.safetensors"), os.path.join(d, "w.safetensors"))
            ds = ds_copy(d)
            src = "ds/images/synth_000000.jpg"
            labels = "lab"
            dev, ins, outs = [], ["w.safetensors", src], ["out", "runs"]
            expect, names = "err", ["lab", "not a folder", "folder", "directory", "not a regular"]
            p = os.path.join(d, labels)
            if kind == "file":
                w(p, b"i am a file"); ins.append(labels)
            elif kind == "fifo":
                fifo(p)
            elif kind == "null":
                devnode(p, 3); dev = [labels]
            elif kind == "immutable":
                os.makedirs(p); immutable(p)
            elif kind == "dangling":
                os.symlink("nowhere", p); expect = "any"; outs += [labels, "nowhere"]
            elif kind == "source_dir":
                labels = "ds/images"; expect = "any"; outs += ["ds/images/"]
                src = "ds/images"; ins = ["w.safetensors"] + ["ds/images/synth_%06d.jpg" % i for i in range(8)]
            elif kind == "true_labels":
                # the dataset's own label folder: a pre-label tree inside it, its files kept
                labels = "ds/labels"; expect = "any"; outs += ["ds/labels/"]
                ins += ["ds/labels/synth_%06d.txt" % i for i in range(8)]
            elif kind in ("dataset_root", "dataset_root_with_data"):
                # the dataset itself: its ground-truth labels, data.yaml and lists must survive
                labels = "ds"; src = "ds/images"; expect = "err"
                ins = ["w.safetensors", "ds/data.yaml", "ds/train.txt", "ds/val.txt"] + ["ds/labels/synth_%06d.txt" % i for i in range(8)]
                names = ["ds", "input", "data.yaml", "labels"]
            elif kind == "existing_labels":
                os.makedirs(p); w(os.path.join(p, "synth_000000.txt"), b"0 0.5 0.5 0.1 0.1\n"); expect = "any"; outs += [labels]
            elif kind == "parent_is_file":
                w(os.path.join(d, "pf"), b"x"); labels = "pf/lab"; ins.append("pf")
            elif kind == "coco_into_fifo":
                os.makedirs(p); fifo(os.path.join(p, "labels.json")); fifo(os.path.join(p, "annotations.json"))
                expect = "any"; outs += [labels]
            argv = ["predict", "--weights", "w.safetensors", "--source", src, "--imgsz", "64", "--conf", "0.0001",
                    "--save-dir", "out", "--save-labels", labels]
            if kind == "coco_into_fifo":
                argv += ["--format", "coco"]
            if kind == "dataset_root_with_data":
                argv += ["--data", "ds/data.yaml"]
            return Spec(argv, inputs=ins, outs=outs, devnodes=dev, expect=expect, names=names, timeout=30)
        return build
    for kind in ["file", "fifo", "null", "immutable", "dangling", "source_dir", "true_labels", "existing_labels", "parent_is_file", "coco_into_fifo",
                 "dataset_root", "dataset_root_with_data"]:
        add(F, "d_predict_save_labels_%s" % kind, pred(kind))

    # forward --out-dir holding the input as out0.npy; eval/coco_eval --json over an input
    def fwd_over_input(d):
        cp(base("tiny.safetensors"), os.path.join(d, "w.safetensors"))
        cp(base("x.npy"), os.path.join(d, "o", "out0.npy"))
        return Spec(["forward", "--weights", "w.safetensors", "--input", "o/out0.npy", "--out-dir", "o"],
                    inputs=["o/out0.npy", "w.safetensors"], names=["out0.npy", "input"])
    add(F, "d_forward_out_dir_holds_input", fwd_over_input)
    def fwd_decoded_is_weights(d):
        cp(base("tiny.safetensors"), os.path.join(d, "o", "decoded.npy"))
        cp(base("x.npy"), os.path.join(d, "x.npy"))
        return Spec(["forward", "--weights", "o/decoded.npy", "--input", "x.npy", "--out-dir", "o"],
                    inputs=["o/decoded.npy", "x.npy"], names=["decoded.npy", "input"])
    add(F, "d_forward_decoded_is_weights", fwd_decoded_is_weights)
    for kind in ["file", "fifo", "full"]:
        def fwd_dir(d, kind=kind):
            cp(base("tiny.safetensors"), os.path.join(d, "w.safetensors"))
            cp(base("x.npy"), os.path.join(d, "x.npy"))
            dev, ins = [], ["w.safetensors", "x.npy"]
            if kind == "file":
                w(os.path.join(d, "o"), b"x"); ins.append("o")
            elif kind == "fifo":
                fifo(os.path.join(d, "o"))
            else:
                os.makedirs(os.path.join(d, "o")); devnode(os.path.join(d, "o", "out0.npy"), 7); dev = ["o/out0.npy"]
            return Spec(["forward", "--weights", "w.safetensors", "--input", "x.npy", "--out-dir", "o"],
                        inputs=ins, devnodes=dev, names=["o", "out0.npy"])
        add(F, "d_forward_out_dir_%s" % kind, fwd_dir)
    for binname in ["coco_eval", "eval"]:
        for kind in ["gt", "dt", "full", "dir"]:
            def ce(d, binname=binname, kind=kind):
                gt, dt = coco_pair()
                w(os.path.join(d, "gt.json"), json.dumps(gt), "w")
                w(os.path.join(d, "dt.json"), json.dumps(dt), "w")
                dev, outs = [], ["out"]
                target = {"gt": "gt.json", "dt": "dt.json", "full": "full.json", "dir": "jd"}[kind]
                if kind == "full":
                    devnode(os.path.join(d, target), 7); dev = [target]
                if kind == "dir":
                    os.makedirs(os.path.join(d, target))
                return Spec([binname, "--coco-gt", "gt.json", "--coco-dt", "dt.json", "--json", target],
                            inputs=["gt.json", "dt.json"], devnodes=dev, outs=outs, names=[target, "input", "regular"])
            add(F, "d_%s_json_%s" % (binname, kind), ce)
    def cam_json(kind):
        def build(d):
            cp(base("rec", "orchard.db3"), os.path.join(d, "rec.db3"))
            dev = []
            target = {"same": "rec.db3", "full": "full.json", "fifo": "f.json"}[kind]
            if kind == "full":
                devnode(os.path.join(d, target), 7); dev = [target]
            if kind == "fifo":
                fifo(os.path.join(d, target))
            return Spec(["deploy", "camera", "--camera", "rec.db3", "--json", target], inputs=["rec.db3"], devnodes=dev,
                        names=[target, "input", "regular"])
        return build
    for kind in ["same", "full", "fifo"]:
        add(F, "d_deploy_camera_json_%s" % kind, cam_json(kind))


# ---------------------------------------------------------------------------------------
# family e: TOML configs for train / summary / export


def set_key(text, table, key, value):
    """TINY_TOML with `key = value` set in [table] (replaced if present, else added)."""
    lines = text.split("\n")
    out, cur, done = [], None, False
    for ln in lines:
        m = re.match(r"\[(.+)\]", ln.strip())
        if m:
            if cur == table and not done:
                out.append("%s = %s" % (key, value))
                done = True
            cur = m.group(1)
        elif cur == table and re.match(r"%s\s*=" % re.escape(key), ln.strip()):
            if not done:
                out.append("%s = %s" % (key, value))
                done = True
            continue
        out.append(ln)
    if not done:
        if cur != table:
            out.append("[%s]" % table)
        out.append("%s = %s" % (key, value))
    return "\n".join(out) + "\n"


def fam_e():
    F = "e_configs"

    def runner(binname, text_or_fn, expect, names, timeout=60, env=None, forbid=()):
        names = list(names) + ["line "]
        def build(d):
            p = os.path.join(d, "c.toml")
            if callable(text_or_fn):
                text_or_fn(d, p)
            else:
                w(p, text_or_fn if isinstance(text_or_fn, bytes) else text_or_fn.encode())
            ins = ["c.toml"] if os.path.isfile(p) else []
            if binname == "summary":
                argv = ["summary", "--config", "c.toml", "--imgsz", "64"]
            elif binname == "export":
                argv = ["export", "--config", "c.toml", "--imgsz", "64", "--out", "out/m.onnx"]
            else:
                ds_copy(d)
                argv = ["train", "--config", "c.toml", "--runs", "runs"]
                ins += ["ds/data.yaml"]
            return Spec(argv, inputs=ins, outs=["out", "runs", "ds/labels.train.cache", "ds/labels.val.cache",
                                                "ds/labels.test.cache", "datasets"],
                        expect=expect, names=names, timeout=timeout, env=env, forbid=forbid)
        return build

    F308 = ["not a finite", "= inf"]
    model_muts = [
        ("width_nan", "width", "nan"), ("width_inf", "width", "inf"), ("width_neginf", "width", "-inf"),
        ("width_1e308", "width", "1e308"), ("width_zero", "width", "0.0"),
        ("width_1e-300", "width", "1e-300"), ("width_str", "width", '"big"'),
        ("depth_nan", "depth", "nan"), ("depth_1e308", "depth", "1e308"),
        ("classes_zero", "num_classes", "0"), ("classes_10001", "num_classes", "10001"),
        ("classes_i64max", "num_classes", "9223372036854775807"), ("classes_overflow", "num_classes", "18446744073709551616"),
        ("levels_empty", "levels", "[]"),
        ("levels_dup", "levels", "[2, 2, 2]"), ("levels_7", "levels", "[3, 4, 7]"),
        ("anchors_1e308", "anchors", "[[[1e308, 1e308], [6.0, 6.0], [8.0, 8.0]], [[10.0, 10.0], [12.0, 12.0], [16.0, 16.0]], [[20.0, 20.0], [26.0, 26.0], [32.0, 32.0]]]"),
        ("anchors_nan", "anchors", "[[[nan, 4.0], [6.0, 6.0], [8.0, 8.0]], [[10.0, 10.0], [12.0, 12.0], [16.0, 16.0]], [[20.0, 20.0], [26.0, 26.0], [32.0, 32.0]]]"),
        ("anchors_short", "anchors", "[[[4.0, 4.0]]]"),
        ("head_convs_1000", "head_convs", "1000"), ("family_bogus", "family", '"resnet"'),
        ("typo_key", "wdth", "0.5"),
    ]
    for nm, k, v in model_muts:
        txt = set_key(TINY_TOML, "model", k, v)
        key = k if nm != "typo_key" else "wdth"
        add(F, "e_model_%s_summary" % nm, runner("summary", txt, "err", ["model." + key, key], forbid=F308 if "1e308" in nm else ()))
    for nm in ["width_1e308", "anchors_1e308", "typo_key"]:
        k, v = [(k, v) for n, k, v in model_muts if n == nm][0]
        txt = set_key(TINY_TOML, "model", k, v)
        key = k if nm != "typo_key" else "wdth"
        fb = F308 if "1e308" in nm else ()
        add(F, "e_model_%s_export" % nm, runner("export", txt, "err", ["model." + key, key], forbid=fb))
        add(F, "e_model_%s_train" % nm, runner("train", txt, "err", ["model." + key, key], timeout=120, forbid=fb))
    train_muts = [
        ("imgsz_8193", "imgsz", "8193"), ("imgsz_8192_batch2", None, None), ("imgsz_1e9", "imgsz", "1000000000"),
        ("imgsz_neg", "imgsz", "-64"),
        ("imgsz_65", "imgsz", "65"), ("epochs_zero", "epochs", "0"),
        ("epochs_huge", "epochs", "99999999999"), ("batch_1e9", "batch", "1000000000"),
        ("lr0_nan", "lr0", "nan"), ("lr0_1e308", "lr0", "1e308"), ("lr0_neg", "lr0", "-0.01"),
        ("momentum_inf", "momentum", "inf"),
        ("data_etc", "data", '"/etc"'), ("data_passwd", "data", '"../../../../../etc/passwd"'),
        ("data_missing", "data", '"nope/data.yaml"'), ("name_escape", "name", '"../../escape"'),
        ("typo_key", "lr", "0.1"),
        ("patience_huge", "patience", "18446744073709551615"),
    ]
    for nm, k, v in train_muts:
        if nm == "imgsz_8192_batch2":
            txt = set_key(set_key(TINY_TOML, "train", "imgsz", "8192"), "train", "batch", "2")
            key = "imgsz"
            names = ["budget", "imgsz", "CITRUS_MAX_TENSOR_BYTES"]
        else:
            txt = set_key(TINY_TOML, "train", k, v)
            key = k
            names = ["train." + k, k]
        if nm == "data_passwd" or nm == "data_etc" or nm == "data_missing":
            names += ["/etc", "passwd", "nope", "data"]
        add(F, "e_train_%s_train" % nm, runner("train", txt, "err", names, timeout=120, forbid=F308 if "1e308" in nm else ()))
    for nm, tbl, k, v in [("mosaic_nan", "augment", "mosaic", "nan"),
                          ("hsv_1e308", "augment", "hsv_h", "1e308"), ("assigner_bogus", "loss", "assigner", '"bogus"'),
                          ("box_gain_neg", "loss", "box_gain", "-1.0"), ("unknown_table", "bogus", "x", "1")]:
        txt = set_key(TINY_TOML, tbl, k, v)
        add(F, "e_%s_%s_train" % (tbl, nm), runner("train", txt, "err", [tbl + "." + k, k, tbl], timeout=120, forbid=F308 if "1e308" in nm else ()))
    # whole-file hostility, each on summary, export and train
    def deep_arrays(d, p):
        w(p, ("[model]\nname = \"tiny\"\nx = " + "[" * 100000 + "]" * 100000 + "\n").encode())
    def deep_tables(d, p):
        w(p, ("[model]\nx = " + "{a = " * 50000 + "1" + "}" * 50000 + "\n").encode())
    def dotted_deep(d, p):
        w(p, ("[model]\n" + ".".join(["a"] * 100000) + " = 1\n").encode())
    def big_file(d, p):
        w(p, (TINY_TOML + "# " + "x" * (17 << 20) + "\n").encode())
    def big_string(d, p):
        w(p, set_key(TINY_TOML, "model", "name", '"' + "n" * (8 << 20) + '"').encode())
    def as_fifo(d, p):
        fifo(p)
    def as_dir(d, p):
        os.makedirs(p)
    def zero_link(d, p):
        os.symlink("/dev/zero", p)
    def dup_key(d, p):
        w(p, (TINY_TOML.replace("width = 0.125", "width = 0.125\nwidth = 0.5")).encode())
    def dup_table(d, p):
        w(p, (TINY_TOML + "\n[model]\nname = \"again\"\n").encode())
    wf = [("empty", b"", ["c.toml", "model", "missing"]),
          ("garbage", random.Random(9).randbytes(4096), ["c.toml", "UTF-8", "TOML"]),
          ("utf16", TINY_TOML.encode("utf-16"), ["c.toml", "UTF-8"]),
          ("utf8_bom", b"\xef\xbb\xbf" + TINY_TOML.encode(), ["c.toml"]),
          ("nul_bytes", TINY_TOML.encode().replace(b"tiny", b"ti\0ny", 1), ["c.toml", "TOML", "line"]),
          ("deep_arrays", deep_arrays, ["c.toml", "recursion", "nest", "deep"]),
          ("deep_tables", deep_tables, ["c.toml", "recursion", "nest", "deep"]),
          ("dotted_deep", dotted_deep, ["c.toml", "recursion", "nest", "deep", "unknown"]),
          ("over_16MiB", big_file, ["c.toml", "limit", "bytes"]),
          ("name_8MB", big_string, ["model.name", "name", "c.toml"]),
          ("fifo", as_fifo, ["c.toml", "FIFO", "regular"]),
          ("dir", as_dir, ["c.toml", "folder", "regular"]),
          ("dev_zero_link", zero_link, ["c.toml", "regular"]),
          ("dup_key", dup_key, ["c.toml", "duplicate", "width"]),
          ("dup_table", dup_table, ["c.toml", "duplicate", "model"])]
    for nm, content, names in wf:
        for bn in (["summary", "export", "train"] if nm in ("fifo", "dir", "deep_arrays", "over_16MiB", "garbage") else ["summary"]):
            ex = "any" if nm in ("utf8_bom", "name_8MB") else "err"
            add(F, "e_file_%s_%s" % (nm, bn), runner(bn, content, ex, names, timeout=120 if bn == "train" else 30))


# ---------------------------------------------------------------------------------------
# family f: YOLO datasets for `dataset check`, `anchors`, `train`


def png_claiming(wd, ht):
    def chunk(t, data):
        return struct.pack(">I", len(data)) + t + data + struct.pack(">I", zlib.crc32(t + data) & 0xFFFFFFFF)
    ihdr = struct.pack(">IIBBBBB", wd, ht, 8, 2, 0, 0, 0)
    idat = zlib.compress(b"\0" * 64)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", idat) + chunk(b"IEND", b"")


def jpeg_claiming(src, wd, ht):
    b = bytearray(src)
    i = b.find(b"\xff\xc0")
    b[i + 5:i + 7] = struct.pack(">H", ht)
    b[i + 7:i + 9] = struct.pack(">H", wd)
    return bytes(b)


def listing(path):
    try:
        return sorted(os.listdir(path))
    except OSError:
        return None


def fam_f():
    F = "f_datasets"
    LBL = "ds/labels/synth_000000.txt"
    IMG = "ds/images/synth_000000.jpg"
    cache_outs = ["ds/labels.train.cache", "ds/labels.val.cache", "ds/labels.test.cache", "ds/labels.cache"]

    def lab_text(t):
        return lambda d: w(os.path.join(d, LBL), t if isinstance(t, bytes) else t.encode())

    def many_rows(n):
        def mk(d):
            row = b"0 0.5 0.5 0.1 0.1\n"
            with open(os.path.join(d, LBL), "wb") as f:
                f.write(row * n)
        return mk

    def special(kind, rel):
        def mk(d):
            p = os.path.join(d, rel)
            os.remove(p)
            if kind == "dir":
                os.makedirs(p)
            elif kind == "fifo":
                fifo(p)
            elif kind == "zero":
                os.symlink("/dev/zero", p)
            elif kind == "missing":
                pass
            elif kind == "empty":
                w(p, b"")
        return mk

    def img_bytes(make):
        def mk(d):
            p = os.path.join(d, IMG)
            w(p, make(r(p)))
        return mk

    def big_label(d):
        with open(os.path.join(d, LBL), "wb") as f:
            f.truncate(65 << 20)

    def long_line(d):
        w(os.path.join(d, LBL), b"0 0.5 0.5 0.1 0.1" + b" 0.1" * 300000 + b"\n")

    def yaml_text(t):
        return lambda d: w(os.path.join(d, "ds", "data.yaml"), t.encode() if isinstance(t, str) else t)

    def yaml_special(kind):
        def mk(d):
            p = os.path.join(d, "ds", "data.yaml")
            os.remove(p)
            if kind == "dir":
                os.makedirs(p)
            else:
                fifo(p)
        return mk

    def list_fifo(d):
        os.remove(os.path.join(d, "ds", "train.txt"))
        fifo(os.path.join(d, "ds", "train.txt"))

    def symlink_loop(d):
        os.symlink(".", os.path.join(d, "ds", "images", "loop"))
        os.symlink("../images", os.path.join(d, "ds", "images", "up"))
        w(os.path.join(d, "ds", "data.yaml"), b"path: .\ntrain: images\nval: images\nnames:\n  0: citrus\n")

    def huge_list(d):
        w(os.path.join(d, "ds", "train.txt"), b"images/synth_000000.jpg\n" * 200000)

    def newline_name(d):
        src = os.path.join(d, IMG)
        dst = os.path.join(d, "ds", "images", "a\nb.jpg")
        shutil.copyfile(src, dst)
        w(os.path.join(d, "ds", "data.yaml"), b"path: .\ntrain: images\nval: images\nnames:\n  0: citrus\n")

    laughs = "a: &a [x, x, x, x, x, x, x, x, x]\n" + "".join(
        "%s: &%s [*%s, *%s, *%s, *%s, *%s, *%s, *%s, *%s, *%s]\n" % ((chr(98 + i), chr(98 + i)) + (chr(97 + i),) * 9) for i in range(8)) + \
        "path: .\ntrain: train.txt\nval: val.txt\nnames:\n  0: citrus\n"
    muts = [
        # (name, mutator, expectation for `dataset check`, names)
        ("label_nan", lab_text("0 nan 0.5 0.1 0.1\n"), "err", ["synth_000000.txt"]),
        ("label_inf", lab_text("0 inf 0.5 0.1 0.1\n"), "err", ["synth_000000.txt"]),
        ("label_1e308", lab_text("0 1e308 0.5 0.1 0.1\n"), "err", ["synth_000000.txt"]),
        ("label_negative", lab_text("0 -0.5 0.5 0.1 0.1\n"), "warn", ["synth_000000.txt"]),
        ("label_over_one", lab_text("0 1.5 0.5 0.1 0.1\n"), "warn", ["synth_000000.txt"]),
        ("label_negative_wh", lab_text("0 0.5 0.5 -0.1 0.1\n"), "warn", ["synth_000000.txt"]),
        ("label_zero_wh", lab_text("0 0.5 0.5 0 0\n"), "warn", ["synth_000000.txt"]),
        ("label_1e6_rows", many_rows(10 ** 6), "err", ["synth_000000.txt"]),
        ("label_10001_rows", many_rows(10001), "err", ["synth_000000.txt"]),
        ("label_crlf", lab_text("0 0.5 0.5 0.1 0.1\r\n0 0.3 0.3 0.1 0.1\r\n"), "ok", []),
        ("label_bom", lab_text(b"\xef\xbb\xbf0 0.5 0.5 0.1 0.1\n"), "any", ["synth_000000.txt"]),
        ("label_class_huge", lab_text("18446744073709551616 0.5 0.5 0.1 0.1\n"), "err", ["synth_000000.txt"]),
        ("label_class_negative", lab_text("-1 0.5 0.5 0.1 0.1\n"), "err", ["synth_000000.txt"]),
        ("label_class_out_of_range", lab_text("1 0.5 0.5 0.1 0.1\n"), "err", ["synth_000000.txt"]),
        ("label_class_float", lab_text("0.0 0.5 0.5 0.1 0.1\n"), "any", ["synth_000000.txt"]),
        ("label_four_fields", lab_text("0 0.5 0.5 0.1\n"), "err", ["synth_000000.txt"]),
        ("label_polygon", lab_text("0 0.1 0.1 0.2 0.1 0.2 0.2\n"), "any", ["synth_000000.txt"]),
        ("label_binary", lab_text(random.Random(2).randbytes(2000)), "err", ["synth_000000.txt"]),
        ("label_nul", lab_text(b"0 0.5\x000.5 0.1 0.1\n"), "err", ["synth_000000.txt"]),
        ("label_duplicates", lab_text("0 0.5 0.5 0.1 0.1\n" * 3), "warn", ["synth_000000.txt"]),
        ("label_long_line_polygon", long_line, "any", ["synth_000000.txt"]),
        ("label_65MiB", big_label, "err", ["synth_000000.txt"]),
        ("label_dir", special("dir", LBL), "err", ["synth_000000.txt"]),
        ("label_fifo", special("fifo", LBL), "err", ["synth_000000.txt"]),
        ("label_dev_zero", special("zero", LBL), "err", ["synth_000000.txt"]),
        ("image_missing", special("missing", IMG), "err", ["synth_000000.jpg"]),
        ("image_zero_bytes", special("empty", IMG), "err", ["synth_000000.jpg"]),
        ("image_truncated", img_bytes(lambda b: b[:len(b) // 2]), "err", ["synth_000000.jpg"]),
        ("image_png_60000", img_bytes(lambda b: png_claiming(60000, 60000)), "err", ["synth_000000.jpg"]),
        ("image_jpeg_sof_60000", img_bytes(lambda b: jpeg_claiming(b, 60000, 60000)), "err", ["synth_000000.jpg"]),
        ("image_png_0x0", img_bytes(lambda b: png_claiming(0, 0)), "err", ["synth_000000.jpg"]),
        ("image_garbage", img_bytes(lambda b: random.Random(4).randbytes(5000)), "err", ["synth_000000.jpg"]),
        ("image_dev_zero", special("zero", IMG), "err", ["synth_000000.jpg"]),
        ("image_dir", special("dir", IMG), "err", ["synth_000000.jpg"]),
        ("image_fifo", special("fifo", IMG), "err", ["synth_000000.jpg"]),
        ("yaml_path_etc", yaml_text("path: /etc\ntrain: passwd\nval: passwd\nnames:\n  0: citrus\n"), "err", ["passwd", "/etc"]),
        ("yaml_list_outside", yaml_text("path: .\ntrain: ../../../../../../etc/passwd\nval: val.txt\nnames:\n  0: citrus\n"), "err", ["passwd", "/etc"]),
        ("yaml_names_100000", yaml_text("path: .\ntrain: train.txt\nval: val.txt\nnames: [" + ", ".join("c%d" % i for i in range(100000)) + "]\n"), "err", ["names", "classes", "data.yaml"]),
        ("yaml_nc_mismatch", yaml_text("path: .\ntrain: train.txt\nval: val.txt\nnc: 3\nnames:\n  0: citrus\n"), "err", ["nc", "names", "data.yaml"]),
        ("yaml_billion_laughs", yaml_text(laughs), "err", ["data.yaml", "alias", "repetition", "recursion"]),
        ("yaml_deep_nesting", yaml_text("path: " + "[" * 100000 + "]" * 100000 + "\n"), "err", ["data.yaml", "recursion", "nest"]),
        ("yaml_deep_unclosed_300k", yaml_text("path: " + "[" * 300000 + "\n"), "err", ["data.yaml", "recursion", "nest"]),
        ("yaml_empty", yaml_text(""), "err", ["data.yaml"]),
        ("yaml_tabs_garbage", yaml_text("path:\t.\n\ttrain: [\n"), "err", ["data.yaml"]),
        ("yaml_dir", yaml_special("dir"), "err", ["data.yaml"]),
        ("yaml_fifo", yaml_special("fifo"), "err", ["data.yaml"]),
        ("list_fifo", list_fifo, "err", ["train.txt"]),
        ("list_200000_lines", huge_list, "any", ["train.txt"]),
        ("images_symlink_loop", symlink_loop, "any", ["loop", "up"]),
        ("image_name_newline", newline_name, "any", ["a\\nb", "a\nb"]),
    ]
    mm = {m[0]: m for m in muts}

    def build_for(binname, nm):
        _, mut, exp, names = mm[nm]
        def build(d):
            ds_copy(d)
            tiny_cfg(d)
            mut(d)
            ins = [p for p in ["ds/data.yaml", LBL, IMG, "ds/train.txt"] if os.path.isfile(os.path.join(d, p))]
            ins += [p for p in ["ds/labels/synth_%06d.txt" % i for i in range(1, 8)]]
            etc_before = listing("/etc")
            outs = cache_outs + ["runs", "out"]
            if binname == "check":
                argv = ["dataset", "check", "ds/data.yaml"]
                to = 30
            elif binname == "anchors":
                argv = ["anchors", "--data", "ds/data.yaml", "--imgsz", "64", "--generations", "50", "--restarts", "1", "--n", "3"]
                to = 30
            else:
                argv = ["train", "--config", "tiny.toml", "--runs", "runs"]
                ins.append("tiny.toml")
                to = 120
            expect = {"err": "err", "warn": "any", "ok": "ok", "any": "any"}[exp]
            if binname != "check" and exp == "err" and not nm.startswith("yaml") and nm not in ("list_fifo",):
                # a bad sample is skipped (and named) by training and anchors; refusing is fine too
                expect = "any"

            def check(d_, out, err, exp=exp, names=names):
                if etc_before is not None and listing("/etc") != etc_before:
                    return "wrote into /etc"
                if exp in ("err", "warn") and names and not any(n in out + err for n in names):
                    return ("unclear", "exit 0, 'N skipped' without naming %s or why" % names[0])
                return None
            sp = Spec(argv, inputs=ins, outs=outs, expect=expect, names=list(names) + ["data.yaml"],
                      check=check, timeout=to)
            if nm == "label_1e308":
                sp.forbid = ["not a finite"]
            return sp
        return build

    for nm in mm:
        add(F, "f_%s_check" % nm, build_for("check", nm))
    for nm in ["label_nan", "label_1e308", "label_1e6_rows", "image_png_60000", "image_truncated", "yaml_billion_laughs",
               "label_fifo", "images_symlink_loop"]:
        add(F, "f_%s_anchors" % nm, build_for("anchors", nm))
    for nm in ["label_nan", "label_1e6_rows", "image_png_60000", "image_jpeg_sof_60000", "image_truncated", "image_fifo",
               "yaml_path_etc", "yaml_billion_laughs", "list_200000_lines", "label_over_one"]:
        add(F, "f_%s_train" % nm, build_for("train", nm))


# ---------------------------------------------------------------------------------------
# family g: COCO JSON for `coco_eval` and `eval --coco-gt --coco-dt`


def fam_g():
    F = "g_coco"

    def mk(name, mut_gt=None, mut_dt=None, expect="err", names=("gt.json", "dt.json"), binname="coco_eval",
           raw_gt=None, raw_dt=None, check_json=False, timeout=30, forbid=()):
        def build(d):
            gt, dt = coco_pair()
            if mut_gt:
                gt = mut_gt(gt) or gt
            if mut_dt:
                dt = mut_dt(dt) or dt
            for fn, obj, raw in [("gt.json", gt, raw_gt), ("dt.json", dt, raw_dt)]:
                p = os.path.join(d, fn)
                if callable(raw):
                    raw(p)
                elif raw is not None:
                    w(p, raw)
                else:
                    w(p, json.dumps(obj, allow_nan=True).encode())
            ins = [f for f in ["gt.json", "dt.json"] if os.path.isfile(os.path.join(d, f))]

            def check(d_, out, err):
                if not check_json:
                    return None
                p = os.path.join(d_, "out", "s.json")
                if not os.path.exists(p):
                    return "no summary json"
                try:
                    j = json.loads(r(p))
                except Exception as e:
                    return "summary json unreadable: %s" % e
                vals = j if isinstance(j, list) else list(j.values()) if isinstance(j, dict) else []
                flat = []
                for v in vals:
                    flat += v if isinstance(v, list) else [v]
                if any(isinstance(v, float) and (v != v or v > 1.0) for v in flat):
                    return "summary holds NaN or > 1: %s" % str(j)[:80]
                return None
            return Spec([binname, "--coco-gt", "gt.json", "--coco-dt", "dt.json", "--json", "out/s.json"],
                        inputs=ins, expect=expect, names=list(names), check=check, timeout=timeout, forbid=forbid)
        add(F, name, build)

    def setk(path, value, which="gt"):
        def f(o):
            cur = o
            for k in path[:-1]:
                cur = cur[k]
            if value is DEL:
                del cur[path[-1]]
            else:
                cur[path[-1]] = value
        return f
    DEL = object()
    mk("g_control", expect="ok", check_json=True)
    mk("g_control_eval", expect="ok", check_json=True, binname="eval")
    gt_muts = [
        ("images_object", ["images"], {}), ("images_missing", ["images"], DEL), ("annotations_missing", ["annotations"], DEL),
        ("categories_missing", ["categories"], DEL), ("image_id_2p64", ["images", 0, "id"], 18446744073709551616),
        ("image_id_float", ["images", 0, "id"], 1.5), ("image_id_1e308", ["images", 0, "id"], 1e308),
        ("image_id_negative", ["images", 0, "id"], -5), ("image_id_string", ["images", 0, "id"], "1"),
        ("bbox_three", ["annotations", 0, "bbox"], [1.0, 2.0, 3.0]), ("bbox_negative_w", ["annotations", 0, "bbox"], [1.0, 2.0, -30.0, 4.0]),
        ("bbox_1e308", ["annotations", 0, "bbox"], [1e308, 2.0, 1e308, 4.0]), ("bbox_null", ["annotations", 0, "bbox"], None),
        ("area_string_nan", ["annotations", 0, "area"], "NaN"), ("area_negative", ["annotations", 0, "area"], -1.0),
        ("iscrowd_2", ["annotations", 0, "iscrowd"], 2), ("ann_image_unknown", ["annotations", 0, "image_id"], 999),
        ("ann_category_unknown", ["annotations", 0, "category_id"], 77), ("category_id_huge", ["categories", 0, "id"], 2 ** 63),
        ("width_zero", ["images", 0, "width"], 0), ("segmentation_junk", ["annotations", 0, "segmentation"], {"counts": "!!", "size": [1]}),
    ]
    for nm, path, v in gt_muts:
        ex = "err"
        if nm in ("area_negative", "iscrowd_2", "width_zero", "segmentation_junk", "bbox_1e308", "category_id_huge", "image_id_negative",
                  "annotations_missing"):
            ex = "any"
        mk("g_gt_%s" % nm, mut_gt=setk(path, v), expect=ex, names=["gt.json"], check_json=True,
           forbid=["not a finite"] if "1e308" in nm else ())
    mk("g_gt_duplicate_image_ids", mut_gt=lambda g: g["images"].append(dict(g["images"][0])), names=["gt.json", "duplicate"], expect="any", check_json=True)
    mk("g_gt_duplicate_ann_ids", mut_gt=lambda g: g["annotations"].append(dict(g["annotations"][0])), names=["gt.json", "duplicate"], expect="any", check_json=True)
    mk("g_gt_json_NaN_token", raw_gt=json.dumps(coco_pair()[0]).replace("2000.0", "NaN").encode(), names=["gt.json"])
    mk("g_gt_deep_nesting", raw_gt=(json.dumps(coco_pair()[0])[:-1] + ', "info": ' + "[" * 100000 + "]" * 100000 + "}").encode(), names=["gt.json", "recursion"], expect="any", check_json=True)
    mk("g_gt_empty", raw_gt=b"", names=["gt.json"])
    mk("g_gt_bom", raw_gt=b"\xef\xbb\xbf" + json.dumps(coco_pair()[0]).encode(), names=["gt.json"], expect="any", check_json=True)
    mk("g_gt_top_level_array", raw_gt=b"[]", names=["gt.json"])
    mk("g_gt_fifo", raw_gt=lambda p: fifo(p), names=["gt.json"])
    mk("g_gt_dir", raw_gt=lambda p: os.makedirs(p), names=["gt.json"], binname="eval")
    mk("g_gt_fifo_eval", raw_gt=lambda p: fifo(p), names=["gt.json"], binname="eval")
    # detections
    mk("g_dt_object", mut_dt=lambda d: {"a": d}, names=["dt.json"])
    mk("g_dt_empty_list", mut_dt=lambda d: [], expect="any", names=["dt.json"], check_json=True)
    mk("g_dt_score_nan_string", mut_dt=lambda d: d[0].__setitem__("score", "NaN"), names=["dt.json", "score"])
    mk("g_dt_score_1e308", mut_dt=lambda d: d[0].__setitem__("score", 1e308), names=["dt.json", "score"], expect="any", check_json=True, forbid=["not a finite"])
    mk("g_dt_score_negative", mut_dt=lambda d: d[0].__setitem__("score", -1.0), names=["dt.json", "score"], expect="any", check_json=True)
    mk("g_dt_bbox_1e999", raw_dt=json.dumps(coco_pair()[1]).replace("50.0", "1e999", 1).encode(), names=["dt.json"])
    mk("g_dt_bbox_1e308", mut_dt=lambda d: d[0].__setitem__("bbox", [1e308, 1e308, 1e308, 1e308]), names=["dt.json", "bbox"], expect="any", check_json=True, forbid=["not a finite"])
    mk("g_dt_image_unknown", mut_dt=lambda d: d[0].__setitem__("image_id", 424242), names=["dt.json", "image"], expect="any", check_json=True)
    mk("g_dt_category_unknown", mut_dt=lambda d: d[0].__setitem__("category_id", 9), names=["dt.json", "categor"], expect="any", check_json=True)
    mk("g_dt_image_id_2p63", mut_dt=lambda d: d[0].__setitem__("image_id", 2 ** 63), names=["dt.json", "image"], expect="any", check_json=True)
    mk("g_dt_bbox_zero_wh", mut_dt=lambda d: d[0].__setitem__("bbox", [1.0, 1.0, 0.0, 0.0]), names=["dt.json"], expect="any", check_json=True)

    def million(p):
        rg = random.Random(7)
        with open(p, "w") as f:
            f.write("[")
            for k in range(10 ** 6):
                if k:
                    f.write(",")
                f.write('{"image_id":%d,"category_id":1,"bbox":[%.1f,%.1f,%.1f,%.1f],"score":%.6f}' % (
                    1 + k % 3, rg.uniform(0, 500), rg.uniform(0, 400), rg.uniform(1, 100), rg.uniform(1, 100), rg.random()))
            f.write("]")
    mk("g_dt_1e6_detections", raw_dt=million, names=["dt.json"], expect="any", check_json=True)
    mk("g_dt_1e6_detections_eval", raw_dt=million, names=["dt.json"], expect="any", check_json=True, binname="eval")
    mk("g_dt_deep_nesting", raw_dt=b"[" * 1000000 + b"]" * 1000000, names=["dt.json", "recursion"])
    mk("g_dt_fifo", raw_dt=lambda p: fifo(p), names=["dt.json"])


# ---------------------------------------------------------------------------------------
# family h: RealSense recordings for `deploy camera` and `deploy run --camera`


def cdr_str(text):
    t = text.encode() if isinstance(text, str) else text
    return b"\x00\x01\x00\x00" + struct.pack("<I", len(t) + 1) + t + b"\x00"


def db_edit(path, fn):
    c = sqlite3.connect(path)
    fn(c)
    c.commit()
    c.close()


def set_topic_text(topic_suffix, text):
    def fn(c):
        tid = [r_[0] for r_ in c.execute("select id, name from topics") if r_[1].endswith(topic_suffix)]
        for t in tid:
            c.execute("update messages set data = ? where topic_id = ?", (cdr_str(text), t))
    return fn


def fam_h():
    F = "h_recordings"
    good = r(base("rec", "orchard.db3"))
    truth = json.loads(r(base("rec", "orchard_truth.json")))
    EXT = "Color_0/tf/ref_1"
    rot_id = "1.000000,0.000000,0.000000,0.000000,1.000000,0.000000,0.000000,0.000000,1.000000"

    def ext(rot, tr):
        return "rotation=%s;translation=%s" % (rot, tr)

    def cam(name, prep, expect="err", names=("rec.db3",), binname="camera", truth_fn=None, outs_extra=(), check=None):
        def build(d):
            p = os.path.join(d, "rec.db3")
            prep(d, p)
            ins = ["rec.db3"] if os.path.isfile(p) else []
            if binname == "camera":
                argv = ["deploy", "camera", "--camera", "rec.db3", "--json", "out/c.json"]
            else:
                t = json.loads(json.dumps(truth))
                if truth_fn:
                    t = truth_fn(t) or t
                tp = os.path.join(d, "truth.json")
                if isinstance(t, (bytes, str)):
                    w(tp, t if isinstance(t, bytes) else t.encode())
                elif t is not None:
                    w(tp, json.dumps(t).encode())
                ins += ["truth.json"] if os.path.isfile(tp) else []
                argv = ["deploy", "run", "--camera", "rec.db3", "--camera-truth", "truth.json", "--json", "out/s.json"]
            os.makedirs(os.path.join(d, "out"), exist_ok=True)
            return Spec(argv, inputs=ins, outs=["out"] + list(outs_extra), expect=expect, names=list(names), check=check)
        add(F, name, build)

    def write_good(d, p):
        w(p, good)

    control = {}

    def same_as_control(d, out, err):
        """exit 0: the JSON must equal what the intact recording gives."""
        if "c" not in control:
            t = os.path.join(WORK, "_control_h")
            shutil.rmtree(t, ignore_errors=True)
            os.makedirs(t)
            w(os.path.join(t, "rec.db3"), good)
            subprocess.run([os.path.join(BIN, "deploy"), "camera", "--camera", "rec.db3", "--json", "c.json"], cwd=t,
                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            control["c"] = json.loads(r(os.path.join(t, "c.json")))
            shutil.rmtree(t, ignore_errors=True)
        p = os.path.join(d, "out", "c.json")
        if not os.path.exists(p):
            return "no JSON written"
        got = json.loads(r(p))
        return None if got == control["c"] else "JSON differs from the intact recording's"

    def then(fn):
        def prep(d, p):
            w(p, good)
            db_edit(p, fn)
        return prep
    cam("h_control", write_good, expect="ok")
    cam("h_control_run", write_good, expect="ok", binname="run")
    for o in [0, 100, 4096, 8192, 16384, len(good) - 1]:
        cam("h_trunc_%d" % o, lambda d, p, o=o: w(p, good[:o]), names=["rec.db3"], expect="any" if o == len(good) - 1 else "err",
            check=same_as_control)
    cam("h_trunc_8192_run", lambda d, p: w(p, good[:8192]), binname="run")
    cam("h_dir", lambda d, p: os.makedirs(p), names=["rec.db3", "folder"])
    cam("h_dir_run", lambda d, p: os.makedirs(p), names=["rec.db3", "folder"], binname="run")
    cam("h_fifo", lambda d, p: fifo(p), names=["rec.db3", "FIFO"])
    cam("h_fifo_run", lambda d, p: fifo(p), names=["rec.db3", "FIFO"], binname="run")
    cam("h_dev_zero_link", lambda d, p: os.symlink("/dev/zero", p))
    cam("h_zero_bytes", lambda d, p: w(p, b""))
    cam("h_garbage", lambda d, p: w(p, random.Random(11).randbytes(24576)))
    cam("h_text_file", lambda d, p: w(p, b"this is not a recording\n" * 100))
    cam("h_empty_sqlite", lambda d, p: db_edit(p, lambda c: c.execute("create table x(a)")), names=["rec.db3", "topics", "messages"])
    cam("h_no_messages_table", then(lambda c: c.execute("drop table messages")), names=["rec.db3", "messages"])
    cam("h_topics_wrong_schema", then(lambda c: (c.execute("drop table topics"), c.execute("create table topics(id, name)"))), names=["rec.db3", "topics", "type"])
    cam("h_no_color_frames", then(lambda c: c.execute("delete from messages where topic_id = 20")), names=["rec.db3", "color", "Color"])
    cam("h_no_depth_topic", then(lambda c: c.execute("delete from topics where id = 15")), names=["rec.db3", "depth", "Depth"], expect="any")
    # extrinsics
    for nm, e_ in [("zero", ext(",".join(["0.000000"] * 9), "-0.015,0,0")),
                   ("scaled_x1000", ext(",".join(["1000.000000" if i in (0, 4, 8) else "0.000000" for i in range(9)]), "-0.015,0,0")),
                   ("mirrored", ext("-1.000000,0,0,0,1.000000,0,0,0,1.000000", "-0.015,0,0")),
                   ("translation_1e308", ext(rot_id, "1e308,0,0")),
                   ("translation_nan", ext(rot_id, "nan,0,0")),
                   ("rotation_inf", ext("inf,0,0,0,1,0,0,0,1", "0,0,0")),
                   ("short_list", ext("1,0,0", "0,0,0")),
                   ("garbled", "rotation=hello;translation=world"),
                   ("empty", "")]:
        cam("h_extrinsics_%s" % nm, then(set_topic_text(EXT, e_)), names=["rec.db3", "extrinsics", "rotation", "translation"])
        if nm in ("zero", "scaled_x1000", "mirrored", "translation_1e308"):
            cam("h_extrinsics_%s_run" % nm, then(set_topic_text(EXT, e_)), names=["rec.db3", "extrinsics", "rotation", "translation"], binname="run")
    cam("h_extrinsics_missing", then(lambda c: c.execute("delete from messages where topic_id = 23")), names=["rec.db3", "extrinsics"])
    # intrinsics and depth units
    def cinfo(fx=None, wh=None):
        """CameraInfo (CDR) of the depth stream with K[0] = fx and/or (width, height) replaced."""
        def fn(c):
            tid = [r_[0] for r_ in c.execute("select id, name from topics") if r_[1].endswith("Depth_0/image/camera_info")][0]
            for mid, data in list(c.execute("select id, data from messages where topic_id = ?", (tid,))):
                b = bytearray(data)
                if wh is not None:
                    i = b.find(b"\x30\x00\x00\x00\x40\x00\x00\x00")
                    b[i:i + 8] = struct.pack("<II", wh[1], wh[0])
                if fx is not None:
                    i = b.find(struct.pack("<d", 100.0))
                    b[i:i + 8] = struct.pack("<d", fx)
                c.execute("update messages set data = ? where id = ?", (bytes(b), mid))
        return fn
    for nm, fx, wh in [("fx_zero", 0.0, None), ("fx_nan", float("nan"), None), ("fx_negative", -100.0, None),
                       ("fx_1e308", 1e308, None), ("width_zero", None, (0, 48)), ("size_4e9", None, (4000000000, 4000000000)),
                       ("size_65535", None, (65535, 65535))]:
        cam("h_intrinsics_%s" % nm, then(cinfo(fx, wh)), names=["rec.db3", "intrinsics", "fx", "width", "camera_info"],
            check=(lambda d, o, e: "exit 0 on hostile intrinsics (unchanged output?)"))
    def text_only(txt):
        def fn(c):
            tid = [r_[0] for r_ in c.execute("select id, name from topics") if r_[1].endswith("Depth_0/image/camera_info")][0]
            c.execute("delete from messages where topic_id = ?", (tid,))
            set_topic_text("Depth_0/camera_info", txt)(c)
        return fn
    for nm, txt in [("text_fx_zero", "width=64;height=48;fx=0;ppx=32;fy=100;ppy=24;model=None;coeffs=0,0,0,0,0"),
                    ("text_width_huge", "width=4000000000;height=4000000000;fx=100;ppx=32;fy=100;ppy=24;model=None;coeffs=0,0,0,0,0")]:
        cam("h_intrinsics_%s" % nm, then(text_only(txt)), names=["rec.db3", "intrinsics", "fx", "width", "camera_info"])
    for nm, txt in [("zero", "0.000000"), ("negative", "-0.001"), ("nan", "nan"), ("1e308", "1e308"), ("garbage", "mm")]:
        cam("h_depth_units_%s" % nm, then(set_topic_text("Depth_Units/value", txt)), names=["rec.db3", "Depth_Units", "depth units", "units"])
    cam("h_depth_png_garbage", then(lambda c: c.execute("update messages set data = ? where id = 15", (b"\x00\x01\x00\x00" + random.Random(1).randbytes(400),))),
        names=["rec.db3", "depth", "frame"])
    # sqlite side files: WAL mode, a hot journal beside the recording
    def wal(d, p):
        w(p, good)
        c = sqlite3.connect(p)
        c.execute("pragma journal_mode=wal")
        c.close()
    cam("h_wal_mode", wal, expect="any", check=same_as_control)
    def hot_journal(d, p):
        w(p, good)
        w(p + "-journal", b"\xd9\xd5\x05\xf9\x20\xa1\x63\xd7" + random.Random(3).randbytes(4000))
    cam("h_hot_journal", hot_journal, expect="any", check=same_as_control)
    def hot_wal(d, p):
        wal(d, p)
        w(p + "-wal", random.Random(5).randbytes(8192))
    cam("h_garbage_wal_beside", hot_wal, expect="any", check=same_as_control)
    # truth files for `deploy run`
    for nm, fn in [("frames_empty", lambda t: t.__setitem__("frames", [])),
                   ("bbox_1e308", lambda t: t["frames"][0]["fruits"][0].__setitem__("bbox", [1e308, 0, 1e308, 10])),
                   ("radius_negative", lambda t: t["frames"][0]["fruits"][0].__setitem__("radius_mm", -40.0)),
                   ("center_1e308", lambda t: t["frames"][0]["fruits"][0].__setitem__("center_mm", [1e308, 0, 700])),
                   ("fruits_100000", lambda t: t["frames"][0].__setitem__("fruits", t["frames"][0]["fruits"] * 100000)),
                   ("not_json", lambda t: b"{frames: nope"),
                   ("deep_nesting", lambda t: b"[" * 200000 + b"]" * 200000)]:
        cam("h_truth_%s_run" % nm, write_good, binname="run", truth_fn=fn, names=["truth.json", "bbox", "radius", "center", "fruits", "frames"],
            expect="any" if nm in ("frames_empty", "fruits_100000", "center_1e308") else "err")
    def truth_fifo(d, p):
        w(p, good)
    def run_truth_fifo(d):
        w(os.path.join(d, "rec.db3"), good)
        fifo(os.path.join(d, "truth.json"))
        return Spec(["deploy", "run", "--camera", "rec.db3", "--camera-truth", "truth.json"], inputs=["rec.db3"], names=["truth.json"])
    add(F, "h_truth_fifo_run", run_truth_fifo)


# ---------------------------------------------------------------------------------------
# family i: the AUBO JSON-RPC simulator (`deploy aubo-sim`)

AUBO_TOKEN_PREFIX = "33535454353536643454"
AUBO_TOKEN_SUFFIX = "43435463466335333566235443434253142434333426365553"


def aubo_token(pw):
    return AUBO_TOKEN_PREFIX + "".join(chr(ord("0") + bin(b).count("1")) for b in pw.encode()) + AUBO_TOKEN_SUFFIX


def frame(body):
    b = body if isinstance(body, bytes) else body.encode()
    return b"SOF\x01" + struct.pack(">I", len(b)) + b


class Aubo:
    def __init__(self, addr, timeout=5.0):
        self.s = socket.create_connection(addr, timeout=timeout)
        self.s.settimeout(timeout)
        self.n = 0

    def send(self, raw):
        self.s.sendall(raw)

    def read(self):
        """One reply frame as JSON; None on close; raises socket.timeout."""
        hdr = b""
        while len(hdr) < 8:
            c = self.s.recv(8 - len(hdr))
            if not c:
                return None
            hdr += c
        n = struct.unpack(">I", hdr[4:8])[0]
        body = b""
        while len(body) < n:
            c = self.s.recv(min(1 << 20, n - len(body)))
            if not c:
                return None
            body += c
        return json.loads(body)

    def login(self, user="aubo", pw="123456"):
        self.send(frame("__login__\n%s\n%s\n0.24.0\n" % (user, aubo_token(pw))))
        return self.read()

    def call(self, method, params=None, raw_params=None):
        self.n += 1
        body = '{"jsonrpc":"2.0","id":%d,"method":%s%s}' % (
            self.n, json.dumps(method),
            (',"params":' + raw_params) if raw_params is not None else
            ((',"params":' + json.dumps(params)) if params is not None else ""))
        self.send(frame(body))
        return self.read()

    def close(self):
        try:
            self.s.close()
        except OSError:
            pass


START = None


def fam_i():
    F = "i_aubo"

    def server_case(name, action, expect="err", words=(), server_args=(), health=True, forbid=("not a finite",)):
        """action(addr, d) -> (reply or None, note); expect: 'err' an error reply, 'ok' a result,
        'any' either, 'hangup' the connection closed (after an error frame or not)."""
        def build(d):
            t0 = time.time()
            argv = ["deploy", "aubo-sim", "--listen", "127.0.0.1:0", "--time-scale", "10"] + list(server_args)
            p = spawn(argv, d, log=name + ".srv")
            addr = None
            base_log = p._logs[2]
            deadline = time.time() + 10
            while time.time() < deadline and addr is None:
                time.sleep(0.05)
                try:
                    txt = open(base_log + ".out").read() + open(base_log + ".err").read()
                except OSError:
                    txt = ""
                m = re.search(r"listening on (\S+):(\d+)", txt)
                if m:
                    addr = (m.group(1), int(m.group(2)))
                if p.poll() is not None:
                    break
            cls, note, line = None, "", ""
            reply = None
            if addr is None:
                rc, to, out, err, _ = reap(p, 1)
                return Result("unclear", rc, first_line(err, out), time.time() - t0, "server did not start", cmdline(argv, d))
            try:
                reply, note = action(addr, d)
            except socket.timeout:
                cls, note = "hang", "no reply in 5 s"
            except (ConnectionError, OSError) as e:
                reply, note = None, "connection: %s" % e
            # the server must still answer a good call, on a new connection
            alive_note = ""
            if health:
                try:
                    c = Aubo(addr)
                    c.login()
                    rep = c.call("rob1.RobotState.getJointPositions")
                    c.close()
                    if not rep or "result" not in rep:
                        alive_note = "health call got %s" % str(rep)[:60]
                except socket.timeout:
                    alive_note = "health call: no reply in 5 s"
                except OSError as e:
                    alive_note = "health call: %s" % e
            died = p.poll()
            try:
                os.killpg(p.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            rc, _, out, err, _ = reap(p, 5)
            line = first_line(err, out)
            msg = ""
            if isinstance(reply, dict) and "error" in reply:
                msg = str(reply["error"].get("message", ""))
                line = ("reply %s: %s" % (reply["error"].get("code"), msg))[:120]
            elif isinstance(reply, dict):
                line = ("reply result: %s" % json.dumps(reply.get("result")))[:120]
            if "panicked at" in err:
                cls = "panic"
                note = (note + "; " if note else "") + [l for l in err.splitlines() if "panicked" in l][0][:100]
            elif died is not None:
                cls = "signal" if died < 0 else "panic" if died == 101 else "unclear"
                note = (note + "; " if note else "") + "server exited %s" % died
            elif cls is None and alive_note:
                cls, note = "hang", alive_note
            elif cls is None:
                if isinstance(reply, dict) and "error" in reply and reply["error"].get("code") == -32603:
                    cls, note = "panic", "caught panic: " + msg[:80]
                elif expect == "err":
                    if not (isinstance(reply, dict) and "error" in reply):
                        cls = "silent"
                        note = note or ("accepted: %s" % str(reply)[:80])
                    elif words and not any(w_.lower() in msg.lower() for w_ in words):
                        cls, note = "unclear", "message names none of " + "|".join(words)
                    elif any(f in msg for f in forbid):
                        cls, note = "unclear", "message says %r" % [f for f in forbid if f in msg][0]
                    else:
                        cls = "ok"
                elif expect == "hangup":
                    cls = "ok"
                elif expect == "ok":
                    cls = "ok" if isinstance(reply, dict) and "result" in reply else "unclear"
                    if cls != "ok":
                        note = note or "a legal call refused: %s" % str(reply)[:80]
                else:
                    cls = "ok"
            return Result(cls, rc if died is None else died, line, time.time() - t0, note, cmdline(argv, d) + "  # " + name)
        add(F, name, build)

    def one(method, params=None, raw_params=None, login=True):
        def act(addr, d):
            c = Aubo(addr)
            if login:
                c.login()
            rep = c.call(method, params, raw_params)
            c.close()
            return rep, ""
        return act

    def raw(data, expect_reply=True, login=True):
        def act(addr, d):
            c = Aubo(addr)
            if login:
                c.login()
            try:
                c.send(data)
            except OSError as e:
                c.close()
                return None, "send: %s" % e
            try:
                rep = c.read() if expect_reply else None
            except (ConnectionError, OSError):
                rep = None
            c.close()
            return rep, ""
        return act

    MJ = "rob1.MotionControl.moveJoint"
    ML = "rob1.MotionControl.moveLine"
    q = [0.5, 0.0, 0.0, 0.0, 0.0, 0.0]

    def mj(**kw):
        p = {"q": q, "v": 0.8, "a": 1.2, "blend_radius": 0.0, "duration": 0.0}
        p.update(kw)
        return p
    # framing
    server_case("i_frame_bad_magic", raw(b"XYZ\x01\x00\x00\x00\x02{}"), expect="any")
    server_case("i_frame_version_2", raw(b"SOF\x02\x00\x00\x00\x02{}"), expect="any")
    server_case("i_frame_len_4G", raw(b"SOF\x01\xff\xff\xff\xff"), expect="any")
    server_case("i_frame_len_100MB_announced", raw(b"SOF\x01" + struct.pack(">I", 100 << 20) + b"{"), expect="any")

    def line_100mb(addr, d):
        c = Aubo(addr, timeout=10)
        c.login()
        chunk = b'{"jsonrpc":"2.0","id":1,"method":"' + b"x" * (1 << 20)
        sent = 0
        try:
            for _ in range(100):
                c.send(chunk)
                sent += len(chunk)
            c.send(b'"}\n')
        except OSError as e:
            c.close()
            return None, "server closed after %d MB (%s)" % (sent >> 20, type(e).__name__)
        try:
            rep = c.read()
        except OSError:
            rep = None
        c.close()
        return rep, "sent %d MB" % (sent >> 20)
    server_case("i_line_100MB_unframed", line_100mb, expect="any")

    def big_framed(addr, d):
        c = Aubo(addr, timeout=10)
        c.login()
        body = '{"jsonrpc":"2.0","id":1,"method":"rob1.RobotState.getJointPositions","params":{"pad":"%s"}}' % ("p" * (15 << 20))
        c.send(frame(body))
        rep = c.read()
        c.close()
        return rep, ""
    server_case("i_frame_15MB_body", big_framed, expect="any")

    def cut(data, keep_open=False):
        def act(addr, d):
            c = Aubo(addr)
            c.login()
            c.send(data)
            if keep_open:
                # the slow client stays; another connection must be served meanwhile
                c2 = Aubo(addr)
                c2.login()
                rep = c2.call("rob1.RobotState.getJointPositions")
                c2.close()
                c.close()
                return ({"result": rep.get("result")} if rep and "result" in rep else {"error": {"message": "second client got %s" % rep}}), ""
            c.close()
            time.sleep(0.2)
            return None, ""
        return act
    server_case("i_disconnect_mid_header", cut(b"SO"), expect="any")
    server_case("i_disconnect_mid_body", cut(b"SOF\x01\x00\x00\x03\xe8" + b"{" * 10), expect="any")
    server_case("i_slow_client_mid_body", cut(b"SOF\x01\x00\x00\x03\xe8" + b"{" * 10, keep_open=True), expect="ok")
    server_case("i_zero_length_body", raw(frame(b"")), words=["parse"])
    server_case("i_malformed_json", raw(frame(b'{"jsonrpc":"2.0","id":1,"method":')), words=["parse"])
    server_case("i_non_utf8_body", raw(frame(b"\xff\xfe\xfd")), words=["parse"])
    server_case("i_json_batch_array", raw(frame(b'[{"jsonrpc":"2.0","id":1,"method":"getRobotNames"}]')), expect="any")
    server_case("i_json_deep_nesting", raw(frame(b"[" * 100000 + b"]" * 100000)), words=["parse", "recursion"])
    server_case("i_json_nan_token", one(MJ, raw_params='{"q":[NaN,0,0,0,0,0],"v":1,"a":1}'), words=["parse"])
    server_case("i_json_1e400", one(MJ, raw_params='{"q":[0.5,0,0,0,0,0],"v":1e400,"a":1}'), words=["parse", "v", "range"])
    server_case("i_call_before_login", one("rob1.RobotState.getJointPositions", login=False), words=["logged in", "login"])
    server_case("i_move_before_login", one(MJ, mj(), login=False), words=["logged in", "login"])

    def bad_login(user, pw):
        def act(addr, d):
            c = Aubo(addr)
            rep = c.login(user, pw)
            c.close()
            return rep, ""
        return act
    server_case("i_login_wrong_password", bad_login("aubo", "nope"), words=["login"])
    server_case("i_login_user_1MB", bad_login("u" * (1 << 20), "123456"), words=["login"])
    server_case("i_login_no_newlines", raw(frame(b"__login__"), login=False), expect="any")
    # parameters
    for nm, params, raw_p, words in [
            ("q_string", mj(q="0.5,0,0,0,0,0"), None, ["q"]), ("q_five", mj(q=q[:5]), None, ["q"]),
            ("q_seven", mj(q=q + [0.0]), None, ["q"]), ("q_nested", mj(q=[q]), None, ["q"]),
            ("v_string", mj(v="fast"), None, ["v"]), ("v_null", mj(v=None), None, ["v"]),
            ("params_list", None, json.dumps([q, 0.8, 1.2, 0.0, 0.0]), ["param", "q"]),
            ("params_missing", None, None, ["param", "q"]), ("params_number", None, "42", ["param", "q"]),
            ("v_1e-300", mj(v=1e-300, a=1.0), None, ["v", "would take"]), ("v_5e-324", mj(v=5e-324, a=1.0), None, ["v", "would take"]),
            ("a_1e-300", mj(v=1.0, a=1e-300), None, ["a", "would take"]), ("va_1e-12", mj(v=1e-12, a=1e-12), None, ["would take"]),
            ("v_1e308", mj(v=1e308), None, ["v"]), ("a_1e308", mj(a=1e308), None, ["a"]), ("v_negative", mj(v=-1.0), None, ["v"]),
            ("v_zero", mj(v=0.0), None, ["v"]), ("q_1e308", mj(q=[1e308, 0, 0, 0, 0, 0]), None, ["J1"]),
            ("q_neg_1e308", mj(q=[0, 0, -1e308, 0, 0, 0]), None, ["J3"]),
            ("duration_1e308", mj(duration=1e308), None, ["duration"]), ("blend_negative", mj(blend_radius=-0.1), None, ["blend_radius"]),
            ("q_wrong_types_mixed", mj(q=[0.5, "a", None, True, {}, []]), None, ["q"])]:
        if nm == "params_missing":
            server_case("i_movejoint_%s" % nm, one(MJ), words=words)
        elif raw_p is not None:
            server_case("i_movejoint_%s" % nm, one(MJ, raw_params=raw_p), words=words, expect="any" if nm == "params_list" else "err")
        else:
            server_case("i_movejoint_%s" % nm, one(MJ, params), words=words)
    pose_start = None
    server_case("i_moveline_pose_1e308", one(ML, {"pose": [1e308, 0, 0.4, 0, 0, 0], "v": 0.1, "a": 0.5}), words=["pose", "reach", "x", "IK", "ik"])
    server_case("i_moveline_pose_nan_string", one(ML, {"pose": ["nan", 0, 0.4, 0, 0, 0], "v": 0.1, "a": 0.5}), words=["pose"])
    server_case("i_moveline_v_5e-324", one(ML, {"pose": [0.3, 0, 0.4, 0, 0, 0], "v": 5e-324, "a": 0.5}), words=["v", "would take", "reach"])
    server_case("i_stopjoint_acc_5e-324", one("rob1.MotionControl.stopJoint", {"acc": 5e-324}), expect="any", words=["acc"])
    server_case("i_stopjoint_acc_1e308", one("rob1.MotionControl.stopJoint", {"acc": 1e308}), words=["acc"])
    server_case("i_method_1MB", one("rob1." + "M" * (1 << 20)), words=["method"])
    server_case("i_method_unknown", one("rob1.MotionControl.selfDestruct"), words=["method"])
    server_case("i_id_object", raw(frame(b'{"jsonrpc":"2.0","id":{"a":[1,2]},"method":"getRobotNames"}')), expect="any")

    def stop_during_move(acc_call):
        def act(addr, d):
            c = Aubo(addr)
            c.login()
            # a slow legal move (about 20 s of simulated time at x10: 2 s of wall time)
            r1 = c.call(MJ, {"q": [1.5, 0, 0, 0, 0, 0], "v": 0.1, "a": 0.5})
            if not r1 or "result" not in r1:
                c.close()
                return {"error": {"message": "the legal move was refused: %s" % r1}}, ""
            time.sleep(0.3)
            t = time.time()
            r2 = c.call(*acc_call)
            dt = time.time() - t
            steady = None
            for _ in range(60):
                s_ = c.call("rob1.RobotState.isSteady")
                if s_ and s_.get("result") is True:
                    steady = time.time() - t
                    break
                time.sleep(0.1)
            c.close()
            if steady is None:
                return {"error": {"message": "the arm still moves 6 s after the stop"}}, "stop replied in %.3f s" % dt
            if dt > 1.0:
                return {"error": {"message": "the stop waited %.1f s" % dt}}, ""
            return r2, "stop replied in %.3f s, steady after %.2f s" % (dt, steady)
        return act
    server_case("i_stopmove_during_move", stop_during_move(("rob1.MotionControl.stopMove", {"quick": True, "all_tasks": True})), expect="ok")
    server_case("i_stopjoint_tiny_acc_during_move", stop_during_move(("rob1.MotionControl.stopJoint", {"acc": 5e-324})), expect="ok")

    def disconnect_mid_call(addr, d):
        c = Aubo(addr)
        c.login()
        c.send(frame(json.dumps({"jsonrpc": "2.0", "id": 1, "method": MJ, "params": {"q": [0.2, 0, 0, 0, 0, 0], "v": 0.5, "a": 1.0}})))
        c.close()
        time.sleep(0.3)
        return None, ""
    server_case("i_disconnect_mid_call", disconnect_mid_call, expect="any")

    def many_conns(addr, d):
        cs = []
        try:
            for _ in range(300):
                cs.append(socket.create_connection(addr, timeout=5))
        except OSError as e:
            pass
        n = len(cs)
        c = Aubo(addr)
        c.login()
        rep = c.call("rob1.RobotState.getJointPositions")
        c.close()
        for x in cs:
            x.close()
        return rep, "%d idle connections open" % n
    server_case("i_300_idle_connections", many_conns, expect="ok")

    def queue_flood(addr, d):
        c = Aubo(addr)
        c.login()
        last = None
        for i in range(200):
            last = c.call(MJ, {"q": [0.5 if i % 2 == 0 else 0.4, 0, 0, 0, 0, 0], "v": 1.0, "a": 3.0})
            if last and "error" in last:
                break
        c.close()
        return last, ""
    server_case("i_queue_flood_200_moves", queue_flood, expect="any", words=["queue"])
    # the CLI of the simulator: refused at start, or served (then one call is made and the
    # inputs, device nodes and the frame log are checked)
    def cli_case(name, args, prep=None, expect="err", names=(), inputs=(), devnodes=(), forbid=()):
        def build(d):
            if prep:
                prep(d)
            t0 = time.time()
            argv = ["deploy"] + list(args)
            before = {i: sha(os.path.join(d, i)) for i in inputs}
            p = spawn(argv, d, log=name)
            base_log = p._logs[2]
            addr, deadline = None, time.time() + 3
            while time.time() < deadline and addr is None and p.poll() is None:
                time.sleep(0.05)
                m = re.search(r"listening on (\S+):(\d+)", open(base_log + ".out").read() + open(base_log + ".err").read())
                if m:
                    addr = (m.group(1), int(m.group(2)))
            served_note = ""
            if addr is not None:
                try:
                    c = Aubo(addr)
                    c.login()
                    c.call("rob1.RobotState.getJointPositions")
                    c.close()
                    served_note = "served a call"
                except OSError as e:
                    served_note = "call failed: %s" % e
            running = p.poll() is None
            if running:
                os.killpg(p.pid, signal.SIGKILL)
            rc, _, out, err, _ = reap(p, 5)
            line = first_line(err, out)
            secs = time.time() - t0
            changed = [i for i in inputs if sha(os.path.join(d, i)) != before[i]]
            bad_dev = [x for x in devnodes if not stat.S_ISCHR(os.lstat(os.path.join(d, x)).st_mode)]
            cmd = cmdline(argv, d)
            if "panicked at" in err:
                return Result("panic", rc, line, secs, "", cmd)
            if changed or bad_dev:
                return Result("clobber", "killed" if running else rc, line, secs,
                              "; ".join(["input changed: " + ",".join(changed)] if changed else [] +
                                        (["device node replaced: " + ",".join(bad_dev)] if bad_dev else [])) + "; " + served_note, cmd)
            if running and addr is None:
                return Result("hang", "killed", line, secs, "blocked before listening (no 'listening on' in 3 s)", cmd)
            if running:
                if expect == "err":
                    return Result("silent", "killed", line, secs, "accepted and served: " + served_note, cmd)
                return Result("ok", "killed", line, secs, "served: " + served_note, cmd)
            if rc in (1, 2) and (not names or any(n.lower() in (err + out).lower() for n in names)):
                if any(f in err for f in forbid):
                    return Result("unclear", rc, line, secs, "message says %r" % forbid[0], cmd)
                return Result("ok", rc, line, secs, "", cmd)
            return Result("unclear", rc, line, secs, "exit %s" % rc, cmd)
        add(F, name, build)

    L = ["aubo-sim", "--listen", "127.0.0.1:0"]
    cli_case("i_cli_time_scale_zero", L + ["--time-scale", "0"], names=["time-scale"])
    cli_case("i_cli_time_scale_nan", L + ["--time-scale", "nan"], names=["time-scale"])
    cli_case("i_cli_time_scale_1e308", L + ["--time-scale", "1e308"], names=["time-scale"], forbid=["not a finite"])
    cli_case("i_cli_time_scale_5e-324", L + ["--time-scale", "5e-324"], expect="any", names=["time-scale"])
    cli_case("i_cli_listen_bad_addr", ["aubo-sim", "--listen", "999.1.1.1:99999"], names=["listen", "999.1.1.1"])
    cli_case("i_cli_log_frames_fifo", L + ["--log-frames", "log.jsonl"], prep=lambda d: fifo(os.path.join(d, "log.jsonl")),
             names=["log.jsonl"])
    cli_case("i_cli_log_frames_is_robot_config", ["--robot-config", "robot.toml"] + L + ["--log-frames", "robot.toml"],
             prep=lambda d: w(os.path.join(d, "robot.toml"), b"# robot config\n"), names=["robot.toml"], inputs=["robot.toml"])
    cli_case("i_cli_log_frames_dev_full", L + ["--log-frames", "full.jsonl"], prep=lambda d: devnode(os.path.join(d, "full.jsonl"), 7),
             names=["full.jsonl"], devnodes=["full.jsonl"])
    cli_case("i_cli_log_frames_dir", L + ["--log-frames", "logdir"], prep=lambda d: os.makedirs(os.path.join(d, "logdir")),
             names=["logdir"])


# ---------------------------------------------------------------------------------------
# family j: resume and signals


def weights_digest(path):
    b = r(path)
    n = struct.unpack("<Q", b[:8])[0]
    h = json.loads(b[8:8 + n])
    h.pop("__metadata__", None)
    return hashlib.sha256(json.dumps(h, sort_keys=True).encode() + b[8 + n:]).hexdigest()


REF = {}


def reference_digest():
    """Final weights of an uninterrupted 4-epoch run (the same config every signal case uses)."""
    if "d" not in REF:
        d = os.path.join(WORK, "_ref_j")
        shutil.rmtree(d, ignore_errors=True)
        os.makedirs(d)
        ds_copy(d)
        tiny_cfg(d, text=TINY_TOML.replace("epochs = 1", "epochs = 4"))
        subprocess.run([os.path.join(BIN, "train"), "--config", "tiny.toml", "--runs", "runs"], cwd=d,
                       stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, preexec_fn=limits, timeout=120)
        REF["d"] = weights_digest(os.path.join(d, "runs", "h", "weights", "last.safetensors"))
        shutil.rmtree(d, ignore_errors=True)
    return REF["d"]


def fam_j():
    F = "j_resume_signals"
    RUN = "runs/h"

    def resume_case(name, mut, expect="err", names=(), extra=(), check=None, prep_full=False):
        def build(d):
            shutil.copytree(base("run1", "ds"), os.path.join(d, "ds"), ignore=shutil.ignore_patterns("*.cache"))
            shutil.copytree(base("run1", "runs"), os.path.join(d, "runs"))
            cp(base("run1", "tiny.toml"), os.path.join(d, "tiny.toml"))
            mut(d)
            ins = [p for p in ["runs/h/config.toml", "tiny.toml", "ds/data.yaml"] if os.path.isfile(os.path.join(d, p))]
            names_ = list(names)

            def ck(d_, out, err):
                st = os.path.join(d_, RUN, "state.json")
                try:
                    j = json.loads(r(st))
                except Exception:
                    return "state.json unreadable after exit 0"
                if check:
                    return check(d_, j, out, err)
                return None
            return Spec(["train", "--resume", RUN] + list(extra), inputs=ins if expect != "ok" else [p for p in ins if "runs/" not in p],
                        outs=["runs", "ds/labels.train.cache", "ds/labels.val.cache", "ds/labels.test.cache", "datasets"],
                        expect=expect, names=names_, check=ck, timeout=120)
        add(F, name, build)

    def edit_json(rel, fn):
        def mut(d):
            p = os.path.join(d, RUN, rel)
            j = json.loads(r(p))
            out = fn(j)
            w(p, (out if isinstance(out, bytes) else json.dumps(j)).encode() if not isinstance(out, bytes) else out)
        return mut

    def put(rel, data):
        return lambda d: w(os.path.join(d, RUN, rel), data)

    def finished(d_, j, out, err):
        return None if j.get("epochs_done") == 2 else "epochs_done %s after resume" % j.get("epochs_done")

    resume_case("j_resume_control", lambda d: None, expect="ok", check=finished)
    resume_case("j_state_epochs_huge", edit_json("state.json", lambda j: j.__setitem__("epochs_done", 99999999999)), names=["state.json", "epochs"])
    resume_case("j_state_epochs_negative", edit_json("state.json", lambda j: j.__setitem__("epochs_done", -1)), names=["state.json", "epochs_done"])
    resume_case("j_state_epochs_string", edit_json("state.json", lambda j: j.__setitem__("epochs_done", "one")), names=["state.json", "epochs_done"])
    resume_case("j_state_checkpoint_outside", edit_json("state.json", lambda j: j.__setitem__("checkpoint", "../../../../../etc")), names=["state.json", "checkpoint", "etc"])
    resume_case("j_state_checkpoint_missing", edit_json("state.json", lambda j: j.__setitem__("checkpoint", "ckpt/epoch-7")), names=["state.json", "checkpoint", "epoch-7"])
    resume_case("j_state_anchors_nan", edit_json("state.json", lambda j: j.__setitem__("anchors", "NaN")), names=["state.json", "anchors"])
    resume_case("j_state_hash_changed", edit_json("state.json", lambda j: j.__setitem__("config_hash", "0000000000000000")), names=["state.json", "config", "hash"])
    resume_case("j_state_garbage", put("state.json", random.Random(8).randbytes(300)), names=["state.json"])
    resume_case("j_state_empty", put("state.json", b""), names=["state.json"])
    resume_case("j_state_deep_nesting", put("state.json", b"[" * 100000 + b"]" * 100000), names=["state.json"])
    resume_case("j_state_fifo", lambda d: (os.remove(os.path.join(d, RUN, "state.json")), fifo(os.path.join(d, RUN, "state.json"))), names=["state.json"])
    resume_case("j_state_missing", lambda d: os.remove(os.path.join(d, RUN, "state.json")), names=["state.json"])

    def cfg_edit(fn):
        def mut(d):
            p = os.path.join(d, RUN, "config.toml")
            w(p, fn(r(p).decode()).encode())
        return mut
    resume_case("j_config_epochs_changed", cfg_edit(lambda t: re.sub(r"epochs = \d+", "epochs = 3", t)), expect="any", names=["config.toml"],
                check=lambda d_, j, o, e: None if j.get("epochs_done") in (2, 3) else "epochs_done %s" % j.get("epochs_done"))
    resume_case("j_config_model_swapped", cfg_edit(lambda t: t.replace("width = 0.125", "width = 0.25")), names=["config.toml"])
    resume_case("j_config_garbage", put("config.toml", b"\x00\xff" * 100), names=["config.toml"])
    resume_case("j_config_missing", lambda d: os.remove(os.path.join(d, RUN, "config.toml")), names=["config.toml"])
    resume_case("j_config_fifo", lambda d: (os.remove(os.path.join(d, RUN, "config.toml")), fifo(os.path.join(d, RUN, "config.toml"))), names=["config.toml"])
    resume_case("j_results_header_only", lambda d: w(os.path.join(d, RUN, "results.csv"), r(os.path.join(d, RUN, "results.csv")).split(b"\n")[0] + b"\n"),
                names=["results.csv"], expect="any", check=finished)
    resume_case("j_results_garbage", put("results.csv", random.Random(6).randbytes(500)), names=["results.csv"])
    resume_case("j_results_extra_rows", lambda d: w(os.path.join(d, RUN, "results.csv"), r(os.path.join(d, RUN, "results.csv")) * 3), names=["results.csv"])
    resume_case("j_results_missing", lambda d: os.remove(os.path.join(d, RUN, "results.csv")), names=["results.csv"], expect="any", check=finished)

    def ckpt_dir(d):
        return os.path.join(d, RUN, "ckpt", "epoch-1")
    resume_case("j_ckpt_missing", lambda d: shutil.rmtree(ckpt_dir(d)), names=["epoch-1", "checkpoint"])
    resume_case("j_ckpt_model_truncated", lambda d: w(os.path.join(ckpt_dir(d), "model.bpk"), r(os.path.join(ckpt_dir(d), "model.bpk"))[:1000]), names=["model.bpk", "epoch-1"])
    resume_case("j_ckpt_optim_garbage", lambda d: w(os.path.join(ckpt_dir(d), "optim.bpk"), random.Random(1).randbytes(5000)), names=["optim.bpk", "epoch-1"])

    def ema_nan(d):
        p = os.path.join(ckpt_dir(d), "ema.safetensors")
        b = bytearray(r(p))
        n = struct.unpack("<Q", b[:8])[0]
        b[8 + n:8 + n + 4] = struct.pack("<f", float("nan"))
        w(p, bytes(b))
    resume_case("j_ckpt_ema_nan", ema_nan, names=["ema.safetensors", "finite", "NaN"])
    resume_case("j_ckpt_model_fifo", lambda d: (os.remove(os.path.join(ckpt_dir(d), "model.bpk")), fifo(os.path.join(ckpt_dir(d), "model.bpk"))), names=["model.bpk"])
    resume_case("j_resume_with_config", lambda d: None, extra=["--config", "tiny.toml"], names=["--config", "resume"])
    resume_case("j_resume_not_a_run", lambda d: shutil.rmtree(os.path.join(d, RUN)), names=["runs/h"])
    resume_case("j_resume_epochs_override_lower", lambda d: None, extra=["--epochs", "1"], expect="any", names=["epochs"])

    # signals at random instants of a 4-epoch tiny training, then --resume to the end
    rg = rng("j_signals")
    plan = [("SIGINT", rg.uniform(0.05, 1.6), 0) for _ in range(9)] + \
           [("SIGTERM", rg.uniform(0.05, 1.6), 0) for _ in range(5)] + \
           [("SIGINT", rg.uniform(0.3, 2.5), 400) for _ in range(3)] + \
           [("SIGINTx2", rg.uniform(0.05, 1.6), 0) for _ in range(2)] + \
           [("SIGKILL", rg.uniform(0.05, 1.6), 0) for _ in range(3)] + \
           [("SIGKILL", rg.uniform(0.3, 2.5), 400) for _ in range(2)]

    def sig_case(sig, at, pause):
        def build(d):
            t0 = time.time()
            ref = reference_digest()
            ds_copy(d)
            tiny_cfg(d, text=TINY_TOML.replace("epochs = 1", "epochs = 4"))
            env = {"CITRUS_TRAIN_SAVE_PAUSE_MS": str(pause)} if pause else {}
            argv = ["train", "--config", "tiny.toml", "--runs", "runs"]
            p = spawn(argv, d, env=env, log="j_sig")
            time.sleep(at)
            rc_first = None
            if p.poll() is None:
                signum = {"SIGINT": signal.SIGINT, "SIGINTx2": signal.SIGINT, "SIGTERM": signal.SIGTERM, "SIGKILL": signal.SIGKILL}[sig]
                os.kill(p.pid, signum)
                if sig == "SIGINTx2":
                    time.sleep(0.05)
                    try:
                        os.kill(p.pid, signal.SIGINT)
                    except ProcessLookupError:
                        pass
            rc1, to1, out1, err1, _ = reap(p, 120)
            notes = ["first run exit %s" % rc1]
            cmd = "cd %s && %s train --config tiny.toml --runs runs & sleep %.3f; kill -%s $!; wait; train --resume runs/h" % (
                d, ("CITRUS_TRAIN_SAVE_PAUSE_MS=%d " % pause) if pause else "", at, sig.replace("x2", ""))
            if to1:
                return Result("hang", "timeout", first_line(err1, out1), time.time() - t0, "the signalled run did not exit", cmd)
            if "panicked at" in err1:
                return Result("panic", rc1, first_line(err1, out1), time.time() - t0, "; ".join(notes), cmd)
            if rc1 not in (0, 130, 143, -9, 1) and not (sig == "SIGKILL" and rc1 == -9):
                return Result("signal" if rc1 < 0 else "unclear", rc1, first_line(err1, out1), time.time() - t0, "; ".join(notes), cmd)
            rc2, out2, err2 = 0, "", ""
            if rc1 != 0:
                if not os.path.exists(os.path.join(d, "runs", "h", "state.json")) and sig != "SIGKILL" and rc1 in (130, 143):
                    notes.append("no state.json after the signal")
                p2 = spawn(["train", "--resume", "runs/h"], d, log="j_sig2")
                rc2, to2, out2, err2, _ = reap(p2, 120)
                notes.append("resume exit %s" % rc2)
                if to2:
                    return Result("hang", "timeout", first_line(err2, out2), time.time() - t0, "; ".join(notes), cmd)
                if "panicked at" in err2:
                    return Result("panic", rc2, first_line(err2, out2), time.time() - t0, "; ".join(notes), cmd)
                if rc2 != 0:
                    # the run cannot be continued: the work done before the signal is lost
                    no_run = not os.path.exists(os.path.join(d, "runs", "h", "state.json"))
                    cls = "ok" if (no_run and sig == "SIGKILL" and "state.json" in err2) else "clobber"
                    return Result(cls, rc2, first_line(err2, out2), time.time() - t0,
                                  "; ".join(notes + (["killed before the first save: nothing to resume"] if cls == "ok" else ["resume refused: work lost"])), cmd)
            wl = os.path.join(d, "runs", "h", "weights", "last.safetensors")
            if not os.path.exists(wl):
                return Result("silent", rc2, first_line(err2, out2), time.time() - t0, "; ".join(notes + ["no last.safetensors"]), cmd)
            got = weights_digest(wl)
            try:
                st = json.loads(r(os.path.join(d, "runs", "h", "state.json")))
            except Exception:
                st = {}
            notes.append("epochs_done %s" % st.get("epochs_done"))
            if got != ref:
                return Result("silent", rc2, first_line(err2, out2), time.time() - t0, "; ".join(notes + ["final weights differ from the uninterrupted run"]), cmd)
            return Result("ok", rc2, first_line(err2 or err1, out2 or out1), time.time() - t0, "; ".join(notes + ["same final weights"]), cmd)
        return build
    for i, (sig, at, pause) in enumerate(plan):
        add(F, "j_%s_%02d_at_%dms%s" % (sig.lower(), i, int(at * 1000), "_savepause" if pause else ""), sig_case(sig, at, pause))

    def sigint_during_resume(d):
        t0 = time.time()
        ref = reference_digest()
        ds_copy(d)
        tiny_cfg(d, text=TINY_TOML.replace("epochs = 1", "epochs = 4"))
        p = spawn(["train", "--config", "tiny.toml", "--runs", "runs", "--stop-after", "1"], d, log="j_r0")
        reap(p, 120)
        p = spawn(["train", "--resume", "runs/h"], d, log="j_r1")
        time.sleep(0.3)
        if p.poll() is None:
            os.kill(p.pid, signal.SIGINT)
        rc1, _, o1, e1, _ = reap(p, 120)
        p = spawn(["train", "--resume", "runs/h"], d, log="j_r2")
        rc2, to, o2, e2, _ = reap(p, 120)
        cmd = "cd %s && train --config tiny.toml --runs runs --stop-after 1; train --resume runs/h & sleep 0.3; kill -INT $!; train --resume runs/h" % d
        if rc2 != 0:
            return Result("clobber", rc2, first_line(e2, o2), time.time() - t0, "second resume refused after a SIGINT in the first (exit %s)" % rc1, cmd)
        got = weights_digest(os.path.join(d, "runs", "h", "weights", "last.safetensors"))
        return Result("ok" if got == ref else "silent", rc2, first_line(e2, o2), time.time() - t0,
                      "first resume exit %s; %s" % (rc1, "same final weights" if got == ref else "final weights differ"), cmd)
    add(F, "j_sigint_during_resume", sigint_during_resume)


FAMILIES = {"a": fam_a, "b": fam_b, "c": fam_c, "d": fam_d, "e": fam_e, "f": fam_f, "g": fam_g, "h": fam_h, "i": fam_i, "j": fam_j}


def load_all():
    for k in sorted(FAMILIES):
        FAMILIES[k]()


def report():
    if not os.path.exists(RESULTS):
        print("no results")
        return
    latest = {}
    with open(RESULTS, newline="") as f:
        for row in csv.DictReader(f):
            latest[row["case"]] = row
    counts = {}
    fams = {}
    for row in latest.values():
        counts[row["class"]] = counts.get(row["class"], 0) + 1
        fams.setdefault(row["family"], {}).setdefault(row["class"], 0)
        fams[row["family"]][row["class"]] += 1
    print("cases:", len(latest), " ".join("%s=%d" % kv for kv in sorted(counts.items())))
    for fm in sorted(fams):
        print("  %-16s %s" % (fm, " ".join("%s=%d" % kv for kv in sorted(fams[fm].items()))))
    for row in sorted(latest.values(), key=lambda r: (r["family"], r["class"], r["case"])):
        if row["class"] != "ok":
            print("%s | %s | %s | %s | %s" % (row["class"], row["case"], row["stderr"], row["note"], row["command"]))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--setup", action="store_true")
    ap.add_argument("--family")
    ap.add_argument("--case")
    ap.add_argument("--list", action="store_true")
    ap.add_argument("--report", action="store_true")
    ap.add_argument("--clean", action="store_true")
    ap.add_argument("--show", action="store_true", help="print the output, keep the case folder, no results row")
    a = ap.parse_args()
    global SHOW
    SHOW = a.show
    if a.clean:
        unfreeze(WORK)
        shutil.rmtree(WORK, ignore_errors=True)
        return
    if a.setup:
        setup()
        return
    if a.report:
        report()
        return
    if a.list:
        load_all()
        by = {}
        for fm, n, _ in CASES:
            by[fm] = by.get(fm, 0) + 1
        for fm in sorted(by):
            print(fm, by[fm])
        print("total", len(CASES))
        return
    if a.family:
        if a.family in FAMILIES:
            FAMILIES[a.family]()
        else:
            load_all()
        if not os.path.exists(os.path.join(BASE, "tiny.safetensors")):
            setup()
        todo = [c for c in CASES if (c[0] == a.family or c[0].startswith(a.family + "_") or a.family in FAMILIES)
                and (not a.case or a.case in c[1])]
        for fm, n, b in todo:
            run_case(fm, n, b)
        return
    ap.print_help()


if __name__ == "__main__":
    main()
