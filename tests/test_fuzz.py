"""Seeded fuzz of damaged inputs, the CI subset (issue 11, item 3).

200 cases of ``bench/fuzz_inputs.py`` (the one implementation, imported by
path): every damage kind -- bad CSV headers, units, strings, NaN, time,
binary, truncated, bit-flipped, spliced and huge CSVs; truncated, bit-flipped,
spliced, CRC-less and size-lying MCAP files; damaged ``metadata.yaml``; bags
of killed recordings -- through ``steer-fit`` (its ``main``), ``replay`` (its
``main``, bag cases) and ``steer-fleet``'s reader (the worker function).
Every run must exit 2 with exactly one line (or read a still-valid input
cleanly): no traceback, no hang.  One still-valid input per reader is fitted
end to end; the others are checked up to the fit.  ``bench/README.md`` has
the 1,000-case run.
"""

import importlib.util
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def load_fuzz():
    spec = importlib.util.spec_from_file_location('fuzz_inputs', REPO / 'bench' / 'fuzz_inputs.py')
    module = importlib.util.module_from_spec(spec)
    sys.modules.setdefault('fuzz_inputs', module)   # dataclasses look their module up
    spec.loader.exec_module(module)
    return module


fuzz = load_fuzz()
CASES = 200
SEED = 11


def test_200_damaged_inputs_exit_2_with_one_line_or_read_cleanly(tmp_path, monkeypatch):
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    started = time.perf_counter()
    with fuzz.ros_domain():
        result = fuzz.run(CASES, SEED, fit_budget=1, huge_mb=2.0, timeout=60.0,
                          workdir=tmp_path)
    wall = time.perf_counter() - started
    summary = result['summary']
    failures = [f'case {c.index} {c.kind} [{c.variant}] {o.reader}: {o.detail}'
                for c in result['cases'] for o in c.failed]
    assert not failures, '\n'.join(failures)
    assert summary['cases'] == CASES and summary['tracebacks'] == 0 and summary['hangs'] == 0
    assert set(summary['per_kind']) == set(fuzz.KINDS)          # every kind was made
    readers = summary['readers']
    bag_cases = sum(1 for c in result['cases'] if fuzz.is_bag_kind(c.kind))
    assert sum(readers['steer-fit']['outcomes'].values()) == CASES
    assert sum(readers['fleet']['outcomes'].values()) == CASES
    assert sum(readers['replay']['outcomes'].values()) == bag_cases > CASES // 3
    for name in ('steer-fit', 'fleet'):
        outcomes = readers[name]['outcomes']
        # most damage is refused; some leaves a valid input, and one of those is fitted
        assert outcomes['rejected'] > CASES // 2, outcomes
        assert outcomes['accepted'] == 1 and outcomes['accepted (read only)'] > 0, outcomes
    assert readers['steer-fit']['exit_codes']['2'] == readers['steer-fit']['outcomes'][
        'rejected']
    assert 0 < readers['replay']['exit_codes']['2'] < bag_cases
    # about 35 s on the 2-core development machine; a reader that turns slow shows here
    assert wall < 120, f'the CI fuzz took {wall:.0f} s (about 35 s expected)'
