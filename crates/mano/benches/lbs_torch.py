#!/usr/bin/env python3
"""PyTorch baseline for the MANO layer benchmark: the same equations (PCA-45 pose, betas,
posedirs on, 21 joints) written the usual way (smplx-style: batched Rodrigues, the kinematic
chain joint by joint, skinning with one einsum), on the same fixture model as benches/lbs.rs.

Usage: python3 crates/mano/benches/lbs_torch.py   (needs torch, numpy)
"""
import os
import time

import numpy as np
import torch

HERE = os.path.dirname(os.path.abspath(__file__))
ARR = os.path.join(HERE, "../../../tests/fixtures/mano/arrays")
PARENTS = [-1, 0, 1, 2, 0, 4, 5, 0, 7, 8, 0, 10, 11, 0, 13, 14]
TIPS = [745, 317, 444, 556, 673]


def load(name):
    return torch.from_numpy(np.load(os.path.join(ARR, name + ".npy"))).float()


vt, sd, pd, jr, w, comps = (load(n) for n in ["v_template", "shapedirs", "posedirs", "J_regressor", "weights", "hands_components"])
pd_flat = pd.reshape(-1, 135).t().contiguous()  # [135, V*3]


def rodrigues(r):
    angle = torch.norm(r + 1e-8, dim=1, keepdim=True)
    d = r / angle
    c, s = torch.cos(angle)[:, :, None], torch.sin(angle)[:, :, None]
    x, y, z = d[:, 0], d[:, 1], d[:, 2]
    zeros = torch.zeros_like(x)
    k = torch.stack([zeros, -z, y, z, zeros, -x, -y, x, zeros], 1).view(-1, 3, 3)
    eye = torch.eye(3)[None]
    return eye + s * k + (1 - c) * torch.bmm(k, k)


def forward(betas, go, pca, transl):
    b = betas.shape[0]
    pose = torch.cat([go, pca @ comps], 1)
    v = vt + torch.einsum("bl,vcl->bvc", betas, sd)
    j = torch.einsum("jv,bvc->bjc", jr, v)
    rot = rodrigues(pose.view(-1, 3)).view(b, 16, 3, 3)
    feat = (rot[:, 1:] - torch.eye(3)).view(b, -1)
    v = v + (feat @ pd_flat).view(b, -1, 3)
    rel = j.clone()
    rel[:, 1:] -= j[:, PARENTS[1:]]
    tm = torch.cat([torch.cat([rot, rel[..., None]], 3), torch.tensor([0, 0, 0, 1.0]).expand(b, 16, 1, 4)], 2)
    chain = [tm[:, 0]]
    for i in range(1, 16):
        chain.append(chain[PARENTS[i]] @ tm[:, i])
    g = torch.stack(chain, 1)
    jt = g[:, :, :3, 3]
    corr = torch.einsum("bjac,bjc->bja", g[:, :, :3, :3], j)
    a = torch.cat([g[:, :, :3, :3], (jt - corr)[..., None]], 3)
    t = torch.einsum("vj,bjac->bvac", w, a)
    vh = torch.cat([v, torch.ones(b, v.shape[1], 1)], 2)
    verts = torch.einsum("bvac,bvc->bva", t, vh) + transl[:, None]
    joints = torch.cat([jt + transl[:, None], verts[:, TIPS]], 1)
    return verts, joints


def timeit(fn, min_time=2.0):
    fn()
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < min_time:
        fn()
        n += 1
    return (time.perf_counter() - t0) / n * 1e3


def main():
    torch.manual_seed(0)
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads")
    for b in [1, 32, 256]:
        ps = [torch.randn(b, 10), torch.randn(b, 3), torch.randn(b, 45), 0.1 * torch.randn(b, 3)]
        with torch.no_grad():
            fwd = timeit(lambda: forward(*ps))
        ps = [p.requires_grad_() for p in ps]

        def fb():
            v, j = forward(*ps)
            ((v ** 2).sum() + j.sum()).backward()
        bwd = timeit(fb)
        print(f"torch_lbs B={b:4d}: forward {fwd:8.3f} ms   forward+backward {bwd:8.3f} ms")


if __name__ == "__main__":
    main()
