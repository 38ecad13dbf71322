"""Forward kinematics of a :class:`~boundary_learn.robot.KinematicTree` in torch (autograd-safe).

The same constants as the numpy FK, so gradients and Hessians through it are the reference for
the closed-form evaluators. (pytorch-kinematics is the independent FK cross-check for values and
first derivatives; its second derivatives under double autograd are not reliable.)
"""

from __future__ import annotations

import torch

from boundary_learn.robot.kinematics import PRISMATIC, REVOLUTE, KinematicTree


def torch_forward(tree: KinematicTree, q: torch.Tensor, links: list[int]) -> torch.Tensor:
    """(B, len(links), 4, 4) link poses for q (B, n); differentiable to any order."""
    dt = q.dtype
    b = q.shape[0]
    eye3 = torch.eye(3, dtype=dt, device=q.device)
    world: list[torch.Tensor] = [torch.eye(4, dtype=dt, device=q.device).expand(b, 4, 4)]
    for i in range(1, tree.n_links):
        t = world[int(tree.parent[i])] @ torch.as_tensor(tree.origin[i], dtype=dt, device=q.device)
        jt = int(tree.joint_type[i])
        if jt in (REVOLUTE, PRISMATIC):
            v = torch.full((b,), float(tree.offset[i]), dtype=dt, device=q.device)
            if tree.q_index[i] >= 0:
                v = v + q[:, int(tree.q_index[i])]
            if tree.mimic_index[i] >= 0:
                v = v + float(tree.mimic_multiplier[i]) * q[:, int(tree.mimic_index[i])]
            ax = torch.as_tensor(tree.axis[i], dtype=dt, device=q.device)
            if jt == REVOLUTE:
                k = torch.zeros(3, 3, dtype=dt, device=q.device)
                k[0, 1], k[0, 2], k[1, 2] = -ax[2], ax[1], -ax[0]
                k = k - k.T
                s, c = torch.sin(v)[:, None, None], torch.cos(v)[:, None, None]
                rot = eye3 + s * k + (1 - c) * (k @ k)
                trans = torch.zeros(b, 3, 1, dtype=dt, device=q.device) * v[:, None, None]
            else:
                rot = eye3.expand(b, 3, 3) + 0 * v[:, None, None]
                trans = (v[:, None] * ax)[:, :, None]
            bottom = torch.tensor([[0.0, 0.0, 0.0, 1.0]], dtype=dt, device=q.device)
            m = torch.cat([torch.cat([rot, trans], dim=2), bottom.expand(b, 1, 4)], dim=1)
            t = t @ m
        world.append(t)
    return torch.stack([world[i] for i in links], dim=1)
