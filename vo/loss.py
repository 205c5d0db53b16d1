"""AD-VO loss: alpha * L_R + L_T, each the sum over the trained pairs of a mean squared error.

For pair p (21, 32 and, with skip-ordering, 31), L_R,p = mean over samples of ||euler_pred - euler_gt||^2
and L_T,p likewise for the translation (squared L2 norm over the three components, as DeepVO-style
losses do; the paper's alpha = 350 balances radians against metres).
"""
from __future__ import annotations

import torch


def pose_loss(pred_euler: torch.Tensor, pred_trans: torch.Tensor, euler: torch.Tensor, trans: torch.Tensor,
              alpha: float = 350.0) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """All inputs (B, P, 3) -> (total loss, {"rot": L_R, "trans": L_T} detached).

    Computed in float32 whatever the autocast dtype of the predictions.
    """
    for name, t in (("pred_euler", pred_euler), ("pred_trans", pred_trans), ("euler", euler), ("trans", trans)):
        if t.ndim != 3 or t.shape[-1] != 3 or t.shape != pred_euler.shape:
            raise ValueError(f"pose_loss: {name} must be (B, P, 3) like pred_euler {tuple(pred_euler.shape)}, got {tuple(t.shape)}")
    rot = ((pred_euler.float() - euler.float()) ** 2).sum(-1).mean(0).sum()  # summed over the P pairs
    tra = ((pred_trans.float() - trans.float()) ** 2).sum(-1).mean(0).sum()
    return alpha * rot + tra, {"rot": rot.detach(), "trans": tra.detach()}
