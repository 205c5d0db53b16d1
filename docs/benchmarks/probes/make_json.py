import json
from pathlib import Path
P = Path("bench-out/probe"); W = Path("bench-out/shipped")
def advo(label, drives):
    d = json.loads((W / label / "report.json").read_text())
    return {"command": d["command"], "precision": d["precision"], "world_seed": d.get("world_seed", 0),
            "advo_run_t_err_pct": {n: d["trajectories"]["advo run"][n]["t_err_pct"] for n in drives},
            "advo_run_r_err_deg_per_m": {n: d["trajectories"]["advo run"][n]["r_err_deg_per_m"] for n in drives},
            "classical_gt_scale_t_err_pct": {n: d["trajectories"]["classical (GT scale)"][n]["t_err_pct"] for n in drives},
            "per_frame": d["hard_frames"], "depth_abs_rel": d.get("depth", {}).get("kitti", {}).get("abs_rel")}
out = {
    "what": "advo run's step-length blend (fallback.length_blend): every read pair's step length moved W of the way toward the metric length of the tracker's own step (step_scale of its triangulated points on the cached depth, taken to camera 0), AD-VO's direction of travel kept. SYNTHETIC-world numbers, not KITTI numbers. fp32 on an AMD EPYC without AVX-512 (AVX2 only), 2 cores.",
    "rule": (P / "rule.md").read_text(),
    "offline": {"how": "bench-out/probe/{gate_probe,lengths,oracle}.py (not committed): apply_classical_fallback on the stored caches of bench_shipped's val-blend-fast / hard-blend-fast runs (the default reproduces them to 5e-11); tools/probe_fallback_variants.py does the same for any setting",
                "first_family_gated_translation_and_blend_cap": json.loads((P / "gate_probe.json").read_text()),
                "second_family_lengths": json.loads((P / "lengths.json").read_text()),
                "oracle": json.loads((P / "oracle.json").read_text())},
    "end_to_end": {"val-lenblend": advo("val-lenblend", ["40", "41", "42", "43", "80", "81"]),
                   "hard-lenblend": advo("hard-lenblend", ["44", "45", "46", "47", "84", "85"]),
                   "previous_default_same_machine": "docs/benchmarks/rotation_blend.json, reproduction_avx2_fp32"},
    "replication_world_seed1": {"how": "bench_shipped --world-seed 1 with the new default; the other arm by tools/probe_fallback_variants.py --variant no-length-blend:length_blend=0 on the same runs",
                                "val-lenblend-s1": advo("val-lenblend-s1", ["40", "41", "42", "43", "80", "81"]),
                                "hard-lenblend-s1": advo("hard-lenblend-s1", ["44", "45", "46", "47", "84", "85"]),
                                "probe_val": (P / "s1_val_probe.md").read_text(), "probe_hard": (P / "s1_hard_probe.md").read_text()},
}
t = W / "test-lenblend" / "report.json"
if t.exists():
    out["test_for_the_record"] = advo("test-lenblend", ["08", "09", "10", "90", "91"])
Path("docs/benchmarks/length_blend.json").write_text(json.dumps(out, indent=1) + "\n")
print("ok", list(out))
