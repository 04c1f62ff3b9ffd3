#!/usr/bin/env python3
"""The core against ONNX Runtime on the same decision, side by side, one thread, one run.

Builds an ONNX graph of one `byol` decision from a cawm-core f32 weight file (glimpse u8 HWC
-> /255 -> the encoder -> [z, e(a_prev)] -> one LSTM step -> actor logits; the encoder is the
`tiny` / `small` convolutions + ReLU -> fc + ReLU -> layer norm, or the `paper` ResNet-18,
BatchNorm folded, globally average-pooled), checks its logits against the core's on a few
glimpses (one episode, the previous action of each step the core's own argmax), then times
both, interleaved in rounds, and prints the ratio table with the CPU model.

    python3 scripts/onnx-bench.py                      # random weights of the `small` preset
    python3 scripts/onnx-bench.py --preset paper --runs 200   # ResNet-18 (issue 13's q8 goal)
    python3 scripts/onnx-bench.py --weights FILE.safetensors [--rounds 5] [--runs 2000]

With random weights (no --weights) the core also times its f16 and q8 files of the same weights
(q8 quantizes the f32 ones, f16 rounds them), each against ONNX Runtime's f32 in the same rounds.

The core's side is `core/examples/decision_timing.rs`, built here by a plain
`cargo build --release -p cawm-core` (no RUSTFLAGS: the core picks its kernels at run time); the script
also times the core's portable path (`CAWM_KERNEL_PATH=portable`) for reference. ONNX Runtime
runs with one intra-op and one inter-op thread, sequential execution, all graph
optimizations; its time is `InferenceSession.run` from Python, so it includes the Python call
(a few microseconds). `onnx`, `onnxruntime`, `numpy` and `safetensors` are pip-installed when
missing. Exit status 1 when the logits disagree (max |diff| > 1e-4 of the logits' scale).
"""

import argparse
import importlib
import json
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from cpuinfo import cpu_model  # noqa: E402  (scripts/cpuinfo.py)

ROOT = Path(__file__).resolve().parent.parent
OBS_SIZE = 84
OBS_LEN = OBS_SIZE * OBS_SIZE * 3
NUM_ACTIONS = 81
START_TOKEN = NUM_ACTIONS
LAYER_NORM_EPS = 1e-5
EPISODE = 25  # decisions per episode in the timing loops (as the core's example)


def ensure_packages():
    missing = []
    for module, package in [("numpy", "numpy"), ("onnx", "onnx"),
                            ("onnxruntime", "onnxruntime"), ("safetensors", "safetensors")]:
        try:
            importlib.import_module(module)
        except ImportError:
            missing.append(package)
    if missing:
        print(f"pip install {' '.join(missing)}", file=sys.stderr)
        subprocess.run([sys.executable, "-m", "pip", "install", "--quiet", *missing], check=True)


def cargo(args, env=None):
    e = dict(os.environ)
    e.pop("RUSTFLAGS", None)  # the point: a plain build
    if env:
        e.update(env)
    subprocess.run(["cargo", *args], cwd=ROOT, check=True, env=e)


def target_dir():
    return Path(os.environ.get("CARGO_TARGET_DIR", ROOT / "target"))


def load_weights(path):
    from safetensors import safe_open
    from safetensors.numpy import load_file
    with safe_open(str(path), framework="numpy") as f:
        meta = f.metadata() or {}
    return load_file(str(path)), meta


