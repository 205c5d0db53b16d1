#!/bin/bash
P=".venv/bin/python tools/probe_fallback_variants.py --vo-ckpt pipeline/weights/vo.pt --variant ratio2:length_outlier_ratio=2 --variant ratio2-opposed:length_outlier_ratio=2,opposed=direction"
$P --world bench-out/shipped/world-val --runs bench-out/shipped/val-lenblend/runs --seqs 40,41,42,43 > bench-out/probe/out_val.md 2> bench-out/probe/out_val.err
$P --world bench-out/shipped/world-hard --runs bench-out/shipped/hard-lenblend/runs --seqs 44,45,46,47 > bench-out/probe/out_hard.md 2> bench-out/probe/out_hard.err
$P --world bench-out/shipped/world-val-s1 --runs bench-out/shipped/val-lenblend-s1/runs --seqs 40,41,42,43 > bench-out/probe/out_val1.md 2> bench-out/probe/out_val1.err
$P --world bench-out/shipped/world-hard-s1 --runs bench-out/shipped/hard-lenblend-s1/runs --seqs 44,45,46,47 > bench-out/probe/out_hard1.md 2> bench-out/probe/out_hard1.err
