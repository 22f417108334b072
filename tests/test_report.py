"""report(): the text of `troca report DIR`, from gm.sqlite alone."""

from __future__ import annotations

import pytest

from troca_drake import messages as M
from troca_drake.gm_store import GmStore
from troca_drake.report import report
from troca_drake.systems.general_manager import GMConfig, gm_step, initial_state, operator_password

OPERATORS = """
operators:
  - {user: alice, role: operator, contact: "+55 19 1111", cell: cell_a}
"""


@pytest.fixture
def run_dir(one_cell_text, tmp_path):
    from troca_drake.scenario import load_scenario
    scenario = load_scenario(data=one_cell_text + OPERATORS)
    config = GMConfig(robots=("troca_1",), peers=("troca_1", "phone.alice"))
    state = initial_state(scenario, config)
    store = GmStore(tmp_path / "gm.sqlite")
    store.write(state)
    pw = operator_password(scenario.seed, "alice")
    steps = [
        [M.login("phone.alice", "gm", 1, 0.5, "alice", "wrong"), M.claim("troca_1", "gm", 1, 0.5, 2)],
        [M.login("phone.alice", "gm", 2, 1.5, "alice", pw), M.picked("troca_1", "gm", 2, 1.5, 2)],
        [],
        [M.delivered("troca_1", "gm", 3, 3.5, 2), M.claim("troca_1", "gm", 4, 3.5, 1)],
        [M.acknowledge("phone.alice", "gm", 3, 4.5, 201), M.failed("troca_1", "gm", 5, 4.5, 1, "blocked"),
         M.inventory_report("troca_1", "gm", 6, 4.5, ("shelf_1.L2S2",), (("shelf_1.L2S2", 777),))],
    ]
    seq = 0
    for k, batch in enumerate(steps, start=1):
        entries = []
        for m in batch:
            seq += 1
            entries.append((seq, m))
        state, _ = gm_step(config, state, tuple(entries), float(k))
        store.write(state)
    store.close()
    return tmp_path


def test_report_text(run_dir):
    text = report(run_dir)
    assert "Requests: 2 created, 1 failures" in text
    assert "  delivered  1" in text and "  open       1" in text
    assert "attend time   (creation -> pickup):    min 2.0 s, mean 2.0 s, max 2.0 s (n=1)" in text
    assert "delivery time (creation -> delivered): min 4.0 s, mean 4.0 s, max 4.0 s (n=1)" in text
    assert "acknowledged by operators: 1" in text
    assert "troca_1      1" in text
    assert "Logins: 1 ok, 1 failed" in text and "alice" in text
    assert "Inventory discrepancies: 1 (unknown_tag 1)" in text and "tag 777 is not in the registry" in text
    assert report(run_dir / "gm.sqlite") == text


def test_report_needs_a_database(tmp_path):
    with pytest.raises(FileNotFoundError, match="no GM database"):
        report(tmp_path)