def build_graph(t, meta):
    """The decision as an ONNX graph: inputs obs (u8 [1, 84, 84, 3]), prev (i64 [1]), h, c
    (f32 [1, H]); outputs logits [1, 81], h', c'."""
    import numpy as np
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    if meta.get("precision", "f32") != "f32":
        raise SystemExit(f"error: the ONNX graph needs an f32 file (metadata precision "
                         f"{meta.get('precision')!r})")
    if meta.get("variant", "byol") != "byol":
        raise SystemExit(f"error: a `byol` file is needed (metadata variant {meta.get('variant')!r})")
    inits, nodes = [], []

    def init(name, array):
        inits.append(numpy_helper.from_array(np.ascontiguousarray(array), name))
        return name

    nodes.append(helper.make_node("Cast", ["obs"], ["obs_f"], to=TensorProto.FLOAT))
    nodes.append(helper.make_node("Mul", ["obs_f", init("inv255", np.array(1.0 / 255.0, np.float32))],
                                  ["obs_s"]))
    nodes.append(helper.make_node("Transpose", ["obs_s"], ["x0"], perm=[0, 3, 1, 2]))
    if "encoder.stem.w" in t:
        resnet18(t, nodes, init, helper)
    else:
        conv_encoder(t, nodes, init, helper)
    nodes.append(helper.make_node("Gather", [init("embed", t["wm.action_embed.w"]), "prev"], ["e"], axis=0))
    nodes.append(helper.make_node("Concat", ["z", "e"], ["lstm_x"], axis=1))
    w_ih, w_hh, b = t["wm.lstm.w_ih"], t["wm.lstm.w_hh"], t["wm.lstm.b"]
    hidden = w_hh.shape[1]
    z_dim = t["encoder.fc.w"].shape[0] if "encoder.fc.w" in t else t["encoder.layer4.1.conv2.w"].shape[0]
    if w_ih.shape[1] != z_dim + t["wm.action_embed.w"].shape[1]:
        raise SystemExit("error: wm.lstm.w_ih: input is not [z, e] (a context variant?)")
    nodes.append(helper.make_node("Gemm", ["lstm_x", init("wih", w_ih), init("lb", b)], ["gi"], transB=1))
    nodes.append(helper.make_node("Gemm", ["h", init("whh", w_hh)], ["gh"], transB=1))
    nodes.append(helper.make_node("Add", ["gi", "gh"], ["gates"]))
    # Gates i, f, g, o (`model::arch`).
    nodes.append(helper.make_node("Split", ["gates", init("split", np.array([hidden] * 4, np.int64))],
                                  ["gate_i", "gate_f", "gate_g", "gate_o"], axis=1))
    nodes.append(helper.make_node("Sigmoid", ["gate_i"], ["si"]))
    nodes.append(helper.make_node("Sigmoid", ["gate_f"], ["sf"]))
    nodes.append(helper.make_node("Tanh", ["gate_g"], ["tg"]))
    nodes.append(helper.make_node("Sigmoid", ["gate_o"], ["so"]))
    nodes.append(helper.make_node("Mul", ["sf", "c"], ["keep"]))
    nodes.append(helper.make_node("Mul", ["si", "tg"], ["write"]))
    nodes.append(helper.make_node("Add", ["keep", "write"], ["c_next"]))
    nodes.append(helper.make_node("Tanh", ["c_next"], ["tc"]))
    nodes.append(helper.make_node("Mul", ["so", "tc"], ["h_next"]))
    nodes.append(helper.make_node("Gemm", ["h_next", init("aw", t["policy.actor.w"]), init("ab", t["policy.actor.b"])],
                                  ["logits"], transB=1))
    graph = helper.make_graph(
        nodes, "cawm_decision",
        [helper.make_tensor_value_info("obs", TensorProto.UINT8, [1, OBS_SIZE, OBS_SIZE, 3]),
         helper.make_tensor_value_info("prev", TensorProto.INT64, [1]),
         helper.make_tensor_value_info("h", TensorProto.FLOAT, [1, hidden]),
         helper.make_tensor_value_info("c", TensorProto.FLOAT, [1, hidden])],
        [helper.make_tensor_value_info("logits", TensorProto.FLOAT, [1, NUM_ACTIONS]),
         helper.make_tensor_value_info("h_next", TensorProto.FLOAT, [1, hidden]),
         helper.make_tensor_value_info("c_next", TensorProto.FLOAT, [1, hidden])],
        inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    onnx.checker.check_model(model)
    return model, hidden


def conv_encoder(t, nodes, init, helper):
    """`tiny` / `small`: 8x8/4, 4x4/2, 3x3/1 convolutions (no padding) + ReLU, flatten, fc +
    ReLU, layer norm (`model::arch`): "x0" -> "z"."""
    stride_of = {8: 4, 4: 2, 3: 1}
    x, i = "x0", 0
    while f"encoder.conv{i}.w" in t:
        w = t[f"encoder.conv{i}.w"]
        k = w.shape[-1]
        if k not in stride_of:
            raise SystemExit(f"error: encoder.conv{i}.w: kernel {k} is not a tiny/small layer")
        s = stride_of[k]
        nodes.append(helper.make_node("Conv", [x, init(f"c{i}w", w), init(f"c{i}b", t[f"encoder.conv{i}.b"])],
                                      [f"conv{i}"], kernel_shape=[k, k], strides=[s, s]))
        nodes.append(helper.make_node("Relu", [f"conv{i}"], [f"relu{i}"]))
        x = f"relu{i}"
        i += 1
    if i == 0:
        raise SystemExit("error: no encoder.conv0.w nor encoder.stem.w: not a decision file")
    nodes.append(helper.make_node("Flatten", [x], ["flat"], axis=1))
    nodes.append(helper.make_node("Gemm", ["flat", init("fcw", t["encoder.fc.w"]), init("fcb", t["encoder.fc.b"])],
                                  ["fc"], transB=1))
    nodes.append(helper.make_node("Relu", ["fc"], ["fcr"]))
    nodes.append(helper.make_node("LayerNormalization",
                                  ["fcr", init("nw", t["encoder.norm.w"]), init("nb", t["encoder.norm.b"])],
                                  ["z"], axis=-1, epsilon=LAYER_NORM_EPS))


def resnet18(t, nodes, init, helper):
    """`paper`: ResNet-18 with BatchNorm folded into every convolution (`model::arch`,
    `ResNetArch::block`): stem 7x7/2 pad 3 + ReLU, max-pool 3x3/2 pad 1, 4 stages x 2 BasicBlocks
    (the first of stages 2-4 strided, with a 1x1/2 projection), global average pool: "x0" -> "z"."""
    def conv(x, name, out, k, s, p):
        nodes.append(helper.make_node("Conv", [x, init(f"{name}.w", t[f"encoder.{name}.w"]),
                                               init(f"{name}.b", t[f"encoder.{name}.b"])],
                                      [out], kernel_shape=[k, k], strides=[s, s], pads=[p] * 4))
        return out

    def relu(x, out):
        nodes.append(helper.make_node("Relu", [x], [out]))
        return out

    x = relu(conv("x0", "stem", "stem", 7, 2, 3), "stem_r")
    nodes.append(helper.make_node("MaxPool", [x], ["pool"], kernel_shape=[3, 3], strides=[2, 2], pads=[1] * 4))
    x = "pool"
    for layer in range(1, 5):
        for j in range(2):
            n = f"layer{layer}.{j}"
            s = 2 if layer > 1 and j == 0 else 1
            y = relu(conv(x, f"{n}.conv1", f"{n}.c1", 3, s, 1), f"{n}.r1")
            y = conv(y, f"{n}.conv2", f"{n}.c2", 3, 1, 1)
            skip = conv(x, f"{n}.down", f"{n}.d", 1, s, 0) if f"encoder.{n}.down.w" in t else x
            nodes.append(helper.make_node("Add", [y, skip], [f"{n}.sum"]))
            x = relu(f"{n}.sum", f"{n}.out")
    nodes.append(helper.make_node("GlobalAveragePool", [x], ["gap"]))
    nodes.append(helper.make_node("Flatten", ["gap"], ["z"], axis=1))


def session(model):
    import onnxruntime as ort
    so = ort.SessionOptions()
    so.intra_op_num_threads = 1
    so.inter_op_num_threads = 1
    so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    return ort.InferenceSession(model.SerializeToString(), so, providers=["CPUExecutionProvider"])


def ort_episode(sess, glimpses, hidden, actions):
    """Logits of one episode through `glimpses`, previous actions `actions` (the core's)."""
    import numpy as np
    h = np.zeros((1, hidden), np.float32)
    c = np.zeros((1, hidden), np.float32)
    prev = START_TOKEN
    out = []
    for i, g in enumerate(glimpses):
        logits, h, c = sess.run(None, {"obs": g[None], "prev": np.array([prev], np.int64), "h": h, "c": c})
        out.append(logits[0])
        prev = actions[i]
    return np.array(out)


def ort_time(sess, glimpses, hidden, runs):
    """p50 / min / p99 of `runs` timed decisions (each its own `run` call), argmax fed back."""
    import numpy as np
    times = []
    h = c = None
    prev = START_TOKEN
    feeds = [g[None] for g in glimpses]
    for i in range(runs + runs // 10):
        if i % EPISODE == 0:
            h = np.zeros((1, hidden), np.float32)
            c = np.zeros((1, hidden), np.float32)
            prev = START_TOKEN
        t0 = time.perf_counter()
        logits, h, c = sess.run(None, {"obs": feeds[i % len(feeds)], "prev": np.array([prev], np.int64),
                                       "h": h, "c": c})
        prev = int(np.argmax(logits[0]))
        dt = time.perf_counter() - t0
        if i >= runs // 10:
            times.append(dt * 1e6)
    times.sort()
    return {"p50": statistics.median(times), "min": times[0], "p99": times[int((len(times) - 1) * 0.99)]}


def core_run(exe, weights, glimpse_file, runs, logits_out=None, path=None):
    args = [str(exe), "--weights", str(weights), "--glimpses", str(glimpse_file), "--runs", str(runs)]
    if logits_out:
        args += ["--logits-out", str(logits_out)]
    env = dict(os.environ)
    env.pop("CAWM_KERNEL_PATH", None)
    if path:
        env["CAWM_KERNEL_PATH"] = path
    out = subprocess.run(args, capture_output=True, text=True, env=env)
    if out.returncode != 0:
        raise SystemExit(f"error: decision_timing failed: {out.stderr.strip()}")
    actions = json.loads(re.search(r"actions=(\[.*\])", out.stdout).group(1))
    m = re.search(r"kernel_path=(\S+) p50_us=([\d.]+) min_us=([\d.]+) p99_us=([\d.]+)", out.stdout)
    timing = None
    if m:
        timing = {"path": m.group(1), "p50": float(m.group(2)), "min": float(m.group(3)),
                  "p99": float(m.group(4))}
    return actions, timing


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--weights", type=Path, help="a cawm-core f32 byol file (default: random weights of --preset)")
    ap.add_argument("--preset", default="small", choices=["tiny", "small", "paper"],
                    help="the random weights' preset (without --weights)")
    ap.add_argument("--glimpses", type=int, default=8, help="glimpses of the parity check and timing loop")
    ap.add_argument("--runs", type=int, default=2000, help="timed decisions per round and side")
    ap.add_argument("--rounds", type=int, default=5, help="interleaved rounds (core, ORT, ...)")
    ap.add_argument("--no-build", action="store_true", help="use the already built example")
    args = ap.parse_args()
    ensure_packages()
    import numpy as np

    if not args.no_build:
        cargo(["build", "--release", "-q", "-p", "cawm-core", "--example", "decision_timing"])
    exe = target_dir() / "release" / "examples" / "decision_timing"
    work = Path(tempfile.mkdtemp(prefix="cawm-onnx-"))
    weights = args.weights
    others = []  # (precision, file): the core's f16 and q8 of the same random weights
    if weights is None:
        empty = work / "one.u8"
        empty.write_bytes(bytes(OBS_LEN))
        for precision in ["f32", "f16", "q8"]:
            f = work / f"{args.preset}-{precision}.safetensors"
            subprocess.run([str(exe), "--preset", args.preset, "--precision", precision, "--random", str(f),
                            "--glimpses", str(empty), "--runs", "0"], check=True, capture_output=True)
            if precision == "f32":
                weights = f
            else:
                others.append((precision, f))
    t, meta = load_weights(weights)
    model, hidden = build_graph(t, meta)
    sess = session(model)

    # Glimpses: seeded uniform bytes (the arithmetic does not depend on the pictures).
    rng = np.random.default_rng(7)
    glimpses = rng.integers(0, 256, size=(args.glimpses, OBS_SIZE, OBS_SIZE, 3), dtype=np.uint8)
    gfile = work / "glimpses.u8"
    gfile.write_bytes(glimpses.tobytes())

    # Parity: the core's logits (and actions) on one episode, ORT's with the same actions.
    lfile = work / "logits.f32"
    actions, _ = core_run(exe, weights, gfile, 0, logits_out=lfile)
    core_logits = np.frombuffer(lfile.read_bytes(), dtype="<f4").reshape(-1, NUM_ACTIONS)
    ort_logits = ort_episode(sess, glimpses, hidden, actions)
    scale = max(1.0, float(np.abs(core_logits).max()))
    err = float(np.abs(core_logits - ort_logits).max()) / scale
    same = bool((core_logits.argmax(1) == ort_logits.argmax(1)).all())
    print(f"parity on {len(glimpses)} glimpses: max |core - ORT| / max(1, |logit|) = {err:.2e}, "
          f"argmax {'the same' if same else 'DIFFERS'}")

    core_best, core_port, ort_t = [], [], []
    core_other = {p: [] for p, _ in others}
    for r in range(args.rounds):
        core_best.append(core_run(exe, weights, gfile, args.runs)[1])
        ort_t.append(ort_time(sess, glimpses, hidden, args.runs))
        for p, f in others:
            core_other[p].append(core_run(exe, f, gfile, args.runs)[1])
        core_port.append(core_run(exe, weights, gfile, args.runs, path="portable")[1])
        extra = "".join(f", core {p} p50 {rows[-1]['p50']:.1f} us" for p, rows in core_other.items())
        print(f"round {r + 1}: core {core_best[-1]['path']} p50 {core_best[-1]['p50']:.1f} us, "
              f"ORT p50 {ort_t[-1]['p50']:.1f} us{extra}, core portable p50 {core_port[-1]['p50']:.1f} us",
              file=sys.stderr)

    def med(rows, key):
        return statistics.median(r[key] for r in rows)

    import onnxruntime
    print(f"\n{meta.get('preset', '?')} decision, batch 1, one thread; {cpu_model()}; "
          f"ONNX Runtime {onnxruntime.__version__}; {args.rounds} interleaved rounds x {args.runs} "
          f"decisions each (medians over rounds)")
    print(f"{'side':<28} {'p50 us':>9} {'min us':>9} {'p99 us':>9} {'p50 / ORT':>10}")
    ort_p50 = med(ort_t, "p50")
    sides = [(f"core ({core_best[0]['path']}, plain build)", core_best)]
    sides += [(f"core {p} ({rows[0]['path']})", rows) for p, rows in core_other.items()]
    sides += [("core (portable)", core_port), ("ONNX Runtime (CPU EP)", ort_t)]
    for name, rows in sides:
        print(f"{name:<28} {med(rows, 'p50'):>9.1f} {med(rows, 'min'):>9.1f} {med(rows, 'p99'):>9.1f} "
              f"{med(rows, 'p50') / ort_p50:>10.2f}")
    for p, rows in [("f32", core_best), *core_other.items()]:
        ratios = [c["p50"] / o["p50"] for c, o in zip(rows, ort_t)]
        print(f"core {p} / ORT f32 p50 per round: {', '.join(f'{x:.2f}' for x in ratios)}")
    if err > 1e-4 or not same:
        print("error: the core's and ONNX Runtime's logits disagree", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
