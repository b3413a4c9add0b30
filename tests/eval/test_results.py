"""The BOP results CSV (sogt.eval.results): writer -> reader round trips, bop_toolkit's own
reading and writing of the format (written out below), and malformed lines refused."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from sogt.errors import SogtError
from sogt.eval.results import COLUMNS, Estimate, read_results, write_results

HEADER = "scene_id,im_id,obj_id,score,R,t,time"
EYE = "1 0 0 0 1 0 0 0 1"


def random_estimates(n, seed=0):
    rng = np.random.default_rng(seed)
    return [Estimate(int(rng.integers(0, 50)), int(rng.integers(0, 1000)), int(rng.integers(1, 30)),
                     float(rng.random()), Rotation.random(random_state=int(rng.integers(1 << 30))).as_matrix(),
                     rng.uniform(-500, 1500, 3), float(rng.uniform(0, 2)) if k % 2 else -1.0)
            for k in range(n)]


def bop_toolkit_load(path):
    """bop_toolkit's inout.load_bop_results (bop19), line by line."""
    out = []
    with open(path) as f:
        for n, line in enumerate(f, start=1):
            if n == 1 and HEADER in line:
                continue
            elems = line.split(",")
            if len(elems) != 7:
                raise ValueError(f"A line does not have 7 comma-sep. elements: {line}")
            out.append({"scene_id": int(elems[0]), "im_id": int(elems[1]), "obj_id": int(elems[2]),
                        "score": float(elems[3]), "R": np.array([float(x) for x in elems[4].split()]).reshape(3, 3),
                        "t": np.array([float(x) for x in elems[5].split()]).reshape(3, 1), "time": float(elems[6])})
    return out


def bop_toolkit_save(path, results):
    """bop_toolkit's inout.save_bop_results: str() of every number, no final newline."""
    lines = [HEADER]
    for r in results:
        lines.append(f"{r['scene_id']},{r['im_id']},{r['obj_id']},{r['score']},"
                     f"{' '.join(map(str, r['R'].flatten().tolist()))},{' '.join(map(str, r['t'].flatten().tolist()))},"
                     f"{r.get('time', -1)}")
    with open(path, "w") as f:
        f.write("\n".join(lines))


def assert_same(got, want, atol_R=5e-9, atol_t=5e-7):
    assert len(got) == len(want)
    for a, b in zip(got, want):
        assert (a.scene_id, a.im_id, a.obj_id) == (b.scene_id, b.im_id, b.obj_id)
        assert a.score == pytest.approx(b.score, abs=5e-7) and a.time == pytest.approx(b.time, abs=5e-7)
        np.testing.assert_allclose(a.R, b.R, rtol=0, atol=atol_R)
        np.testing.assert_allclose(np.ravel(a.t), np.ravel(b.t), rtol=0, atol=atol_t)


def test_header_is_bop19s():
    assert ",".join(COLUMNS) == HEADER


def test_write_then_read_gives_the_estimates_back(tmp_path):
    ests = random_estimates(40)
    write_results(tmp_path / "r.csv", ests)
    back = read_results(tmp_path / "r.csv")
    # R at 8 decimals, t (mm), score and time at 6: half a unit of the last digit at most.
    assert_same(back, ests)
    assert [e.time for e in back[:2]] == [-1.0, pytest.approx(ests[1].time, abs=5e-7)]
    assert all(e.R.shape == (3, 3) and e.t.shape == (3,) for e in back)
    assert read_results(tmp_path / "r.csv")[0].scene_id == ests[0].scene_id  # reading twice: same file
    write_results(tmp_path / "empty.csv", [])
    assert (tmp_path / "empty.csv").read_text() == HEADER + "\n" and read_results(tmp_path / "empty.csv") == []


def test_bop_toolkit_reads_what_sogt_writes_and_sogt_what_it_writes(tmp_path):
    ests = random_estimates(12, seed=1)
    write_results(tmp_path / "sogt.csv", ests)
    theirs = [Estimate(r["scene_id"], r["im_id"], r["obj_id"], r["score"], r["R"], r["t"], r["time"])
              for r in bop_toolkit_load(tmp_path / "sogt.csv")]
    assert_same(theirs, ests)
    # bop_toolkit writes full-precision floats and no final newline: read exactly.
    bop_toolkit_save(tmp_path / "bop.csv", [{"scene_id": e.scene_id, "im_id": e.im_id, "obj_id": e.obj_id,
                                             "score": e.score, "R": e.R, "t": e.t, "time": e.time} for e in ests])
    assert_same(read_results(tmp_path / "bop.csv"), ests, atol_R=0, atol_t=0)


