"""`quadmpc mutate`'s C mutants still name the code they break: a template edit that moves or
rewrites a mutated line must update its mutant (else `make mutate` stops on it), and a mutant
applied to a copy changes exactly that line there and nothing in the working tree; a partial run
leaves the whole run's record."""
import json
import shutil

import pytest
from quadmpc.firmware_sim.mutation import C_MUTANTS, ROOT, apply, main, occurrences


@pytest.mark.parametrize("m", C_MUTANTS, ids=[m.name for m in C_MUTANTS])
def test_mutant_finds_its_line_exactly_once(m):
    assert occurrences((ROOT / m.path).read_text(), m) == 1
    assert all((ROOT / t).is_file() for t in m.tests)


def test_mutant_changes_the_copy_only(tmp_path):
    m = C_MUTANTS[0]
    before = (ROOT / m.path).read_text()
    (tmp_path / m.path).parent.mkdir(parents=True)
    shutil.copy2(ROOT / m.path, tmp_path / m.path)
    apply(tmp_path, m)
    after = (tmp_path / m.path).read_text()
    assert occurrences(after, m) == 0 and m.new.strip() in after
    assert len(after.splitlines()) == len(before.splitlines())
    assert (ROOT / m.path).read_text() == before


def test_a_partial_run_keeps_the_whole_runs_record(tmp_path, monkeypatch, capsys):
    """`quadmpc mutate --only NAME` (or one half) writes results/mutation_subset.json: the record of
    the whole run, results/mutation.json, is left as it was."""
    monkeypatch.chdir(tmp_path)
    record = tmp_path / "results" / "mutation.json"
    record.parent.mkdir()
    record.write_text("the whole run\n")
    main(parts=("c",), names="a name no mutant has")
    assert record.read_text() == "the whole run\n"
    subset = json.loads((tmp_path / "results" / "mutation_subset.json").read_text())
    assert subset["summary"]["all"]["mutants"] == 0
    assert "mutation_subset.json" in capsys.readouterr().out
