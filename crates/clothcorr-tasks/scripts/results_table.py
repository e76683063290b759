import json,os
# The README's Evaluation table from eval_all.sh's output; run from the repository root.
R='out/eval/results'
thesis={'fold-aligned':'FFN 4.26 ± 2.62 · FFAN 5.54 ± 1.71 · HAC-Cloth (GT flow) 5.87','fold-easy':'FFAN (GT flow in RANSAC) / FFN: thesis Fig. 4.7 (plot only)','fold-medium':'thesis Fig. 4.7 (plot only)','fold-hard':'thesis Fig. 4.7 (plot only)','fold-multistep':'FFN 37.97 (no subgoals; 25.04 with) · HAC-Cloth 25.74','smooth-crumpled':'NI: VCD ≈ HAC-Cloth (Fig. 5.7, plot only)','smooth-flipped':'NI: HAC-Cloth > VCD (Fig. 5.7, plot only)','smooth-align':'NI: GT flow 0.952 · goal points 0.902 · no corr. 0.899 · est. flow 0.776'}
times={}
for l in open(R+'/times.txt'):
    p=l.split()
    if len(p)==4 and p[3]=='s': times[(p[0],p[1])]=float(p[2])
print('| suite | policy | horizon | particle dist. mm | sym. mm | aligned mm | NI | coverage | success @5/10/20 mm (judged) | eval wall s | thesis |')
print('| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |')
for s in ['fold-aligned','fold-easy','fold-medium','fold-hard','fold-multistep','smooth-crumpled','smooth-flipped','smooth-align']:
  for p in ['oracle-flow','oracle-replay','random']:
    f=f'{R}/{s}_{p}.json'
    if not os.path.exists(f): continue
    e=json.load(open(f)); m=e['summary']
    st=lambda k,d=2: f"{m[k]['mean']:.{d}f} ± {m[k]['std']:.{d}f}"
    sc=m['success']
    j={'particle_distance':'plain','aligned':'aligned','symmetric':'sym.'}[sc['judged_on']]
    print(f"| {s} | {p} | {e['horizon']} | {st('particle_distance_mm')} | {st('particle_distance_sym_mm')} | {st('particle_distance_aligned_mm')} | {st('ni',3)} | {st('coverage',3)} | {100*sc['at_5mm']:.0f}/{100*sc['at_10mm']:.0f}/{100*sc['at_20mm']:.0f} % ({j}) | {times.get((s,p),float('nan')):.0f} | {thesis[s] if p=='oracle-flow' else ''} |")
