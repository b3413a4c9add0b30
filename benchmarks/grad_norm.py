"""The global gradient norm of a `sogt train` checkpoint on a few of its own training batches:
what --clip-grad (10, SO-Pose's) would do to it. Runs logged since --clip-grad have the norm
of every logged step in log.csv's grad_norm; this measures older checkpoints.

Run: python3 benchmarks/grad_norm.py RUN/last.pt [--batches 13] [--threads 1]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402
import torch  # noqa: E402

from sogt.train.augment import augment_batch  # noqa: E402
from sogt.train.loop import (ShuffleBuffer, TrainConfig, collate, load_network, loss_weights,  # noqa: E402
                             make_dataset, net_config, sample_config)
from sogt.train.objective import crop_coords, total_loss  # noqa: E402


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("checkpoint", type=Path)
    ap.add_argument("--batches", type=int, default=13)
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    net, state = load_network(args.checkpoint)
    cfg = TrainConfig(**{k: v for k, v in state["config"].items() if k in TrainConfig.__dataclass_fields__})
    proto = net_config(cfg, 1)
    table, dataset = make_dataset(cfg, sample_config(cfg, proto), proto.n_regions)
    dataset.set_epoch(0)
    points = torch.as_tensor(table.points * 1e-3, dtype=torch.float32)
    weights = loss_weights(cfg)
    net.train()
    order = np.random.default_rng(0).permutation(len(dataset))
    buffer = ShuffleBuffer(cfg.batch, np.random.default_rng(0))
    norms = []
    for samples in buffer.batches(dataset[int(i)] for i in order):
        batch = collate(samples)
        if cfg.augment:
            batch = augment_batch(batch)
        loss, _ = total_loss(net(batch["rgb"], batch["obj_index"], crop_coords(batch)), batch, points, weights,
                             state["step"] / cfg.steps, net.cfg.site_res)
        net.zero_grad()
        loss.backward()
        norms.append(float(torch.nn.utils.clip_grad_norm_(net.parameters(), float("inf"))))
        print(f"batch {len(norms)}: loss {loss.item():.3f}, gradient norm {norms[-1]:.2f}", flush=True)
        if len(norms) == args.batches:
            break
    print(f"{args.checkpoint} (step {state['step']}): gradient norm median {np.median(norms):.2f}, "
          f"range {min(norms):.2f}-{max(norms):.2f} over {len(norms)} batches of {cfg.batch}")


if __name__ == "__main__":
    main()
