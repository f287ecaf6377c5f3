#!/usr/bin/env python3
"""PyTorch baseline for `grasptta bench tta`: the same operations at the reference widths
(N = 3000, 778 hand points, the released ContactNet without STN, GraspCVAE with STN), random
weights, a sphere of 3000 points, batch 32, contiguous inputs, with the networks of
tests/fixtures/nets/torch_nets.py and the MANO layer of crates/mano/benches/lbs_torch.py.

- tta_step_ms: one offline iteration as a direct PyTorch port of the paper does it: the frozen
  object encoder under no_grad, the decoder with gradients, MANO, ContactNet's whole forward
  (no_grad: its map is the target), L_TTA (nearest neighbours from a full distance matrix, as
  the reference computes them), backward, momentum SGD.
- tta_object_s: the cascade for one object (encoder, decoder, MANO) and 10 such iterations.
- released_step_ms: one step of the released script (gen_diverse_grasp_ho3d.py): the 61-D
  vectors optimised directly, ContactNet's map detached, its loss.

Usage: python3 crates/cli/benches/tta_torch.py [--batch 32] [--repeats 1] [--threads 2]
Prints one JSON object with the same keys as `grasptta bench tta --json`.
"""
import argparse
import importlib.util
import json
import os
import time

import torch

HERE = os.path.dirname(os.path.abspath(__file__))
spec = importlib.util.spec_from_file_location("nets_torch", os.path.join(HERE, "nets_torch.py"))
nb = importlib.util.module_from_spec(spec)
spec.loader.exec_module(nb)
torch_nets = nb.torch_nets


def distances(obj, verts, prior):
    sq, idx = (torch.cdist(obj, verts) ** 2).min(2)
    near = torch.gather(verts, 1, idx[..., None].expand(-1, -1, 3))
    normals = torch.gather(nb.vertex_normals(verts.detach()), 1, idx[..., None].expand(-1, -1, 3))
    inside = (((near.detach() - obj) * normals).sum(2) > 0).float()
    sq_prior = (torch.cdist(obj, verts[:, prior]) ** 2).min(2)[0]
    return sq, inside, sq_prior


def omega(sq):
    return 2 * torch.sigmoid(-200 * torch.sqrt(sq + 1e-16))


def tta_loss(obj, verts, target, prior):
    """L_TTA, paper form: 5·L_refine + 1·L_H + 5·L_penetr."""
    b = obj.shape[0]
    sq, inside, sq_prior = distances(obj, verts, prior)
    refine = ((omega(sq) - target) ** 2).sum() / b
    l_h = (sq_prior * (sq_prior <= 1e-4).float()).sum() / b
    l_p = (sq * inside).sum() / b
    return 5 * refine + l_h + 5 * l_p


def released_loss(obj, verts, target, prior):
    """The released script: 2.5·3000·mean D_prior (2 cm to any vertex) + 1e-4·consistency + 7·120·L_penetr."""
    b = obj.shape[0]
    sq, inside, sq_prior = distances(obj, verts, prior)
    mask = sq < 0.02**2
    contact = 3000.0 * sq_prior[mask].sum() / (b * mask.sum().clamp(min=1))
    consistency = 1e-4 * ((omega(sq) - target) ** 2).sum() / b
    return 2.5 * contact + consistency + 7 * 120 * (sq * inside).sum() / b


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--batch", type=int, default=32)
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--threads", type=int, default=2)
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    torch.manual_seed(0)
    b, n = a.batch, 3000
    torch_nets.use(torch_nets.Widths.reference())
    cvae, cn = torch_nets.GraspCVAE().eval(), torch_nets.ContactNet("reference").eval()
    for p in list(cvae.parameters()) + list(cn.parameters()):
        p.requires_grad_(False)
    decoder = list(cvae.cvae.decoder.parameters())
    for p in decoder:
        p.requires_grad_(True)
    d = torch.randn(n, 3)
    obj1 = 0.04 * d / d.norm(dim=1, keepdim=True)
    obj = obj1[None].expand(b, n, 3).contiguous()
    diag = (obj.max(1)[0] - obj.min(1)[0]).norm(dim=1)
    obj4 = torch.cat([obj, diag[:, None, None].expand(b, n, 1)], 2).transpose(2, 1).contiguous()
    obj3 = obj.transpose(2, 1).contiguous()
    z = torch.randn(b, 64)
    prior = torch.arange(0, 778, 7)
    opt = torch.optim.SGD(decoder, lr=6.25e-6, momentum=0.8)

    def features():
        with torch.no_grad():
            return cvae.obj_encoder(obj4)[0]

    def step(fo):
        opt.zero_grad()
        verts = nb.mano(cvae.cvae.decoder(torch.cat([z, fo], 1)))
        with torch.no_grad():
            target = cn(obj3, verts.transpose(2, 1).contiguous())
            target = target / target.max(1, keepdim=True)[0]
        tta_loss(obj, verts, target, prior).backward()
        opt.step()

    def whole_object():
        fo = features()
        with torch.no_grad():
            nb.mano(cvae.cvae.decoder(torch.cat([z, fo], 1)))
        for _ in range(10):
            step(features())

    fo = features()
    tta_step_ms = nb.time_ms(a.repeats, lambda: step(features()))
    tta_object_s = nb.time_ms(a.repeats, whole_object) / 1e3
    with torch.no_grad():
        start = cvae.cvae.decoder(torch.cat([z, fo], 1))
    recon = start.clone().requires_grad_(True)
    ropt = torch.optim.SGD([recon], lr=6.25e-6, momentum=0.8)

    def released_step():
        ropt.zero_grad()
        verts = nb.mano(recon)
        target = cn(obj3, verts.transpose(2, 1).contiguous())
        target = (target / target.max(1, keepdim=True)[0]).detach()
        released_loss(obj, verts, target, prior).backward()
        ropt.step()

    out = {
        "implementation": f"pytorch {torch.__version__}",
        "preset": "reference",
        "batch": b,
        "points": n,
        "threads": a.threads,
        "tta_step_ms": tta_step_ms,
        "tta_object_s": tta_object_s,
        "released_step_ms": nb.time_ms(a.repeats, released_step),
    }
    print(json.dumps(out))


if __name__ == "__main__":
    main()
