"""The divergence guard on loss sequences whose answer is known."""

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from sogt.train.divergence import DivergenceGuard  # noqa: E402


def healthy_losses(n: int, seed: int = 0) -> np.ndarray:
    """A falling loss (6 -> ~2) with 30% batch noise, a 30% step up when a term joins at 20%,
    and a single-batch spike of 100x every 37 steps."""
    rng = np.random.default_rng(seed)
    t = np.arange(n)
    loss = (2.0 + 4.0 * np.exp(-t / (0.3 * n))) * np.exp(0.3 * rng.standard_normal(n))
    loss[t >= 0.2 * n] *= 1.3
    loss[::37] *= 100.0
    return loss


def first_alarm(guard: DivergenceGuard, losses) -> int | None:
    for i, x in enumerate(losses):
        if guard.update(float(x)) is not None:
            return i
    return None


def test_a_healthy_run_never_alarms():
    """The spikes lift a 100-step mean to ~4x its floor; the median ignores them."""
    assert first_alarm(DivergenceGuard(), healthy_losses(20000)) is None


@pytest.mark.parametrize("jump", [4.0, 10.0, 1000.0])
def test_a_runaway_loss_alarms_within_half_a_window(jump):
    losses = healthy_losses(8000, seed=1)
    onset = 6000
    losses[onset:] *= jump
    guard = DivergenceGuard(window=100, factor=3.0)
    alarm = first_alarm(guard, losses)
    assert alarm is not None and onset <= alarm <= onset + 50, alarm
    assert guard.median() > 3.0 * guard.lowest


def test_a_rise_below_the_factor_is_tolerated():
    losses = healthy_losses(8000, seed=2)
    losses[6000:] *= 1.5
    assert first_alarm(DivergenceGuard(), losses) is None


def test_state_survives_a_checkpoint_and_resumes_the_same_decisions(tmp_path):
    """A guard saved mid-run (through torch's weights_only loader, as last.pt is read) and
    restored alarms at the same step as one never stopped."""
    losses = healthy_losses(8000, seed=3)
    losses[7000:] *= 10.0
    straight = first_alarm(DivergenceGuard(), losses)
    guard = DivergenceGuard()
    assert first_alarm(guard, losses[:6500]) is None
    torch.save({"guard": guard.state()}, tmp_path / "g.pt")
    restored = DivergenceGuard.from_state(torch.load(tmp_path / "g.pt", weights_only=True)["guard"])
    assert restored.lowest == guard.lowest and list(restored.recent) == list(guard.recent)
    assert 6500 + first_alarm(restored, losses[6500:]) == straight
