"""Ranger's gradient centralisation and Lookahead, and the warm-up/cosine lr schedule."""

import math

import pytest

torch = pytest.importorskip("torch")

from sogt.train.loop import WARMUP_FACTOR, lr_factor, warmup_steps  # noqa: E402
from sogt.train.ranger import centralize_gradients, ranger  # noqa: E402


def test_centralize_gradients_removes_the_mean_of_weights_only():
    conv = torch.arange(2 * 3 * 2 * 2, dtype=torch.float64).view(2, 3, 2, 2).requires_grad_()
    bias = torch.zeros(2, dtype=torch.float64, requires_grad=True)
    conv.grad = conv.detach().clone() ** 2
    bias.grad = torch.tensor([1.0, 5.0], dtype=torch.float64)
    want = conv.grad.clone()
    for o in range(2):  # per output channel, by hand
        want[o] -= want[o].sum() / want[o].numel()
    centralize_gradients([conv, bias])
    assert torch.allclose(conv.grad, want) and torch.equal(bias.grad, torch.tensor([1.0, 5.0], dtype=torch.float64))


def test_ranger_steps_on_centralised_gradients():
    """Eight Ranger steps (Lookahead's k above that, so no sync) equal torch's RAdam with
    betas 0.95/0.999 and eps 1e-5 on gradients centralised by hand; RAdam's rectified steps
    (from the sixth) tell eps 1e-5 from the default 1e-8, and centralisation matters."""
    torch.manual_seed(0)
    w0 = torch.randn(4, 3, dtype=torch.float64) * 1e-3
    grads = [torch.randn(4, 3, dtype=torch.float64) * 1e-4 + 2e-4 for _ in range(8)]

    def run(make, centralise_by_hand):
        w = w0.clone().requires_grad_()
        opt = make([w])
        for g in grads:
            w.grad = g - g.mean(dim=1, keepdim=True) if centralise_by_hand else g.clone()
            opt.step()
        return w.detach()

    ours = run(lambda p: ranger(p, lr=0.1, k=100), False)
    assert ranger([torch.zeros(2, 2, requires_grad=True)]).inner.defaults["eps"] == 1e-5
    radam = lambda eps: (lambda p: torch.optim.RAdam(p, lr=0.1, betas=(0.95, 0.999), eps=eps))  # noqa: E731
    assert torch.allclose(ours, run(radam(1e-5), True), rtol=0, atol=1e-12)
    assert not torch.allclose(ours, run(radam(1e-8), True), rtol=0, atol=1e-9)
    assert not torch.allclose(ours, run(radam(1e-5), False), rtol=0, atol=1e-9)


def test_a_restored_ranger_takes_the_lr_set_through_it():
    """torch's load_state_dict replaces RAdam's param_groups; Lookahead's must follow, or an lr
    set on the wrapper after a resume never reaches the step."""
    w = torch.zeros(3, requires_grad=True)
    saved = ranger([w], lr=1e-3)
    w.grad = torch.ones(3)
    saved.step()
    opt = ranger([w], lr=1e-3)
    opt.load_state_dict(saved.state_dict())
    assert opt.param_groups is opt.inner.param_groups and opt.state is opt.inner.state
    opt.param_groups[0]["lr"] = 0.0
    before = w.detach().clone()
    w.grad = torch.ones(3)
    opt.step()
    assert torch.equal(w.detach(), before)


def test_lr_warms_up_then_stays_flat_then_anneals():
    total = 20000
    warm = warmup_steps(total)
    assert warm == 1000 and warmup_steps(300) == 30
    assert lr_factor(0, total) == pytest.approx(WARMUP_FACTOR)
    assert lr_factor(warm // 2, total) == pytest.approx(WARMUP_FACTOR + (1 - WARMUP_FACTOR) / 2)
    assert lr_factor(warm, total) == 1.0 and lr_factor(int(0.7 * total), total) == 1.0
    mid = (0.72 + 1.0) / 2
    assert lr_factor(int(mid * total), total) == pytest.approx(0.5 * (1 + math.cos(math.pi / 2)), abs=1e-3)
    assert lr_factor(total, total) == pytest.approx(0.0, abs=1e-12)
