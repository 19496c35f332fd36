"""Prototype (tenth session, before ``--bases-from identities`` existed): a stage-2 start model whose
bases are K-means (seed 4) of the per-identity mean stage-1 meshes.

    python prototype_identity_init.py STAGE1_MODEL OUT_MODEL [K] [TRAIN_CONFIG_JSON]

reads the collections /work/birdcpu/data/part* (the seven of ../bird_cpu_nopool/data.sh) and
prints the wing-tip height of each basis; ``vmr train --stages stage2 --init-model OUT_MODEL`` then
trains on with those bases. The chain's own option does the same with its K-means seed.
"""

import glob
import json
import sys

import numpy as np
import torch
from scipy.cluster.vq import kmeans2

from vmr.data import RenderedCollection
from vmr.model.images import load_images
from vmr.model.io import load_model, save_model
from vmr.model.train import TrainConfig, kmeans_bases, new_stage2_model, reconstruct_all


def wing(verts: torch.Tensor) -> torch.Tensor:
    """(N, V, 3) -> (N,): mean height of the 5 % most lateral vertices at unit RMS radius."""
    v = verts - verts.mean(1, keepdim=True)
    v = v / v.square().sum(-1).mean(1).sqrt().view(-1, 1, 1)
    k = max(1, int(0.05 * v.shape[1]))
    idx = v[..., 0].abs().topk(k, dim=1).indices
    return torch.gather(v[..., 1], 1, idx).mean(1)


def main() -> None:
    torch.set_num_threads(2)
    src, out = sys.argv[1], sys.argv[2]
    k = int(sys.argv[3]) if len(sys.argv) > 3 else 8
    model = load_model(src)
    shapes, assets = [], []
    for root in sorted(glob.glob("/work/birdcpu/data/part*")):
        images = load_images(root, split="train", progress=False)
        shapes.append(reconstruct_all(model, images, "cpu"))
        meta = {s["id"]: s for s in RenderedCollection(root, split="train").samples}
        assets += [meta[i]["asset"] for i in images.ids]
    shapes, assets = torch.cat(shapes), np.array(assets)
    names = sorted(set(assets))
    means = torch.stack([shapes[torch.as_tensor(assets == a)].mean(0) for a in names])
    print(f"images {len(shapes)}, identities {len(names)}")
    print("per-image K-means bases' wing heights", np.round(wing(kmeans_bases(shapes, k, 4)).numpy(), 2))
    centres, labels = kmeans2(means.reshape(len(names), -1).double().numpy(), k, minit="++", seed=4)
    used = np.unique(labels)
    bases = torch.as_tensor(centres[used], dtype=torch.float32).reshape(len(used), -1, 3)
    print("identity K-means bases' wing heights", np.round(wing(bases).numpy(), 2))
    for label in used:
        print(" basis", label, [names[i] for i in np.where(labels == label)[0]])
    cfg = TrainConfig.from_dict(json.load(open(sys.argv[4]))) if len(sys.argv) > 4 else TrainConfig()
    save_model(out, new_stage2_model(cfg, model, bases), {"note": "stage-2 start, identity-mean K-means bases"})
    print("wrote", out)


if __name__ == "__main__":
    main()
