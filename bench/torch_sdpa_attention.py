"""torch.nn.functional.scaled_dot_product_attention forward + backward at the shapes of
bench/bench_cuda_attention.cpp: the issue's baseline, run in the same device call as that benchmark.
Two timings, warm-up excluded, medians: "per call" = CUDA events around one forward (+ backward), as
bench_cuda_attention.cpp times ours (it includes Python's and autograd's host time between the
kernels, which at these sizes is most of it); "back-to-back" = events around 20 calls in a row
divided by 20, so the GPU queue stays full and the figure is the kernels' own time (the issue's
cuDNN figures are of this kind). bf16 uses torch's default backend choice (cuDNN / flash on Hopper);
f32 uses whatever torch picks for f32 (efficient or math)."""
import statistics
import sys

import torch
import torch.nn.functional as F

shapes = [(6, 16, 313, 313, 64), (1, 16, 1024, 1878, 64)]
print("torch", torch.__version__, "device", torch.cuda.get_device_name(0),
      "cudnn", torch.backends.cudnn.version(), flush=True)
for dtype in (torch.bfloat16, torch.float32):
    for (b, h, lq, lk, d) in shapes:
        g = torch.Generator(device="cuda").manual_seed(0)
        q = (torch.rand(b, h, lq, d, device="cuda", generator=g) * 2 - 1).to(dtype).requires_grad_()
        k = (torch.rand(b, h, lk, d, device="cuda", generator=g) * 2 - 1).to(dtype).requires_grad_()
        v = (torch.rand(b, h, lk, d, device="cuda", generator=g) * 2 - 1).to(dtype).requires_grad_()
        w = (torch.rand(b, h, lq, d, device="cuda", generator=g) * 2 - 1).to(dtype)

        def step(fwd_only=False):
            q.grad = k.grad = v.grad = None
            o = F.scaled_dot_product_attention(q, k, v)
            if not fwd_only:
                o.backward(w)

        for mode in ("fwd", "fwdbwd"):
            for _ in range(5):
                step(mode == "fwd")
            torch.cuda.synchronize()
            times = []
            for _ in range(50):
                e0, e1 = torch.cuda.Event(enable_timing=True), torch.cuda.Event(enable_timing=True)
                e0.record()
                step(mode == "fwd")
                e1.record()
                e1.synchronize()
                times.append(e0.elapsed_time(e1) * 1e3)
            chained = []
            for _ in range(10):
                e0, e1 = torch.cuda.Event(enable_timing=True), torch.cuda.Event(enable_timing=True)
                e0.record()
                for _ in range(20):
                    step(mode == "fwd")
                e1.record()
                e1.synchronize()
                chained.append(e0.elapsed_time(e1) * 1e3 / 20)
            print(f"torch_sdpa/{str(dtype).replace('torch.', '')}/{mode}/{b}x{h}x{lq}x{lk}x{d}: "
                  f"per call median {statistics.median(times):.1f} us (min {min(times):.1f}), "
                  f"back-to-back median {statistics.median(chained):.1f} us", flush=True)
sys.exit(0)
