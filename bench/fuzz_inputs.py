#!/usr/bin/env python3
"""Seeded fuzz of damaged inputs through the readers users feed files to (issue 11, item 3).

Every case is a damaged copy of a good input, made from a seed in a
temporary directory (nothing is committed), and goes through three readers:

* **steer-fit** -- :func:`steer_estimator.cli.main` in this process, stdout and
  stderr captured at the file-descriptor level.  Passes when it exits 2 with
  exactly one line on stderr (``steer-fit: error: ...``), or exits 0 (the
  damage left a valid input, e.g. a flipped digit) with nothing on stderr but
  ``steer-fit:`` notes.
* **replay** -- :func:`steer_sim.replay_node.main` (the executable's entry
  point, ``-p rate:=1000.0`` so that a bag that is still valid plays in
  milliseconds), for bag cases.  Passes when it exits 2 with exactly one
  ``[ERROR]`` line (``cannot play: ...``), or plays and exits 0 without one.
* **steer-fleet's reader** -- the worker function
  :func:`steer_fleet.fleet.fit_input` on a :class:`~steer_fleet.fleet.FitTask`
  built as ``steer-fleet`` builds it (content hash, driver id from the bag's
  metadata, recording time).  Passes when it returns one row whose ``error``
  is ``None`` (fitted) or one line naming the input.

Any exception escaping a reader, a ``Traceback`` in its output, a wrong exit
code, more than one line, or a case running past ``--timeout`` seconds is a
failure.  With ``--fleet-batch N`` a real ``steer-fleet`` run (a subprocess on
a LocalCluster of one worker) fits a directory of N damaged inputs plus a good
one: every input must be a row (the bad ones with a one-line error) and the
good one fitted.

Damage kinds (``--kinds`` lists them): CSV files with bad headers, wrong units,
strings, NaN/inf, non-monotonic or repeated time, empty, binary, truncated,
bit-flipped, spliced and huge (``--huge-mb``, default 50 MB) content; MCAP files
truncated, bit-flipped, spliced, damaged with their checksums zeroed (what a
writer without CRCs leaves; the parsers are then on their own), with sizes
claiming gigabytes; ``metadata.yaml`` of rosbag2 directories truncated,
bit-flipped, spliced, with wrong values, and YAML bombs; and the bag of a
recording killed mid-write (see ``steer_common.bags.BagRecorder``).

A fit of an input that is still valid costs about 2 s (the engine, not the
reader); ``--fit-budget B`` fits only the first B of them per reader and
checks the rest up to the fit (``steer_estimator.cli.load_input`` +
``prepare_window`` + ``validate_window``; ``fleet.load_prepared``), which is
what the CI subset does (``tests/test_fuzz.py``: 200 cases, ``fit_budget=1``).

Usage::

    .venv/bin/python bench/fuzz_inputs.py --cases 1000 --seed 0 [--fit-budget B]
        [--huge-mb 50] [--fleet-batch 12] [--timeout 120] [--json OUT.json] [--keep DIR]

Prints one line per failing case and a summary: cases per kind, outcomes and
exit codes per reader, tracebacks, hangs, wall time and peak memory.  Exit
code 0 when nothing failed, 1 otherwise.
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import dataclasses
import gzip
import io
import json
import os
import resource
import shutil
import signal
import struct
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Callable, Dict, List, Optional, Sequence

import numpy as np

REPO = Path(__file__).resolve().parents[1]
SHIPPED_BAGS = ('thesis_step1_table-2-2', 'thesis_simplified_set-3', 'demo_drive_switch')
MCAP_MAGIC = b'\x89MCAP0\r\n'
HEADER = 't,curvature,lateral_error,torque,wheel_angle'
#: Fit settings of the fuzz: the smallest GA; the reader is under test, not the engine.
FIT_ARGS = ('--no-progress', '--repetitions', '1', '--population', '4', '--generations', '1')


# ---------------------------------------------------------------------------- base inputs

@dataclasses.dataclass
class Base:
    """The good inputs every case damages a copy of."""

    root: Path
    csv_text: str
    csv_rows: List[str]
    bag_dir: Path            # a short generated bag (8 s, ground truth)
    mcap_bytes: bytes        # its .mcap
    meta_text: str           # its metadata.yaml
    shipped: Dict[str, Path]
    huge_mb: float
    recorded_dir: Path        # the same drive written by BagRecorder (a chunk per second)
    recorded_mcap: bytes
    recorded_meta: tuple      # its metadata.yaml when the recording started, and at the end

    def mcap_source(self, rng) -> tuple:
        """(bag directory, mcap bytes) of the generated bag or, one time in four, a shipped one."""
        if self.shipped and rng.random() < 0.25:
            name = sorted(self.shipped)[int(rng.integers(len(self.shipped)))]
            bag = self.shipped[name]
            mcap = next(bag.glob('*.mcap'))
            return bag, mcap.read_bytes()
        return self.bag_dir, self.mcap_bytes


def make_base(root: Path, huge_mb: float = 50.0) -> Base:
    """Write the good inputs (an 8 s closed-loop drive as CSV and as a bag) below ``root``."""
    from steer_model.datasets import closed_loop_run
    from steer_model.io import write_signal_csv
    from steer_model.profiles import get_driver
    from steer_common.bags import BagRecorder, DEFAULT_START_TIME_NS, SIGNAL_NAMES, write_bag
    root.mkdir(parents=True, exist_ok=True)
    table = closed_loop_run('smooth', 'mixed-road', duration=8.0, seed=1, remnant_std=0.05)
    write_signal_csv(root / 'good.csv', table)
    text = (root / 'good.csv').read_text()
    bag = root / 'good_bag'
    write_bag(bag, table, [(0.0, get_driver('smooth'))],
              custom_data={'steer.driver': 'smooth', 'steer.source': 'fuzz base'})
    shipped = {n: REPO / 'bags' / n for n in SHIPPED_BAGS if (REPO / 'bags' / n).is_dir()}
    recorded = root / 'recorded_bag'
    with BagRecorder(recorded, custom_data={'steer.driver': 'smooth'}, sync_s=3600.0) as bag_:
        initial_meta = (recorded / 'metadata.yaml').read_text()
        bag_.write_profile(DEFAULT_START_TIME_NS, get_driver('smooth'))
        for k, t in enumerate(table.t.tolist()):
            bag_.write_sample(DEFAULT_START_TIME_NS + int(np.rint(t * 1e9)),
                              {n: float(getattr(table, n)[k]) for n in SIGNAL_NAMES})
    return Base(root, text, text.splitlines()[1:], bag, next(bag.glob('*.mcap')).read_bytes(),
                (bag / 'metadata.yaml').read_text(), shipped, huge_mb, recorded,
                (recorded / 'recorded_bag.mcap').read_bytes(),
                (initial_meta, (recorded / 'metadata.yaml').read_text()))


# ---------------------------------------------------------------------------- damage helpers

def flip_bits(data: bytes, rng, count: int, lo: int = 0, hi: Optional[int] = None) -> bytes:
    """Flip ``count`` random bits in ``data[lo:hi]``."""
    out = bytearray(data)
    hi = len(out) if hi is None else hi
    if hi <= lo:
        return bytes(out)
    for _ in range(count):
        at = int(rng.integers(lo, hi))
        out[at] ^= 1 << int(rng.integers(8))
    return bytes(out)


def splice(data: bytes, other: bytes, rng) -> bytes:
    """Replace, insert, delete or duplicate a random block (from ``other`` when inserting)."""
    n = len(data)
    if n < 4:
        return data + other[:64]
    how = rng.choice(['replace', 'insert', 'delete', 'duplicate', 'concatenate'])
    a = int(rng.integers(0, n - 1))
    length = int(rng.integers(1, max(2, min(n - a, 4096))))
    if how == 'replace':
        b = int(rng.integers(0, max(1, len(other) - length)))
        return data[:a] + other[b:b + length] + data[a + length:]
    if how == 'insert':
        b = int(rng.integers(0, max(1, len(other) - length)))
        return data[:a] + other[b:b + length] + data[a:]
    if how == 'delete':
        return data[:a] + data[a + length:]
    if how == 'duplicate':
        return data[:a + length] + data[a:a + length] + data[a + length:]
    return data + other


def mcap_records(data: bytes, start: int, stop: int):
    """(opcode, position, length) of the MCAP records in ``data[start:stop]`` (well-formed)."""
    pos = start
    while pos + 9 <= stop:
        opcode = data[pos]
        (length,) = struct.unpack_from('<Q', data, pos + 1)
        if pos + 9 + length > stop:
            return
        yield opcode, pos, length
        pos += 9 + length


def zero_crcs(data: bytes) -> bytes:
    """Zero every CRC of a well-formed MCAP file (chunks, data section, summary).

    A CRC of 0 means "not available", so readers skip the check: this is what
    a writer without checksums (rosbags' default) produces, and it exposes
    the parsers to the damage applied next.
    """
    out = bytearray(data)
    footer = len(out) - 8 - 29
    summary_start, offset_start = struct.unpack_from('<QQ', out, footer + 9)
    end = summary_start or offset_start or footer
    for opcode, pos, _ in mcap_records(out, len(MCAP_MAGIC), end):
        if opcode == 0x06:
            struct.pack_into('<I', out, pos + 9 + 24, 0)
        elif opcode == 0x0F:
            struct.pack_into('<I', out, pos + 9, 0)
    struct.pack_into('<I', out, footer + 25, 0)
    return bytes(out)


def chunk_positions(data: bytes) -> List[int]:
    """Positions of the chunk records of a well-formed MCAP file."""
    footer = len(data) - 8 - 29
    summary_start, offset_start = struct.unpack_from('<QQ', data, footer + 9)
    end = summary_start or offset_start or footer
    return [pos for opcode, pos, _ in mcap_records(data, len(MCAP_MAGIC), end) if opcode == 0x06]


def write_bytes(path: Path, data: bytes) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(data)
    return path


def bag_copy(source: Path, out: Path, mcap: Optional[bytes] = None,
             meta: Optional[str] = None) -> Path:
    """Copy a bag directory to ``out``, replacing its .mcap bytes and/or metadata.yaml."""
    shutil.copytree(source, out)
    if mcap is not None:
        write_bytes(next(out.glob('*.mcap')), mcap)
    if meta is not None:
        (out / 'metadata.yaml').write_bytes(meta.encode('utf-8', 'surrogateescape')
                                            if isinstance(meta, str) else meta)
    return out


def mcap_target(base: Base, rng, out: Path, data: bytes, source: Path) -> Path:
    """Put damaged MCAP bytes into a bag directory copy, or alone as a ``.mcap`` file."""
    if rng.random() < 0.5:
        return bag_copy(source, out / 'bag', mcap=data)
    return write_bytes(out / 'damaged.mcap', data)


# ---------------------------------------------------------------------------- CSV cases

def _csv(out: Path, text, name: str = 'damaged.csv') -> Path:
    data = text if isinstance(text, bytes) else text.encode('utf-8')
    return write_bytes(out / name, data)


def csv_header(base: Base, rng, out: Path) -> tuple:
    names = HEADER.split(',')
    rows = base.csv_rows
    how = str(rng.choice(['rename', 'drop', 'duplicate', 'upper', 'semicolon', 'tab',
                          'no-header', 'garbage', 'reorder', 'extra', 'units', 'bom',
                          'quoted', 'spaces', 'empty-names']))
    if how == 'rename':
        i = int(rng.integers(len(names)))
        names[i] = str(rng.choice(['time', 'T', 'torque_Nm', 'lateral error', 'x', '',
                                   names[i] + '_']))
        text = ','.join(names) + '\n' + '\n'.join(rows)
    elif how == 'drop':
        del names[int(rng.integers(len(names)))]
        text = ','.join(names) + '\n' + '\n'.join(rows)
    elif how == 'duplicate':
        i, j = rng.choice(len(names), 2, replace=False)
        names[int(j)] = names[int(i)]
        text = ','.join(names) + '\n' + '\n'.join(rows)
    elif how == 'upper':
        text = HEADER.upper() + '\n' + '\n'.join(rows)
    elif how in ('semicolon', 'tab'):
        sep = ';' if how == 'semicolon' else '\t'
        text = base.csv_text.replace(',', sep)
    elif how == 'no-header':
        text = '\n'.join(rows)
    elif how == 'garbage':
        text = ''.join(chr(int(c)) for c in rng.integers(33, 127, 40)) + '\n' + '\n'.join(rows)
    elif how == 'reorder':
        order = rng.permutation(len(names))
        lines = [','.join(names[i] for i in order)]
        for row in rows:
            cells = row.split(',')
            lines.append(','.join(cells[i] for i in order))
        text = '\n'.join(lines)
    elif how == 'extra':
        text = HEADER + ',speed\n' + '\n'.join(r + ',25' for r in rows)
    elif how == 'units':
        text = 't [s],curvature [1/m],lateral_error [m],torque [N m],wheel_angle [rad]\n' + \
            '\n'.join(rows)
    elif how == 'bom':
        text = '\ufeff' + base.csv_text
    elif how == 'quoted':
        text = ','.join(f'"{n}"' for n in names) + '\n' + '\n'.join(rows)
    elif how == 'spaces':
        text = ' , '.join(names) + ' \n' + '\n'.join(rows)
    else:
        text = ',,,,\n' + '\n'.join(rows)
    return how, _csv(out, text)


def _scaled(base: Base, column: int, factor: float = 1.0, offset: float = 0.0) -> str:
    lines = [HEADER]
    for row in base.csv_rows:
        cells = row.split(',')
        cells[column] = repr(float(cells[column]) * factor + offset)
        lines.append(','.join(cells))
    return '\n'.join(lines) + '\n'


def csv_units(base: Base, rng, out: Path) -> tuple:
    how = str(rng.choice(['t-ms', 't-ns', 't-ks', 't-min', 't-epoch', 'lateral-mm',
                          'curvature-per-km', 'torque-Nmm', 'wheel-deg', 'all-x1000']))
    column, factor, offset = {
        't-ms': (0, 1e3, 0.0), 't-ns': (0, 1e9, 0.0), 't-ks': (0, 1e-3, 0.0),
        't-min': (0, 1 / 60, 0.0), 't-epoch': (0, 1.0, 1.4516064e9),
        'lateral-mm': (2, 1e3, 0.0), 'curvature-per-km': (1, 1e3, 0.0),
        'torque-Nmm': (3, 1e3, 0.0), 'wheel-deg': (4, 180 / np.pi, 0.0),
        'all-x1000': (None, 1e3, 0.0)}[how]
    if column is None:
        text = base.csv_text
        for c in range(1, 5):
            text = _scaled(Base(**{**base.__dict__, 'csv_rows': text.splitlines()[1:]}), c,
                           factor)
    else:
        text = _scaled(base, column, factor, offset)
    return how, _csv(out, text)


STRINGS = ('abc', '', 'NULL', 'None', 'null', '1,5', '0.5 m', '1e', '--1', '0x10', '1.2.3',
           '١٢٣', '１２', '1_0', ' 3 ', 'true', '½', '"', "'", '\\N', '#', '0.1\x00')


def csv_strings(base: Base, rng, out: Path) -> tuple:
    rows = [r.split(',') for r in base.csv_rows]
    count = int(rng.integers(1, 6))
    used = []
    for _ in range(count):
        i, j = int(rng.integers(len(rows))), int(rng.integers(5))
        value = str(rng.choice(STRINGS))
        rows[i][j] = value
        used.append(value)
    text = HEADER + '\n' + '\n'.join(','.join(r) for r in rows) + '\n'
    return 'cells ' + ' '.join(repr(u) for u in used), _csv(out, text)


def csv_nonfinite(base: Base, rng, out: Path) -> tuple:
    rows = [r.split(',') for r in base.csv_rows]
    value = str(rng.choice(['nan', 'NaN', 'inf', '-inf', 'Infinity', '1e999', '-1e400',
                            '+nan', 'NAN']))
    for _ in range(int(rng.integers(1, 4))):
        rows[int(rng.integers(len(rows)))][int(rng.integers(5))] = value
    return value, _csv(out, HEADER + '\n' + '\n'.join(','.join(r) for r in rows) + '\n')


def csv_time(base: Base, rng, out: Path) -> tuple:
    rows = [r.split(',') for r in base.csv_rows]
    n = len(rows)
    how = str(rng.choice(['swap', 'duplicate-row', 'repeat-t', 'reverse', 'back-at-end',
                          'constant', 'gap', 'huge-gap', 'jitter', 'negative', 'sub-ns',
                          'shuffle']))
    if how == 'swap':
        i = int(rng.integers(n - 1))
        rows[i][0], rows[i + 1][0] = rows[i + 1][0], rows[i][0]
    elif how == 'duplicate-row':
        i = int(rng.integers(n))
        rows.insert(i, list(rows[i]))
    elif how == 'repeat-t':
        i = int(rng.integers(1, n))
        rows[i][0] = rows[i - 1][0]
    elif how == 'reverse':
        rows.reverse()
    elif how == 'back-at-end':
        rows = rows + [list(r) for r in rows]
    elif how == 'constant':
        for r in rows:
            r[0] = '1.0'
    elif how == 'gap':
        a = int(rng.integers(1, n // 2))
        del rows[a:a + int(rng.integers(10, n // 3))]
    elif how == 'huge-gap':
        a = int(rng.integers(1, n))
        shift = float(rng.choice([1e4, 1e7, 1e12, 1e300]))
        for r in rows[a:]:
            r[0] = repr(float(r[0]) + shift)
    elif how == 'jitter':
        t = np.array([float(r[0]) for r in rows])
        t = t + rng.uniform(-0.003, 0.003, n)
        t.sort()
        for r, v in zip(rows, t):
            r[0] = repr(float(v))
    elif how == 'negative':
        for r in rows:
            r[0] = repr(float(r[0]) - 100.0)
    elif how == 'sub-ns':
        for k, r in enumerate(rows):
            r[0] = repr(1e9 + k * 1e-8)
    else:
        order = rng.permutation(n)
        rows = [rows[i] for i in order]
    return how, _csv(out, HEADER + '\n' + '\n'.join(','.join(r) for r in rows) + '\n')


def csv_empty(base: Base, rng, out: Path) -> tuple:
    how = str(rng.choice(['empty', 'newline', 'blank-lines', 'header-only', 'one-row',
                          'four-seconds', 'header-crlf-only']))
    text = {'empty': '', 'newline': '\n', 'blank-lines': '  \n\n\t\n',
            'header-only': HEADER + '\n', 'one-row': HEADER + '\n' + base.csv_rows[0] + '\n',
            'four-seconds': HEADER + '\n' + '\n'.join(base.csv_rows[:400]) + '\n',
            'header-crlf-only': HEADER + '\r\n\r\n'}[how]
    return how, _csv(out, text)


def csv_binary(base: Base, rng, out: Path) -> tuple:
    how = str(rng.choice(['random', 'header+random', 'utf16', 'gzip', 'mcap-as-csv',
                          'nul-bytes', 'latin1', 'utf32']))
    if how == 'random':
        data = rng.bytes(int(rng.integers(1, 1 << 16)))
    elif how == 'header+random':
        data = (HEADER + '\n').encode() + rng.bytes(int(rng.integers(1, 1 << 16)))
    elif how == 'utf16':
        data = base.csv_text.encode('utf-16')
    elif how == 'utf32':
        data = base.csv_text.encode('utf-32')
    elif how == 'gzip':
        data = gzip.compress(base.csv_text.encode())
    elif how == 'mcap-as-csv':
        data = base.mcap_bytes
    elif how == 'nul-bytes':
        data = flip_bits(base.csv_text.encode(), rng, 0)
        data = bytearray(data)
        for _ in range(int(rng.integers(1, 20))):
            data[int(rng.integers(len(data)))] = 0
        data = bytes(data)
    else:
        data = ('t\xb5,curvature,lateral_error,torque,wheel_angle\n'
                + '\n'.join(base.csv_rows)).encode('latin-1')
    return how, _csv(out, data)


def csv_truncated(base: Base, rng, out: Path) -> tuple:
    data = base.csv_text.encode()
    at = int(rng.integers(0, len(data)))
    return f'at byte {at} of {len(data)}', _csv(out, data[:at])


def csv_bitflip(base: Base, rng, out: Path) -> tuple:
    count = int(rng.integers(1, 17))
    return f'{count} bit(s)', _csv(out, flip_bits(base.csv_text.encode(), rng, count))


def csv_spliced(base: Base, rng, out: Path) -> tuple:
    data = base.csv_text.encode()
    other = base.mcap_bytes if rng.random() < 0.3 else base.csv_text.encode()
    if rng.random() < 0.2:
        return 'two files concatenated', _csv(out, data + data)
    return 'block', _csv(out, splice(data, other, rng))


def csv_huge(base: Base, rng, out: Path) -> tuple:
    """Huge CSV files (``base.huge_mb``): memory and time must stay bounded."""
    size = int(base.huge_mb * 1e6)
    how = str(rng.choice(['rows', 'same-row', 'one-line', 'wide-header', 'nul', 'long-cell']))
    path = out / 'huge.csv'
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, 'wb') as handle:
        if how == 'rows':          # a valid drive of ~ size bytes: too long for one fit
            handle.write((HEADER + '\n').encode())
            per_row = 40
            rows = size // per_row
            block = 100_000
            for start in range(0, rows, block):
                k = np.arange(start, min(rows, start + block))
                text = '\n'.join(f'{i / 100:.2f},{0.002 * np.sin(i / 500):.6f},0.01,0.1,0.01'
                                 for i in k.tolist())
                handle.write(text.encode() + b'\n')
        elif how == 'same-row':
            handle.write((HEADER + '\n').encode())
            row = b'0.5,0.001,0.01,0.1,0.01\n'
            handle.write(row * (size // len(row)))
        elif how == 'one-line':
            handle.write(b'1' * size)
        elif how == 'wide-header':
            handle.write((','.join(f'c{i}' for i in range(size // 8)) + '\n').encode()[:size])
        elif how == 'nul':
            handle.write(b'\0' * size)
        else:
            handle.write((HEADER + '\n0,' + '9' * (size - 64) + ',0,0,0\n').encode())
    return f'{how} {size / 1e6:.0f} MB', path


# ---------------------------------------------------------------------------- MCAP cases

def mcap_truncated(base: Base, rng, out: Path) -> tuple:
    source, data = base.mcap_source(rng)
    at = int(rng.integers(0, len(data)))
    return f'at byte {at} of {len(data)} ({source.name})', \
        mcap_target(base, rng, out, data[:at], source)


def mcap_bitflip(base: Base, rng, out: Path) -> tuple:
    source, data = base.mcap_source(rng)
    count = int(rng.integers(1, 9))
    region = str(rng.choice(['anywhere', 'head', 'tail']))
    lo, hi = {'anywhere': (0, len(data)), 'head': (0, min(len(data), 512)),
              'tail': (max(0, len(data) - 2048), len(data))}[region]
    return f'{count} bit(s) {region} ({source.name})', \
        mcap_target(base, rng, out, flip_bits(data, rng, count, lo, hi), source)


def mcap_spliced(base: Base, rng, out: Path) -> tuple:
    source, data = base.mcap_source(rng)
    other = base.mcap_bytes if rng.random() < 0.7 else rng.bytes(8192)
    return f'block ({source.name})', mcap_target(base, rng, out, splice(data, other, rng),
                                                 source)


def mcap_nocrc(base: Base, rng, out: Path) -> tuple:
    source, data = base.mcap_source(rng)
    data = zero_crcs(data)
    how = str(rng.choice(['bitflip', 'truncated', 'spliced', 'chunk-bytes']))
    if how == 'bitflip':
        data = flip_bits(data, rng, int(rng.integers(1, 9)))
    elif how == 'truncated':
        data = data[:int(rng.integers(0, len(data)))]
    elif how == 'spliced':
        data = splice(data, base.mcap_bytes, rng)
    else:                       # bit flips inside a compressed chunk
        chunks = chunk_positions(data)
        if chunks:
            at = chunks[int(rng.integers(len(chunks)))]
            data = flip_bits(data, rng, int(rng.integers(1, 5)), at + 9 + 40, at + 9 + 200)
    return f'{how}, CRCs zeroed ({source.name})', mcap_target(base, rng, out, data, source)


def mcap_huge_claim(base: Base, rng, out: Path) -> tuple:
    """Sizes that claim gigabytes (CRCs zeroed so that the parsers see them)."""
    source, data = base.mcap_source(rng)
    data = bytearray(zero_crcs(data))
    chunks = chunk_positions(bytes(data))
    how = str(rng.choice(['chunk-uncompressed-size', 'chunk-records-length', 'record-length',
                          'zstd-bomb', 'footer-offset', 'header-string']))
    huge = (2**31, 2**40, 2**62, 2**64 - 1)[int(rng.integers(4))]
    if how == 'chunk-uncompressed-size' and chunks:
        struct.pack_into('<Q', data, chunks[0] + 9 + 16, huge)
    elif how == 'chunk-records-length' and chunks:
        (name_length,) = struct.unpack_from('<I', data, chunks[0] + 9 + 28)
        struct.pack_into('<Q', data, chunks[0] + 9 + 32 + name_length, huge)
    elif how == 'record-length':
        at = chunks[int(rng.integers(len(chunks)))] if chunks and rng.random() < 0.5 \
            else len(MCAP_MAGIC)
        struct.pack_into('<Q', data, at + 1, huge)
    elif how == 'zstd-bomb' and chunks:
        from backports import zstd
        bomb = zstd.compress(b'\0' * (256 << 20))      # 256 MiB of zeros in ~8 kB
        at = chunks[0]
        (name_length,) = struct.unpack_from('<I', data, at + 9 + 28)
        (records_length,) = struct.unpack_from('<Q', data, at + 9 + 32 + name_length)
        head = bytearray(data[at:at + 9 + 32 + name_length])
        struct.pack_into('<Q', head, 9 + 16, (256 << 20) if rng.random() < 0.5 else 1024)
        body = bytes(head[9:]) + struct.pack('<Q', len(bomb)) + bomb
        record = bytes([0x06]) + struct.pack('<Q', len(body)) + body
        end = at + 9 + 32 + name_length + 8 + records_length
        data = bytearray(bytes(data[:at]) + record + bytes(data[end:]))
    elif how == 'footer-offset':
        struct.pack_into('<Q', data, len(data) - 8 - 29 + 9, huge)
    else:
        struct.pack_into('<I', data, len(MCAP_MAGIC) + 9, 2**31 - 1)
    return f'{how} ({source.name})', mcap_target(base, rng, out, bytes(data), source)


def bag_killed(base: Base, rng, out: Path) -> tuple:
    """The bag of a recording killed at a random byte (BagRecorder: a chunk per second).

    Its metadata.yaml is the one written when the recording started or the
    final one (a kill between the final metadata.yaml and the MCAP footer).
    """
    data = base.recorded_mcap
    at = int(rng.integers(0, len(data)))
    which = int(rng.integers(2))
    meta = base.recorded_meta[which]
    if rng.random() < 0.25:
        return f'at byte {at} of {len(data)}, bare .mcap', \
            write_bytes(out / 'killed.mcap', data[:at])
    return f'at byte {at} of {len(data)}, {("initial", "final")[which]} metadata.yaml', \
        bag_copy(base.recorded_dir, out / 'bag', mcap=data[:at], meta=meta)


# ---------------------------------------------------------------------------- metadata cases

def _meta_source(base: Base, rng) -> tuple:
    source, _ = base.mcap_source(rng)
    return source, (source / 'metadata.yaml').read_text()


def meta_truncated(base: Base, rng, out: Path) -> tuple:
    source, text = _meta_source(base, rng)
    at = int(rng.integers(0, len(text)))
    return f'at char {at} of {len(text)}', bag_copy(source, out / 'bag', meta=text[:at])


def meta_bitflip(base: Base, rng, out: Path) -> tuple:
    source, text = _meta_source(base, rng)
    count = int(rng.integers(1, 9))
    data = flip_bits(text.encode(), rng, count)
    return f'{count} bit(s)', bag_copy(source, out / 'bag', meta=data)


def meta_spliced(base: Base, rng, out: Path) -> tuple:
    source, text = _meta_source(base, rng)
    lines = text.splitlines()
    how = str(rng.choice(['swap-lines', 'duplicate-line', 'delete-line', 'foreign-line',
                          'block', 'dedent', 'indent']))
    i, j = (int(x) for x in rng.integers(0, len(lines), 2))
    if how == 'swap-lines':
        lines[i], lines[j] = lines[j], lines[i]
    elif how == 'duplicate-line':
        lines.insert(i, lines[i])
    elif how == 'delete-line':
        del lines[i]
    elif how == 'foreign-line':
        other = base.meta_text.splitlines()
        lines.insert(i, other[int(rng.integers(len(other)))])
    elif how == 'dedent':
        lines[i] = lines[i].lstrip()
    elif how == 'indent':
        lines[i] = '   ' + lines[i]
    else:
        return how, bag_copy(source, out / 'bag',
                             meta=splice(text.encode(), base.csv_text.encode(), rng))
    return how, bag_copy(source, out / 'bag', meta='\n'.join(lines) + '\n')


def _set(text: str, key: str, value: str, rng, nth: Optional[int] = None) -> str:
    """Replace the value of a ``key:`` line (a random or the ``nth`` occurrence)."""
    lines = text.splitlines()
    hits = [k for k, line in enumerate(lines) if line.strip().startswith(key + ':')]
    if not hits:
        return text
    k = hits[int(rng.integers(len(hits))) if nth is None else min(nth, len(hits) - 1)]
    indent = lines[k][:len(lines[k]) - len(lines[k].lstrip())]
    lines[k] = f'{indent}{key}: {value}'
    # a block value (the next lines indented deeper) goes with the key
    depth = len(indent)
    while k + 1 < len(lines) and (len(lines[k + 1]) - len(lines[k + 1].lstrip()) > depth
                                  or lines[k + 1].lstrip().startswith('- ') and
                                  len(lines[k + 1]) - len(lines[k + 1].lstrip()) > depth):
        del lines[k + 1]
    return '\n'.join(lines) + '\n'


def meta_values(base: Base, rng, out: Path) -> tuple:
    source, text = _meta_source(base, rng)
    mcap_name = next(source.glob('*.mcap')).name
    changes = [
        ('message_count', str(rng.choice(['1000000000000000', '-1', 'many', '1.5', '0', '[]']))),
        ('relative_file_paths', str(rng.choice(['[missing.mcap]', '[../../etc/passwd]',
                                                '[/etc/hostname]', '[]', '""',
                                                f'[{mcap_name}, {mcap_name}]',
                                                '[' + ', '.join(['x.mcap'] * 1000) + ']']))),
        ('storage_identifier', str(rng.choice(['sqlite3', '""', 'mcapp', '42']))),
        ('version', str(rng.choice(['99', '0', 'x', '-9', '8']))),
        ('nanoseconds', str(rng.choice(['-5', '99999999999999999999', 'abc', '1e30']))),
        ('nanoseconds_since_epoch', str(rng.choice(['-1', '18446744073709551616', 'now']))),
        ('type', str(rng.choice(['std_msgs/msg/String', 'nope/msg/Nope', 'not a type', '""',
                                 'steer_msgs/msg/DriverProfile', '[1, 2]']))),
        ('name', str(rng.choice(['"/bad name!"', '""', '/road/curvature', '"//x"', '123',
                                 '/clock', '"/a/%"']))),
        ('offered_qos_profiles', str(rng.choice(['garbage', '[]', '[1, 2]', '{}', 'null',
                                                 '"- history: x"']))),
        ('depth', str(rng.choice(['-1', '1e12', 'deep', '99999999999']))),
        ('reliability', str(rng.choice(['maybe', '7', 'reliable', '""']))),
        ('durability', str(rng.choice(['forever', '3']))),
        ('type_description_hash', str(rng.choice(['RIHS01_00', 'x', '""', 'RIHS01_' + 'f' * 64]))),
        ('custom_data', str(rng.choice(['{a: [1, 2]}', '"text"', '{k: ' + 'x' * 100000 + '}',
                                        '[1]', '{steer.driver_id: null}']))),
        ('compression_mode', str(rng.choice(['file', 'message', 'zzz']))),
        ('compression_format', str(rng.choice(['zstd', 'lz4', 'xz']))),
        ('path', str(rng.choice(['missing.mcap', '../x.mcap', '""']))),
        ('serialization_format', str(rng.choice(['json', '""', 'cdr2']))),
    ]
    key, value = changes[int(rng.integers(len(changes)))]
    return f'{key}: {value[:40]}', bag_copy(source, out / 'bag', meta=_set(text, key, value, rng))


def meta_yaml_bomb(base: Base, rng, out: Path) -> tuple:
    source, text = _meta_source(base, rng)
    how = str(rng.choice(['laughs', 'deep-nesting', 'huge', 'python-tag', 'anchors-in-topics',
                          'missing', 'binary', 'empty', 'not-a-mapping']))
    if how == 'laughs':
        bomb = ['custom_data:', '  a: &a ["lol","lol","lol","lol","lol","lol","lol","lol"]']
        for k in range(1, 9):
            bomb.append(f'  {chr(97 + k)}: &{chr(97 + k)} [' + ','.join(
                [f'*{chr(96 + k)}'] * 9) + ']')
        body = text.replace('  custom_data:', '  custom_old:')
        meta = body.rstrip('\n') + '\n' + '\n'.join('  ' + line for line in bomb) + '\n'
    elif how == 'deep-nesting':
        depth = int(rng.choice([1000, 100000]))
        meta = text.rstrip('\n') + '\n  custom_extra: ' + '[' * depth + ']' * depth + '\n'
    elif how == 'huge':
        size = int(min(base.huge_mb, 20) * 1e6)
        meta = text.rstrip('\n') + '\n  custom_extra: "' + 'x' * size + '"\n'
    elif how == 'python-tag':
        meta = text.replace('ros_distro: rosbags',
                            'ros_distro: !!python/object/apply:os.getcwd []')
    elif how == 'anchors-in-topics':
        meta = text.replace('  topics_with_message_count:', '  topics_with_message_count: &t')
        meta = meta.rstrip('\n') + '\n  more_topics: *t\n'
    elif how == 'missing':
        path = bag_copy(source, out / 'bag')
        (path / 'metadata.yaml').unlink()
        return how, path
    elif how == 'binary':
        return how, bag_copy(source, out / 'bag', meta=rng.bytes(4096))
    elif how == 'empty':
        meta = ''
    else:
        meta = '- just\n- a list\n'
    return how, bag_copy(source, out / 'bag', meta=meta)


KINDS: Dict[str, Callable] = {
    'csv_header': csv_header, 'csv_units': csv_units, 'csv_strings': csv_strings,
    'csv_nonfinite': csv_nonfinite, 'csv_time': csv_time, 'csv_empty': csv_empty,
    'csv_binary': csv_binary, 'csv_truncated': csv_truncated, 'csv_bitflip': csv_bitflip,
    'csv_spliced': csv_spliced, 'csv_huge': csv_huge,
    'mcap_truncated': mcap_truncated, 'mcap_bitflip': mcap_bitflip,
    'mcap_spliced': mcap_spliced, 'mcap_nocrc': mcap_nocrc, 'mcap_huge_claim': mcap_huge_claim,
    'bag_killed': bag_killed,
    'meta_truncated': meta_truncated, 'meta_bitflip': meta_bitflip,
    'meta_spliced': meta_spliced, 'meta_values': meta_values, 'meta_yaml_bomb': meta_yaml_bomb,
}
#: Relative frequency of each kind (the huge files are slow to write and read).
WEIGHTS = {k: 1.0 for k in KINDS}
WEIGHTS['csv_huge'] = 0.15


def case_kinds(count: int, kinds: Sequence[str]) -> List[str]:
    """Deterministic, weighted round robin of kinds: every kind appears early."""
    credit = {k: 0.0 for k in kinds}
    order = []
    for _ in range(count):
        for k in kinds:
            credit[k] += WEIGHTS.get(k, 1.0)
        kind = max(kinds, key=lambda k: credit[k])
        credit[kind] -= sum(WEIGHTS.get(k, 1.0) for k in kinds)
        order.append(kind)
    return order


# ---------------------------------------------------------------------------- running readers

class Hang(Exception):
    """A reader ran past the time limit."""


@contextlib.contextmanager
def time_limit(seconds: float):
    """Raise :class:`Hang` in the main thread after ``seconds``."""
    def alarm(signum, frame):
        raise Hang(f'still running after {seconds:g} s')
    previous = signal.signal(signal.SIGALRM, alarm)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)


@contextlib.contextmanager
def captured():
    """Capture stdout and stderr of Python code and of C code (file descriptors 1, 2)."""
    sys.stdout.flush()
    sys.stderr.flush()
    out_file = tempfile.TemporaryFile()
    err_file = tempfile.TemporaryFile()
    saved = os.dup(1), os.dup(2)
    text = {}
    out_py = io.TextIOWrapper(os.fdopen(os.dup(out_file.fileno()), 'wb'), write_through=True)
    err_py = io.TextIOWrapper(os.fdopen(os.dup(err_file.fileno()), 'wb'), write_through=True)
    try:
        os.dup2(out_file.fileno(), 1)
        os.dup2(err_file.fileno(), 2)
        with contextlib.redirect_stdout(out_py), contextlib.redirect_stderr(err_py):
            yield text
    finally:
        for stream in (out_py, err_py, sys.stdout, sys.stderr):
            with contextlib.suppress(Exception):
                stream.flush()
        os.dup2(saved[0], 1)
        os.dup2(saved[1], 2)
        os.close(saved[0])
        os.close(saved[1])
        for name, handle in (('out', out_file), ('err', err_file)):
            handle.seek(0)
            text[name] = handle.read().decode('utf-8', 'replace')
            handle.close()
        out_py.close()
        err_py.close()


@dataclasses.dataclass
class Outcome:
    """What one reader did with one case."""

    reader: str
    status: str                  # 'rejected', 'accepted', 'accepted (read only)', 'FAIL'
    detail: str                  # the one line (error or note), or why it failed
    exit_code: Optional[int]
    seconds: float
    traceback: bool = False
    hang: bool = False


def _lines(text: str) -> List[str]:
    return [line for line in text.splitlines() if line.strip()]


def _precheck(path: Path) -> Optional[BaseException]:
    """The reader up to the fit (steer-fit's load, prepare, validate); the error or None."""
    from steer_model.io import InputDataError
    from steer_estimator.cli import load_input
    from steer_estimator.estimation import FitSettings, prepare_window, validate_window
    try:
        settings = FitSettings()
        table, _ = prepare_window(load_input(path), settings)
        validate_window(table, settings)
    except (InputDataError, ValueError, OSError) as error:
        return error
    return None


def run_steer_fit(path: Path, timeout: float, fit: bool) -> Outcome:
    """``steer-fit PATH`` in this process."""
    from steer_estimator import cli
    started = time.perf_counter()
    if not fit:
        with captured() as text:
            try:
                with time_limit(timeout):
                    error = _precheck(path)
            except Hang as hang:
                error = hang
            except BaseException as exc:   # noqa: B902 (a traceback is what we look for)
                error = exc
        seconds = time.perf_counter() - started
        if error is None:
            return Outcome('steer-fit', 'accepted (read only)', '', None, seconds)
        if isinstance(error, Hang):
            return Outcome('steer-fit', 'FAIL', f'hang: {error}', None, seconds, hang=True)
    code, trace = None, None
    with captured() as text:
        try:
            with time_limit(timeout):
                code = cli.main([str(path), *FIT_ARGS])
        except Hang as hang:
            trace = hang
        except BaseException as exc:   # noqa: B902
            trace = exc
    seconds = time.perf_counter() - started
    err = _lines(text['err'])
    if isinstance(trace, Hang):
        return Outcome('steer-fit', 'FAIL', f'hang: {trace}', None, seconds, hang=True)
    if trace is not None:
        return Outcome('steer-fit', 'FAIL', f'{type(trace).__name__}: {trace}'[:300], None,
                       seconds, traceback=True)
    tb = 'Traceback' in text['err'] or 'Traceback' in text['out']
    if tb:
        return Outcome('steer-fit', 'FAIL', 'Traceback in the output', code, seconds, True)
    if code == 2:
        if len(err) == 1 and err[0].startswith('steer-fit: error: '):
            return Outcome('steer-fit', 'rejected', err[0], code, seconds)
        return Outcome('steer-fit', 'FAIL', f'exit 2 with {len(err)} stderr line(s): '
                       f'{" | ".join(err)[:300]}', code, seconds)
    if code == 0:
        if all(line.startswith('steer-fit: ') for line in err):
            return Outcome('steer-fit', 'accepted', ' | '.join(err)[:200], code, seconds)
        return Outcome('steer-fit', 'FAIL', f'exit 0 with stderr {" | ".join(err)[:300]}',
                       code, seconds)
    return Outcome('steer-fit', 'FAIL', f'exit code {code}: {" | ".join(err)[:300]}', code,
                   seconds)


def run_replay(path: Path, timeout: float) -> Outcome:
    """``replay PATH --ros-args -p rate:=1000.0`` (the executable's main) in this process."""
    from steer_sim import replay_node
    started = time.perf_counter()
    code, trace = None, None
    with captured() as text:
        try:
            with time_limit(timeout):
                code = replay_node.main(['replay', str(path), '--ros-args', '-p', 'rate:=1000.0',
                                         '--log-level', 'warn'])
        except Hang as hang:
            trace = hang
        except BaseException as exc:   # noqa: B902
            trace = exc
    seconds = time.perf_counter() - started
    output = text['err'] + text['out']
    errors = [line for line in _lines(output) if '[ERROR]' in line]
    if isinstance(trace, Hang):
        return Outcome('replay', 'FAIL', f'hang: {trace}', None, seconds, hang=True)
    if trace is not None:
        return Outcome('replay', 'FAIL', f'{type(trace).__name__}: {trace}'[:300], None,
                       seconds, traceback=True)
    if 'Traceback' in output:
        return Outcome('replay', 'FAIL', 'Traceback in the output', code, seconds, True)
    if code == 2:
        if len(errors) == 1 and ('cannot play: ' in errors[0] or 'playback failed' in errors[0]):
            return Outcome('replay', 'rejected', errors[0].split(']: ', 1)[-1], code, seconds)
        return Outcome('replay', 'FAIL', f'exit 2 with {len(errors)} error line(s): '
                       f'{" | ".join(errors)[:300]}', code, seconds)
    if code == 0 and not errors:
        return Outcome('replay', 'accepted', '', code, seconds)
    return Outcome('replay', 'FAIL', f'exit code {code}: {" | ".join(errors)[:300]}', code,
                   seconds)


def fleet_task(path: Path):
    """A FitTask for one input, built as steer-fleet builds it (hash, driver id, time)."""
    from steer_fleet import fleet
    from steer_estimator.estimation import FitSettings
    item = fleet.discover_inputs([path])[0]
    try:
        digest = fleet.content_hash(item.path)
    except OSError:
        digest = None
    driver, _ = fleet.driver_id(item.path, 'topic')
    return fleet.FitTask(item.path, item.input_format, digest, 'fuzz', driver,
                         fleet.recorded_at(item.path),
                         FitSettings(population=4, generations=1), 1)


def run_fleet_reader(path: Path, timeout: float, fit: bool) -> Outcome:
    """steer-fleet's reader on one input: task planning and the worker function."""
    from steer_fleet import fleet
    started = time.perf_counter()
    rows, trace = None, None
    with captured() as text:
        try:
            with time_limit(timeout):
                task = fleet_task(path)
                if fit:
                    rows = fleet.fit_input(task)
                else:
                    table, _, error, _, _ = fleet.load_prepared(task)
                    rows = [fleet.error_row(task, error)] if error is not None else None
        except Hang as hang:
            trace = hang
        except BaseException as exc:   # noqa: B902
            trace = exc
    seconds = time.perf_counter() - started
    if isinstance(trace, Hang):
        return Outcome('fleet', 'FAIL', f'hang: {trace}', None, seconds, hang=True)
    if trace is not None:
        return Outcome('fleet', 'FAIL', f'{type(trace).__name__}: {trace}'[:300], None,
                       seconds, traceback=True)
    if 'Traceback' in text['err'] + text['out']:
        return Outcome('fleet', 'FAIL', 'Traceback in the output', None, seconds, True)
    if rows is None:
        return Outcome('fleet', 'accepted (read only)', '', None, seconds)
    if len(rows) != 1:
        return Outcome('fleet', 'FAIL', f'{len(rows)} rows for one input', None, seconds)
    error = rows[0].get('error')
    if error is None:
        return Outcome('fleet', 'accepted', '', None, seconds)
    if isinstance(error, str) and error.strip() and '\n' not in error \
            and error.startswith(str(Path(path).absolute())):
        return Outcome('fleet', 'rejected', error, None, seconds)
    return Outcome('fleet', 'FAIL', f'error row is not one line naming the input: {error!r}'
                   [:300], None, seconds)


# ---------------------------------------------------------------------------- the run

@dataclasses.dataclass
class Case:
    """One damaged input."""

    index: int
    kind: str
    variant: str
    path: Path
    outcomes: List[Outcome] = dataclasses.field(default_factory=list)

    @property
    def failed(self) -> List[Outcome]:
        """The outcomes that failed."""
        return [o for o in self.outcomes if o.status == 'FAIL']


def is_bag_kind(kind: str) -> bool:
    """Whether ``kind`` makes a bag (replay reads it too)."""
    return not kind.startswith('csv_')


def run(cases: int = 200, seed: int = 0, kinds: Optional[Sequence[str]] = None,
        fit_budget: Optional[int] = None, huge_mb: float = 50.0, timeout: float = 120.0,
        workdir: Optional[Path] = None, readers: Sequence[str] = ('steer-fit', 'replay', 'fleet'),
        report: Optional[Callable[[Case], None]] = None) -> dict:
    """Make and run ``cases`` damaged inputs; return the results and the summary.

    Parameters
    ----------
    cases, seed : int
        Number of cases; case ``i`` is made from ``numpy.random.default_rng([seed, i])``.
    kinds : sequence of str, optional
        Damage kinds (default all of :data:`KINDS`), in a weighted round robin.
    fit_budget : int, optional
        Fit at most this many still-valid inputs per reader (default: all).
    huge_mb : float
        Size of the huge CSV files [MB].
    timeout : float
        Seconds per case and reader before it counts as a hang.
    workdir : Path, optional
        Where the cases are written (default a temporary directory, removed).
    readers : sequence of str
        ``steer-fit``, ``replay``, ``fleet``.
    report : callable, optional
        Called with each finished case.
    """
    kinds = list(kinds or KINDS)
    unknown = [k for k in kinds if k not in KINDS]
    if unknown:
        raise ValueError(f'unknown kind(s) {", ".join(unknown)}; known: {", ".join(KINDS)}')
    own = workdir is None
    root = Path(tempfile.mkdtemp(prefix='steer-fuzz-')) if own else Path(workdir)
    started = time.perf_counter()
    fits = collections.Counter()
    results: List[Case] = []
    try:
        base = make_base(root / 'base', huge_mb)
        if fit_budget is None or fit_budget > 0:
            # warm the engine (numba compilation) outside the timed cases
            run_steer_fit(root / 'base' / 'good.csv', 600.0, True)
        for index, kind in enumerate(case_kinds(cases, kinds)):
            rng = np.random.default_rng([seed, index])
            out = root / f'case_{index:05d}'
            variant, path = KINDS[kind](base, rng, out)
            case = Case(index, kind, variant, path)
            for reader in readers:
                if reader == 'replay' and not is_bag_kind(kind):
                    continue
                if reader == 'replay':
                    case.outcomes.append(run_replay(path, timeout))
                    continue
                allowed = fit_budget is None or fits[reader] < fit_budget
                runner = run_steer_fit if reader == 'steer-fit' else run_fleet_reader
                outcome = runner(path, timeout, allowed)
                if outcome.status == 'accepted':
                    fits[reader] += 1
                case.outcomes.append(outcome)
            results.append(case)
            if report is not None:
                report(case)
            shutil.rmtree(out, ignore_errors=True)
    finally:
        if own:
            shutil.rmtree(root, ignore_errors=True)
    wall = time.perf_counter() - started
    return {'cases': results, 'summary': summarize(results, wall)}


def summarize(results: Sequence[Case], wall: float) -> dict:
    """Counts per kind and per reader, exit codes, tracebacks, hangs, times, memory."""
    per_kind = collections.Counter(c.kind for c in results)
    readers: Dict[str, dict] = {}
    for case in results:
        for o in case.outcomes:
            entry = readers.setdefault(o.reader, {'outcomes': collections.Counter(),
                                                  'exit_codes': collections.Counter(),
                                                  'seconds': 0.0, 'slowest': 0.0})
            entry['outcomes'][o.status] += 1
            if o.exit_code is not None:
                entry['exit_codes'][str(o.exit_code)] += 1
            entry['seconds'] += o.seconds
            entry['slowest'] = max(entry['slowest'], o.seconds)
    outcomes = [o for c in results for o in c.outcomes]
    return {
        'cases': len(results), 'per_kind': dict(sorted(per_kind.items())),
        'readers': {r: {'outcomes': dict(e['outcomes']), 'exit_codes': dict(e['exit_codes']),
                        'seconds': round(e['seconds'], 2), 'slowest_s': round(e['slowest'], 2)}
                    for r, e in readers.items()},
        'runs': len(outcomes),
        'failures': sum(1 for o in outcomes if o.status == 'FAIL'),
        'tracebacks': sum(1 for o in outcomes if o.traceback),
        'hangs': sum(1 for o in outcomes if o.hang),
        'wall_s': round(wall, 1),
        'peak_rss_mb': round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
    }


def format_summary(summary: dict) -> str:
    """Human-readable summary."""
    lines = [f'{summary["cases"]} cases, {summary["runs"]} reader runs in {summary["wall_s"]} s '
             f'(peak RSS {summary["peak_rss_mb"]} MB): {summary["failures"]} failure(s), '
             f'{summary["tracebacks"]} traceback(s), {summary["hangs"]} hang(s)', '',
             'cases per kind:']
    for kind, count in summary['per_kind'].items():
        lines.append(f'  {kind:18s} {count:5d}')
    lines += ['', 'per reader:']
    for reader, entry in summary['readers'].items():
        outcomes = ', '.join(f'{k} {v}' for k, v in sorted(entry['outcomes'].items()))
        codes = ', '.join(f'{k}: {v}' for k, v in sorted(entry['exit_codes'].items()))
        lines.append(f'  {reader:10s} {outcomes}' + (f'; exit codes {codes}' if codes else '')
                     + f'; {entry["seconds"]:.1f} s, slowest {entry["slowest_s"]:.1f} s')
    if 'fleet_batch' in summary:
        lines += ['', f'steer-fleet batch: {summary["fleet_batch"]["message"]}']
    return '\n'.join(lines)


# ---------------------------------------------------------------------------- fleet batch

def fleet_batch(count: int, seed: int, huge_mb: float = 5.0, timeout: float = 600.0,
                kinds: Optional[Sequence[str]] = None, workdir: Optional[Path] = None) -> dict:
    """Run the real ``steer-fleet`` on a directory of ``count`` damaged inputs and a good one.

    Returns a dict with ``ok`` (bool), ``message`` and the numbers: every input
    a row, every damaged one either fitted or an error row with one line, the
    good one fitted, exit code 1, no traceback on stderr.
    """
    import pyarrow.parquet as pq
    kinds = [k for k in (kinds or KINDS) if k != 'csv_huge']
    own = workdir is None
    root = Path(tempfile.mkdtemp(prefix='steer-fuzz-fleet-')) if own else Path(workdir)
    try:
        base = make_base(root / 'base', huge_mb)
        fleet_dir = root / 'fleet'
        inputs = []
        for index, kind in enumerate(case_kinds(count, kinds)):
            rng = np.random.default_rng([seed, 10**6 + index])
            _, path = KINDS[kind](base, rng, root / f'case_{index:04d}')
            target = fleet_dir / f'driver_{index % 3}' / f'input_{index:04d}{path.suffix}'
            target.parent.mkdir(parents=True, exist_ok=True)
            shutil.move(str(path), target)
            inputs.append(target)
        good = fleet_dir / 'driver_good' / 'good.csv'
        good.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(base.root / 'good.csv', good)
        out = root / 'profiles.parquet'
        command = [str(Path(sys.executable).with_name('steer-fleet')), str(fleet_dir),
                   '--out', str(out), '--workers', '1', '--dashboard-address', 'none',
                   '--no-progress', '--population', '4', '--generations', '1',
                   '--retries', '0']
        started = time.perf_counter()
        done = subprocess.run(command, capture_output=True, text=True, timeout=timeout,
                              env={**os.environ, 'MPLBACKEND': 'Agg'})
        seconds = time.perf_counter() - started
        problems = []
        if 'Traceback' in done.stderr:
            problems.append('a Traceback on stderr')
        if done.returncode != 1:
            problems.append(f'exit code {done.returncode} (expected 1)')
        rows = pq.read_table(out).to_pylist() if out.exists() else []
        by_input = {r['input']: r for r in rows}
        expected = [str(p.absolute()) for p in inputs] + [str(good.absolute())]
        found = [p for p in expected if p in by_input]
        discovered = len(by_input)
        missing = [p for p in expected if p not in by_input]
        if missing:
            # an input discover_inputs does not take (e.g. a bag directory without
            # metadata.yaml holding no .mcap) is not an input; every other must be a row
            problems.append(f'{len(missing)} input(s) without a row: '
                            + ', '.join(os.path.basename(m) for m in missing[:5]))
        errors = [r for r in rows if r.get('error')]
        bad_errors = [r for r in errors if '\n' in r['error']
                      or not r['error'].startswith(r['input'])]
        if bad_errors:
            problems.append(f'{len(bad_errors)} error row(s) not one line naming the input')
        if by_input.get(str(good.absolute()), {}).get('error', 'missing') is not None:
            problems.append('the good input was not fitted: '
                            f'{by_input.get(str(good.absolute()), {}).get("error", "no row")}')
        message = (f'{len(expected)} inputs ({count} damaged + 1 good), {discovered} rows, '
                   f'{len(errors)} error rows, exit code {done.returncode}, {seconds:.1f} s'
                   + ('; PROBLEMS: ' + '; '.join(problems) if problems else '; ok'))
        return {'ok': not problems, 'message': message, 'inputs': len(expected),
                'rows': discovered, 'error_rows': len(errors), 'found': len(found),
                'exit_code': done.returncode, 'seconds': round(seconds, 1),
                'stderr_tail': done.stderr[-2000:]}
    finally:
        if own:
            shutil.rmtree(root, ignore_errors=True)


# ---------------------------------------------------------------------------- command line

@contextlib.contextmanager
def ros_domain():
    """Keep ``ROS_DOMAIN_ID`` when it is set, else take a free one in turn (steer_common.domains)."""
    if os.environ.get('ROS_DOMAIN_ID'):
        yield os.environ['ROS_DOMAIN_ID']
        return
    from steer_common import domains
    with domains.domain_id() as domain_id:
        os.environ['ROS_DOMAIN_ID'] = str(domain_id)
        yield domain_id


def main(argv=None) -> int:
    """Run the fuzz from the command line; 0 when nothing failed."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--cases', type=int, default=1000)
    parser.add_argument('--seed', type=int, default=0)
    parser.add_argument('--kinds', default=None,
                        help='comma-separated damage kinds (default all): ' + ', '.join(KINDS))
    parser.add_argument('--fit-budget', type=int, default=None, metavar='B',
                        help='fit at most B still-valid inputs per reader (default all)')
    parser.add_argument('--huge-mb', type=float, default=50.0)
    parser.add_argument('--timeout', type=float, default=120.0)
    parser.add_argument('--fleet-batch', type=int, default=12, metavar='N',
                        help='damaged inputs of the steer-fleet batch run (0: none)')
    parser.add_argument('--readers', default='steer-fit,replay,fleet')
    parser.add_argument('--json', metavar='OUT.json')
    parser.add_argument('--keep', metavar='DIR', help='write the cases here and keep them')
    parser.add_argument('--verbose', action='store_true', help='one line per case')
    args = parser.parse_args(argv)
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    os.environ.setdefault('MPLBACKEND', 'Agg')

    def report(case):
        for o in case.outcomes:
            if o.status == 'FAIL' or args.verbose:
                print(f'case {case.index} {case.kind} [{case.variant}] {o.reader}: {o.status} '
                      f'{o.detail}', flush=True)

    with ros_domain():
        result = run(args.cases, args.seed, args.kinds.split(',') if args.kinds else None,
                     args.fit_budget, args.huge_mb, args.timeout,
                     Path(args.keep) if args.keep else None, args.readers.split(','), report)
    summary = result['summary']
    ok = summary['failures'] == 0
    if args.fleet_batch:
        batch = fleet_batch(args.fleet_batch, args.seed)
        summary['fleet_batch'] = {k: v for k, v in batch.items() if k != 'stderr_tail'}
        ok = ok and batch['ok']
        if not batch['ok']:
            print(batch['stderr_tail'])
    print()
    print(format_summary(summary))
    if args.json:
        Path(args.json).write_text(json.dumps(summary, indent=2) + '\n')
    return 0 if ok else 1


if __name__ == '__main__':
    sys.exit(main())
