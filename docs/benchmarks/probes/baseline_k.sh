#!/bin/bash
# advo baseline --scale gt with heading_coupling 1 on the val / hard windows (bench_shipped's renders)
echo "heading_coupling: 1.0" > bench-out/probe/k1.yaml
for s in "world-val 40 41 42 43" "world-hard 44 45 46 47"; do set -- $s; w=$1; shift
  for q in "$@"; do .venv/bin/advo -q baseline --data bench-out/shipped/$w --seq $q --out bench-out/probe/bl-k1 --scale gt --config bench-out/probe/k1.yaml; done
done
