"""The AD-VO benchmark behind `tools/benchmark_vo.py` (not installed:
the scripts put tools/ on sys.path). One concept per module:

- `sequences`: the KITTI split (00-07 train, 08-10 test), their lengths, the real-KITTI layout check
- `profiles`: the smoke / mini / full budgets, their flag overrides, training slices and workload
- `rows`: the table's rows, what each learned row reads and its training config
- `paper`: the paper's own Tables 1-2
- `state`: WORK/benchmark.json (settings, step timings), the clock, the machine
- `data`: synthetic world, depth net and disparity cache of a run
- `runs`: every row trained and run on 08-10 (and on training slices), the constant reference
- `evaluation`: devkit evaluation, the ordering check, the GT-path-length scale diagnostic
- `skill`: motion skill of the runs against the constant predictor
- `speed`: frames/s and fraction of the matmul peak of the nets
- `projection`: wall time of another profile from a run's step timings
- `tables`, `plots`, `report`: WORK/report.md and WORK/report.json
- `benchmark`: one whole run, step after step
"""
