#!/usr/bin/env python3
"""PyTorch baseline for `grasptta bench nets`: the same four operations at the reference
widths (N = 3000, 778 hand points, the reference ContactNet), on random weights and inputs,
with the PyTorch networks of tests/fixtures/nets/torch_nets.py and the smplx-style MANO layer of
crates/mano/benches/lbs_torch.py. The GraspCVAE training step has the same objective as ours
(L_V, L_θ, L_β, KLD, L_penetr, L_H, L_O with nearest neighbours from a full distance matrix, as
the reference computes them), then Adam.

Usage: python3 crates/cli/benches/nets_torch.py [--batch 32] [--repeats 3] [--threads 2]
Prints one JSON object with the same keys as `grasptta bench nets --json`.
"""
import argparse
import importlib.util
import json
import os
import sys
import time

import numpy as np
import torch

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(HERE, "../../../tests/fixtures/nets"))
import torch_nets  # noqa: E402

spec = importlib.util.spec_from_file_location("lbs_torch", os.path.join(HERE, "../../mano/benches/lbs_torch.py"))
lbs = importlib.util.module_from_spec(spec)
spec.loader.exec_module(lbs)
FACES = torch.from_numpy(np.load(os.path.join(HERE, "../../../tests/fixtures/mano/arrays/f.npy")).astype(np.int64))


def mano(params):
    return lbs.forward(params[:, :10], params[:, 10:13], params[:, 13:58], params[:, 58:61])[0]


def vertex_normals(v):
    a, b, c = v[:, FACES[:, 0]], v[:, FACES[:, 1]], v[:, FACES[:, 2]]
    fn = torch.cross(b - a, c - a, dim=2)
    n = torch.zeros_like(v)
    for k in range(3):
        n.index_add_(1, FACES[:, k], fn)
    return n / (n.norm(dim=2, keepdim=True) + 1e-12)


def objective(net, obj, obj4, hand, params_gt, contact_gt, eps, prior):
    params, mu, log_var = net(obj4, hand.transpose(2, 1), eps)
    b = params.shape[0]
    verts = mano(params)
    l_v = ((verts - hand) ** 2).sum() / b
    l_theta = ((params[:, 10:58] - params_gt[:, 10:58]) ** 2).sum() / b
    l_beta = ((params[:, :10] - params_gt[:, :10]) ** 2).sum() / b
    kld = -0.5 * (1 + log_var - mu**2 - log_var.exp()).sum() / b
    sq, idx = (torch.cdist(obj, verts) ** 2).min(2)
    near = torch.gather(verts, 1, idx[..., None].expand(-1, -1, 3))
    normals = torch.gather(vertex_normals(verts.detach()), 1, idx[..., None].expand(-1, -1, 3))
    inside = (((near.detach() - obj) * normals).sum(2) > 0).float()
    l_p = (sq * inside).sum() / b
    sq_prior = (torch.cdist(obj, verts[:, prior]) ** 2).min(2)[0]
    l_h = (sq_prior * (sq_prior <= 1e-4).float()).sum() / b
    omega = 2 * torch.sigmoid(-2 * 100 * torch.sqrt(sq + 1e-16))
    l_o = ((omega - contact_gt) ** 2).mean()
    return 20 * l_v + 0.1 * l_theta + 0.1 * l_beta + 0.05 * kld + 5 * l_p + 1500 * l_h + 100 * l_o


def time_ms(repeats, fn):
    fn()
    t = []
    for _ in range(max(1, repeats)):
        s = time.perf_counter()
        fn()
        t.append((time.perf_counter() - s) * 1e3)
    return sorted(t)[len(t) // 2]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--batch", type=int, default=32)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--threads", type=int, default=2)
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    torch.manual_seed(0)
    b, n = a.batch, 3000
    torch_nets.use(torch_nets.Widths.reference())
    cvae, cn = torch_nets.GraspCVAE(), torch_nets.ContactNet("reference")
    obj = (torch.rand(b, n, 3) - 0.5) * 0.1
    diag = (obj.max(1)[0] - obj.min(1)[0]).norm(dim=1)
    obj4 = torch.cat([obj, diag[:, None, None].expand(b, n, 1)], 2).transpose(2, 1).contiguous()
    params_gt = torch.zeros(b, 61)
    params_gt[:, 13:58] = torch.rand(b, 45) - 0.5
    params_gt[:, 58] = 0.06
    with torch.no_grad():
        hand = mano(params_gt)
        contact_gt = 2 * torch.sigmoid(-200 * torch.sqrt((torch.cdist(obj, hand) ** 2).min(2)[0] + 1e-16))
    z = torch.randn(b, 64)
    prior = torch.arange(0, 778, 7)

    cvae.eval()
    cn.eval()

    def cvae_inference():
        with torch.no_grad():
            mano(cvae.sample(obj4, z))

    def contact_forward():
        with torch.no_grad():
            cn(obj4, hand.transpose(2, 1))

    cvae_inference_ms = time_ms(a.repeats, cvae_inference)
    contactnet_forward_ms = time_ms(a.repeats, contact_forward)
    cvae.train()
    cn.train()
    opt_c = torch.optim.Adam(cvae.parameters(), lr=1e-4)
    opt_n = torch.optim.Adam(cn.parameters(), lr=1e-4)

    def cvae_step():
        opt_c.zero_grad()
        objective(cvae, obj, obj4, hand, params_gt, contact_gt, torch.randn(b, 64), prior).backward()
        opt_c.step()

    def contact_step():
        opt_n.zero_grad()
        ((cn(obj4, hand.transpose(2, 1)) - contact_gt) ** 2).mean().backward()
        opt_n.step()

    out = {
        "implementation": f"pytorch {torch.__version__}",
        "preset": "reference",
        "batch": b,
        "points": n,
        "threads": a.threads,
        "cvae_inference_ms": cvae_inference_ms,
        "contactnet_forward_ms": contactnet_forward_ms,
        # BatchNorm cannot train on one sample.
        "cvae_train_step_ms": time_ms(a.repeats, cvae_step) if b >= 2 else None,
        "contactnet_train_step_ms": time_ms(a.repeats, contact_step) if b >= 2 else None,
    }
    print(json.dumps(out))


if __name__ == "__main__":
    main()
