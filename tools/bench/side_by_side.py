"""Side-by-side benchmark of the Rust models and their PyTorch twin (issue 15, item 2).

    /work/venvs/worldmodel/bin/python tools/bench/side_by_side.py [--threads 1,2] [--repeats 5]
        [--only gemm,dit_train,pixel_train,dit_rollout,pixel_rollout,evaluator]
        [--eval-python /work/venvs/evaluator/bin/python] [--json OUT.json] [--table-from OUT.json]
        [--rust-exe target/release/deps/side_by_side-HASH]

For each thread count, in one run: the evaluator baseline (transformers, through
tools/fixtures/evaluator/bench_transformers.py in the evaluator venv), the torch side of the
world models (a fresh process of this script with `--torch-worker`, torch.set_num_threads(n))
and the Rust side (`cargo bench -p pelican-train --bench side_by_side`, RAYON_NUM_THREADS=n),
on the same shapes; then one table with the ratios. Every figure is the median of `--repeats`
runs after a warm-up. Both sides run the same work:

* GEMM: f32 `[m, k] x [k, n]` of the models' sizes, torch.matmul vs candle's Tensor::matmul;
  each side's best is its peak for the "% of peak" column.
* DiT flow-matching training step (forward, target-only loss + MoE balance loss, backward,
  grad-norm clipping, AdamW, EMA), random weights at the demo's config
  (models/demo/world_model_dit/config.json): with 1 x 1 patches and 4 clips of 5 x 8 x 8 = 320
  tokens (the issue's figure, the `cpu_small` preset's patch size), and as the demo trains
  (2 x 2 patches: 80 tokens per clip, batch 8 as world_model_train.json).
  The twin's MoE evaluates every routed expert on every token; here it follows the Rust
  model's dispatch rule (dense below 16 MFLOP of extra work, else each expert on its own
  tokens), so both sides do the same FLOPs.
* pixel_unet training step, batch 16 at the demo's size (models/demo/world_model): weighted
  squared error of one step, backward, clipping, AdamW.
* Rollouts of the demo checkpoints, 17 frames (5 latent frames for the DiT): the 4-step
  causal student with its KV cache at M = 1 and 10 candidates in one batch, the 35-step
  bidirectional Euler sampler (shift 5) at M = 1; the pixel model at M = 1 and 10. The Rust
  DiT rollout prefills the shared first frame once; the twin prefills the batch.
* Evaluator: the f32 scoring forward (final hidden states) of the mid-size random Qwen3-VL of
  bench_transformers.py, transformers (eager attention) vs candle, same weights and inputs.

FLOPs are counted on the torch side with torch.utils.flop_counter (matmuls, convolutions,
attention; forward and backward) and used for both sides' GFLOP/s.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import pathlib
import statistics
import subprocess
import sys
import tempfile
import time

ROOT = pathlib.Path(__file__).resolve().parents[2]
TWIN = ROOT / "tools/fixtures/world_model"
DEMO_DIT = ROOT / "models/demo/world_model_dit"
DEMO_PIXEL = ROOT / "models/demo/world_model"
# Same list as crates/pelican-train/benches/side_by_side.rs (GEMMS).
GEMMS = [
    ("dit_train_qkv", 1280, 128, 128),
    ("dit_train_ffn", 1280, 128, 512),
    ("dit_rollout_m10", 160, 128, 128),
    ("pixel_level0", 16384, 216, 24),
    ("pixel_level2", 1024, 864, 96),
    ("square_1024", 1024, 1024, 1024),
]
CLIP_FRAMES, LATENT_FRAMES, LATENT_HW = 17, 5, 8
DENSE_DISPATCH_EXTRA_FLOPS = 16_000_000  # pelican_models::world_model::moe


# --------------------------------------------------------------------------------------------
# torch side (runs in its own process: `--torch-worker`)


def timed(repeats, fn):
    fn()
    wall, cpu = [], []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return {"seconds": statistics.median(wall), "cpu_seconds": statistics.median(cpu), "all": wall}


def count_flops(fn):
    from torch.utils.flop_counter import FlopCounterMode

    with FlopCounterMode(display=False) as fc:
        fn()
    return fc.get_total_flops()


def torch_gemms(torch):
    out = []
    g = torch.Generator().manual_seed(11)
    for name, m, k, n in GEMMS:
        a = torch.randn(m, k, generator=g)
        b = torch.randn(k, n, generator=g)
        torch.matmul(a, b)
        t0 = time.perf_counter()
        torch.matmul(a, b)
        once = max(time.perf_counter() - t0, 1e-6)
        calls = min(max(int(0.1 / once), 1), 10_000)
        per = []
        for _ in range(5):
            t0 = time.perf_counter()
            for _ in range(calls):
                torch.matmul(a, b)
            per.append((time.perf_counter() - t0) / calls)
        s = statistics.median(per)
        out.append({"name": name, "m": m, "k": k, "n": n, "seconds": s, "gflops": 2 * m * k * n / s / 1e9})
    return out


def bench_dit_class(tdit, torch, F):
    class BenchDit(tdit.Dit):
        """The twin with the Rust model's MoE dispatch (same result, same FLOPs)."""

        def moe(self, prefix, u, routed_scale):
            m = self.cfg["moe"]
            nr, k = m["num_routed"], m["top_k"]
            n, d = u.shape
            if n * (nr - k) * 4 * d * m["expert_hidden"] <= DENSE_DISPATCH_EXTRA_FLOPS:
                return super().moe(prefix, u, routed_scale)
            rho = torch.sigmoid(u @ self.params[f"{prefix}.router.weight"].T)
            bias = self.buffers.get(f"{prefix}.selection_bias", torch.zeros(nr, dtype=u.dtype))
            top = (rho.detach() + bias).topk(k, dim=-1)
            chosen = torch.zeros_like(rho).scatter(1, top.indices, 1.0)
            masked = rho * chosen
            g = m["route_scale"] * masked / masked.sum(-1, keepdim=True)
            out = sum(self.expert(f"{prefix}.shared.{j}", u) for j in range(m["num_shared"]))
            if routed_scale != 0.0:
                routed = torch.zeros_like(u)
                for i in range(nr):
                    rows = (top.indices == i).any(-1).nonzero().squeeze(1)
                    if rows.numel():
                        y = self.expert(f"{prefix}.routed.{i}", u.index_select(0, rows))
                        routed = routed.index_add(0, rows, y * g.index_select(0, rows)[:, i : i + 1])
                out = out + routed_scale * routed
            counts = chosen.sum(0)
            f_i = counts / max(n * k, 1)
            p_i = (rho / rho.sum(-1, keepdim=True)).mean(0)
            return out, tdit.Routing(counts, nr * (p_i * f_i).sum(), math.inf)

    return BenchDit


