"""cosim.recorder.Recorder: preallocated typed blocks, rows rewritten, truncation, column types."""

from __future__ import annotations

import numpy as np
import pytest

from fobiped_fmu.results.recorder import Recorder


def test_blocks_rows_and_column_types():
    rec = Recorder(4)
    q = rec.add(["p.q[1]", "p.q[2]"], "Real")
    n = rec.add(["p.n"], "Integer")
    f = rec.add(["p.fallen"], "Boolean")
    assert q.shape == (4, 2) and n.shape == (4, 1)
    for row in range(3):
        rec.time[row] = 0.1 * row
        q[row] = [row + 0.5, -row]
        n[row] = row
        f[row] = row == 2
    q[1] = [9.0, 9.0]              # a row written twice (event-sync rollback): the last write counts
    rec.record(2, 0.2, {"p.q[2]": 7.25})
    rec.truncate(3)
    cols = rec.columns
    assert list(cols) == ["p.q[1]", "p.q[2]", "p.n", "p.fallen"]   # the order added
    assert cols["p.q[1]"].tolist() == [0.5, 9.0, 2.5]
    assert cols["p.q[2]"].tolist() == [0.0, 9.0, 7.25]
    assert cols["p.n"].dtype == np.int64 and cols["p.n"].tolist() == [0, 1, 2]
    assert cols["p.fallen"].dtype == bool and cols["p.fallen"].tolist() == [False, False, True]
    assert rec.time.tolist() == [0.0, 0.1, 0.2]
    assert all(c.flags.c_contiguous for c in cols.values())
    q[0] = [-1.0, -1.0]            # columns are copies: later writes do not reach them
    assert cols["p.q[1]"][0] == 0.5


def test_bad_use_is_named():
    rec = Recorder(2)
    rec.add(["a"], "Real")
    with pytest.raises(ValueError, match=r"\['a'\] added twice"):
        rec.add(["a"], "Integer")
    with pytest.raises(ValueError, match="kind = 'String'"):
        rec.add(["b"], "String")
    with pytest.raises(ValueError, match="rows = 3 outside 0..2"):
        rec.truncate(3)
    with pytest.raises(ValueError, match="rows = 0 must be"):
        Recorder(0)
