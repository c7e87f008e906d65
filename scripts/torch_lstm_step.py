#!/usr/bin/env python3
"""One LSTM training step in PyTorch on the shapes of `morph bench train`.

3 layers x 140 hidden, input 96, batch 64 x 100 frames, linear head of 7 on ReLU(h),
L2 loss, Adam: forward + backward + optimizer step, median over --steps after a warm-up.
Prints one JSON object.

Install (CPU wheel):
    python3 -m pip install torch --index-url https://download.pytorch.org/whl/cpu
"""

import argparse
import json
import statistics
import time

import torch


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=5)
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args()
    torch.manual_seed(1)
    torch.set_num_threads(args.threads)
    batch, frames, inp, hidden, layers, out = 64, 100, 96, 140, 3, 7
    lstm = torch.nn.LSTM(inp, hidden, num_layers=layers, batch_first=True)
    head = torch.nn.Linear(hidden, out)
    params = list(lstm.parameters()) + list(head.parameters())
    opt = torch.optim.Adam(params, lr=1e-3)
    x = torch.rand(batch, frames, inp) * 2 - 1
    y = torch.rand(batch, frames, out)
    times = []
    for i in range(args.steps + 1):
        t = time.perf_counter()
        opt.zero_grad()
        h, _ = lstm(x)
        loss = ((head(torch.relu(h)) - y) ** 2).mean()
        loss.backward()
        opt.step()
        if i > 0:
            times.append(time.perf_counter() - t)
    print(json.dumps({
        "torch": torch.__version__,
        "threads": args.threads,
        "steps": args.steps,
        "step_s_median": statistics.median(times),
        "samples_s": times,
    }))


if __name__ == "__main__":
    main()
