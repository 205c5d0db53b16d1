#!/bin/bash
for k in 0.5 1.0; do
P=".venv/bin/python bench-out/probe/coupling.py $k --vo-ckpt pipeline/weights/vo.pt"
$P --world bench-out/shipped/world-val --runs bench-out/shipped/val-lenblend/runs --seqs 40,41,42,43 > bench-out/probe/cpl${k}_val.md 2> bench-out/probe/cpl${k}_val.err
$P --world bench-out/shipped/world-hard --runs bench-out/shipped/hard-lenblend/runs --seqs 44,45,46,47 > bench-out/probe/cpl${k}_hard.md 2> bench-out/probe/cpl${k}_hard.err
$P --world bench-out/shipped/world-val-s1 --runs bench-out/shipped/val-lenblend-s1/runs --seqs 40,41,42,43 > bench-out/probe/cpl${k}_val1.md 2> bench-out/probe/cpl${k}_val1.err
$P --world bench-out/shipped/world-hard-s1 --runs bench-out/shipped/hard-lenblend-s1/runs --seqs 44,45,46,47 > bench-out/probe/cpl${k}_hard1.md 2> bench-out/probe/cpl${k}_hard1.err
done
