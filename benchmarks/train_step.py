"""
Where a training step's time goes: the model's forward pass, the walk, loss and backward.

The ``mixed`` family at N = 50, 100 and 200 (32 graphs, K = 100 paths, S = 100, the
shipped weights, one torch thread, as ``nco2-train --threads 1``): median seconds
over ``--steps`` steps after one warm-up step, and the step's ratio to its walk,
which bounds what moving the model to a GPU (``nco2-train --device cuda``) could
make a step shorter by, since the walk stays on the CPU.

    .venv/bin/python benchmarks/train_step.py [--steps 5] [--sizes 50,100,200]
"""

import argparse
import statistics
import sys
import time

import numpy as np
import torch
from tqdm import tqdm

from nco2_ros.instances.generate import random_problems
from nco2_ros.heatmap.losses import objective_loss
from nco2_ros.heatmap.network import features, load_model
from nco2_ros.heatmap.walk import construct, ProblemBatch


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument('--steps', type=int, default=5)
    parser.add_argument('--sizes', default='50,100,200')
    args = parser.parse_args()
    torch.set_num_threads(1)
    model = load_model()
    model.train()
    generator, rng = torch.Generator().manual_seed(0), np.random.default_rng(0)
    rows = []
    for n in tqdm([int(v) for v in args.sizes.split(',')], desc='sizes'):
        times = []
        for _ in range(args.steps + 1):
            batch = ProblemBatch.from_problems(random_problems(32, n, rng, family='mixed'), 100,
                                               generator)
            began = time.perf_counter()
            heatmap = model(*features(batch))
            walked = time.perf_counter()
            rollouts = construct(batch, heatmap, 100, generator)
            lossed = time.perf_counter()
            loss, _ = objective_loss('reinforce_pop', rollouts, heatmap, batch.p_f)
            model.zero_grad()
            loss.backward()
            times.append((walked - began, lossed - walked, time.perf_counter() - lossed))
        forward, walk, backward = (statistics.median(t[i] for t in times[1:]) for i in range(3))
        rows.append((n, forward, walk, backward))
    print('one training step (32 graphs, K = 100, S = 100, mixed family), one torch thread, '
          'median seconds')
    print(f'{"N":>5s} {"forward":>8s} {"walk":>8s} {"backward":>9s} {"step / walk":>12s}')
    for n, forward, walk, backward in rows:
        print(f'{n:5d} {forward:8.3f} {walk:8.3f} {backward:9.3f} '
              f'{(forward + walk + backward) / walk:12.1f}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