def random_params(specs, torch, fan_in_dim):
    g = torch.Generator().manual_seed(3)
    out = {}
    for name, shape, role in specs:
        z = torch.randn(shape, generator=g)
        if role in ("w", "w0"):
            t = z / math.sqrt(shape[fan_in_dim])
        elif role == "b":
            t = 0.1 * z
        elif role == "n":
            t = 1.0 + 0.1 * z
        else:
            t = 0.5 * z
        out[name] = t.contiguous().requires_grad_(True)
    return out


def torch_dit_train(torch, tdit, BenchDit, cfg, batch, repeats):
    params = random_params(tdit.param_specs(cfg), torch, 1)
    buffers = {n: torch.zeros(s) for n, s in tdit.buffer_specs(cfg)}
    model = BenchDit(cfg, params, buffers)
    plist = list(params.values())
    opt = torch.optim.AdamW(plist, lr=1e-4, betas=(0.9, 0.999), eps=1e-8, weight_decay=0.01)
    ema = [p.detach().clone() for p in plist]
    c, a = cfg["latent_channels"], cfg["action"]["action_dim"]
    g = torch.Generator().manual_seed(5)
    shape = (batch, c, LATENT_FRAMES, LATENT_HW, LATENT_HW)
    clean, video = torch.randn(shape, generator=g), torch.randn(shape, generator=g)
    values = torch.randn(batch, CLIP_FRAMES, a, generator=g)

    def step():
        noise = torch.randn(shape, generator=g)
        sigmas = torch.rand(batch, generator=g)
        model.margins.clear()
        task, bal = tdit.flow_step_loss(model, clean, 1, sigmas, noise, [0] * batch, values, video, 1.0)
        loss = task + bal
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(plist, 1.0)
        opt.step()
        with torch.no_grad():
            torch._foreach_lerp_(ema, [p.detach() for p in plist], 0.001)

    r = timed(repeats, step)
    r["flops"] = count_flops(step)
    p = cfg["patch_spatial"]
    r.update(batch=batch, patch_spatial=p, tokens_per_clip=LATENT_FRAMES * (LATENT_HW // p) ** 2)
    return r


def torch_pixel_train(torch, tpix, repeats):
    cfg = json.loads((DEMO_PIXEL / "config.json").read_text())
    params = random_params(tpix.param_specs(cfg), torch, 0)
    net = tpix.PixelUnet(cfg, params)
    plist = list(params.values())
    opt = torch.optim.AdamW(plist, lr=2e-3, weight_decay=1e-4)
    b, r = 16, cfg["work_size"]
    g = torch.Generator().manual_seed(9)
    inputs = torch.randn(b, r, r, 9, generator=g)
    joints = torch.randn(b, 3 * cfg["action_dim"], generator=g)
    target = torch.randn(b, r, r, 3, generator=g)
    weight = torch.where(torch.rand(b, r, r, 1, generator=g) < 0.05, 21.0, 1.0)
    tasks = torch.zeros(b, dtype=torch.long)

    def step():
        pred = net.step(inputs, joints, tasks)
        loss = ((pred - target) ** 2 * weight).sum() / (weight.sum() * 3)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(plist, 1.0)
        opt.step()

    out = timed(repeats, step)
    out["flops"] = count_flops(step)
    out["batch"] = b
    return out


def torch_dit_rollout(torch, tdit, BenchDit, repeats):
    base = tdit.Dit.load(DEMO_DIT, dtype=torch.float32)
    model = BenchDit(base.cfg, base.params, base.buffers)
    cfg = model.cfg
    c, a, h = cfg["latent_channels"], cfg["action"]["action_dim"], LATENT_HW
    g = torch.Generator().manual_seed(1)
    first = torch.randn(1, c, 1, h, h, generator=g)
    state = torch.randn(1, 1, a, generator=g)
    video0 = torch.randn(1, c, 1, h, h, generator=g)
    values = torch.cat([state.expand(10, -1, -1), torch.randn(10, CLIP_FRAMES - 1, a, generator=g)], 1)
    video = torch.cat([video0.expand(10, -1, -1, -1, -1), torch.randn(10, c, LATENT_FRAMES - 1, h, h, generator=g)], 2)
    out = {}
    for name, m, teacher in [("dit_student_m1", 1, False), ("dit_student_m10", 10, False), ("dit_teacher35_m1", 1, True)]:
        cond = first.expand(m, -1, -1, -1, -1)

        def run():
            with torch.no_grad():
                model.margins.clear()
                if teacher:
                    noise = torch.randn(m, c, LATENT_FRAMES - 1, h, h, generator=g)
                    tdit.sample_bidirectional(model, cond, noise, [0] * m, values[:m], video[:m], 35, 5.0)
                else:
                    noise = [[torch.randn(m, c, 1, h, h, generator=g) for _ in range(4)] for _ in range(LATENT_FRAMES)]
                    tdit.stream(model, cond, LATENT_FRAMES, noise, [0] * m, values[:m], video[:m])

        r = timed(repeats, run)
        r["flops"] = count_flops(run)
        r["candidates"] = m
        out[name] = r
        print(f"  torch {name}: {r['seconds']:.3f} s", file=sys.stderr)
    return out


def torch_pixel_rollout(torch, tpix, repeats):
    net = tpix.PixelUnet.load(DEMO_PIXEL, dtype=torch.float32)
    cfg = net.cfg
    s, a = cfg["frame_size"], cfg["action_dim"]
    g = torch.Generator().manual_seed(2)
    first = torch.randint(0, 256, (s, s, 3), generator=g, dtype=torch.uint8)
    av = torch.randint(0, 256, (10, CLIP_FRAMES, s, s, 3), generator=g, dtype=torch.uint8)
    joints = torch.rand(10, CLIP_FRAMES, a, generator=g) - 0.5
    out = {}
    for m in (1, 10):

        def run():
            with torch.no_grad():
                net.rollout(first, av[:m], joints[:m], 0)

        r = timed(repeats, run)
        r["flops"] = count_flops(run)
        r["candidates"] = m
        out[f"pixel_rollout_m{m}"] = r
        print(f"  torch pixel_m{m}: {r['seconds']:.3f} s", file=sys.stderr)
    return out


def torch_worker(args):
    import torch
    import torch.nn.functional as F

    sys.path.insert(0, str(TWIN))
    from twin import dit as tdit
    from twin import pixel_unet as tpix

    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    BenchDit = bench_dit_class(tdit, torch, F)
    want = lambda n: args.only is None or n in args.only  # noqa: E731
    out = {"threads": torch.get_num_threads(), "torch": torch.__version__, "repeats": args.repeats}
    if want("gemm"):
        print("torch: gemm", file=sys.stderr)
        out["gemm"] = torch_gemms(torch)
    if want("dit_train"):
        print("torch: dit_train", file=sys.stderr)
        demo = json.loads((DEMO_DIT / "config.json").read_text())
        issue = dict(demo, patch_spatial=1)
        out["dit_train_p1_b4"] = torch_dit_train(torch, tdit, BenchDit, issue, 4, args.repeats)
        out["dit_train_demo_b8"] = torch_dit_train(torch, tdit, BenchDit, demo, 8, args.repeats)
    if want("pixel_train"):
        print("torch: pixel_train", file=sys.stderr)
        out["pixel_train_b16"] = torch_pixel_train(torch, tpix, args.repeats)
    if want("dit_rollout"):
        print("torch: dit_rollout", file=sys.stderr)
        out.update(torch_dit_rollout(torch, tdit, BenchDit, args.repeats))
    if want("pixel_rollout"):
        print("torch: pixel_rollout", file=sys.stderr)
        out.update(torch_pixel_rollout(torch, tpix, args.repeats))
    print(json.dumps(out))


# --------------------------------------------------------------------------------------------
# driver


def last_json(text):
    for line in reversed(text.strip().splitlines()):
        if line.startswith("{"):
            return json.loads(line)
    raise ValueError("no JSON line in the output")


def build_rust():
    cmd = ["cargo", "bench", "-p", "pelican-train", "--bench", "side_by_side", "--no-run", "--message-format=json"]
    res = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, check=True)
    for line in res.stdout.splitlines():
        msg = json.loads(line)
        if msg.get("reason") == "compiler-artifact" and msg.get("target", {}).get("name") == "side_by_side":
            if msg.get("executable"):
                return msg["executable"]
    raise RuntimeError("side_by_side bench executable not found")


def machine():
    cpu = "unknown"
    for line in pathlib.Path("/proc/cpuinfo").read_text().splitlines():
        if line.startswith("model name"):
            cpu = line.split(":", 1)[1].strip()
            break
    return {"cpu": cpu, "cores": os.cpu_count()}


def uptime():
    return subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()


def env_for(threads):
    # OMP_WAIT_POLICY=PASSIVE: with the default spin-wait, torch's two OpenMP threads on a
    # loaded 2-core machine spent 90 % of their samples spinning in libgomp's barrier while
    # their peer was descheduled (a 2-thread torch pass took 10x its 1-thread time); passive
    # waiting makes them sleep as rayon's idle workers do.
    # The MALLOC_* values are the ones the `pelican` binary sets for itself at start-up
    # (crates/pelican-cli/src/allocator.rs), so the Rust side runs as pelican does; torch keeps
    # its own caching allocator either way.
    env = dict(os.environ)
    env.update(RAYON_NUM_THREADS=str(threads), OMP_NUM_THREADS=str(threads), BENCH_THREADS=str(threads),
               BENCH_DTYPES="f32", OMP_WAIT_POLICY="PASSIVE",
               MALLOC_TRIM_THRESHOLD_=str(1 << 30), MALLOC_TOP_PAD_=str(256 << 20),
               MALLOC_MMAP_THRESHOLD_=str(32 << 20))
    return env


def run_side(name, cmd, threads):
    print(f"[{uptime()}] {name}, {threads} thread(s): {' '.join(cmd[:3])} ...", file=sys.stderr)
    res = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, env=env_for(threads))
    sys.stderr.write(res.stderr[-4000:])
    if res.returncode != 0:
        raise RuntimeError(f"{name} failed ({res.returncode})")
    return last_json(res.stdout)