def test_blank_lines_and_a_missing_time_are_accepted(tmp_path):
    path = tmp_path / "r.csv"
    path.write_text(f"{HEADER}\n\n3,4,5,0.25,{EYE},1.5 -2 300\n\n")
    (e,) = read_results(path)
    assert (e.scene_id, e.im_id, e.obj_id, e.score, e.time) == (3, 4, 5, 0.25, -1.0)
    np.testing.assert_array_equal(e.R, np.eye(3))
    np.testing.assert_array_equal(e.t, [1.5, -2.0, 300.0])


@pytest.mark.parametrize("row, message", [
    (f"-1,0,1,0.5,{EYE},0 0 500,-1", r":3 scene_id: expected a whole number >= 0"),
    (f"0,0,1,nan,{EYE},0 0 500,-1", r":3 score: expected a finite number"),
    (f"0,0,1,0.5,{EYE},0 inf 500,-1", r":3 t\[1\]: expected a finite number"),
    (f"0,0,1,0.5,{EYE} 0,0 0 500,-1", r":3 R: expected a list of length <= 9"),
    ("0,0,1,0.5,1 0 0,0 0 500,-1", r":3 R: expected a list of length >= 9"),
    (f"0,0,1,0.5,{EYE},0 500,-1", r":3 t: expected a list of length >= 3"),
    (f"0,1.5,1,0.5,{EYE},0 0 500,-1", r":3: malformed results line"),
    (f"0,0,one,0.5,{EYE},0 0 500,-1", r":3: malformed results line"),
    ("0,0,1,0.5", r":3: malformed results line"),
])
def test_a_bad_line_is_refused_with_its_number(tmp_path, row, message):
    path = tmp_path / "r.csv"
    path.write_text(f"{HEADER}\n0,0,1,0.5,{EYE},0 0 500,-1\n{row}\n")
    with pytest.raises(SogtError, match=message):
        read_results(path)


@pytest.mark.parametrize("text", ["", "scene_id,im_id,obj_id,score,R,t\n", "a,b\n1,2\n"])
def test_a_file_without_the_header_is_not_a_results_file(tmp_path, text):
    (tmp_path / "r.csv").write_text(text)
    with pytest.raises(SogtError, match="is not a BOP results CSV"):
        read_results(tmp_path / "r.csv")


def test_a_line_with_an_eighth_column_is_refused(tmp_path):
    (tmp_path / "r.csv").write_text(f"{HEADER}\n0,0,1,0.5,{EYE},0 0 500,0.1,7\n")
    with pytest.raises(SogtError, match=":2"):
        read_results(tmp_path / "r.csv")


@pytest.mark.parametrize("bad, message", [
    ({"t": np.array([np.nan, 0.0, 500.0])}, r"line 3 of .* to write t\[0\]: expected a finite number"),
    ({"obj_id": -2}, r"line 3 of .* to write obj_id: expected a whole number >= 0"),
    ({"R": np.eye(2)}, r"line 3 of .* to write R: expected a list of length >= 9"),
])
def test_writing_a_bad_estimate_raises_and_leaves_no_file(tmp_path, bad, message):
    good = random_estimates(2, seed=2)
    fields = {**good[1].__dict__, **bad}
    with pytest.raises(SogtError, match=message):
        write_results(tmp_path / "r.csv", [good[0], Estimate(**fields)])
    assert not (tmp_path / "r.csv").exists()


def test_scores_keep_their_order_through_the_file(tmp_path):
    ests = [Estimate(0, 0, 1, s, np.eye(3), np.array([0.0, 0.0, 500.0])) for s in (3e-7, 2e-7, 1e-7)]
    write_results(tmp_path / "r.csv", ests)
    scores = [e.score for e in read_results(tmp_path / "r.csv")]
    assert scores[0] > scores[1] > scores[2]
