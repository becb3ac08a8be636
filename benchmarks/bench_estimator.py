"""The whole global envelope of one failure degree (every altitude and gamma of the database,
all K boundary points) from the shipped estimator, numpy on one core, against the same
networks evaluated by torch in the same process.

    python benchmarks/bench_estimator.py [--estimator DIR]

The last line is: envelope_ms=<t> points=<K> slices=<n>
"""
from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")          # one core
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from envelope.estimator import Estimator  # noqa: E402


def median_ms(fn, n=200) -> float:
    fn()
    t = []
    for _ in range(n):
        t0 = time.perf_counter()
        fn()
        t.append(time.perf_counter() - t0)
    return 1e3 * float(np.median(t))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--estimator", default=None)
    args = ap.parse_args(argv)
    import torch

    torch.set_num_threads(1)
    est = Estimator.load(args.estimator)
    degrees = np.linspace(*est.degree_range, 37)
    it = iter(np.tile(degrees, 1000))
    env_ms = median_ms(lambda: est.envelope(float(next(it))))
    env = est.envelope(12.5)
    slices = env.V.shape[0] * env.V.shape[1]
    # baseline: the same networks through torch
    w = [torch.tensor(a) for a in (est.weights.W1, est.weights.b1, est.weights.W2, est.weights.b2,
                                   est.weights.W3, est.weights.b3)]
    H, G = np.meshgrid(env.h, env.gamma, indexing="ij")
    x = torch.tensor(est._x(H.ravel(), G.ravel(), np.full(H.size, 12.5)), dtype=torch.float32)

    def torch_forward():
        with torch.no_grad():
            a = torch.tanh(torch.einsum("mi,nih->nmh", x, w[0]) + w[1][:, None])
            a = torch.tanh(torch.einsum("nmh,nhk->nmk", a, w[2]) + w[3][:, None])
            return torch.einsum("nmh,nho->nmo", a, w[4]) + w[5][:, None]

    torch_ms = median_ms(torch_forward)
    print(f"numpy envelope (all {slices} slices x {est.K} points, {est.K + 1} networks): {env_ms:.3f} ms")
    print(f"torch forward of the same networks: {torch_ms:.3f} ms (ratio {torch_ms / env_ms:.2f}); paper: 2200 ms")
    print(f"envelope_ms={env_ms:.3f} points={est.K} slices={slices}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
