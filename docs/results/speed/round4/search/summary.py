import csv, glob, os, collections
res = collections.defaultdict(dict)
for d in sorted(glob.glob('*-s*/')):
    name, seed = d.rstrip('/').rsplit('-s', 1)
    f = d + 'evals.csv'
    if not os.path.exists(f): continue
    rows = list(csv.DictReader(open(f)))
    hit = next((int(r['env_steps']) for r in rows if float(r['return_mean']) >= -6.0), None)
    done = os.path.exists(d + 'done.json')
    last = int(rows[-1]['env_steps']) if rows else 0
    best = max(float(r['return_mean']) for r in rows) if rows else None
    res[name][seed] = (hit if hit else (f'>{last}' if done else f'..{last}'), round(best, 2))
for n, v in res.items():
    print(n.ljust(14), '  '.join(f's{s}: {v[s][0]} (best {v[s][1]})' for s in sorted(v)))
