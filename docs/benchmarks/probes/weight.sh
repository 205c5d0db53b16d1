#!/bin/bash
P=".venv/bin/python tools/probe_fallback_variants.py --vo-ckpt pipeline/weights/vo.pt --variant w0.6:blend=0.6 --variant w0.75:blend=0.75"
$P --world bench-out/shipped/world-val --runs bench-out/shipped/val-coupling/runs --seqs 40,41,42,43 > bench-out/probe/w_val.md 2> bench-out/probe/w_val.err
$P --world bench-out/shipped/world-hard --runs bench-out/shipped/hard-coupling/runs --seqs 44,45,46,47 > bench-out/probe/w_hard.md 2> bench-out/probe/w_hard.err
$P --world bench-out/shipped/world-val-s1 --runs bench-out/shipped/val-lenblend-s1/runs --seqs 40,41,42,43 > bench-out/probe/w_val1.md 2> bench-out/probe/w_val1.err
$P --world bench-out/shipped/world-hard-s1 --runs bench-out/shipped/hard-lenblend-s1/runs --seqs 44,45,46,47 > bench-out/probe/w_hard1.md 2> bench-out/probe/w_hard1.err
