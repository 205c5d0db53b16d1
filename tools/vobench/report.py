"""WORK/report.md and WORK/report.json of a finished run: one function per section of the markdown."""
from __future__ import annotations

import json
import math
import os
from dataclasses import asdict
from pathlib import Path

from .evaluation import check_ordering
from .paper import PAPER_KEYS, paper_methods
from .profiles import Profile, train_plan, workload
from .projection import cpu_share, project_profiles, sum_steps
from .rows import LABELS, ROWS, reversal_note
from .sequences import kitti_lengths
from .state import State, machine_info
from .tables import format_g, format_scaled, format_seconds, format_skill, format_table


def write_report(work: Path, state: State, prof: Profile, methods: dict, speed: dict, command: str, wall_s: float,
                 tests: list[tuple[str, int]], kitti: str | None, skills: dict | None = None,
                 scaled: dict | None = None) -> Path:
    """Write both files; ``command``: the run's command line as the report shows it. Returns report.md."""
    from advo.depth.engine.atomic import atomic_write_text

    lengths = kitti_lengths()
    steps = state.steps
    measured = workload(prof, lengths)
    projections = {} if kitti else project_profiles(steps, prof, lengths)  # the profiles are synthetic-world budgets
    order = check_ordering(methods)
    machine = state.data.get("machine") or machine_info()
    md = (_header(work, state, prof, command, machine, wall_s, kitti) + _budget(prof, tests, kitti, lengths, measured)
          + _results(methods, order, tests) + _motion_skill(skills) + _scaled(scaled, tests) + _paper(kitti)
          + _training(steps) + _trajectories(tests) + _speed(speed, steps) + _timings(steps)
          + _projections(projections, steps, machine) + _notes(kitti))
    report_md = work / "report.md"
    atomic_write_text(report_md, "\n".join(md))
    report = {"profile": asdict(prof), "command": command, "machine": machine, "kitti": kitti,
              "wall_s_this_invocation": round(wall_s, 1), "wall_s_all_steps": round(_step_total(steps), 1),
              "tests": dict(tests), "workload": measured, "table": methods, "ordering": order, "motion_skill": skills, "scaled_to_gt_path": scaled,
              "paper_real_kitti_not_comparable": paper_methods(), "speed": speed, "steps": steps,
              "projections": projections,
              "plots": sorted(str(p.relative_to(work)) for p in (work / "eval").glob("*.png"))}
    atomic_write_text(work / "report.json", json.dumps(_finite(report), indent=2) + "\n")
    return report_md


def _step_total(steps: dict) -> float:
    return sum(v["seconds"] for v in steps.values())


def _header(work: Path, state: State, prof: Profile, command: str, machine: dict, wall_s: float,
            kitti: str | None) -> list[str]:
    world = "real KITTI odometry images" if kitti else "advo's synthetic world along the real KITTI trajectories"
    md = [f"# AD-VO benchmark, profile `{prof.name}` ({world})", "",
          f"Command: `{command}`  ", f"Work folder: `{work}`  ",
          f"Machine: {machine['cpu']}, {machine['cores']} cores, torch {machine['torch']} ({machine['torch_threads']} threads)"
          + (f", GPU {machine['gpu']}" if machine.get("gpu") else "") + f", load average at start {machine['load_average_at_start']}  ",
          f"Wall time: {format_seconds(wall_s)} this invocation; {format_seconds(_step_total(state.steps))} summed over all "
          f"steps of the run ({len(state.data['invocations'])} invocation(s)).", ""]
    if prof.name == "smoke":
        md += ["**Smoke profile: a plumbing check. The networks are barely trained; the numbers mean nothing.**", ""]
    return md


def _budget(prof: Profile, tests: list[tuple[str, int]], kitti: str | None, lengths: dict[str, int],
            measured: dict[str, int]) -> list[str]:
    return ["## Budget", "",
            f"- size {prof.size[0]}x{prof.size[1]} (render, depth net, VO nets)",
            "- training: " + ("KITTI 00-07, whole" if kitti else
                              f"{len(train_plan(prof, lengths))} sequences: {prof.train_slices} slice(s) x "
                              f"{prof.train_frames or 'all'} frames of each of 00-07 ({measured['train_frames']} frames)"),
            "- test: " + ", ".join(f"{s} first {n} frames" for s, n in tests),
            f"- depth: {prof.depth_encoder}, {prof.depth_epochs} epoch(s) x {prof.depth_steps or 'all'} steps of "
            f"{prof.depth_batch}, Adam {prof.depth_lr:g} (Godard's loss and augmentation)",
            f"- VO rows: {prof.vo_epochs} epoch(s) over {measured['triples_per_epoch']} triples, batch {prof.vo_batch}, "
            + (f"Adam {prof.vo_lr:g} halved every {prof.vo_lr_step} epoch(s)" if not prof.vo_overrides else
               f"Adam {prof.vo_lr:g} with " + ", ".join(f"{k}={v}" for k, v in prof.vo_overrides))
            + ", alpha 350 (every learned row the same)"] + [f"- {n}" for n in [reversal_note(prof, bool(kitti))] if n] + [""]