def fmt_s(x):
    return "-" if x is None else (f"{x:.3f}" if x >= 0.01 else f"{x * 1e3:.3f} ms")


def cpu_ratio(a, b):
    ca, cb = a.get("cpu_seconds"), b.get("cpu_seconds")
    return f"{ca / cb:.2f}x" if ca and cb else "-"


def table(results, info):
    lines = []
    add = lines.append
    add(f"machine: {info['machine']['cpu']}, {info['machine']['cores']} cores; torch {info.get('torch', '?')}")
    for t, load in info["load"].items():
        add(f"load at {t} thread(s): {load}")
    add("")
    add("| figure | threads | torch s | Rust s | torch s / Rust s | torch CPU s | Rust CPU s | CPU ratio | torch GFLOP/s | Rust GFLOP/s | torch % of its GEMM peak | Rust % of its GEMM peak | torch GFLOP per CPU s | Rust GFLOP per CPU s |")
    add("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    ratios = []
    for t, r in results.items():
        tor, rs = r["torch"], r["rust"]
        peak_t = max((g["gflops"] for g in tor.get("gemm", [])), default=None)
        peak_r = max((g["gflops"] for g in rs.get("gemm", [])), default=None)
        for gt, gr in zip(tor.get("gemm", []), rs.get("gemm", [])):
            shape = f"GEMM {gt['name']} {gt['m']}x{gt['k']}x{gt['n']}"
            add(f"| {shape} | {t} | {fmt_s(gt['seconds'])} | {fmt_s(gr['seconds'])} | {gt['seconds'] / gr['seconds']:.2f}x | | | "
                f"| {gt['gflops']:.1f} | {gr['gflops']:.1f} | {100 * gt['gflops'] / peak_t:.0f} % | {100 * gr['gflops'] / peak_r:.0f} % | | |")
        names = [
            ("dit_train_p1_b4", "DiT flow-matching train step, 1x1 patches, 4 x 320 tokens"),
            ("dit_train_demo_b8", "DiT flow-matching train step, demo 2x2 patches, 8 x 80 tokens"),
            ("pixel_train_b16", "pixel_unet train step, batch 16 (32x32 work)"),
            ("dit_student_m1", "DiT 4-step causal student rollout, M = 1"),
            ("dit_student_m10", "DiT 4-step causal student rollout, M = 10"),
            ("dit_teacher35_m1", "DiT 35-step bidirectional teacher rollout, M = 1"),
            ("pixel_rollout_m1", "pixel rollout, M = 1"),
            ("pixel_rollout_m10", "pixel rollout, M = 10"),
            ("evaluator_f32", "evaluator f32 scoring forward (8 videos x 16 frames)"),
        ]
        for key, label in names:
            a, b = tor.get(key), rs.get(key)
            if a is None or b is None:
                continue
            fl = a.get("flops")
            gt = fl / a["seconds"] / 1e9 if fl else None
            gr = fl / b["seconds"] / 1e9 if fl else None
            cells = [
                label, str(t), fmt_s(a["seconds"]), fmt_s(b["seconds"]), f"{a['seconds'] / b['seconds']:.2f}x",
                fmt_s(a.get("cpu_seconds")), fmt_s(b.get("cpu_seconds")), cpu_ratio(a, b),
                f"{gt:.1f}" if gt else "-", f"{gr:.1f}" if gr else "-",
                f"{100 * gt / peak_t:.0f} %" if gt and peak_t else "-",
                f"{100 * gr / peak_r:.0f} %" if gr and peak_r else "-",
                f"{fl / a['cpu_seconds'] / 1e9:.1f}" if fl and a.get("cpu_seconds") else "-",
                f"{fl / b['cpu_seconds'] / 1e9:.1f}" if fl and b.get("cpu_seconds") else "-",
            ]
            add("| " + " | ".join(cells) + " |")
        for num, den, label in [
            ("dit_student_m10", "dit_student_m1", "DiT Best-of-M cost, M = 10 / M = 1 (per decision)"),
            ("pixel_rollout_m10", "pixel_rollout_m1", "pixel Best-of-M cost, M = 10 / M = 1 (per decision)"),
            ("dit_teacher35_m1", "dit_student_m1", "DiT 35-step teacher / 4-step student (speed-up)"),
        ]:
            if all(k in tor and k in rs for k in (num, den)):
                ratios.append((label, t, tor[num]["seconds"] / tor[den]["seconds"], rs[num]["seconds"] / rs[den]["seconds"]))
    add("")
    add("| ratio | threads | torch | Rust |")
    add("|---|---|---|---|")
    for label, t, a, b in ratios:
        add(f"| {label} | {t} | {a:.2f}x | {b:.2f}x |")
    return "\n".join(lines)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--threads", default="1,2")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--only", default=None)
    ap.add_argument("--eval-python", default="/work/venvs/evaluator/bin/python")
    ap.add_argument("--json", default=None)
    ap.add_argument("--rust-exe", default=None, help="a side_by_side bench binary built before (skips cargo)")
    ap.add_argument("--table-from", default=None, help="print the table of a saved --json file")
    ap.add_argument("--torch-worker", action="store_true")
    args = ap.parse_args()
    args.only = args.only.split(",") if args.only else None
    if args.torch_worker:
        args.threads = int(args.threads)
        return torch_worker(args)
    if args.table_from:
        saved = json.loads(pathlib.Path(args.table_from).read_text())
        return print(table(saved["results"], saved["info"]))
    threads = [int(t) for t in args.threads.split(",")]
    want_eval = (args.only is None or "evaluator" in args.only) and pathlib.Path(args.eval_python).exists()
    print("building the Rust bench ...", file=sys.stderr)
    exe = args.rust_exe or build_rust()
    info = {"machine": machine(), "load": {}, "command": " ".join(sys.argv)}
    results = {}
    eval_dir = pathlib.Path(tempfile.gettempdir()) / "pelican-side-by-side-evaluator"
    only = ["--only", ",".join(args.only)] if args.only else []
    for t in threads:
        info["load"][t] = uptime()
        tor = run_side("torch", [sys.executable, __file__, "--torch-worker", "--threads", str(t),
                                 "--repeats", str(args.repeats)] + only, t)
        info["torch"] = tor.get("torch")
        eval_args = []
        if want_eval:
            ev = run_side("transformers", [args.eval_python, str(ROOT / "tools/fixtures/evaluator/bench_transformers.py"),
                                           str(eval_dir), "--repeats", str(min(args.repeats, 3))], t)
            tor["evaluator_f32"] = {"seconds": ev["f32_seconds"], "cpu_seconds": ev["f32_cpu_seconds"]}
            eval_args = ["--eval-dir", str(eval_dir)]
        rs = run_side("rust", [exe, "--repeats", str(args.repeats)] + only + eval_args, t)
        results[t] = {"torch": tor, "rust": rs}
        info["load"][t] += f" -> {uptime()}"
        if args.json:  # after every thread count, so that a long run keeps what it measured
            pathlib.Path(args.json).write_text(json.dumps({"info": info, "results": results}, indent=1))
    text = table(results, info)
    print(text)


if __name__ == "__main__":
    main()
