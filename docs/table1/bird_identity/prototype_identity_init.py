"""Prototype: stage-2 start model whose bases are K-means of per-identity mean shapes."""
import sys, json, numpy as np, torch
from vmr.model.io import load_model, save_model
from vmr.model.images import load_images
from vmr.model.train import reconstruct_all, kmeans_bases, new_stage2_model, TrainConfig
from vmr.data import RenderedCollection
from scipy.cluster.vq import kmeans2
torch.set_num_threads(2)
src, out = sys.argv[1], sys.argv[2]
k = int(sys.argv[3]) if len(sys.argv) > 3 else 8
model = load_model(src)
roots = sorted(__import__("glob").glob("/work/birdcpu/data/part*"))
S, assets = [], []
for r in roots:
    ims = load_images(r, split="train", progress=False)
    S.append(reconstruct_all(model, ims, "cpu"))
    meta = {s["id"]: s for s in RenderedCollection(r, split="train").samples}
    assets += [meta[i]["asset"] for i in ims.ids]
S = torch.cat(S); assets = np.array(assets)
names = sorted(set(assets))
means = torch.stack([S[torch.as_tensor(assets == a)].mean(0) for a in names])
def wing(V):
    V = V - V.mean(1, keepdim=True); V = V / V.square().sum(-1).mean(1).sqrt().view(-1, 1, 1)
    kk = max(1, int(0.05 * V.shape[1])); idx = V[..., 0].abs().topk(kk, dim=1).indices
    return torch.gather(V[..., 1], 1, idx).mean(1)
print("images", len(S), "identities", len(names))
print("wing height: images std %.3f, range %.2f..%.2f" % (wing(S).std(), wing(S).min(), wing(S).max()))
std = kmeans_bases(S, k, 4)
print("per-image K-means bases wing heights", np.round(wing(std).numpy(), 2))
c, lab = kmeans2(means.reshape(len(names), -1).double().numpy(), k, minit="++", seed=4)
used = np.unique(lab)
bases = torch.as_tensor(c[used], dtype=torch.float32).reshape(len(used), -1, 3)
print("identity K-means bases wing heights", np.round(wing(bases).numpy(), 2))
for l in used: print(" basis", l, [names[i] for i in np.where(lab == l)[0]])
cfg = TrainConfig.from_dict(json.load(open(sys.argv[4]))) if len(sys.argv) > 4 else TrainConfig()
m2 = new_stage2_model(cfg, model, bases)
save_model(out, m2, {"note": "stage-2 start, identity-mean K-means bases"})
print("wrote", out)