def _results(methods: dict, order: dict, tests: list[tuple[str, int]]) -> list[str]:
    """The table in the paper's layout and the paper's ordering checked on it."""
    md = ["## Table 1-2 layout: t_err [%] / r_err [deg/m] (KITTI devkit, 100..800 m sub-sequences)", "",
          format_table({LABELS[k]: m for k, m in methods.items()}, [s for s, _ in tests]), "",
          "avg: pooled over all sub-sequences of 08-10 (the devkit's mean); std: spread of the per-sequence "
          "errors weighted by their number of sub-sequences. '-': no value (e.g. a sequence shorter than 100 m).", ""]
    md += ["### Expected ordering (paper): AD-VO < D-VO (SO) < D-VO (no SO) in translation error", "",
           f"- {order['text']}",
           "- per sequence: " + ", ".join(f"{s} {'holds' if v else 'does not hold' if v is False else 'n/a'}"
                                          for s, v in order["per_sequence"].items())]
    if order["holds"] is False:
        md += ["- The paper's ordering is NOT reproduced by this run. It is reported as measured, not tuned for. "
               "See the motion skill below (does each net read motion from its input, or output the average "
               "motion?), the training summary (final training losses, epochs) and the oracle row for how far "
               "each net is from what its input allows."]
    return md


def _motion_skill(skills: dict | None) -> list[str]:
    if not skills:
        return []
    ref = skills["reference"]
    return ["", "### Motion skill: per-frame motion against the constant predictor (`vo/skill.py`)", "",
            f"skill = 1 - MSE / MSE of always predicting the training set's mean frame-to-frame motion "
            f"({ref['trans'][2]:.3f} m forward, yaw {ref['euler'][1]:.4f} rad): 1 is perfect, 0 means the net "
            "outputs its training average whatever it sees, below 0 is worse than that. Test: 08-10 pooled; "
            "train: " + ", ".join(next((e['train']['sequences'] for e in skills['rows'].values() if e.get('train')), []))
            + " (sequences the nets were fitted to). A net with train skill well above its test skill has memorised "
            "its training streets; a mean forward step above the truth is a scale error that t_err inherits "
            "(skip-ordering trains on 2-frame steps too, so a net that cannot see the step size drifts towards "
            "the mean of 1- and 2-frame steps).", ""] + format_skill(skills)


def _scaled(scaled: dict | None, tests: list[tuple[str, int]]) -> list[str]:
    if not scaled:
        return []
    md = ["", "### Diagnostic: every row with its scale from the GT path length (uses the ground truth)", "",
          "Each run's translations multiplied, per sequence, by the GT path length over the predicted path "
          "length (`scale_to_gt_path`), then evaluated again; r_err does not change. What is left is the "
          "error in direction and in the frame-to-frame variation of the step: if the ordering holds here "
          "but not above, the rows differ above by a global scale bias.", ""]
    return md + format_scaled(scaled, [s for s, _ in tests]) + ["", f"- scaled: {scaled['ordering']['text']}"]


def _paper(kitti: str | None) -> list[str]:
    note = ("the paper's own numbers, real KITTI (same sequences; our networks and training budget differ)" if kitti else
            "the paper's own numbers: REAL KITTI, NOT COMPARABLE with the synthetic-world numbers above")
    return ["", f"### {note}", "", format_table(paper_methods(), exact=True), "",
            f"Paper's ordering: {check_ordering({k: paper_methods()[v] for k, v in PAPER_KEYS.items()})['text']}.", ""]


def _training(steps: dict) -> list[str]:
    md = ["## Training summary", "", "| row | epochs | triples seen | final train loss | rot part | trans part | seconds |",
          "|---|---|---|---|---|---|---|"]
    for row in ROWS:
        t = steps.get(f"vo-train:{row.key}")
        if t:
            md.append(f"| {row.key} | {t['epochs']} | {t['triples']} | {format_g(t.get('final_train_loss'))} | "
                      f"{format_g(t.get('final_train_rot'))} | {format_g(t.get('final_train_trans'))} | {t['seconds']:.0f} |")
    if "depth" in steps:
        d = steps["depth"]
        md += ["", f"Depth net: {d['steps']} steps, {d['images_per_s']} images/s, final loss {format_g(d.get('final_loss'))}, "
                   f"{d['seconds']:.0f} s."]
    return md


