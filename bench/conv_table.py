#!/usr/bin/env python3
"""Tabulates bench_conv JSON (--benchmark_repetitions=N --benchmark_report_aggregates_only=true):
per case, pass and thread count, the median GFLOP/s of vigt/conv2d (or conv_transpose2d), the GEMM it is
equivalent to (vigt/sgemm_equiv) and oneDNN, and conv / sgemm_equiv. With --cpu, 1-thread rates are
scaled by real_time / cpu_time (the calling thread's CPU time: removes the time the core was given to
other processes on a shared machine; meaningless for 2 threads, which keep wall time).

usage: bench/conv_table.py run.json [--cpu]"""
import json
import re
import sys


def main():
    path = sys.argv[1]
    use_cpu = "--cpu" in sys.argv[2:]
    data = json.load(open(path))
    rates = {}  # (impl, case, threads) -> GFLOP/s
    for b in data["benchmarks"]:
        if b.get("aggregate_name", "median") != "median" or "GFLOPS" not in b:
            continue
        name = b["run_name"] if "run_name" in b else b["name"]
        m = re.match(r"(vigt/sgemm_equiv|vigt/conv2d|vigt/conv_transpose2d|onednn/conv2d)/(.*)/threads:(\d+)$", name)
        if not m:
            continue
        impl, case, threads = m.group(1), m.group(2), int(m.group(3))
        g = b["GFLOPS"]
        if use_cpu and threads == 1 and b.get("cpu_time", 0) > 0:
            g *= b["real_time"] / b["cpu_time"]
        key = "conv" if impl.startswith("vigt/conv") else impl.split("/")[0] if impl.startswith("onednn") else "gemm"
        rates[(key, case, threads)] = g
    cases = sorted({(c, t) for (_, c, t) in rates}, key=lambda ct: (ct[0], ct[1]))
    print(f"{'case':44s} {'thr':>3s} {'conv':>7s} {'gemm_eq':>7s} {'onednn':>7s} {'conv/gemm':>9s}")
    for c, t in cases:
        conv, gemm, dnnl = (rates.get((k, c, t)) for k in ("conv", "gemm", "onednn"))
        fmt = lambda v: f"{v:7.1f}" if v else "      -"
        ratio = f"{conv / gemm:9.2f}" if conv and gemm else "        -"
        print(f"{c:44s} {t:3d} {fmt(conv)} {fmt(gemm)} {fmt(dnnl)} {ratio}")


if __name__ == "__main__":
    main()
