#!/usr/bin/env python3
"""Tables of ``sensors_15ms.py mc`` runs (their ``--json`` files named ``mc_noisy_*.json`` / ``mc_clean_*.json``).

usage: sensors_report.py [--dir DIR] [--seeds LO-HI] [--drivers D] [--published]
Per (driver, T, sensor noise, set): mean signed error +- its standard error over seeds,
mean |error|/sigma / 2-sigma coverage / median stated relative sigma, published count;
and the paired noise effect (noisy estimate / noise-free estimate - 1, same drive)."""
import argparse, collections, glob, json
import numpy as np
Q = ('G*K_p', 'G*K_c', 'K_t', 'T_I', 'T_L')
LABEL = {'a0': 'a, moment_std 0', 'd': 'd: +yaw+head+a_y'}
p = argparse.ArgumentParser(); p.add_argument('--seeds', default='100-107')
p.add_argument('--published', action='store_true', help='only fits not refused')
p.add_argument('--drivers', default='smooth,random')
p.add_argument('--dir', default='/tmp', help='where the mc_noisy_*.json / mc_clean_*.json are')
a = p.parse_args(); lo, hi = map(int, a.seeds.split('-'))
fits = {}   # (driver, T, noise, set, seed) -> fit
for path in sorted(glob.glob(a.dir.rstrip('/') + '/mc_*.json')):
    noise = 'realistic' if '/mc_noisy_' in path else 'none'
    for row in json.load(open(path))['rows']:
        if not lo <= row['seed'] <= hi or row['driver'] not in a.drivers.split(','):
            continue
        for f in row['fits']:
            fits[(row['driver'], row['duration'], noise, f['set'], row['seed'])] = f
groups = collections.defaultdict(list)
for (d, T, n, s, seed), f in fits.items():
    if 'error' in f or (a.published and f['refusal'] is not None):
        continue
    groups[(d, T, n, s)].append(f)
order = lambda k: (k[0] != 'smooth', -k[1], k[2] != 'realistic', k[3])
ms = lambda e: f'{100*np.mean(e):+.1f} ± {100*np.std(e, ddof=1)/np.sqrt(len(e)):.1f} %' if len(e) > 1 else '-'
pub = lambda k: f"{sum(fits[kk]['refusal'] is None for kk in fits if kk[:4] == k)}/{sum(1 for kk in fits if kk[:4] == k)}"
print(f"seeds {lo}-{hi}; {'published fits only' if a.published else 'all fits, published or refused'}\n")
print('Mean signed error ± standard error over seeds:\n')
print('| driver | T | sensor noise | set | n | published | ' + ' | '.join(Q) + ' |')
print('|---|---|---|---|---|---|' + '---|' * len(Q))
for k in sorted(groups, key=order):
    m = groups[k]
    print(f'| {k[0]} | {k[1]:.0f} s | {k[2]} | {LABEL[k[3]]} | {len(m)} | {pub(k)} | '
          + ' | '.join(ms([f['quantities'][q]['error'] for f in m]) for q in Q) + ' |')
print('\nMean |error|/σ / 2σ coverage / median stated relative σ:\n')
print('| driver | T | sensor noise | set | ' + ' | '.join(Q) + ' |')
print('|---|---|---|---|' + '---|' * len(Q))
for k in sorted(groups, key=order):
    cells = []
    for q in Q:
        qs = [f['quantities'][q] for f in groups[k]]
        z = np.array([abs(x['z']) for x in qs if x['z'] is not None])
        r = [x['rel_std'] for x in qs if x['rel_std'] is not None]
        cells.append(f'{z.mean():.2f} / {100*np.mean(z <= 2):.0f} % / {100*np.median(r):.3g} %' if z.size else '-')
    print(f'| {k[0]} | {k[1]:.0f} s | {k[2]} | {LABEL[k[3]]} | ' + ' | '.join(cells) + ' |')
print('\nPaired noise effect, realistic vs none on the same drive (estimate ratio - 1), mean ± SE [median]:\n')
print('| driver | T | set | n | ' + ' | '.join(Q) + ' |')
print('|---|---|---|---|' + '---|' * len(Q))
keys = sorted({k[:2] + (k[3],) for k in groups}, key=lambda k: (k[0] != 'smooth', -k[1], k[2]))
for d, T, s in keys:
    pairs = []
    for seed in range(lo, hi + 1):
        fn, fc = fits.get((d, T, 'realistic', s, seed)), fits.get((d, T, 'none', s, seed))
        if not fn or not fc or 'error' in fn or 'error' in fc:
            continue
        if a.published and (fn['refusal'] or fc['refusal']):
            continue
        pairs.append((fn, fc))
    cells = []
    for q in Q:
        r = [fn['quantities'][q]['value'] / fc['quantities'][q]['value'] - 1 for fn, fc in pairs]
        cells.append(ms(r) + f' [{100*np.median(r):+.1f}]' if len(r) > 1 else '-')
    print(f'| {d} | {T:.0f} s | {LABEL[s]} | {len(pairs)} | ' + ' | '.join(cells) + ' |')
print('\nRefusals / errors:\n')
for k in sorted({kk[:4] for kk in fits}, key=order):
    c = collections.Counter()
    for kk, f in fits.items():
        if kk[:4] != k: continue
        if 'error' in f: c['error: ' + f['error'][:60]] += 1
        elif f['refusal'] is None: c['published'] += 1
        else:
            t = f['refusal']
            c['refused: ' + (t.split('the driver: ')[1].split(' is known')[0] if 'the driver: ' in t else t[:50])] += 1
    print(f'- {k[0]} {k[1]:.0f} s {k[2]} {LABEL[k[3]]}: ' + ', '.join(f'{x} x{y}' for x, y in sorted(c.items())))