def _trajectories(tests: list[tuple[str, int]]) -> list[str]:
    return ["", "## Trajectories (x-z, like the paper's Fig. 3)", "", "![08-10](eval/fig3_xz.png)", "",
            "Per sequence (full extent, every row): " + ", ".join(f"[{s}](eval/{s}_trajectory.png)" for s, _ in tests)
            + "; error curves: " + ", ".join(f"[{s}](eval/{s}_errors.png)" for s, _ in tests) + ", [all](eval/all_errors.png).", ""]


def _speed(speed: dict, steps: dict) -> list[str]:
    md = [f"## Speed ({speed['device']}; fp32 matmul peak measured in this run: {speed['matmul_peak_gflops']} GFLOP/s, "
          f"{speed['matmul']}; torch threads {speed['torch_threads']})", "",
          "| what | frames/s (median) | frames/s (best) | GFLOP/frame | GFLOP/s | fraction of matmul peak |", "|---|---|---|---|---|---|"]
    for r in speed["rows"]:
        md.append(f"| {r['what']} | {r['fps_median']} | {r['fps_best']} | {r['gflop_per_frame']} | {r['gflops_median']} | "
                  f"{100 * r['peak_fraction']:.1f} % |")
    md += ["", "Per row, whole test sequences (vo run: batch 32 from the cache / images; baseline: frame by frame):", ""]
    for row in ROWS:
        pre = f"baseline:{row.key}" if row.kind == "baseline" else f"vo-run:{row.key}"
        s, n = sum_steps(steps, pre, "seconds"), sum_steps(steps, pre, "frames")
        if n:
            md.append(f"- {row.key}: {n / s:.1f} frames/s ({int(n)} frames in {s:.1f} s, incl. start-up)")
    return md


def _timings(steps: dict) -> list[str]:
    """Seconds per step, the per-sequence steps of a row summed."""
    md = ["", "## Step timings", "", "| step | seconds |", "|---|---|"]
    groups: dict[str, float] = {}
    for k, v in steps.items():
        key = k.split(":")[0] + (f" {k.split(':')[1]}" if k.startswith(("vo-", "baseline")) else "")
        groups[key] = groups.get(key, 0.0) + v["seconds"]
    return md + [f"| {k} | {v:.1f} |" for k, v in groups.items()]


def _projections(projections: dict, steps: dict, machine: dict) -> list[str]:
    if not projections:
        return []
    md = ["", "## Projected wall time on this machine (rates measured in this run)", ""]
    for name, p in projections.items():
        md.append(f"- `{name}`: " + ("not projectable (a stage has no timing)" if p is None else
                                     f"{format_seconds(p['total_s'])} at this run's share of the machine; "
                                     f"{format_seconds(p['cpu_bound_s'])} of CPU time per core"))
    share = cpu_share(steps)
    md += ["", "Per-frame stages scale with frames, training with images/triples seen plus the start-up "
               "cost measured here (so a projection from a tiny run over-weights start-up and warm-up). "
               f"The steps got {share:.0%} of the {os.cpu_count()} cores on average (CPU seconds per "
               f"wall second; load average at start {machine['load_average_at_start']}). CPU time per core is "
               "what the run would take alone if its CPU work stayed the same; on an oversubscribed machine "
               "torch's threads spin while they wait, so both figures overstate an idle-machine run."]
    if share < 0.8:
        md += ["", f"**Warning: this run had only {share:.0%} of the machine (other jobs were running): "
                   "its timings and projections do not describe an idle machine.**"]
    return md


def _notes(kitti: str | None) -> list[str]:
    return ["", "## Notes", "",
            "- Synthetic-world numbers are not comparable with any KITTI number: other images, exact "
            "calibration, no dynamic objects, far fewer training frames." if not kitti else
            "- Real KITTI images; frame budgets do not apply (the stages read whole sequences).",
            "- Classical rows: `advo baseline` (OpenCV tracks, 5-point RANSAC); GT-scale row uses one global factor "
            "from the ground truth's position range, as the paper treats VISO2-M.",
            "- Flow-VO: Farneback flow of each pair as input (the P-CNN / Flowdometry role), not P-CNN itself.",
            "- Oracle row: AD-VO trained and run on the synthetic world's exact disparity (n/a on real KITTI).",
            ""]


def _finite(x):
    """``x`` with every NaN / inf float as None (strict JSON)."""
    if isinstance(x, dict):
        return {k: _finite(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_finite(v) for v in x]
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x
