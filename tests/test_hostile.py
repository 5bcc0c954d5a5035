"""The hostile cases of ``tests/hostile.py``: each handled, nonsense in seconds, memory bounded.

Every case is its own test: the exit code, the message, one ``Error:`` line and
no traceback, every file of the case's folder byte-identical afterwards, no
partial output, no temporary file, and at most 10 s (see :func:`hostile.run_case`).
"""

from __future__ import annotations

import hashlib

import pytest
from hostile import CLASSES, MAX_RSS, MAX_SECONDS, generate, measure_memory, run_case

SEED = 0
CASES = generate(SEED)


def test_generator_has_60_cases_in_every_class_and_is_seeded(tmp_path):
    names = [c.name for c in CASES]
    assert len(CASES) >= 60 and len(set(names)) == len(names)
    for cls in CLASSES:
        assert sum(c.cls == cls for c in CASES) >= 5, cls
    other = generate(SEED + 1)
    assert [c.name for c in other] == names
    # another seed damages other drives in other ways; the same seed the same
    pick = names.index("a row with an extra field")
    digests = []
    for k, cases in enumerate((CASES, generate(SEED), other)):
        folder = tmp_path / f"s{k}"
        folder.mkdir()
        cases[pick].setup(folder)
        digests.append(hashlib.sha256((folder / "x.csv").read_bytes()).hexdigest())
    assert digests[0] == digests[1] != digests[2]


@pytest.mark.parametrize("case", CASES, ids=[f"{c.cls}: {c.name}" for c in CASES])
def test_hostile_case(case, tmp_path):
    outcome = run_case(case, tmp_path / "case")
    assert outcome.exit_code == case.exit_code, outcome.output
    assert outcome.seconds < MAX_SECONDS
    assert outcome.handled, "; ".join(outcome.problems) + "\n" + outcome.output


MEMORY = [c for c in CASES if c.memory]


@pytest.mark.parametrize("case", MEMORY, ids=[c.name for c in MEMORY])
def test_hostile_memory_stays_bounded(case, tmp_path):
    code, rss = measure_memory(case, tmp_path / "case")
    assert code == case.exit_code
    assert rss < MAX_RSS, f"peak RSS {rss / 2**20:.0f} MiB"
