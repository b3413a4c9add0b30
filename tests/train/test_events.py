"""train.events: the rows EventLog writes read back through TensorBoard's own reader, under
the documented tags; a purge step drops what a resumed run logs again; no tensorboard, no events."""

import math
import sys

import pytest

pytest.importorskip("torch")
pytest.importorskip("tensorboard")

from sogt.errors import SogtWarning  # noqa: E402
from sogt.train.events import EVENTS_PREFIX, EventLog  # noqa: E402


def read(folder) -> dict:
    """{tag: [(step, value), ...]} of every scalar in folder's event files."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    events = EventAccumulator(str(folder))
    events.Reload()
    return {tag: [(e.step, e.value) for e in events.Scalars(tag)] for tag in events.Tags()["scalars"]}


def test_tags():
    assert EventLog.tag("loss") == "loss/loss" and EventLog.tag("xyz") == "loss/xyz"
    assert EventLog.tag("lr") == "optim/lr" and EventLog.tag("grad_norm") == "optim/grad_norm"
    assert EventLog.tag("val_ADD(-S)_0.1d") == "val/ADD(-S)_0.1d"


def test_rows_read_back_under_their_tags(tmp_path):
    log = EventLog(tmp_path)
    rows = [{"step": 1, "epoch": 0, "seconds": 1.5, "loss": 2.5, "xyz": 0.25, "lr": 0.01, "grad_norm": 3.0},
            {"step": 2, "epoch": 0, "seconds": 3.0, "loss": 1.5, "xyz": 0.125, "lr": 0.005, "grad_norm": 2.0,
             "val_median_re_deg": 40.0}]
    for row in rows:
        log.add(row)
    log.close()
    assert any(p.name.startswith(EVENTS_PREFIX) for p in tmp_path.iterdir())
    got = read(tmp_path)
    assert set(got) == {"loss/loss", "loss/xyz", "optim/lr", "optim/grad_norm", "val/median_re_deg"}
    assert got["loss/loss"] == [(1, 2.5), (2, 1.5)]
    assert got["loss/xyz"] == [(1, 0.25), (2, 0.125)]
    assert [s for s, _ in got["optim/lr"]] == [1, 2]
    assert got["optim/lr"][1][1] == pytest.approx(0.005)  # stored as float32
    assert got["val/median_re_deg"] == [(2, 40.0)]


def test_only_finite_numbers_are_written(tmp_path):
    log = EventLog(tmp_path)
    log.add({"step": 1, "loss": math.nan, "xyz": math.inf, "mask": 0.5, "note": "text", "region": None})
    log.close()
    assert read(tmp_path) == {"loss/mask": [(1, 0.5)]}


def test_a_resumed_run_drops_the_steps_it_logs_again(tmp_path):
    first = EventLog(tmp_path)
    for step, loss in ((1, 4.0), (2, 3.0), (3, 2.0)):
        first.add({"step": step, "loss": loss})
    first.close()
    again = EventLog(tmp_path, purge_step=3)  # resumed from the checkpoint of step 2
    for step, loss in ((3, 2.5), (4, 1.0)):
        again.add({"step": step, "loss": loss})
    again.close()
    assert read(tmp_path)["loss/loss"] == [(1, 4.0), (2, 3.0), (3, 2.5), (4, 1.0)]


def test_without_tensorboard_one_warning_and_no_events(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "torch.utils.tensorboard", None)  # import fails
    with pytest.warns(SogtWarning, match="pip install tensorboard"):
        log = EventLog(tmp_path)
    log.add({"step": 1, "loss": 1.0})
    log.close()
    assert list(tmp_path.iterdir()) == []


def test_numpy_scalars_are_numbers_too(tmp_path):
    import numpy as np

    log = EventLog(tmp_path)
    log.add({"step": np.int64(3), "loss": np.float32(0.5), "xyz": np.float64(0.25)})
    log.close()
    assert read(tmp_path) == {"loss/loss": [(3, 0.5)], "loss/xyz": [(3, 0.25)]}
