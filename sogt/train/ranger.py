"""Ranger (Wright 2019) = torch's RAdam with gradient centralisation (Yong et al. 2020),
wrapped in Lookahead (Zhang et al. 2019), as GDR-Net and SO-Pose train.

torch ships RAdam but neither Lookahead nor gradient centralisation, and the packages that
offer Ranger are unmaintained, so both are the few lines below: before each step every
weight's gradient with more than one dimension loses its mean over all but the output axis;
every k steps the slow weights move a fraction alpha towards the fast ones, and the fast
weights restart from there.
"""

from __future__ import annotations

import torch


class Lookahead(torch.optim.Optimizer):
    """Lookahead over any inner optimizer (k steps, interpolation alpha)."""

    def __init__(self, inner: torch.optim.Optimizer, k: int = 6, alpha: float = 0.5, centralize: bool = False):
        self.inner, self.k, self.alpha, self.centralize = inner, k, alpha, centralize
        self.param_groups = inner.param_groups
        self.defaults = inner.defaults
        self.state = inner.state
        self._steps = 0
        self._slow = [[p.detach().clone() for p in g["params"]] for g in self.param_groups]

    @torch.no_grad()
    def step(self, closure=None):
        if self.centralize:
            centralize_gradients(p for g in self.param_groups for p in g["params"])
        loss = self.inner.step(closure)
        self._steps += 1
        if self._steps % self.k == 0:
            for group, slow in zip(self.param_groups, self._slow):
                for p, s in zip(group["params"], slow):
                    s.add_(p - s, alpha=self.alpha)
                    p.copy_(s)
        return loss

    def zero_grad(self, set_to_none: bool = True):
        self.inner.zero_grad(set_to_none=set_to_none)

    def state_dict(self):
        return {"inner": self.inner.state_dict(), "steps": self._steps, "slow": self._slow}

    def load_state_dict(self, state):
        self.inner.load_state_dict(state["inner"])
        # torch replaces the inner lists on load; an lr set through the wrapper must reach RAdam
        self.param_groups, self.state = self.inner.param_groups, self.inner.state
        self._steps = state["steps"]
        for mine, saved in zip(self._slow, state["slow"]):
            for m, s in zip(mine, saved):
                m.copy_(s)


def centralize_gradients(params) -> None:
    """Subtract from each gradient with dim > 1 its mean over all axes but the first (the
    output channels of a conv or linear weight); biases and norms keep theirs."""
    for p in params:
        if p.grad is not None and p.grad.dim() > 1:
            p.grad.sub_(p.grad.mean(dim=tuple(range(1, p.grad.dim())), keepdim=True))


def ranger(params, lr: float = 1e-4, weight_decay: float = 0.0, k: int = 6, alpha: float = 0.5,
           eps: float = 1e-5, centralize: bool = True) -> Lookahead:
    """Ranger with the defaults of GDR-Net's (RAdam betas 0.95/0.999, eps 1e-5, gradient
    centralisation of conv and linear weights, Lookahead k=6, alpha=0.5)."""
    inner = torch.optim.RAdam(params, lr=lr, betas=(0.95, 0.999), eps=eps, weight_decay=weight_decay)
    return Lookahead(inner, k, alpha, centralize)
